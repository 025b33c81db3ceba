// The V4L2 mmap streaming loop (docs/CAPTURE.md, "V4L2"). Everything goes through V4l2Io, so the
// same code runs on the kernel and on FakeUvcDevice.
#include <fcntl.h>
#include <libv4l2.h>
#include <linux/videodev2.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <thread>

#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/v4l2.hpp"

namespace skyshade::capture {
namespace {

class SystemV4l2Io : public V4l2Io {
 public:
  int open(const char* path, int flags) override {
    const int fd = ::open(path, flags | O_CLOEXEC);
    if (fd < 0) return fd;
    // Formats as the device sends them: no libv4lconvert emulation in between.
    const int wrapped = v4l2_fd_open(fd, V4L2_DISABLE_CONVERSION);
    if (wrapped < 0) {
      const int e = errno;
      ::close(fd);
      errno = e;
    }
    return wrapped;
  }
  int close(int fd) override { return v4l2_close(fd); }
  int ioctl(int fd, unsigned long request, void* arg) override { return v4l2_ioctl(fd, request, arg); }
  void* mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) override {
    return v4l2_mmap(addr, length, prot, flags, fd, static_cast<int64_t>(offset));
  }
  int munmap(void* addr, std::size_t length) override { return v4l2_munmap(addr, length); }
  int poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) override {
    return ::poll(fds, nfds, timeout_ms);
  }
};

std::string err(int e) { return std::strerror(e); }

}  // namespace

std::shared_ptr<V4l2Io> system_v4l2_io() { return std::make_shared<SystemV4l2Io>(); }

std::optional<PixelFormat> pixel_format_from_fourcc(std::uint32_t fourcc) {
  switch (fourcc) {
    case V4L2_PIX_FMT_GREY: return PixelFormat::Mono8;
    case V4L2_PIX_FMT_Y16: return PixelFormat::Mono16;
    case V4L2_PIX_FMT_YUYV: return PixelFormat::Yuyv;
    case V4L2_PIX_FMT_MJPEG: return PixelFormat::Mjpeg;
    default: return std::nullopt;
  }
}

std::uint32_t fourcc_from_pixel_format(PixelFormat format) {
  switch (format) {
    case PixelFormat::Mono8: return V4L2_PIX_FMT_GREY;
    case PixelFormat::Mono16: return V4L2_PIX_FMT_Y16;
    case PixelFormat::Yuyv: return V4L2_PIX_FMT_YUYV;
    case PixelFormat::Mjpeg: return V4L2_PIX_FMT_MJPEG;
    default: return 0;
  }
}

std::string fourcc_to_string(std::uint32_t f) {
  std::string s;
  for (int k = 0; k < 4; ++k) {
    const char c = static_cast<char>((f >> (8 * k)) & 0xFFU);
    s += (c >= 32 && c < 127) ? c : '?';
  }
  return s;
}

void V4l2Options::validate() const {
  if (width < 0 || height < 0)
    throw InvalidArgument("v4l2 size " + std::to_string(width) + "x" + std::to_string(height));
  if (buffers < 2 || buffers > 32)
    throw InvalidArgument("v4l2 buffers " + std::to_string(buffers) + " not in 2..32");
  if (reconnect_attempts < 0) throw InvalidArgument("reconnect_attempts must be >= 0");
  if (pixel_format && fourcc_from_pixel_format(*pixel_format) == 0)
    throw InvalidArgument(std::string("v4l2 cannot deliver pixel format ") + to_string(*pixel_format) +
                          " (Mono8=GREY, Mono16=Y16, YUYV, MJPEG)");
}

V4l2Source::V4l2Source(std::string device, V4l2Options options, std::shared_ptr<V4l2Io> io)
    : device_(std::move(device)), options_(std::move(options)), io_(std::move(io)) {
  options_.validate();
  if (!io_) throw InvalidArgument("V4l2Source: no io");
  info_.camera_id = "v4l2:" + device_;
  info_.kind = "v4l2";
}

V4l2Source::~V4l2Source() { teardown(); }

SourceInfo V4l2Source::info() const { return info_; }

int V4l2Source::xioctl(unsigned long request, void* arg) {
  int r;
  do {
    r = io_->ioctl(fd_, request, arg);
  } while (r < 0 && errno == EINTR);
  return r;
}

