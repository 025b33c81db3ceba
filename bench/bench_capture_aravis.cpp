// Sustained Aravis capture over loopback from arv-fake-gv-camera-0.8 (a separate process, so the
// CPU we report is the receiver's alone): frames/s, CPU per frame and loss at 1 MP and 4 MP,
// Mono8 and Mono16, with skyshade's configuration (socket buffer sized to the payload, enough
// buffers) against the naive one (kernel-default socket buffer, 2 buffers), in the same run; then
// packet-loss accounting against a known injected loss ratio.
//
//   bench_capture_aravis [--seconds S] [--fps-1mp F] [--fps-4mp F] [--lost-per-thousand N]
#include <signal.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "bench_common.hpp"
#include "skyshade/capture/aravis_source.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

extern char** environ;
namespace sc = skyshade::capture;
using namespace std::chrono_literals;

namespace {

class FakeProcess {
 public:
  FakeProcess(const std::string& serial, int lost) {
    std::vector<std::string> args = {"arv-fake-gv-camera-0.8", "-i", "127.0.0.1", "-s", serial};
    if (lost > 0) args.insert(args.end(), {"-r", std::to_string(lost)});
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (posix_spawnp(&pid_, argv[0], nullptr, nullptr, argv.data(), environ) != 0)
      throw skyshade::IoError("cannot run arv-fake-gv-camera-0.8");
  }
  ~FakeProcess() {
    kill(pid_, SIGINT);
    waitpid(pid_, nullptr, 0);
  }
  FakeProcess(const FakeProcess&) = delete;
  FakeProcess& operator=(const FakeProcess&) = delete;

