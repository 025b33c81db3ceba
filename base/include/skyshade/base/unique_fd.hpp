#pragma once
// RAII for file descriptors (docs/CONVENTIONS.md: "Every C handle lives in exactly one RAII
// owner"). One owner per descriptor, closed by its destructor on every path, moved never copied.
//   UniqueFd fd{::open(path, O_RDONLY | O_CLOEXEC)};
// Pointer-like C handles take a std::unique_ptr with a deleter, next to the code that uses them.
#include <utility>

#include <unistd.h>

namespace skyshade {

// A POSIX file descriptor, closed by its destructor; -1 holds nothing.
class UniqueFd {
 public:
  UniqueFd() = default;
  explicit UniqueFd(int fd) noexcept : fd_(fd) {}
  UniqueFd(UniqueFd&& other) noexcept : fd_(other.release()) {}
  UniqueFd& operator=(UniqueFd&& other) noexcept {
    if (this != &other) reset(other.release());
    return *this;
  }
  UniqueFd(const UniqueFd&) = delete;
  UniqueFd& operator=(const UniqueFd&) = delete;
  ~UniqueFd() { reset(); }

  int get() const noexcept { return fd_; }
  explicit operator bool() const noexcept { return fd_ >= 0; }
  // Gives up ownership without closing.
  int release() noexcept { return std::exchange(fd_, -1); }
  // Closes what it holds (if anything) and takes `fd`.
  void reset(int fd = -1) noexcept {
    if (fd_ >= 0) ::close(fd_);
    fd_ = fd;
  }

 private:
  int fd_ = -1;
};

}  // namespace skyshade
