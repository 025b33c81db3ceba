#include "skyshade/base/read_file.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

#include "skyshade/base/resource_limits.hpp"
#include "skyshade/base/unique_fd.hpp"
#include "skyshade/error.hpp"

namespace skyshade {
std::string file_type_name(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a regular file";
}

void refuse_to_replace_non_regular(const std::string& path, const std::string& what) {
  if (struct stat st {}; ::stat(path.c_str(), &st) == 0 && !S_ISREG(st.st_mode))
    throw IoError("refusing to write " + what + " '" + path + "': it exists and is " + file_type_name(st.st_mode) +
                  ", not a regular file");
}

namespace {

// Throws IoError unless st describes a regular file of at most max_bytes.
void check_regular(const struct stat& st, const std::string& path, std::uint64_t max_bytes, const std::string& what) {
  if (!S_ISREG(st.st_mode)) throw IoError(what + " '" + path + "' is " + file_type_name(st.st_mode) + ", not a regular file");
  if (static_cast<std::uint64_t>(st.st_size) > max_bytes)
    throw LimitExceeded("max_file_bytes", what + " '" + path + "' is too large: " + std::to_string(st.st_size) +
                                              " bytes (at most " + std::to_string(max_bytes) + ")");
}

}  // namespace

void require_regular_file(const std::string& path, const std::string& what, std::uint64_t max_bytes) {
  max_bytes = file_size_cap(max_bytes);
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) throw IoError("cannot open " + what + " '" + path + "': " + std::strerror(errno));
  check_regular(st, path, max_bytes, what);
}

template <typename Bytes>
Bytes read_regular_file(const std::string& path, std::uint64_t max_bytes, const std::string& what) {
  max_bytes = file_size_cap(max_bytes);
  require_regular_file(path, what, max_bytes);
  // O_NONBLOCK: should the path turn into a FIFO after the check, open() must not wait for a
  // writer; fstat() below then refuses it.
  const UniqueFd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK));
  if (!fd) throw IoError("cannot open " + what + " '" + path + "': " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd.get(), &st) != 0) throw IoError("cannot stat " + what + " '" + path + "': " + std::strerror(errno));
  check_regular(st, path, max_bytes, what);
  Bytes content(static_cast<std::size_t>(st.st_size), 0);
  std::size_t have = 0;
  for (;;) {
    if (have == content.size()) {
      // The file may have grown since fstat: read on, but never past the cap.
      if (have > max_bytes) break;
      content.resize(std::min<std::uint64_t>(max_bytes + 1, have + 65536));
      if (have == content.size()) break;
    }
    const ssize_t n = ::read(fd.get(), content.data() + have, content.size() - have);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw IoError("cannot read " + what + " '" + path + "': " + std::strerror(errno));
    }
    if (n == 0) break;
    have += static_cast<std::size_t>(n);
  }
  if (have > max_bytes)
    throw LimitExceeded("max_file_bytes", what + " '" + path + "' is too large: more than " + std::to_string(max_bytes) + " bytes");
  content.resize(have);
  return content;
}

template std::string read_regular_file<std::string>(const std::string&, std::uint64_t, const std::string&);
template std::vector<std::uint8_t> read_regular_file<std::vector<std::uint8_t>>(const std::string&, std::uint64_t,
                                                                                const std::string&);

}  // namespace skyshade
