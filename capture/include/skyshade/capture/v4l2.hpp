#pragma once
// V4L2 (UVC) cameras by mmap streaming, behind a seam over open/close/ioctl/mmap/munmap/poll so
// the same loop runs against the kernel (through libv4l2, conversion disabled) and against an
// in-memory UVC device (FakeUvcDevice) in tests and benchmarks. docs/CAPTURE.md, "V4L2".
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

// ---- An in-memory UVC device for tests and benchmarks ----------------------------------------

struct FakeUvcConfig {
  std::string path = "/dev/video-fake0";
  int width = 640;
  int height = 480;
  std::vector<std::uint32_t> fourccs;  // empty: MJPG, YUYV, GREY, Y16 (a UVC webcam's order)
  int row_padding_bytes = 0;           // bytesperline = width * bpp + this (stride handling)
  // true: a frame is produced the moment a buffer is queued while streaming (an infinitely fast
  // camera, for benchmarks); false: only produce_frame() produces one (tests).
  bool auto_fill = true;
  std::string card = "skyshade fake UVC camera";
  // >= 0: GREY, Y16 and YUYV frames are one still level that follows the exposure (full scale
  // at 16 ms, linear), applied this many frames after it was set (a sensor's lag); -1: the
  // cycled test images. For the exposure-lag probe and brackets end to end.
  int exposure_lag_frames = -1;
  // The buffers' timestamp clock: V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC (stamped when the frame is
  // filled, as uvcvideo stamps the start of exposure) or, for the fallback, _UNKNOWN or _COPY.
  std::uint32_t timestamp_flag = 0x2000;  // V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC
  // Added to the stamp (a driver whose clock runs ahead or behind; 0: none).
  std::int64_t timestamp_offset_ns = 0;
};

// Speaks the V4L2 ioctl protocol a UVC driver speaks (QUERYCAP, ENUM_FMT, G/S_FMT, REQBUFS,
// QUERYBUF, QBUF, DQBUF, STREAMON/OFF, S/G_CTRL exposure) on one device path; its fd is a real
// eventfd (semaphore mode) that poll() sees readable while a filled buffer waits. Thread-safe.
class FakeUvcDevice : public V4l2Io {
 public:
  explicit FakeUvcDevice(FakeUvcConfig config = {});
  ~FakeUvcDevice() override;

  int open(const char* path, int flags) override;
  int close(int fd) override;
  int ioctl(int fd, unsigned long request, void* arg) override;
  void* mmap(void* addr, std::size_t length, int prot, int flags, int fd, off_t offset) override;
  int munmap(void* addr, std::size_t length) override;
  int poll(struct pollfd* fds, nfds_t nfds, int timeout_ms) override;

  // The exact bytes frame `sequence` carries in `fourcc` (width x height, no padding), so tests
  // know the truth. Eight distinct frames, cycled (sequence % 8); MJPEG frames are real JPEGs.
  std::vector<std::uint8_t> frame_bytes(std::uint64_t sequence, std::uint32_t fourcc) const;

  // Test controls.
  bool produce_frame();                 // fills the oldest queued buffer; false if none queued
  void fail_next_frames(int n);         // mark with V4L2_BUF_FLAG_ERROR
  void short_next_frames(int n);        // bytesused = half the image
  void drop_next_frames(int n);         // the sensor loses n frames (sequence jumps)
  void unplug();                        // every later call on an open fd: ENODEV; open: ENOENT
  void replug();
  std::uint64_t frames_produced() const;
  int opens() const;
  double exposure_s() const;            // last V4L2_CID_EXPOSURE_ABSOLUTE written

 private:
  struct Buf {
    std::vector<std::uint8_t> mem;
    bool queued = false;
    bool filled = false;
    std::uint32_t bytesused = 0;
    std::uint32_t flags = 0;
    std::uint32_t sequence = 0;
    std::int64_t timestamp_ns = 0;
  };
  bool fill_one_locked();
  void signal_locked();
  std::uint32_t bpp_locked(std::uint32_t fourcc) const;

  FakeUvcConfig config_;
  mutable std::mutex mutex_;
  int efd_ = -1;       // the open fd (eventfd), -1 when closed
  bool unplugged_ = false;
  bool streaming_ = false;
  std::uint32_t fourcc_ = 0;
  std::uint32_t bytesperline_ = 0;
  std::uint32_t sizeimage_ = 0;
  std::vector<Buf> bufs_;
  std::vector<std::size_t> fill_order_;  // queued buffer indices, FIFO
  std::vector<std::size_t> done_order_;  // filled, waiting for DQBUF
  std::uint64_t sequence_ = 0;
  std::uint64_t produced_ = 0;
  std::vector<double> exposure_history_;  // per filled frame (exposure_lag_frames >= 0)
  int fail_next_ = 0;
  int short_next_ = 0;
  int opens_ = 0;
  double exposure_s_ = 0;
  std::vector<std::vector<std::uint8_t>> jpegs_;
  std::map<std::uint32_t, std::vector<std::vector<std::uint8_t>>> cache_;  // fourcc -> 8 frames
};

}  // namespace skyshade::capture
