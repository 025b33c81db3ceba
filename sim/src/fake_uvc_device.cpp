// An in-memory UVC device speaking the V4L2 ioctl protocol, for tests and benchmarks: the capture
// loop in v4l2_source.cpp runs against it unchanged. Its fd is a real eventfd in semaphore mode,
// one count per filled buffer, so poll() behaves as on a real device.
#include <linux/videodev2.h>
#include <sys/eventfd.h>
#include <sys/mman.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <cerrno>
#include <cstdio>
#include <cstring>

#include "skyshade/capture/clock.hpp"
#include "skyshade/sim/fake_uvc_device.hpp"

namespace skyshade::sim {

using namespace capture;  // the device answers capture's V4L2 seam

namespace {
constexpr std::size_t kPage = 4096;
std::size_t round_page(std::size_t n) { return (n + kPage - 1) / kPage * kPage; }

int fail(int e) {
  errno = e;
  return -1;
}

// The ioctl request groups that need only the configuration and plain values; those on the
// buffers (REQBUFS, QUERYBUF/QBUF, DQBUF, STREAMON/OFF) stay in FakeUvcDevice::ioctl, where
// the private buffer state is.

// VIDIOC_QUERYCAP: a uvcvideo capture device that streams.
int query_capabilities(const FakeUvcConfig& config, v4l2_capability* c) {
  std::memset(c, 0, sizeof *c);
  std::snprintf(reinterpret_cast<char*>(c->driver), sizeof c->driver, "uvcvideo");
  std::snprintf(reinterpret_cast<char*>(c->card), sizeof c->card, "%s", config.card.c_str());
  std::snprintf(reinterpret_cast<char*>(c->bus_info), sizeof c->bus_info, "usb-fake-%s", config.path.c_str());
  c->version = (6U << 16) | (1U << 8);
  c->device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
  c->capabilities = c->device_caps | V4L2_CAP_DEVICE_CAPS;
  return 0;
}

// VIDIOC_ENUM_FMT: the configured formats in order.
int enum_format(const FakeUvcConfig& config, v4l2_fmtdesc* d) {
  if (d->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || d->index >= config.fourccs.size()) return fail(EINVAL);
  const std::uint32_t f = config.fourccs[d->index];
  const std::uint32_t index = d->index;
  std::memset(d, 0, sizeof *d);
  d->index = index;
  d->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  d->pixelformat = f;
  d->flags = f == V4L2_PIX_FMT_MJPEG ? V4L2_FMT_FLAG_COMPRESSED : 0;
  std::snprintf(reinterpret_cast<char*>(d->description), sizeof d->description, "%s", fourcc_to_string(f).c_str());
  return 0;
}

// VIDIOC_S_FMT's choice: like a driver, an unknown format becomes the first one offered.
std::uint32_t negotiate_fourcc(const FakeUvcConfig& config, std::uint32_t want) {
  return std::find(config.fourccs.begin(), config.fourccs.end(), want) != config.fourccs.end()
             ? want
             : config.fourccs.front();
}

// VIDIOC_G_FMT/S_FMT's answer for the current format (bpp 0: compressed).
void describe_format(const FakeUvcConfig& config, std::uint32_t fourcc, std::uint32_t bytesperline,
                     std::uint32_t sizeimage, v4l2_format* fmt) {
  std::memset(&fmt->fmt.pix, 0, sizeof fmt->fmt.pix);
  fmt->fmt.pix.width = static_cast<std::uint32_t>(config.width);  // one size only: drivers answer with the nearest they have
  fmt->fmt.pix.height = static_cast<std::uint32_t>(config.height);
  fmt->fmt.pix.pixelformat = fourcc;
  fmt->fmt.pix.field = V4L2_FIELD_NONE;
  fmt->fmt.pix.bytesperline = bytesperline;
  fmt->fmt.pix.sizeimage = sizeimage;
  fmt->fmt.pix.colorspace = V4L2_COLORSPACE_SRGB;
}

// VIDIOC_S_CTRL/G_CTRL: manual exposure only, V4L2_CID_EXPOSURE_ABSOLUTE in 100 us units.
int exposure_control(unsigned long request, v4l2_control* c, double& exposure_s) {
  if (c->id == V4L2_CID_EXPOSURE_AUTO) {
    if (request == VIDIOC_G_CTRL) c->value = V4L2_EXPOSURE_MANUAL;
    return 0;
  }
  if (c->id == V4L2_CID_EXPOSURE_ABSOLUTE) {
    if (request == VIDIOC_S_CTRL) exposure_s = c->value * 1e-4;
    else c->value = static_cast<std::int32_t>(exposure_s * 1e4 + 0.5);
    return 0;
  }
  return fail(EINVAL);
}

// Reads the eventfd's counts until none is left (it is non-blocking).
void drain_eventfd(int fd) {
  std::uint64_t count = 0;
  while (::read(fd, &count, sizeof count) == sizeof count) {
  }
}
}  // namespace

FakeUvcDevice::FakeUvcDevice(FakeUvcConfig config) : config_(std::move(config)) {
  // Bounded: the fake renders eight frames up front (100000 x 100000 was a std::bad_alloc).
  constexpr int kMaxSide = 8192;
  if (config_.width <= 0 || config_.height <= 0 || config_.width % 2 != 0 || config_.width > kMaxSide ||
      config_.height > kMaxSide)
    throw InvalidArgument("fake UVC size " + std::to_string(config_.width) + "x" +
                          std::to_string(config_.height) + " (width must be even, both in 1.." +
                          std::to_string(kMaxSide) + ")");
  if (config_.fourccs.empty())
    config_.fourccs = {V4L2_PIX_FMT_MJPEG, V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_Y16};
  fourcc_ = config_.fourccs.front();
  // Eight distinct JPEGs, cycled, so MJPEG frames are real camera-like bytes.
  for (int k = 0; k < 8; ++k) {
    cv::Mat img(config_.height, config_.width, CV_8UC3);
    for (int y = 0; y < img.rows; ++y)
      for (int x = 0; x < img.cols; ++x)
        img.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uchar>((x + 32 * k) & 0xFF),
                                            static_cast<uchar>((y * 2) & 0xFF),
                                            static_cast<uchar>(((x ^ y) + k) & 0xFF));
    std::vector<std::uint8_t> jpg;
    cv::imencode(".jpg", img, jpg, {cv::IMWRITE_JPEG_QUALITY, 90});
    jpegs_.push_back(std::move(jpg));
  }
}

