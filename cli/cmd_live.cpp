// skyshade live: the session loop on live cameras (docs/SESSION.md "Live"). Two capture threads
// feed one processing loop: the sky camera's brackets (capture::BracketController: software
// trigger, read-back checked, a camera's exposure lag settled) and the HMD camera's frames (the
// newest kept when processing falls behind: a late frame is worth nothing to a wearer; drops
// counted). A lost camera is reported at once and reopened with backoff; meanwhile the session
// holds the last sky (the HMD frames flag its age) or waits for HMD frames. Ctrl-C ends it
// cleanly: the report is written as for a replay.
// A replay:DIR spec stands in for either camera (its recorded role=sky / role=hmd stream, paced
// in real time, --replay-speed times faster): the same threads and queue run in tests.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <csignal>
#include <cstdio>
#include <deque>
#include <mutex>
#include <thread>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "session_loop.hpp"
#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/open_source.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

std::atomic<bool> g_interrupted{false};
extern "C" void on_live_sigint(int) { g_interrupted.store(true); }

// The frames between the capture threads and the loop. HMD frames beyond `max_hmd` waiting are
// dropped oldest first (counted); sky frames are never dropped (a bracket is small and rare).
class FrameQueue {
 public:
  explicit FrameQueue(std::size_t max_hmd) : max_hmd_(max_hmd) {}
  void push(FeedFrame f) {
    std::lock_guard lock(m_);
    if (f.hmd) {
      std::size_t waiting = 0;
      for (const auto& q : q_) waiting += q.hmd ? 1 : 0;
      if (waiting >= max_hmd_) {
        const auto it = std::find_if(q_.begin(), q_.end(), [](const FeedFrame& q) { return q.hmd; });
        q_.erase(it);
        ++hmd_dropped_;
      }
    }
    q_.push_back(std::move(f));
    cv_.notify_one();
  }
  void producer_done() {
    std::lock_guard lock(m_);
    ++done_;
    cv_.notify_one();
  }
  // Blocks until a frame, or every producer done and nothing left (nullopt), or interrupted.
  std::optional<FeedFrame> pop(int producers) {
    std::unique_lock lock(m_);
    while (q_.empty() && done_ < producers && !g_interrupted.load()) cv_.wait_for(lock, std::chrono::milliseconds(100));
    if (q_.empty()) return std::nullopt;
    FeedFrame f = std::move(q_.front());
    q_.pop_front();
    return f;
  }
  std::uint64_t hmd_dropped() const {
    std::lock_guard lock(m_);
    return hmd_dropped_;
  }

 private:
  mutable std::mutex m_;
  std::condition_variable cv_;
  std::deque<FeedFrame> q_;
  std::size_t max_hmd_;
  std::uint64_t hmd_dropped_ = 0;
  int done_ = 0;
};

struct Events {
  std::mutex m;
  std::vector<std::string> list;
  void add(const std::string& what, bool quiet) {
    if (!quiet) std::fprintf(stderr, "\nlive: %s\n", what.c_str());
    std::lock_guard lock(m);
    if (list.size() < 1000) list.push_back(what);
  }
};

// A replay:DIR spec gets the recording's stream of that role (else its first camera).
capture::OpenOptions open_options_for(const std::string& spec, const std::string& role, double speed) {
  capture::OpenOptions o;
  if (spec.rfind("replay:", 0) == 0) {
    const capture::RecordingIndex index = capture::read_recording_index(spec.substr(7));
    for (const auto& c : index.cameras)
      if (const auto r = c.settings.find("role"); r != c.settings.end() && r->second == role) o.replay.camera = c.dir;
    if (o.replay.camera.empty() && !index.cameras.empty()) o.replay.camera = index.cameras.front().dir;
    o.replay.pacing = capture::ReplayPacing::RealTime;
    o.replay.speed = speed;
  }
  return o;
}

}  // namespace

