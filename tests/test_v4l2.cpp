// The V4L2 capture loop, unchanged, against the in-memory UVC device: formats, strides, buffer
// error flags, short buffers, sensor drops, unplug (ENODEV) and reconnect, and recording it.
#include <gtest/gtest.h>
#include <linux/videodev2.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <filesystem>
#include <thread>

#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/open_source.hpp"
#include "skyshade/sim/fake_uvc_device.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/capture/v4l2.hpp"

using namespace skyshade::capture;
using namespace skyshade::sim;
namespace fs = std::filesystem;
using std::chrono::milliseconds;

namespace {

std::shared_ptr<FakeUvcDevice> device(int w = 64, int h = 48, bool auto_fill = true, int padding = 0) {
  FakeUvcConfig c;
  c.width = w;
  c.height = h;
  c.auto_fill = auto_fill;
  c.row_padding_bytes = padding;
  return std::make_shared<FakeUvcDevice>(c);
}

Frame must_next(V4l2Source& s) {
  for (int i = 0; i < 100; ++i)
    if (auto f = s.next(milliseconds(50))) return *f;
  throw std::runtime_error("no frame");
}

}  // namespace

struct FormatCase {
  PixelFormat format;
  std::uint32_t fourcc;
  int padding;
};

class V4l2Formats : public ::testing::TestWithParam<FormatCase> {};

TEST_P(V4l2Formats, FramesAreTheSensorsBytes) {
  const FormatCase c = GetParam();
  auto dev = device(64, 48, true, c.padding);
  V4l2Options o;
  o.pixel_format = c.format;
  V4l2Source src("/dev/video-fake0", o, dev);
  src.start();
  EXPECT_EQ(src.fourcc(), c.fourcc);
  EXPECT_EQ(src.info().vendor, "uvcvideo");
  for (std::uint64_t k = 0; k < 10; ++k) {
    const Frame f = must_next(src);
    EXPECT_EQ(f.status, FrameStatus::Good);
    EXPECT_EQ(f.format, c.format);
    EXPECT_EQ(f.width, 64);
    EXPECT_EQ(f.height, 48);
    EXPECT_EQ(f.sequence, k);
    EXPECT_EQ(f.camera_id, "v4l2:/dev/video-fake0");
    EXPECT_GT(f.t.device_ns, 0);
    EXPECT_TRUE(f.data == dev->frame_bytes(k, c.fourcc)) << "frame " << k;
    if (c.format == PixelFormat::Mjpeg) {
      const cv::Mat img = cv::imdecode(f.data, cv::IMREAD_UNCHANGED);
      EXPECT_EQ(img.cols, 64);
      EXPECT_EQ(img.rows, 48);
    }
  }
  EXPECT_EQ(src.stats().frames_good, 10U);
  EXPECT_EQ(src.stats().sequence_gaps, 0U);
  src.stop();
  EXPECT_FALSE(src.connected());
}

INSTANTIATE_TEST_SUITE_P(All, V4l2Formats,
                         ::testing::Values(FormatCase{PixelFormat::Mono8, V4L2_PIX_FMT_GREY, 0},
                                           FormatCase{PixelFormat::Mono8, V4L2_PIX_FMT_GREY, 64},
                                           FormatCase{PixelFormat::Mono16, V4L2_PIX_FMT_Y16, 0},
                                           FormatCase{PixelFormat::Mono16, V4L2_PIX_FMT_Y16, 32},
                                           FormatCase{PixelFormat::Yuyv, V4L2_PIX_FMT_YUYV, 0},
                                           FormatCase{PixelFormat::Yuyv, V4L2_PIX_FMT_YUYV, 16},
                                           FormatCase{PixelFormat::Mjpeg, V4L2_PIX_FMT_MJPEG, 0}));

TEST(V4l2, DefaultFormatIsTheDeepestOffered) {
  auto dev = device();
  V4l2Source src("/dev/video-fake0", {}, dev);
  src.start();
  EXPECT_EQ(src.fourcc(), V4L2_PIX_FMT_Y16);
  FakeUvcConfig c;
  c.fourccs = {V4L2_PIX_FMT_MJPEG};
  auto only_mjpeg = std::make_shared<FakeUvcDevice>(c);
  V4l2Options want_grey;
  want_grey.pixel_format = PixelFormat::Mono8;
  V4l2Source grey("/dev/video-fake0", want_grey, only_mjpeg);
  try {
    grey.start();
    FAIL() << "GREY is not offered";
  } catch (const skyshade::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("offers MJPG"), std::string::npos) << e.what();
  }
  V4l2Options rgb;
  rgb.pixel_format = PixelFormat::Rgb8;
  EXPECT_THROW(V4l2Source("/dev/video-fake0", rgb, dev), skyshade::InvalidArgument);
  EXPECT_THROW(V4l2Source("/dev/nothing", {}, dev).start(), skyshade::IoError);
}

