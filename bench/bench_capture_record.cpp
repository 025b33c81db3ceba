// Recording throughput to disk and replay throughput (1 MP and 4 MP, mono8 and mono16), against
// the naive method in the same run; the V4L2 capture loop over the in-memory UVC device.
//
// Truth: every frame's pixels are known; after each recording the frames are replayed and their
// CRC-32C compared with the truth, so "error" is the number of frames that did not come back
// bit-identical (must be 0). Methods:
//   recorder/full    Recorder, writer thread, temp + fsync + rename + dir fsync + index fdatasync
//                    (group commit of up to 16 frames), PNG zlib level 1 — survives power loss
//   recorder/kernel  the same without fsync (survives SIGKILL, not power loss)
//   naive/imwrite    cv::imwrite + fprintf of a CSV line in the capture thread, no fsync
//   naive/sync+fsync the capture thread encodes, writes and fsyncs each frame itself
// "capture ms/frame" is how long the capture thread is held per frame (push() vs the naive write):
// what decides whether a camera at N fps loses frames.
//
// usage: bench_capture_record [--quick] [--dir DIR]   (DIR on the disk to measure; default /tmp)
#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/resource.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>

#include "bench_common.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/crc32c.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/capture/v4l2.hpp"
#include "skyshade/sim/fake_uvc_device.hpp"

namespace fs = std::filesystem;
using namespace skyshade::capture;
using namespace skyshade::sim;

namespace {

// A sky-like frame: smooth radial gradient (a fisheye's image circle), a bright sun, read noise.
// Compresses like a real sky frame would (smooth + noise), unlike a constant or random image.
Frame sky_frame(int size, bool wide, std::uint64_t seq) {
  Frame f;
  f.camera_id = "bench";
  f.sequence = seq;
  f.width = f.height = size;
  f.format = wide ? PixelFormat::Mono16 : PixelFormat::Mono8;
  f.bits_per_sample = wide ? 12 : 8;
  f.data.resize(static_cast<std::size_t>(size) * size * (wide ? 2 : 1));
  std::mt19937 rng(static_cast<unsigned>(seq) + 1);
  std::normal_distribution<float> noise(0.f, wide ? 6.f : 1.5f);
  const float max = wide ? 4095.f : 255.f;
  const float c = static_cast<float>(size) / 2;
  for (int y = 0; y < size; ++y)
    for (int x = 0; x < size; ++x) {
      const float r = std::hypot(static_cast<float>(x) - c, static_cast<float>(y) - c) / c;
      const float sun = std::hypot(static_cast<float>(x) - c * 1.3f, static_cast<float>(y) - c * 0.7f);
      float v = r > 1 ? 0.02f : 0.6f - 0.3f * r * r;
      if (sun < static_cast<float>(size) / 40) v = 1.2f;
      v = std::clamp(v * max + noise(rng), 0.f, max);
      const auto iv = static_cast<std::uint16_t>(v);
      const std::size_t i = static_cast<std::size_t>(y) * size + x;
      if (wide) {
        f.data[2 * i] = static_cast<std::uint8_t>(iv & 0xFF);
        f.data[2 * i + 1] = static_cast<std::uint8_t>(iv >> 8);
      } else {
        f.data[i] = static_cast<std::uint8_t>(iv);
      }
    }
  f.t.host_monotonic_ns = 1'000'000'000 + static_cast<std::int64_t>(seq) * 50'000'000;
  f.t.wall_ns = 1'765'000'000'000'000'000 + static_cast<std::int64_t>(seq) * 50'000'000;
  return f;
}

struct Result {
  double fps = 0;
  double mb_s = 0;          // pixel MB/s
  double capture_ms = 0;    // capture thread held per frame
  double file_mb = 0;       // bytes on disk per frame
  int errors = -1;          // frames not bit-identical on replay (-1: not checked)
};

int verify_replay(const std::string& dir, const std::vector<Frame>& truth, double* replay_fps,
                  double* replay_mb_s) {
  ReplaySource src(dir);
  src.start();
  int errors = 0;
  std::size_t n = 0;
  std::uint64_t bytes = 0;
  const std::int64_t t0 = monotonic_now_ns();
  try {
    for (;;) {
      auto f = src.next(std::chrono::seconds(1));
      if (!f) continue;
      const Frame& want = truth[n % truth.size()];
      if (f->status != FrameStatus::Good || crc32c(f->data.data(), f->data.size()) !=
                                                 crc32c(want.data.data(), want.data.size()))
        ++errors;
      bytes += f->data.size();
      ++n;
    }
  } catch (const EndOfStream&) {
  }
  const double s = static_cast<double>(monotonic_now_ns() - t0) * 1e-9;
  if (replay_fps) *replay_fps = static_cast<double>(n) / s;
  if (replay_mb_s) *replay_mb_s = static_cast<double>(bytes) / s / 1e6;
  return errors;
}

std::uint64_t dir_bytes(const std::string& dir) {
  std::uint64_t b = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) b += e.file_size();
  return b;
}