FakeUvcDevice::~FakeUvcDevice() {
  if (efd_ >= 0) ::close(efd_);
}

std::uint32_t FakeUvcDevice::bpp_locked(std::uint32_t fourcc) const {
  switch (fourcc) {
    case V4L2_PIX_FMT_GREY: return 1;
    case V4L2_PIX_FMT_Y16:
    case V4L2_PIX_FMT_YUYV: return 2;
    default: return 0;
  }
}

std::vector<std::uint8_t> FakeUvcDevice::frame_bytes(std::uint64_t sequence, std::uint32_t fourcc) const {
  // Eight distinct images, cycled: a fill is then a copy (as a DMA would be), not a render.
  const std::uint64_t seq = sequence % 8;
  const auto w = static_cast<std::size_t>(config_.width);
  const auto h = static_cast<std::size_t>(config_.height);
  std::vector<std::uint8_t> out;
  switch (fourcc) {
    case V4L2_PIX_FMT_MJPEG:
      return jpegs_[seq % jpegs_.size()];
    case V4L2_PIX_FMT_GREY:
      out.resize(w * h);
      for (std::size_t y = 0; y < h; ++y)
        for (std::size_t x = 0; x < w; ++x) out[y * w + x] = static_cast<std::uint8_t>(x + y + seq);
      return out;
    case V4L2_PIX_FMT_YUYV:
      out.resize(w * h * 2);
      for (std::size_t y = 0; y < h; ++y)
        for (std::size_t x = 0; x < w * 2; ++x)
          out[y * w * 2 + x] = static_cast<std::uint8_t>((x & 1U) ? 128 + (y & 15U) : x / 2 + y + seq);
      return out;
    case V4L2_PIX_FMT_Y16:
      out.resize(w * h * 2);
      for (std::size_t y = 0; y < h; ++y)
        for (std::size_t x = 0; x < w; ++x) {
          const auto v = static_cast<std::uint16_t>((x * 37 + y * 101 + seq * 13) & 0xFFFFU);
          out[(y * w + x) * 2] = static_cast<std::uint8_t>(v & 0xFFU);
          out[(y * w + x) * 2 + 1] = static_cast<std::uint8_t>(v >> 8);
        }
      return out;
    default:
      return out;
  }
}

