#pragma once
// V4L2 (UVC) cameras by mmap streaming, behind a seam over open/close/ioctl/mmap/munmap/poll so
// the same loop runs against the kernel (through libv4l2, conversion disabled) and against an
// in-memory UVC device (sim::FakeUvcDevice, sim/) in tests and benchmarks. docs/CAPTURE.md, "V4L2".
// Formats: MJPEG (kept as the camera's bytes), YUYV (kept as-is), GREY (Mono8), Y16 (Mono16).
#include <poll.h>
#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/capture/frame.hpp"

namespace skyshade::capture {

// The system calls the capture loop makes; each behaves like its POSIX/V4L2 namesake (returns
// -1 and sets errno on failure).
class V4l2Io {
 public:
  virtual ~V4l2Io() = default;
  virtual int open(const char* path, int flags) = 0;
  virtual int close(int fd) = 0;
  virtual int ioctl(int fd, unsigned long request, void* arg) = 0;
  virtual void* mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) = 0;
  virtual int munmap(void* addr, std::size_t length) = 0;
  virtual int poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) = 0;
};

// The kernel through libv4l2 (v4l2_fd_open with V4L2_DISABLE_CONVERSION: formats as the device
// gives them) and libc poll.
std::shared_ptr<V4l2Io> system_v4l2_io();

// V4L2 fourcc <-> PixelFormat for the formats we carry (GREY, Y16, YUYV, MJPG).
std::optional<PixelFormat> pixel_format_from_fourcc(std::uint32_t fourcc);
std::uint32_t fourcc_from_pixel_format(PixelFormat format);  // 0 when V4L2 has none we take
std::string fourcc_to_string(std::uint32_t fourcc);

struct V4l2Options {
  int width = 0;   // 0: the device's current size
  int height = 0;
  // Empty: the first of Y16, GREY, YUYV, MJPEG the device offers (most bits first).
  std::optional<PixelFormat> pixel_format;
  int buffers = 4;  // mmap buffers requested (2..32)
  // After ENODEV (unplug) or POLLERR: reopen tries, the first at once, then each after twice the
  // previous wait, starting at reconnect_backoff. Then next() throws IoError.
  int reconnect_attempts = 5;
  std::chrono::milliseconds reconnect_backoff{50};
  void validate() const;
};

class V4l2Source : public FrameSource {
 public:
  V4l2Source(std::string device, V4l2Options options = {},
             std::shared_ptr<V4l2Io> io = system_v4l2_io());
  ~V4l2Source() override;
  V4l2Source(const V4l2Source&) = delete;
  V4l2Source& operator=(const V4l2Source&) = delete;

  SourceInfo info() const override;
  // Opens, negotiates the format, maps the buffers and streams. Throws IoError / InvalidArgument
  // (format not offered: the message lists what is).
  void start() override;
  void stop() override;
  std::optional<Frame> next(std::chrono::nanoseconds timeout) override;
  bool set_exposure_s(double exposure_s) override;  // V4L2_CID_EXPOSURE_ABSOLUTE (100 us units)
  bool set_gain_db(double) override { return false; }
  SourceStats stats() const override { return stats_; }

  bool connected() const { return fd_ >= 0; }
  std::uint32_t fourcc() const { return fourcc_; }
  int width() const { return width_; }
  int height() const { return height_; }
  // Why the device was last lost ("" when never): reported as soon as it happens.
  const std::string& last_loss() const { return last_loss_; }
  std::uint64_t losses() const { return losses_; }

 private:
  struct Buffer {
    void* data = nullptr;
    std::size_t length = 0;
  };
  void open_and_stream();
  void teardown() noexcept;
  void lose(const std::string& why);
  int xioctl(unsigned long request, void* arg);

  std::string device_;
  V4l2Options options_;
  std::shared_ptr<V4l2Io> io_;
  SourceInfo info_;
  int fd_ = -1;
  bool streaming_wanted_ = false;
  std::vector<Buffer> buffers_;
  std::uint32_t fourcc_ = 0;
  PixelFormat format_ = PixelFormat::Mono8;
  int width_ = 0;
  int height_ = 0;
  std::uint32_t bytesperline_ = 0;
  std::uint32_t sizeimage_ = 0;
  double exposure_s_ = 0;
  // Sequence numbers kept monotone over reconnects and 32-bit wrap.
  bool have_seq_ = false;
  std::uint32_t last_raw_seq_ = 0;
  std::uint64_t seq_base_ = 0;
  std::uint64_t last_seq_ = 0;
  // Loss and reconnect.
  bool lost_ = false;
  int attempts_ = 0;
  std::int64_t next_attempt_ns_ = 0;
  std::string last_loss_;
  std::uint64_t losses_ = 0;
  SourceStats stats_;
};

// A V4L2 capture node as `skyshade cameras` lists it.
struct V4l2Device {
  DeviceInfo info;
  std::vector<std::string> formats;  // fourccs the device offers; "*" marks ones we carry
  std::string problem;               // why it could not be queried ("" when fine)
};

// /dev/video* with VIDIOC_QUERYCAP: capture-capable nodes only (UVC cameras also expose a
// metadata node, which is not a camera). Never throws for a node; its problem says what failed.
std::vector<V4l2Device> list_v4l2_devices();

}  // namespace skyshade::capture
