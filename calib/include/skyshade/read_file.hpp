#pragma once
// One checked way to read an untrusted input file whole (issue 28): only a regular file, only up
// to a size cap, and never blocking. std::ifstream would read /dev/zero until memory runs out,
// block forever on a FIFO, throw std::ios_base::failure on a directory, and read a 2.5 GB file
// before anyone could say it is too large.
// Header-only so that every module can use it without a build change.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <string>

#include "skyshade/error.hpp"

namespace skyshade {

namespace detail {
inline std::string file_kind(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a regular file";
}

// Throws IoError unless st describes a regular file of at most max_bytes.
inline void check_regular(const struct stat& st, const std::string& path, std::uint64_t max_bytes,
                          const std::string& what) {
  if (!S_ISREG(st.st_mode))
    throw IoError(what + " '" + path + "' is " + file_kind(st.st_mode) + ", not a regular file");
  if (static_cast<std::uint64_t>(st.st_size) > max_bytes)
    throw IoError(what + " '" + path + "' is too large: " + std::to_string(st.st_size) +
                  " bytes (at most " + std::to_string(max_bytes) + ")");
}
}  // namespace detail

// Throws IoError unless path names (through symlinks) an existing regular file of at most
// max_bytes. `what` names the file's role in messages ("camera model", "image").
inline void require_regular_file(const std::string& path, const std::string& what,
                                 std::uint64_t max_bytes = UINT64_MAX) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0)
    throw IoError("cannot open " + what + " '" + path + "': " + std::strerror(errno));
  detail::check_regular(st, path, max_bytes, what);
}

// The whole content of the regular file `path`, at most max_bytes, as a std::string or a
// std::vector<std::uint8_t>. Throws IoError naming the path and the reason (missing, a
// directory/FIFO/device, too large, a read error).
template <typename Bytes = std::string>
Bytes read_regular_file(const std::string& path, std::uint64_t max_bytes, const std::string& what) {
  require_regular_file(path, what, max_bytes);
  // O_NONBLOCK: should the path turn into a FIFO after the check, open() must not wait for a
  // writer; fstat() below then refuses it.
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) throw IoError("cannot open " + what + " '" + path + "': " + std::strerror(errno));
  struct FdCloser {
    int fd;
    ~FdCloser() { ::close(fd); }
  } closer{fd};
  struct stat st {};
  if (::fstat(fd, &st) != 0) throw IoError("cannot stat " + what + " '" + path + "': " + std::strerror(errno));
  detail::check_regular(st, path, max_bytes, what);
  Bytes content(static_cast<std::size_t>(st.st_size), 0);
  std::size_t have = 0;
  for (;;) {
    if (have == content.size()) {
      // The file may have grown since fstat: read on, but never past the cap.
      if (have > max_bytes) break;
      content.resize(std::min<std::uint64_t>(max_bytes + 1, have + 65536));
      if (have == content.size()) break;
    }
    const ssize_t n = ::read(fd, content.data() + have, content.size() - have);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw IoError("cannot read " + what + " '" + path + "': " + std::strerror(errno));
    }
    if (n == 0) break;
    have += static_cast<std::size_t>(n);
  }
  if (have > max_bytes)
    throw IoError(what + " '" + path + "' is too large: more than " + std::to_string(max_bytes) + " bytes");
  content.resize(have);
  return content;
}

}  // namespace skyshade