void V4l2Source::open_and_stream() {
  fd_ = io_->open(device_.c_str(), O_RDWR | O_NONBLOCK);
  if (fd_ < 0) throw IoError("cannot open " + device_ + ": " + err(errno));
  auto fail = [&](const std::string& what, int e) {
    teardown();
    if (e == ENODEV) lost_ = true;
    throw IoError(device_ + ": " + what + ": " + err(e));
  };
  v4l2_capability cap{};
  if (xioctl(VIDIOC_QUERYCAP, &cap) < 0) fail("VIDIOC_QUERYCAP", errno);
  const std::uint32_t caps =
      (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  if (!(caps & V4L2_CAP_VIDEO_CAPTURE) || !(caps & V4L2_CAP_STREAMING)) {
    teardown();
    throw IoError(device_ + " is not a streaming video capture device");
  }
  info_.vendor = reinterpret_cast<const char*>(cap.driver);
  info_.model = reinterpret_cast<const char*>(cap.card);
  info_.serial = reinterpret_cast<const char*>(cap.bus_info);

  std::vector<std::uint32_t> offered;
  for (std::uint32_t i = 0;; ++i) {
    v4l2_fmtdesc d{};
    d.index = i;
    d.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(VIDIOC_ENUM_FMT, &d) < 0) {
      if (errno == EINVAL) break;
      fail("VIDIOC_ENUM_FMT", errno);
    }
    offered.push_back(d.pixelformat);
  }
  auto list = [&] {
    std::string s;
    for (auto f : offered) s += (s.empty() ? "" : ", ") + fourcc_to_string(f);
    return s.empty() ? std::string("none") : s;
  };
  std::uint32_t want = 0;
  if (options_.pixel_format) {
    want = fourcc_from_pixel_format(*options_.pixel_format);
    if (std::find(offered.begin(), offered.end(), want) == offered.end()) {
      teardown();
      throw InvalidArgument(device_ + " does not offer " + fourcc_to_string(want) + " (offers " +
                            list() + ")");
    }
  } else {
    for (std::uint32_t f : {V4L2_PIX_FMT_Y16, V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_MJPEG})
      if (want == 0 && std::find(offered.begin(), offered.end(), f) != offered.end()) want = f;
    if (want == 0) {
      teardown();
      throw InvalidArgument(device_ + " offers no format we record losslessly (offers " + list() + ")");
    }
  }
  v4l2_format fmt{};
  fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(VIDIOC_G_FMT, &fmt) < 0) fail("VIDIOC_G_FMT", errno);
  if (options_.width > 0) fmt.fmt.pix.width = static_cast<std::uint32_t>(options_.width);
  if (options_.height > 0) fmt.fmt.pix.height = static_cast<std::uint32_t>(options_.height);
  fmt.fmt.pix.pixelformat = want;
  fmt.fmt.pix.field = V4L2_FIELD_NONE;
  if (xioctl(VIDIOC_S_FMT, &fmt) < 0) fail("VIDIOC_S_FMT", errno);
  if (fmt.fmt.pix.pixelformat != want) {
    teardown();
    throw IoError(device_ + " answered S_FMT " + fourcc_to_string(want) + " with " +
                  fourcc_to_string(fmt.fmt.pix.pixelformat));
  }
  fourcc_ = want;
  format_ = *pixel_format_from_fourcc(want);
  width_ = static_cast<int>(fmt.fmt.pix.width);
  height_ = static_cast<int>(fmt.fmt.pix.height);
  bytesperline_ = fmt.fmt.pix.bytesperline;
  sizeimage_ = fmt.fmt.pix.sizeimage;
  const std::uint32_t row = static_cast<std::uint32_t>(width_) * static_cast<std::uint32_t>(bytes_per_pixel(format_));
  if (format_ != PixelFormat::Mjpeg && (bytesperline_ < row || sizeimage_ < bytesperline_ * static_cast<std::uint32_t>(height_)))
    fail("S_FMT gave bytesperline " + std::to_string(bytesperline_) + ", sizeimage " +
             std::to_string(sizeimage_) + " for " + std::to_string(width_) + "x" + std::to_string(height_),
         EINVAL);

  v4l2_requestbuffers req{};
  req.count = static_cast<std::uint32_t>(options_.buffers);
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  if (xioctl(VIDIOC_REQBUFS, &req) < 0) fail("VIDIOC_REQBUFS", errno);
  if (req.count < 2) fail("VIDIOC_REQBUFS gave " + std::to_string(req.count) + " buffers", ENOMEM);
  buffers_.assign(req.count, Buffer{});
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(VIDIOC_QUERYBUF, &b) < 0) fail("VIDIOC_QUERYBUF", errno);
    void* p = io_->mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_,
                        static_cast<off_t>(b.m.offset));
    if (p == MAP_FAILED) fail("mmap", errno);
    buffers_[i] = Buffer{p, b.length};
  }
  for (std::uint32_t i = 0; i < req.count; ++i) {
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = i;
    if (xioctl(VIDIOC_QBUF, &b) < 0) fail("VIDIOC_QBUF", errno);
  }
  if (exposure_s_ > 0) {  // settings re-applied after a reconnect
    v4l2_control c{V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL};
    xioctl(VIDIOC_S_CTRL, &c);
    v4l2_control e{V4L2_CID_EXPOSURE_ABSOLUTE, static_cast<std::int32_t>(exposure_s_ * 1e4 + 0.5)};
    xioctl(VIDIOC_S_CTRL, &e);
  }
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (xioctl(VIDIOC_STREAMON, &type) < 0) fail("VIDIOC_STREAMON", errno);
  have_seq_ = false;  // the driver restarts its count
}

