#pragma once
// RAII for C handles (docs/CONVENTIONS.md: "RAII around every C handle"). One owner per
// handle, released by its destructor on every path, moved never copied.
//   UniqueHandle<apriltag_detector_t, apriltag_detector_destroy> detector{apriltag_detector_create()};
//   UniqueFd fd{::open(path, O_RDONLY | O_CLOEXEC)};
#include <memory>
#include <utility>

#include <unistd.h>

namespace skyshade {

// Calls `Release` on a non-null pointer.
template <auto Release>
struct ReleaseWith {
  template <typename T>
  void operator()(T* p) const noexcept {
    if (p) Release(p);
  }
};

// A pointer-like C handle released by `Release` (e.g. mrcal, apriltag, aravis, GLib objects).
template <typename T, auto Release>
using UniqueHandle = std::unique_ptr<T, ReleaseWith<Release>>;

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