int FakeUvcDevice::open(const char* path, int flags) {
  (void)flags;
  std::lock_guard lock(mutex_);
  if (path == nullptr || config_.path != path || unplugged_) {
    errno = ENOENT;
    return -1;
  }
  if (efd_ >= 0) {
    errno = EBUSY;
    return -1;
  }
  efd_ = ::eventfd(0, EFD_SEMAPHORE | EFD_NONBLOCK | EFD_CLOEXEC);
  if (efd_ < 0) return -1;
  ++opens_;
  streaming_ = false;
  bufs_.clear();
  fill_order_.clear();
  done_order_.clear();
  return efd_;
}

int FakeUvcDevice::close(int fd) {
  std::lock_guard lock(mutex_);
  if (fd != efd_ || fd < 0) {
    errno = EBADF;
    return -1;
  }
  ::close(efd_);
  efd_ = -1;
  streaming_ = false;
  bufs_.clear();
  fill_order_.clear();
  done_order_.clear();
  return 0;
}

void FakeUvcDevice::signal_locked() {
  const std::uint64_t one = 1;
  if (efd_ >= 0 && ::write(efd_, &one, sizeof one) != sizeof one) {
  }
}

bool FakeUvcDevice::fill_one_locked() {
  if (!streaming_ || fill_order_.empty()) {
    if (streaming_) ++sequence_;  // the sensor ran with no buffer to fill: a lost frame
    return false;
  }
  const std::size_t i = fill_order_.front();
  fill_order_.erase(fill_order_.begin());
  Buf& b = bufs_[i];
  auto& cached = cache_[fourcc_];
  if (cached.empty())
    for (std::uint64_t k = 0; k < 8; ++k) cached.push_back(frame_bytes(k, fourcc_));
  const std::vector<std::uint8_t>& img = cached[sequence_ % 8];
  const std::uint32_t bpp = bpp_locked(fourcc_);
  if (bpp == 0) {
    std::memcpy(b.mem.data(), img.data(), std::min(img.size(), b.mem.size()));
    b.bytesused = static_cast<std::uint32_t>(std::min(img.size(), b.mem.size()));
  } else {
    const std::size_t row = static_cast<std::size_t>(config_.width) * bpp;
    for (int y = 0; y < config_.height; ++y)
      std::memcpy(b.mem.data() + static_cast<std::size_t>(y) * bytesperline_,
                  img.data() + static_cast<std::size_t>(y) * row, row);
    b.bytesused = sizeimage_;
  }
  if (config_.exposure_lag_frames >= 0 && bpp != 0) {
    exposure_history_.push_back(exposure_s_);
    const auto lag = static_cast<std::size_t>(config_.exposure_lag_frames);
    const double applied = exposure_history_.size() > lag ? exposure_history_[exposure_history_.size() - 1 - lag] : 0.0;
    if (exposure_history_.size() > 64) exposure_history_.erase(exposure_history_.begin());
    const double level = std::clamp(applied / 0.016, 0.0, 1.0);
    const auto v8 = static_cast<std::uint8_t>(std::lround(level * 255));
    const auto v16 = static_cast<std::uint16_t>(std::lround(level * 65535));
    for (int y = 0; y < config_.height; ++y) {
      std::uint8_t* row = b.mem.data() + static_cast<std::size_t>(y) * bytesperline_;
      for (int x = 0; x < config_.width; ++x) {
        if (fourcc_ == V4L2_PIX_FMT_GREY) {
          row[x] = v8;
        } else if (fourcc_ == V4L2_PIX_FMT_Y16) {
          row[2 * x] = static_cast<std::uint8_t>(v16 & 0xff);
          row[2 * x + 1] = static_cast<std::uint8_t>(v16 >> 8);
        } else {  // YUYV: the level in Y, neutral chroma
          row[2 * x] = v8;
          row[2 * x + 1] = 128;
        }
      }
    }
  }
  b.flags = 0;
  if (fail_next_ > 0) {
    --fail_next_;
    b.flags |= V4L2_BUF_FLAG_ERROR;
  }
  if (short_next_ > 0) {
    --short_next_;
    b.bytesused /= 2;
  }
  b.sequence = static_cast<std::uint32_t>(sequence_);
  b.timestamp_ns = monotonic_now_ns() + config_.timestamp_offset_ns;
  b.queued = false;
  b.filled = true;
  ++sequence_;
  ++produced_;
  done_order_.push_back(i);
  signal_locked();
  return true;
}