Result run_recorder(const std::string& dir, const std::vector<Frame>& truth, int frames,
                    Durability d, double* replay_fps, double* replay_mb_s) {
  fs::remove_all(dir);
  RecorderOptions o;
  o.durability = d;
  o.push_wait = std::chrono::seconds(10);  // the benchmark measures sustained disk rate
  o.min_free_bytes = 64 << 20;
  SourceInfo info;
  info.camera_id = "bench";
  double push_s = 0;
  const std::int64_t t0 = monotonic_now_ns();
  RecorderStats st;
  {
    Recorder rec(dir, o);
    const int cam = rec.add_camera(info);
    for (int i = 0; i < frames; ++i) {
      Frame f = truth[static_cast<std::size_t>(i) % truth.size()];
      f.sequence = static_cast<std::uint64_t>(i);
      f.t.wall_ns += i;  // distinct names
      const std::int64_t p0 = monotonic_now_ns();
      rec.push(cam, std::move(f));
      push_s += static_cast<double>(monotonic_now_ns() - p0) * 1e-9;
    }
    st = rec.close();
  }
  const double s = static_cast<double>(monotonic_now_ns() - t0) * 1e-9;
  Result r;
  r.fps = static_cast<double>(st.frames_written) / s;
  r.mb_s = static_cast<double>(st.pixel_bytes) / s / 1e6;
  r.capture_ms = push_s / frames * 1e3;
  r.file_mb = static_cast<double>(st.bytes_written) / static_cast<double>(std::max<std::uint64_t>(1, st.frames_written)) / 1e6;
  r.errors = verify_replay(dir, truth, replay_fps, replay_mb_s) +
             static_cast<int>(frames - static_cast<int>(st.frames_written));
  return r;
}

Result run_naive(const std::string& dir, const std::vector<Frame>& truth, int frames, bool fsync_each) {
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::int64_t t0 = monotonic_now_ns();
  std::FILE* csv = std::fopen((dir + "/data.csv").c_str(), "w");
  std::uint64_t pixels = 0;
  for (int i = 0; i < frames; ++i) {
    const Frame& f = truth[static_cast<std::size_t>(i) % truth.size()];
    cv::Mat m(f.height, f.width, f.format == PixelFormat::Mono16 ? CV_16UC1 : CV_8UC1,
              const_cast<std::uint8_t*>(f.data.data()));
    const std::string path = dir + "/" + std::to_string(i) + ".png";
    if (fsync_each) {
      std::vector<std::uint8_t> png;
      cv::imencode(".png", m, png, {cv::IMWRITE_PNG_COMPRESSION, 1});
      const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        if (::write(fd, png.data(), png.size()) < 0) std::perror("write");
        ::fsync(fd);
        ::close(fd);
      }
    } else {
      cv::imwrite(path, m, {cv::IMWRITE_PNG_COMPRESSION, 1});
    }
    std::fprintf(csv, "%d,%d.png\n", i, i);
    pixels += f.data.size();
  }
  std::fclose(csv);
  const double s = static_cast<double>(monotonic_now_ns() - t0) * 1e-9;
  Result r;
  r.fps = frames / s;
  r.mb_s = static_cast<double>(pixels) / s / 1e6;
  r.capture_ms = s / frames * 1e3;  // the capture thread does all of it
  r.file_mb = static_cast<double>(dir_bytes(dir)) / frames / 1e6;
  int errors = 0;
  for (int i = 0; i < frames; ++i) {
    const Frame& f = truth[static_cast<std::size_t>(i) % truth.size()];
    cv::Mat back = cv::imread(dir + "/" + std::to_string(i) + ".png", cv::IMREAD_UNCHANGED);
    if (back.empty() || back.total() * back.elemSize() != f.data.size() ||
        std::memcmp(back.data, f.data.data(), f.data.size()) != 0)
      ++errors;
  }
  r.errors = errors;
  return r;
}

