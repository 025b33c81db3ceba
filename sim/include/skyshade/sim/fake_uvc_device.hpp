#pragma once
// An in-memory UVC device for tests, benchmarks and `skyshade capture --camera v4l2-fake:`:
// it speaks the V4L2 ioctl protocol behind capture's V4l2Io seam, so the capture loop in
// capture/src/v4l2_source.cpp runs against it unchanged. docs/CAPTURE.md, "V4L2".
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "skyshade/capture/open_source.hpp"
#include "skyshade/capture/v4l2.hpp"

namespace skyshade::sim {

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
class FakeUvcDevice : public capture::V4l2Io {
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

// capture::open_source, plus the simulated camera
//   v4l2-fake:[WxH][:lag=N]   a FakeUvcDevice through the real V4L2 capture loop (formats MJPEG,
//                             YUYV, GREY, Y16; lag: the sensor's exposure lag in frames, 0..32).
// Throws as capture::open_source does.
std::unique_ptr<capture::FrameSource> open_source(const std::string& spec, const capture::OpenOptions& options = {});

}  // namespace skyshade::sim