int FakeUvcDevice::ioctl(int fd, unsigned long request, void* arg) {
  std::lock_guard lock(mutex_);
  if (fd != efd_ || fd < 0) {
    errno = EBADF;
    return -1;
  }
  if (unplugged_) {
    errno = ENODEV;
    return -1;
  }
  switch (request) {
    case VIDIOC_QUERYCAP:
      return query_capabilities(config_, static_cast<v4l2_capability*>(arg));
    case VIDIOC_ENUM_FMT:
      return enum_format(config_, static_cast<v4l2_fmtdesc*>(arg));
    case VIDIOC_G_FMT:
    case VIDIOC_S_FMT: {
      auto* fmt = static_cast<v4l2_format*>(arg);
      if (fmt->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
      if (request == VIDIOC_S_FMT) {
        if (streaming_ || !bufs_.empty()) return fail(EBUSY);
        fourcc_ = negotiate_fourcc(config_, fmt->fmt.pix.pixelformat);
      }
      const std::uint32_t bpp = bpp_locked(fourcc_);
      const auto w = static_cast<std::uint32_t>(config_.width);
      const auto h = static_cast<std::uint32_t>(config_.height);
      bytesperline_ = bpp == 0 ? 0 : w * bpp + static_cast<std::uint32_t>(config_.row_padding_bytes);
      sizeimage_ = bpp == 0 ? w * h * 2 : bytesperline_ * h;
      describe_format(config_, fourcc_, bytesperline_, sizeimage_, fmt);
      return 0;
    }
    case VIDIOC_REQBUFS: {
      auto* r = static_cast<v4l2_requestbuffers*>(arg);
      if (r->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || r->memory != V4L2_MEMORY_MMAP) return fail(EINVAL);
      if (streaming_) return fail(EBUSY);
      bufs_.clear();
      fill_order_.clear();
      done_order_.clear();
      if (r->count == 0) return 0;
      r->count = std::clamp<std::uint32_t>(r->count, 2, 32);
      bufs_.resize(r->count);
      for (auto& b : bufs_) b.mem.assign(round_page(sizeimage_), 0);
      return 0;
    }
    case VIDIOC_QUERYBUF:
    case VIDIOC_QBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (b->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || b->memory != V4L2_MEMORY_MMAP ||
          b->index >= bufs_.size())
        return fail(EINVAL);
      Buf& buf = bufs_[b->index];
      if (request == VIDIOC_QUERYBUF) {
        b->length = static_cast<std::uint32_t>(buf.mem.size());
        b->m.offset = static_cast<std::uint32_t>(b->index * buf.mem.size());
        b->flags = V4L2_BUF_FLAG_MAPPED | (buf.queued ? V4L2_BUF_FLAG_QUEUED : 0U) |
                   (buf.filled ? V4L2_BUF_FLAG_DONE : 0U);
        return 0;
      }
      if (buf.queued || buf.filled) return fail(EINVAL);
      buf.queued = true;
      fill_order_.push_back(b->index);
      if (streaming_ && config_.auto_fill) fill_one_locked();
      return 0;
    }
    case VIDIOC_DQBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (b->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || b->memory != V4L2_MEMORY_MMAP) return fail(EINVAL);
      if (!streaming_ || done_order_.empty()) return fail(EAGAIN);
      std::uint64_t count = 0;
      if (::read(efd_, &count, sizeof count) != sizeof count) return fail(EAGAIN);
      const std::size_t i = done_order_.front();
      done_order_.erase(done_order_.begin());
      Buf& buf = bufs_[i];
      buf.filled = false;
      b->index = static_cast<std::uint32_t>(i);
      b->bytesused = buf.bytesused;
      b->flags = V4L2_BUF_FLAG_MAPPED | V4L2_BUF_FLAG_DONE | (config_.timestamp_flag & V4L2_BUF_FLAG_TIMESTAMP_MASK) | buf.flags;
      b->field = V4L2_FIELD_NONE;
      b->sequence = buf.sequence;
      b->length = static_cast<std::uint32_t>(buf.mem.size());
      b->m.offset = static_cast<std::uint32_t>(i * buf.mem.size());
      b->timestamp.tv_sec = buf.timestamp_ns / 1'000'000'000LL;
      b->timestamp.tv_usec = (buf.timestamp_ns % 1'000'000'000LL) / 1000;
      return 0;
    }
    case VIDIOC_STREAMON:
    case VIDIOC_STREAMOFF: {
      if (*static_cast<int*>(arg) != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
      if (request == VIDIOC_STREAMON) {
        if (bufs_.empty()) return fail(EINVAL);
        streaming_ = true;
        if (config_.auto_fill)
          while (!fill_order_.empty()) fill_one_locked();
        return 0;
      }
      streaming_ = false;
      drain_eventfd(efd_);
      for (auto& b : bufs_) b.queued = b.filled = false;
      fill_order_.clear();
      done_order_.clear();
      return 0;
    }
    case VIDIOC_S_CTRL:
    case VIDIOC_G_CTRL:
      return exposure_control(request, static_cast<v4l2_control*>(arg), exposure_s_);
    default:
      return fail(ENOTTY);
  }
}

void* FakeUvcDevice::mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) {
  (void)addr;
  (void)prot;
  (void)flags;
  std::lock_guard lock(mutex_);
  if (fd != efd_ || fd < 0 || unplugged_) {
    errno = unplugged_ ? ENODEV : EBADF;
    return MAP_FAILED;
  }
  for (std::size_t i = 0; i < bufs_.size(); ++i)
    if (static_cast<off_t>(i * bufs_[i].mem.size()) == offset && length <= bufs_[i].mem.size())
      return bufs_[i].mem.data();
  errno = EINVAL;
  return MAP_FAILED;
}