 private:
  pid_t pid_ = -1;
};

std::unique_ptr<sc::AravisSource> open_when_up(const sc::AravisOptions& o) {
  const auto t0 = sc::monotonic_now_ns();
  for (;;) {
    try {
      return std::make_unique<sc::AravisSource>(o);
    } catch (const skyshade::IoError&) {
      if (sc::monotonic_now_ns() - t0 > 10'000'000'000) throw;
      std::this_thread::sleep_for(100ms);
    }
  }
}

struct Result {
  double fps = 0;
  double cpu_ms_per_frame = 0;
  std::uint64_t good = 0, bad = 0, packets_lost = 0, gaps = 0;
  double mb_per_s = 0;
};

Result run(sc::AravisOptions o, double seconds) {
  auto src = open_when_up(o);
  src->start();
  // Warm-up: the first frames include the stream's start.
  for (int i = 0; i < 3; ++i) src->next(2s);
  const auto s0 = src->stats();
  const double c0 = skyshade::bench::cpu_s();
  const auto t0 = sc::monotonic_now_ns();
  std::uint64_t bytes = 0, frames = 0;
  while (sc::monotonic_now_ns() - t0 < static_cast<std::int64_t>(seconds * 1e9)) {
    auto f = src->next(500ms);
    if (!f) continue;
    ++frames;
    bytes += f->data.size();
  }
  const double dt = static_cast<double>(sc::monotonic_now_ns() - t0) * 1e-9;
  const double dc = skyshade::bench::cpu_s() - c0;
  const auto s1 = src->stats();
  src->stop();
  Result r;
  r.good = s1.frames_good - s0.frames_good;
  r.bad = (s1.frames_incomplete + s1.frames_timeout + s1.frames_corrupt) -
          (s0.frames_incomplete + s0.frames_timeout + s0.frames_corrupt);
  r.packets_lost = s1.packets_lost - s0.packets_lost;
  r.gaps = s1.sequence_gaps - s0.sequence_gaps;
  r.fps = static_cast<double>(r.good) / dt;
  r.cpu_ms_per_frame = frames > 0 ? dc * 1e3 / static_cast<double>(frames) : 0;
  r.mb_per_s = static_cast<double>(bytes) / dt / 1e6;
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 3, fps_1mp = 60, fps_4mp = 15;
  int lost = 10;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    const double v = std::atof(argv[i + 1]);
    if (a == "--seconds") seconds = v;
    else if (a == "--fps-1mp") fps_1mp = v;
    else if (a == "--fps-4mp") fps_4mp = v;
    else if (a == "--lost-per-thousand") lost = static_cast<int>(v);
    else {
      std::fprintf(stderr, "unknown option %s\n", argv[i]);
      return 2;
    }
  }
  try {
    std::printf("Aravis over loopback from arv-fake-gv-camera-0.8, %.0f s per case; requested "
                "%.0f fps at 1 MP, %.0f fps at 4 MP\n", seconds, fps_1mp, fps_4mp);
    std::printf("%-22s %-9s %8s %8s %8s %8s %10s %12s %9s\n", "case", "config", "req fps",
                "good fps", "bad", "gaps", "pkts lost", "CPU ms/frame", "MB/s");
    {
      FakeProcess fake("BENCH", 0);
      struct Case {
        const char* name;
        int w, h;
        const char* fmt;
        double fps;
      };
      const Case cases[] = {{"1 MP Mono8", 1024, 1024, "Mono8", fps_1mp},
                            {"1 MP Mono16", 1024, 1024, "Mono16", fps_1mp},
                            {"4 MP Mono8", 2048, 2048, "Mono8", fps_4mp},
                            {"4 MP Mono16", 2048, 2048, "Mono16", fps_4mp}};
      for (const auto& c : cases) {
        for (bool naive : {false, true}) {
          sc::AravisOptions o;
          o.device_id = "Aravis-Fake-BENCH";
          o.width = c.w;
          o.height = c.h;
          o.pixel_format = c.fmt;
          o.frame_rate_hz = c.fps;
          o.exposure_s = 0.001;
          if (naive) {
            o.socket_buffer_auto = false;  // the kernel's default receive buffer
            o.n_buffers = 2;
          }
          const Result r = run(o, seconds);
          std::printf("%-22s %-9s %8.1f %8.1f %8llu %8llu %10llu %12.3f %9.1f\n", c.name,
                      naive ? "naive" : "skyshade", c.fps, r.fps,
                      static_cast<unsigned long long>(r.bad),
                      static_cast<unsigned long long>(r.gaps),
                      static_cast<unsigned long long>(r.packets_lost), r.cpu_ms_per_frame,
                      r.mb_per_s);
        }
      }
    }
    // Loss accounting: the fake drops lost/1000 of its GVSP packets and never resends.
    {
      FakeProcess fake("BENCHLOSS", lost);
      sc::AravisOptions o;
      o.device_id = "Aravis-Fake-BENCHLOSS";
      o.width = 1024;
      o.height = 1024;
      o.pixel_format = "Mono8";
      o.frame_rate_hz = fps_1mp;
      o.packet_resend = false;  // the fake never serves resends
      int packet_size = 0;
      {
        auto probe = open_when_up(o);
        packet_size = probe->link_stats().packet_size_bytes;
      }
      const Result r = run(o, seconds);
      const double frames = static_cast<double>(r.good + r.bad);
      // GVSP data per packet = packet size - 36 bytes (IP 20, UDP 8, GVSP 8); plus a leader and
      // a trailer packet per frame.
      const double packets_per_frame =
          std::ceil(1024.0 * 1024.0 / (packet_size - 36)) + 2;
      const double predicted_lost = packets_per_frame * lost / 1000.0;
      const double p = lost / 1000.0;
      const double predicted_damaged = 1.0 - std::pow(1.0 - p, packets_per_frame);
      // Aravis 0.8.26 counts, for a failed frame, every packet after its first hole
      // (n_packets - (last_valid_packet + 1) in _close_frame): expected per frame
      // N - (1-p)(1-(1-p)^N)/p, far above the N p packets really dropped.
      const double predicted_aravis =
          packets_per_frame - (1 - p) * (1 - std::pow(1 - p, packets_per_frame)) / p;
      std::printf("\nloss injected: %d per 1000 packets (--gvsp-lost-ratio %d), no resend, 1 MP Mono8\n",
                  lost, lost);
      std::printf("frames %.0f: good %llu, damaged %llu (%.1f%%), packets lost %llu = %.2f per "
                  "frame\n", frames, static_cast<unsigned long long>(r.good),
                  static_cast<unsigned long long>(r.bad), frames > 0 ? 100.0 * static_cast<double>(r.bad) / frames : 0,
                  static_cast<unsigned long long>(r.packets_lost),
                  frames > 0 ? static_cast<double>(r.packets_lost) / frames : 0);
      std::printf("predicted from the ratio: packet size %d B, %.0f packets a frame -> %.2f lost "
                  "per frame, %.1f%% of frames damaged\n", packet_size, packets_per_frame,
                  predicted_lost, 100.0 * predicted_damaged);
      std::printf("Aravis' n_missing_packets counts from a frame's first hole to its end: "
                  "predicted %.1f per frame\n", predicted_aravis);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_capture_aravis: %s\n", e.what());
    return 1;
  }
  return 0;
}