int run_live(const Argv& argv) {
  const Args args(argv, session_value_options({"sky", "hmd", "exposures-us", "duration", "replay-speed", "settle-frames"}),
                  session_flags());
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  const std::string sky_spec = args.required("sky");
  const std::optional<std::string> hmd_spec = args.value("hmd");
  if (hmd_spec && !args.value("scene")) throw UsageError("--hmd needs --scene SCENE.json (and --site) to composite");
  const double duration_s = args.number_or("duration", 0);  // 0: until Ctrl-C or the sources end
  if (!(duration_s >= 0)) throw UsageError("--duration must be >= 0");
  const double speed = args.number_or("replay-speed", 1);
  if (!(speed > 0)) throw UsageError("--replay-speed must be > 0");
  const bool quiet = args.flag("quiet");
  std::vector<double> exposures_s;
  for (double us : parse_number_list(args.value("exposures-us").value_or("2,40,800,16000,320000"), "--exposures-us")) {
    if (!(us > 0)) throw UsageError("--exposures-us: exposures must be > 0");
    exposures_s.push_back(us * 1e-6);
  }
  capture::BracketOptions bo;
  bo.exposures_s = exposures_s;
  bo.settle_frames = static_cast<int>(args.number_or("settle-frames", bo.settle_frames));
  bo.validate();
  const bool sky_is_replay = sky_spec.rfind("replay:", 0) == 0;

  g_interrupted.store(false);
  const auto previous = std::signal(SIGINT, on_live_sigint);
  FrameQueue queue(4);
  Events events;
  std::atomic<bool> stop{false};
  const auto t_start = std::chrono::steady_clock::now();
  auto time_up = [&]() {
    return g_interrupted.load() || stop.load() ||
           (duration_s > 0 && std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count() > duration_s);
  };
  // Opens a camera, reopening with backoff (0.5 s doubling to 8 s) while it cannot be.
  auto open_with_backoff = [&](const std::string& spec, const std::string& role) -> std::unique_ptr<capture::FrameSource> {
    double wait_s = 0.5;
    while (!time_up()) {
      try {
        return capture::open_source(spec, open_options_for(spec, role, speed));
      } catch (const Error& e) {
        events.add(role + " camera " + spec + " cannot be opened: " + e.what() + "; retrying in " + format_value(wait_s) + " s", quiet);
        std::this_thread::sleep_for(std::chrono::duration<double>(wait_s));
        wait_s = std::min(8.0, 2 * wait_s);
      }
    }
    return nullptr;
  };

  std::thread sky_thread([&]() {
    while (!time_up()) {
      std::unique_ptr<capture::FrameSource> src = open_with_backoff(sky_spec, "sky");
      if (!src) break;
      try {
        if (sky_is_replay) {
          // A recording's brackets, as recorded (the bracket controller has nothing to set).
          src->start();
          while (!time_up()) {
            std::optional<capture::Frame> f = src->next(std::chrono::milliseconds(200));
            if (f) queue.push({false, std::move(*f)});
          }
        } else {
          capture::BracketController brackets(*src, bo);
          src->start();
          while (!time_up())
            for (capture::Frame& f : brackets.next_bracket()) queue.push({false, std::move(f)});
        }
        src->stop();
      } catch (const capture::EndOfStream&) {
        break;  // a replay ran out
      } catch (const Error& e) {
        // A lost camera (cable pulled, stalled): said at once; the loop holds the last sky.
        events.add(std::string("sky camera lost: ") + e.what() + "; reopening", quiet);
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
      }
    }
    queue.producer_done();
  });
  std::thread hmd_thread([&]() {
    while (hmd_spec && !time_up()) {
      std::unique_ptr<capture::FrameSource> src = open_with_backoff(*hmd_spec, "hmd");
      if (!src) break;
      try {
        src->start();
        while (!time_up()) {
          std::optional<capture::Frame> f = src->next(std::chrono::milliseconds(200));
          if (f) queue.push({true, std::move(*f)});
        }
        src->stop();
      } catch (const capture::EndOfStream&) {
        break;
      } catch (const Error& e) {
        events.add(std::string("HMD camera lost: ") + e.what() + "; reopening", quiet);
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
      }
    }
    queue.producer_done();
  });

  SessionFeed feed;
  feed.title = "Live session: sky " + sky_spec + (hmd_spec ? ", HMD " + *hmd_spec : std::string());
  feed.hmd_half = hmd_spec.has_value();
  feed.bracket_size = exposures_s.size();
  feed.next = [&]() { return queue.pop(2); };
  feed.summary = [&]() {
    SourceSummary s;
    s.line = "Live: " + std::to_string(queue.hmd_dropped()) + " HMD frame(s) dropped because processing fell behind" +
             (g_interrupted.load() ? "; ended by Ctrl-C." : ".");
    s.dropped = queue.hmd_dropped();
    std::lock_guard lock(events.m);
    s.events = events.list;
    return s;
  };
  int rc = 1;
  try {
    rc = run_session_loop(args, feed);
  } catch (...) {
    stop.store(true);
    sky_thread.join();
    hmd_thread.join();
    std::signal(SIGINT, previous);
    throw;
  }
  stop.store(true);
  sky_thread.join();
  hmd_thread.join();
  std::signal(SIGINT, previous);
  return rc;
}

}  // namespace skyshade::cli