int FakeUvcDevice::munmap(void* addr, std::size_t length) {
  (void)addr;
  (void)length;
  return 0;  // the memory belongs to the buffers; freed with REQBUFS(0) or close
}

int FakeUvcDevice::poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) {
  const int r = ::poll(fds, nfds, timeout_ms);
  std::lock_guard lock(mutex_);
  if (unplugged_)
    for (nfds_t k = 0; k < nfds; ++k)
      if (fds[k].fd == efd_) fds[k].revents |= POLLERR | POLLHUP;  // as uvcvideo after unplug
  return r;
}

bool FakeUvcDevice::produce_frame() {
  std::lock_guard lock(mutex_);
  return fill_one_locked();
}

void FakeUvcDevice::fail_next_frames(int n) {
  std::lock_guard lock(mutex_);
  fail_next_ = n;
}

void FakeUvcDevice::short_next_frames(int n) {
  std::lock_guard lock(mutex_);
  short_next_ = n;
}

void FakeUvcDevice::drop_next_frames(int n) {
  std::lock_guard lock(mutex_);
  sequence_ += static_cast<std::uint64_t>(std::max(0, n));
}

void FakeUvcDevice::unplug() {
  std::lock_guard lock(mutex_);
  unplugged_ = true;
  signal_locked();  // wake a poller, as the kernel does
}

