#include "skyshade/base/write_file.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

#include "skyshade/base/read_file.hpp"
#include "skyshade/base/unique_fd.hpp"
#include "skyshade/error.hpp"

namespace skyshade {
namespace {

// write() may write less than asked (signals, pipes); EINTR is retried.
void write_all(int fd, std::string_view bytes, const std::string& temporary, const std::string& what) {
  while (!bytes.empty()) {
    const ssize_t n = ::write(fd, bytes.data(), bytes.size());
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw IoError("error writing " + what + " '" + temporary + "': " + std::strerror(errno));
    bytes.remove_prefix(static_cast<std::size_t>(n));
  }
}

}  // namespace

void write_file_replacing(const std::string& path, std::string_view bytes, const std::string& what) {
  if (path.empty()) throw IoError("no path given for " + what);
  refuse_to_replace_non_regular(path, what);
  const std::string temporary = path + ".tmp";
  // O_NOFOLLOW | O_NONBLOCK: a symlink or a FIFO left at the temporary's name fails here
  // instead of redirecting or blocking the write.
  UniqueFd fd(::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC | O_NOFOLLOW | O_NONBLOCK, 0644));
  if (!fd) throw IoError("cannot write " + what + " '" + temporary + "': " + std::strerror(errno));
  try {
    write_all(fd.get(), bytes, temporary, what);
    // A rename without fsync may reach the disk before the data: after a power cut the new name
    // could hold nothing.
    if (::fsync(fd.get()) != 0) throw IoError("error writing " + what + " '" + temporary + "': " + std::strerror(errno));
    if (::close(fd.release()) != 0)
      throw IoError("error writing " + what + " '" + temporary + "': " + std::strerror(errno));
    if (std::rename(temporary.c_str(), path.c_str()) != 0)
      throw IoError("cannot rename '" + temporary + "' to '" + path + "': " + std::strerror(errno));
  } catch (...) {
    std::remove(temporary.c_str());
    throw;
  }
}

}  // namespace skyshade