void V4l2Source::teardown() noexcept {
  if (fd_ < 0) return;
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  io_->ioctl(fd_, VIDIOC_STREAMOFF, &type);
  for (auto& b : buffers_)
    if (b.data) io_->munmap(b.data, b.length);
  buffers_.clear();
  v4l2_requestbuffers req{};
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_MMAP;
  io_->ioctl(fd_, VIDIOC_REQBUFS, &req);
  io_->close(fd_);
  fd_ = -1;
}

void V4l2Source::start() {
  if (fd_ >= 0) return;
  streaming_wanted_ = true;
  lost_ = false;
  attempts_ = 0;
  open_and_stream();
}

void V4l2Source::stop() {
  streaming_wanted_ = false;
  teardown();
}

void V4l2Source::lose(const std::string& why) {
  teardown();
  lost_ = true;
  ++losses_;
  last_loss_ = device_ + ": " + why;
  attempts_ = 0;
  next_attempt_ns_ = monotonic_now_ns();
  seq_base_ = last_seq_ + 1;  // the reopened device counts from 0 again
}

bool V4l2Source::set_exposure_s(double exposure_s) {
  if (!(exposure_s > 0)) return false;
  exposure_s_ = exposure_s;
  if (fd_ < 0) return true;  // applied at start
  v4l2_control c{V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL};
  xioctl(VIDIOC_S_CTRL, &c);
  v4l2_control e{V4L2_CID_EXPOSURE_ABSOLUTE, static_cast<std::int32_t>(exposure_s * 1e4 + 0.5)};
  return xioctl(VIDIOC_S_CTRL, &e) == 0;
}