void FakeUvcDevice::replug() {
  std::lock_guard lock(mutex_);
  unplugged_ = false;
  exposure_s_ = 0;  // a camera plugged back in comes up with its defaults
}

std::uint64_t FakeUvcDevice::frames_produced() const {
  std::lock_guard lock(mutex_);
  return produced_;
}

int FakeUvcDevice::opens() const {
  std::lock_guard lock(mutex_);
  return opens_;
}

double FakeUvcDevice::exposure_s() const {
  std::lock_guard lock(mutex_);
  return exposure_s_;
}

namespace {

// Keeps the fake device alive as long as the source that uses it.
class FakeV4l2Source : public V4l2Source {
 public:
  FakeV4l2Source(const std::shared_ptr<FakeUvcDevice>& dev, const std::string& path, V4l2Options o)
      : V4l2Source(path, std::move(o), dev), dev_(dev) {}

 private:
  std::shared_ptr<FakeUvcDevice> dev_;
};

// A simulated camera has no sensor to bound it: the largest real UVC sensors are ~8K wide.
constexpr int kMaxFakeSide = 8192;

}  // namespace

std::unique_ptr<FrameSource> open_source(const std::string& spec, const OpenOptions& options) {
  if (spec.rfind("v4l2-fake:", 0) != 0) return capture::open_source(spec, options);
  FakeUvcConfig c;
  const std::string size = spec.substr(10);
  if (!size.empty()) {
    int w = 0;
    int h = 0;
    int lag = -1;
    char tail = 0;
    const int n = std::sscanf(size.c_str(), "%dx%d:lag=%d%c", &w, &h, &lag, &tail);
    if ((n != 2 && n != 3) || w <= 0 || h <= 0 || (n == 3 && (lag < 0 || lag > 32)) ||
        (n == 2 && size.find(':') != std::string::npos))
      throw InvalidArgument("camera spec '" + spec + "': expected v4l2-fake:WIDTHxHEIGHT[:lag=N], N in 0..32");
    c.exposure_lag_frames = lag;
    c.width = w;
    c.height = h;
  }
  if (options.width > 0) c.width = options.width;
  if (options.height > 0) c.height = options.height;
  if (c.width > kMaxFakeSide || c.height > kMaxFakeSide)
    throw InvalidArgument("camera spec '" + spec + "': a fake camera of " + std::to_string(c.width) + "x" +
                          std::to_string(c.height) + " is over " + std::to_string(kMaxFakeSide) + " px a side");
  c.path = "/dev/video-fake0";
  V4l2Options v;
  v.width = options.width;
  v.height = options.height;
  v.pixel_format = options.pixel_format;
  auto dev = std::make_shared<FakeUvcDevice>(c);
  auto s = std::make_unique<FakeV4l2Source>(dev, c.path, v);
  if (options.exposure_s > 0) s->set_exposure_s(options.exposure_s);
  return s;
}

}  // namespace skyshade::sim