void v4l2_loop(std::uint32_t fourcc, PixelFormat pf, int w, int h, int frames) {
  FakeUvcConfig c;
  c.width = w;
  c.height = h;
  auto dev = std::make_shared<FakeUvcDevice>(c);
  V4l2Options o;
  o.pixel_format = pf;
  V4l2Source src(c.path, o, dev);
  src.start();
  const double c0 = skyshade::bench::cpu_s();
  const std::int64_t t0 = monotonic_now_ns();
  int good = 0;
  int errors = 0;
  std::uint64_t bytes = 0;
  for (int i = 0; i < frames; ++i) {
    auto f = src.next(std::chrono::seconds(1));
    if (!f) continue;
    good += f->status == FrameStatus::Good;
    bytes += f->data.size();
    if (i < 8 && f->data != dev->frame_bytes(f->sequence, fourcc)) ++errors;  // truth, first 8
  }
  const double s = static_cast<double>(monotonic_now_ns() - t0) * 1e-9;
  const double cpu = skyshade::bench::cpu_s() - c0;
  src.stop();
  // Naive lower bound: one memcpy of the same bytes per frame (what the loop must at least do).
  std::vector<std::uint8_t> a(bytes / std::max(1, frames)), b(a.size());
  const double mc = skyshade::bench::best_time_s([&] {
    for (int i = 0; i < 50; ++i) {
      std::memcpy(b.data(), a.data(), a.size());
      skyshade::bench::keep(b);
    }
  }, 3) / 50;
  std::printf("  %-5s %dx%d  %8.0f frames/s  %7.1f MB/s  CPU %6.1f us/frame  memcpy %6.1f us/frame  "
              "good %d/%d  wrong %d\n",
              fourcc_to_string(fourcc).c_str(), w, h, frames / s, static_cast<double>(bytes) / s / 1e6,
              cpu / frames * 1e6, mc * 1e6, good, frames, errors);
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = skyshade::bench::has_flag(argc, argv, "--quick");
  std::string base = "/tmp";
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--dir") base = argv[i + 1];
  base += "/skyshade-bench-capture-" + std::to_string(::getpid());
  std::printf("bench_capture_record: recording to %s (%s)\n", base.c_str(), quick ? "quick" : "full");
  std::printf("%-22s %-9s %9s %9s %12s %10s %7s %10s %10s\n", "case", "method", "frames/s", "MB/s",
              "capture ms", "MB/frame", "wrong", "replay f/s", "replay MB/s");
  for (int size : {1024, 2048}) {
    for (bool wide : {false, true}) {
      const int frames = quick ? (size == 1024 ? 16 : 6) : (size == 1024 ? 80 : 24);
      std::vector<Frame> truth;
      for (std::uint64_t k = 0; k < 4; ++k) truth.push_back(sky_frame(size, wide, k));
      char name[64];
      std::snprintf(name, sizeof name, "%.0f MP %s", size * size / 1e6, wide ? "mono16(12b)" : "mono8");
      auto print = [&](const char* method, const Result& r, double rf, double rmb) {
        std::printf("%-22s %-17s %7.1f %9.1f %12.3f %10.3f %7d", name, method, r.fps, r.mb_s, r.capture_ms,
                    r.file_mb, r.errors);
        if (rf > 0) std::printf(" %10.1f %10.1f", rf, rmb);
        std::printf("\n");
      };
      double rf = 0, rmb = 0;
      const Result full = run_recorder(base + "/full", truth, frames, Durability::Full, &rf, &rmb);
      print("recorder/full", full, rf, rmb);
      const Result kern = run_recorder(base + "/kernel", truth, frames, Durability::Kernel, nullptr, nullptr);
      print("recorder/kernel", kern, 0, 0);
      const Result naive = run_naive(base + "/naive", truth, frames, false);
      print("naive/imwrite", naive, 0, 0);
      const Result nsync = run_naive(base + "/naive-sync", truth, frames, true);
      print("naive/sync+fsync", nsync, 0, 0);
      std::printf("%-22s ratios: full/naive %.2fx frames/s, capture thread held %.0fx less than naive\n", name,
                  full.fps / naive.fps, naive.capture_ms / std::max(1e-6, full.capture_ms));
    }
  }
  fs::remove_all(base);
  std::printf("\nV4L2 mmap loop over the in-memory UVC device (eventfd poll, DQBUF, copy, QBUF):\n");
  const int n = quick ? 200 : 1000;
  v4l2_loop(V4L2_PIX_FMT_GREY, PixelFormat::Mono8, 1280, 800, n);
  v4l2_loop(V4L2_PIX_FMT_Y16, PixelFormat::Mono16, 1280, 800, n);
  v4l2_loop(V4L2_PIX_FMT_YUYV, PixelFormat::Yuyv, 1280, 800, n);
  v4l2_loop(V4L2_PIX_FMT_MJPEG, PixelFormat::Mjpeg, 1280, 800, n);
  v4l2_loop(V4L2_PIX_FMT_Y16, PixelFormat::Mono16, 2048, 2048, n / 4);
  return 0;
}