std::optional<Frame> V4l2Source::next(std::chrono::nanoseconds timeout) {
  if (!streaming_wanted_) throw InvalidArgument(device_ + ": next() before start()");
  const std::int64_t deadline = monotonic_now_ns() + timeout.count();
  while (lost_) {
    const std::int64_t now = monotonic_now_ns();
    if (now >= next_attempt_ns_) {
      if (attempts_ >= options_.reconnect_attempts)
        throw IoError(last_loss_ + "; not back after " + std::to_string(attempts_) + " reopen attempts");
      ++attempts_;
      try {
        open_and_stream();
        lost_ = false;
        ++stats_.reconnects;
        break;
      } catch (const Error&) {
        teardown();
        lost_ = true;
        next_attempt_ns_ = now + options_.reconnect_backoff.count() * 1'000'000LL * (1LL << (attempts_ - 1));
      }
    }
    const std::int64_t wait = std::min(deadline, next_attempt_ns_) - monotonic_now_ns();
    if (monotonic_now_ns() >= deadline) return std::nullopt;
    if (wait > 0) std::this_thread::sleep_for(std::chrono::nanoseconds(wait));
  }

  pollfd p{fd_, POLLIN, 0};
  const std::int64_t left = deadline - monotonic_now_ns();
  const int ms = left <= 0 ? 0 : static_cast<int>((left + 999'999) / 1'000'000);
  const int r = io_->poll(&p, 1, ms);
  if (r < 0) {
    if (errno == EINTR) return std::nullopt;
    throw IoError(device_ + ": poll: " + err(errno));
  }
  if (r == 0) return std::nullopt;
  if (p.revents & (POLLERR | POLLHUP | POLLNVAL)) {
    lose("poll reported POLLERR/POLLHUP (device gone)");
    return std::nullopt;
  }
  v4l2_buffer b{};
  b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  b.memory = V4L2_MEMORY_MMAP;
  if (xioctl(VIDIOC_DQBUF, &b) < 0) {
    const int e = errno;
    if (e == EAGAIN) return std::nullopt;
    if (e == ENODEV || e == EIO) {
      lose(std::string("VIDIOC_DQBUF: ") + err(e));
      return std::nullopt;
    }
    throw IoError(device_ + ": VIDIOC_DQBUF: " + err(e));
  }
  const std::int64_t host_ns = monotonic_now_ns();
  const std::int64_t wall_ns = wall_now_ns();
  Frame f;
  f.camera_id = info_.camera_id;
  f.format = format_;
  f.width = width_;
  f.height = height_;
  f.bits_per_sample = format_ == PixelFormat::Mono16 ? 16 : 8;
  f.exposure_requested_s = exposure_s_;
  f.t.device_ns = static_cast<std::int64_t>(b.timestamp.tv_sec) * 1'000'000'000LL +
                  static_cast<std::int64_t>(b.timestamp.tv_usec) * 1000LL;
  // A driver stamp on CLOCK_MONOTONIC (uvcvideo: the start of exposure) is when the frame was
  // captured, which can be several frames before this dequeue (the buffers wait in the queue):
  // the host times are that instant, so that a frame exposed before an exposure write is known as
  // such. Another clock, or a stamp from the future or over 10 s old (a driver's bug), falls back
  // to the dequeue.
  const std::int64_t age_ns = host_ns - f.t.device_ns;
  if ((b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC && f.t.device_ns > 0 &&
      age_ns >= 0 && age_ns <= 10'000'000'000LL) {
    f.t.host_monotonic_ns = f.t.device_ns;
    f.t.wall_ns = wall_ns - age_ns;
  } else {
    f.t.host_monotonic_ns = host_ns;
    f.t.wall_ns = wall_ns;
  }
  // 64-bit sequence: the driver's 32-bit count, unwrapped, continued over reconnects.
  if (have_seq_ && b.sequence < last_raw_seq_) seq_base_ += std::uint64_t{1} << 32;
  f.sequence = seq_base_ + b.sequence;
  if (have_seq_ && f.sequence > last_seq_ + 1) stats_.sequence_gaps += f.sequence - last_seq_ - 1;
  have_seq_ = true;
  last_raw_seq_ = b.sequence;
  last_seq_ = f.sequence;

  const bool index_ok = b.index < buffers_.size();
  const auto* src = index_ok ? static_cast<const std::uint8_t*>(buffers_[b.index].data) : nullptr;
  const std::size_t length = index_ok ? buffers_[b.index].length : 0;
  const std::size_t used = std::min<std::size_t>(b.bytesused, length);
  if (format_ == PixelFormat::Mjpeg) {
    f.data.assign(src, src + used);
    f.status = used == 0 ? FrameStatus::Incomplete : FrameStatus::Good;
  } else {
    const std::size_t row = static_cast<std::size_t>(width_) * static_cast<std::size_t>(bytes_per_pixel(format_));
    const std::size_t need = static_cast<std::size_t>(bytesperline_) * static_cast<std::size_t>(height_ - 1) + row;
    f.data.resize(row * static_cast<std::size_t>(height_));
    if (src && used >= need) {
      for (int y = 0; y < height_; ++y)
        std::memcpy(f.data.data() + row * static_cast<std::size_t>(y),
                    src + static_cast<std::size_t>(bytesperline_) * static_cast<std::size_t>(y), row);
      f.status = FrameStatus::Good;
    } else {
      // What arrived, row by row; the rest stays zero. Never Good.
      for (int y = 0; y < height_ && src; ++y) {
        const std::size_t at = static_cast<std::size_t>(bytesperline_) * static_cast<std::size_t>(y);
        if (at >= used) break;
        std::memcpy(f.data.data() + row * static_cast<std::size_t>(y), src + at, std::min(row, used - at));
      }
      f.status = FrameStatus::Incomplete;
    }
  }
  if (b.flags & V4L2_BUF_FLAG_ERROR) f.status = FrameStatus::Corrupt;
  if (!index_ok) f.status = FrameStatus::Corrupt;
  switch (f.status) {
    case FrameStatus::Good: ++stats_.frames_good; break;
    case FrameStatus::Incomplete: ++stats_.frames_incomplete; break;
    case FrameStatus::Timeout: ++stats_.frames_timeout; break;
    case FrameStatus::Corrupt: ++stats_.frames_corrupt; break;
  }
  if (index_ok && xioctl(VIDIOC_QBUF, &b) < 0) {
    const int e = errno;
    if (e == ENODEV || e == EIO) lose(std::string("VIDIOC_QBUF: ") + err(e));
    else throw IoError(device_ + ": VIDIOC_QBUF: " + err(e));
  }
  return f;
}

}  // namespace skyshade::capture