// A frame waits in the driver's queue between its capture and the dequeue; the host times are
// the capture when the driver stamps on CLOCK_MONOTONIC, the dequeue otherwise.
TEST(V4l2, HostTimesAreTheDriversMonotonicStampElseTheDequeue) {
  struct Case {
    const char* what;
    std::uint32_t flag;
    std::int64_t offset_ns;
    bool capture_time;
  };
  const Case cases[] = {{"monotonic stamp", V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC, 0, true},
                        {"unknown clock", V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN, 0, false},
                        {"copied stamp", V4L2_BUF_FLAG_TIMESTAMP_COPY, 0, false},
                        {"stamp from the future", V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC, 1'000'000'000LL, false},
                        {"stamp over 10 s old", V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC, -20'000'000'000LL, false}};
  constexpr std::int64_t kWait_ns = 80'000'000;
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    FakeUvcConfig cfg;
    cfg.width = 32;
    cfg.height = 16;
    cfg.auto_fill = false;
    cfg.timestamp_flag = c.flag;
    cfg.timestamp_offset_ns = c.offset_ns;
    auto dev = std::make_shared<FakeUvcDevice>(cfg);
    V4l2Options o;
    o.pixel_format = PixelFormat::Mono8;
    V4l2Source src("/dev/video-fake0", o, dev);
    src.start();
    const std::int64_t before_ns = monotonic_now_ns();
    ASSERT_TRUE(dev->produce_frame());
    const std::int64_t filled_ns = monotonic_now_ns();
    std::this_thread::sleep_for(std::chrono::nanoseconds(kWait_ns));  // the frame waits in the queue
    const Frame f = must_next(src);
    const std::int64_t after_mono_ns = monotonic_now_ns(), after_wall_ns = wall_now_ns();
    EXPECT_EQ(f.status, FrameStatus::Good);
    EXPECT_GE(f.t.device_ns, before_ns + c.offset_ns);  // the driver's stamp, whatever its clock
    EXPECT_LE(f.t.device_ns, filled_ns + c.offset_ns);
    if (c.capture_time) {
      EXPECT_EQ(f.t.host_monotonic_ns, f.t.device_ns);
      EXPECT_LE(f.t.host_monotonic_ns, filled_ns);
    } else {
      EXPECT_GE(f.t.host_monotonic_ns, filled_ns + kWait_ns);
    }
    // wall_ns is the same instant on the other clock.
    const std::int64_t skew_ns = (after_wall_ns - f.t.wall_ns) - (after_mono_ns - f.t.host_monotonic_ns);
    EXPECT_LT(std::abs(skew_ns), 5'000'000) << skew_ns;
    src.stop();
  }
}

TEST(V4l2, ErrorFlagsShortBuffersAndDropsAreNeverGood) {
  auto dev = device(32, 16, false);
  V4l2Options o;
  o.pixel_format = PixelFormat::Mono8;
  V4l2Source src("/dev/video-fake0", o, dev);
  src.start();
  // Nothing produced: poll times out on the eventfd.
  EXPECT_FALSE(src.next(milliseconds(5)).has_value());
  ASSERT_TRUE(dev->produce_frame());
  EXPECT_EQ(must_next(src).status, FrameStatus::Good);
  dev->fail_next_frames(2);
  ASSERT_TRUE(dev->produce_frame());
  ASSERT_TRUE(dev->produce_frame());
  EXPECT_EQ(must_next(src).status, FrameStatus::Corrupt);
  EXPECT_EQ(must_next(src).status, FrameStatus::Corrupt);
  dev->short_next_frames(1);
  ASSERT_TRUE(dev->produce_frame());
  const Frame shortf = must_next(src);
  EXPECT_EQ(shortf.status, FrameStatus::Incomplete);
  EXPECT_EQ(shortf.data.size(), 32U * 16U);  // what arrived, the rest zero
  dev->drop_next_frames(3);
  ASSERT_TRUE(dev->produce_frame());
  const Frame after = must_next(src);
  EXPECT_EQ(after.status, FrameStatus::Good);
  EXPECT_EQ(after.sequence, 7U);
  EXPECT_TRUE(after.data == dev->frame_bytes(7, V4L2_PIX_FMT_GREY));
  const SourceStats st = src.stats();
  EXPECT_EQ(st.frames_good, 2U);
  EXPECT_EQ(st.frames_corrupt, 2U);
  EXPECT_EQ(st.frames_incomplete, 1U);
  EXPECT_EQ(st.sequence_gaps, 3U);
}

TEST(V4l2, UnplugIsReportedAtOnceAndReconnectsWithSettings) {
  auto dev = device(32, 16, true);
  V4l2Options o;
  o.pixel_format = PixelFormat::Mono8;
  o.reconnect_backoff = milliseconds(5);
  o.reconnect_attempts = 50;
  V4l2Source src("/dev/video-fake0", o, dev);
  ASSERT_TRUE(src.set_exposure_s(0.004));
  src.start();
  EXPECT_DOUBLE_EQ(dev->exposure_s(), 0.004);
  std::uint64_t last = 0;
  for (int k = 0; k < 3; ++k) last = must_next(src).sequence;
  dev->unplug();
  EXPECT_FALSE(src.next(milliseconds(20)).has_value());
  EXPECT_FALSE(src.connected());
  EXPECT_EQ(src.losses(), 1U);
  EXPECT_NE(src.last_loss().find("device gone"), std::string::npos) << src.last_loss();
  EXPECT_FALSE(src.next(milliseconds(20)).has_value());  // still gone: retries fail quietly
  dev->replug();
  EXPECT_EQ(dev->exposure_s(), 0.0);
  const Frame f = must_next(src);
  EXPECT_TRUE(src.connected());
  EXPECT_EQ(src.stats().reconnects, 1U);
  EXPECT_GT(f.sequence, last);  // monotone across the reconnect
  EXPECT_EQ(f.status, FrameStatus::Good);
  EXPECT_DOUBLE_EQ(dev->exposure_s(), 0.004);  // re-applied
  EXPECT_DOUBLE_EQ(f.exposure_requested_s, 0.004);
  EXPECT_GE(dev->opens(), 2);
}

// The exposure lag through the real V4L2 loop: a sensor 2 frames late, and the buffers already
// filled when the exposure is written (their capture stamps say so, so they do not count). Brackets
// settled by the measurement carry their exposure in every pixel; one frame less mixes them.
TEST(V4l2, ExposureLagIsMeasuredThroughTheQueueAndSettlesBrackets) {
  FakeUvcConfig c;
  c.width = 32;
  c.height = 16;
  c.exposure_lag_frames = 2;
  auto dev = std::make_shared<FakeUvcDevice>(c);
  V4l2Options o;
  o.pixel_format = PixelFormat::Mono8;
  V4l2Source src("/dev/video-fake0", o, dev);
  src.start();
  ExposureLagOptions lo;
  lo.base_exposure_s = 0.002;  // 12.5 % and 50 % of full scale
  lo.frame_timeout = milliseconds(200);
  const ExposureLagResult r = measure_exposure_lag(src, lo);
  EXPECT_FALSE(r.software_trigger);
  EXPECT_NEAR(r.low_level, 32.0 / 255, 1e-9);
  EXPECT_NEAR(r.high_level, 128.0 / 255, 1e-9);
  // The sensor's 2 exactly: the frames waiting in the queue at the write carry their capture
  // stamps, so the probe knows them as in flight (before 2026-12-14, stamped at dequeue, it read 6).
  EXPECT_EQ(r.lag_frames, 2);
  EXPECT_EQ(r.step_lags, std::vector<int>(4, r.lag_frames));  // deterministic device
  EXPECT_EQ(r.settle_frames, r.lag_frames + 1);
  const std::vector<double> exposures = {0.001, 0.004, 0.008};
  auto wrong_frames = [&](int settle) {
    BracketOptions bo;
    bo.exposures_s = exposures;
    bo.settle_frames = settle;
    bo.frame_timeout = milliseconds(200);
    BracketController bc(src, bo);
    int wrong = 0;
    for (int b = 0; b < 3; ++b) {
      const auto frames = bc.next_bracket();
      for (std::size_t k = 0; k < frames.size(); ++k)
        wrong += frames[k].data.at(0) != static_cast<std::uint8_t>(std::lround(exposures[k] / 0.016 * 255));
    }
    return wrong;
  };
  EXPECT_EQ(wrong_frames(r.settle_frames), 0);
  EXPECT_EQ(wrong_frames(r.lag_frames), 0);
  EXPECT_GT(wrong_frames(r.lag_frames - 1), 0);
  std::printf("v4l2 fake, sensor lag 2: measured %d frames, settle %d\n", r.lag_frames, r.settle_frames);
}

TEST(V4l2, GoneForGoodThrowsAfterTheAttempts) {
  auto dev = device(32, 16, true);
  V4l2Options o;
  o.reconnect_backoff = milliseconds(1);
  o.reconnect_attempts = 3;
  V4l2Source src("/dev/video-fake0", o, dev);
  src.start();
  must_next(src);
  dev->unplug();
  bool threw = false;
  for (int i = 0; i < 200 && !threw; ++i) {
    try {
      src.next(milliseconds(5));
    } catch (const skyshade::IoError& e) {
      threw = true;
      EXPECT_NE(std::string(e.what()).find("3 reopen attempts"), std::string::npos) << e.what();
    }
  }
  EXPECT_TRUE(threw);
}

TEST(V4l2, SecondOpenIsBusyAndStreamingNeedsBuffers) {
  auto dev = device();
  const int fd = dev->open("/dev/video-fake0", 0);
  ASSERT_GE(fd, 0);
  EXPECT_EQ(dev->open("/dev/video-fake0", 0), -1);
  EXPECT_EQ(errno, EBUSY);
  int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  EXPECT_EQ(dev->ioctl(fd, VIDIOC_STREAMON, &type), -1);
  EXPECT_EQ(errno, EINVAL);
  v4l2_requestbuffers req{};
  req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  req.memory = V4L2_MEMORY_USERPTR;
  req.count = 4;
  EXPECT_EQ(dev->ioctl(fd, VIDIOC_REQBUFS, &req), -1);
  EXPECT_EQ(dev->ioctl(fd, 0xdeadU, nullptr), -1);
  EXPECT_EQ(errno, ENOTTY);
  EXPECT_EQ(dev->close(fd), 0);
}

TEST(V4l2, RecordedFromTheFakeDeviceAndReplayedBitForBit) {
  const std::string dir = (fs::temp_directory_path() / ("skyshade-v4l2rec-" + std::to_string(::getpid()))).string();
  fs::remove_all(dir);
  for (PixelFormat pf : {PixelFormat::Yuyv, PixelFormat::Mjpeg, PixelFormat::Mono16}) {
    fs::remove_all(dir);
    OpenOptions oo;
    oo.pixel_format = pf;
    auto src = skyshade::sim::open_source("v4l2-fake:64x32", oo);
    src->start();
    std::vector<Frame> sent;
    {
      Recorder rec(dir);
      const int cam = rec.add_camera(src->info());
      while (sent.size() < 12)
        if (auto f = src->next(milliseconds(100))) {
          sent.push_back(*f);
          rec.push(cam, std::move(*f));
        }
      EXPECT_EQ(rec.close().frames_written, 12U);
    }
    src->stop();
    ReplaySource rep(dir);
    rep.start();
    for (const Frame& want : sent) {
      auto got = rep.next(milliseconds(100));
      ASSERT_TRUE(got.has_value());
      EXPECT_EQ(got->format, pf);
      EXPECT_TRUE(got->data == want.data);
      EXPECT_EQ(got->sequence, want.sequence);
      EXPECT_EQ(got->t.device_ns, want.t.device_ns);
    }
    EXPECT_THROW(rep.next(milliseconds(1)), EndOfStream);
  }
  EXPECT_THROW(skyshade::sim::open_source("aravis:nothing", {}), skyshade::Error);  // not built, or no such camera
  EXPECT_THROW(skyshade::sim::open_source("usb:3", {}), skyshade::InvalidArgument);
  EXPECT_THROW(skyshade::sim::open_source("v4l2-fake:12", {}), skyshade::InvalidArgument);
  fs::remove_all(dir);
}
