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
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/open_source.hpp"
#include "skyshade/sim/fake_uvc_device.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

std::atomic<bool> g_interrupted{false};
extern "C" void on_live_sigint(int) { g_interrupted.store(true); }

// The frames between the capture threads and the loop: the sky's in order, never dropped (a
// bracket is small and rare); of the HMD's only the newest waits (a late frame is worth nothing
// to a wearer), the one it replaces counted as dropped. Every operation is O(1) under the lock,
// so a camera delivering faster than the loop can take cannot starve it.
class FrameQueue {
 public:
  void push(FeedFrame f) {
    std::optional<FeedFrame> replaced;  // freed after the lock is let go (a frame is megabytes)
    {
      std::lock_guard lock(m_);
      if (f.hmd) {
        if (hmd_) ++hmd_dropped_, replaced = std::move(hmd_);
        hmd_ = std::move(f);
      } else {
        sky_.push_back(std::move(f));
      }
    }
    cv_.notify_one();
  }
  void producer_done() {
    std::lock_guard lock(m_);
    ++done_;
    cv_.notify_one();
  }
  // The older of the next sky frame and the waiting HMD frame; nullopt once every producer is
  // done and nothing is left (or on Ctrl-C with nothing left).
  std::optional<FeedFrame> pop(int producers) {
    std::unique_lock lock(m_);
    while (sky_.empty() && !hmd_ && done_ < producers && !g_interrupted.load())
      cv_.wait_for(lock, std::chrono::milliseconds(100));
    const bool sky_first =
        !sky_.empty() && (!hmd_ || sky_.front().frame.t.host_monotonic_ns <= hmd_->frame.t.host_monotonic_ns);
    if (sky_first) {
      FeedFrame f = std::move(sky_.front());
      sky_.pop_front();
      return f;
    }
    if (hmd_) {
      std::optional<FeedFrame> f = std::move(hmd_);
      hmd_.reset();
      return f;
    }
    return std::nullopt;
  }
  std::uint64_t hmd_dropped() const {
    std::lock_guard lock(m_);
    return hmd_dropped_;
  }

 private:
  mutable std::mutex m_;
  std::condition_variable cv_;
  std::deque<FeedFrame> sky_;
  std::optional<FeedFrame> hmd_;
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
capture::OpenOptions open_options_for(const std::string& spec, const std::string& role, double speed,
                                      const capture::OpenOptions& base) {
  capture::OpenOptions o = base;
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

// The command line, validated in the order it always was.
struct LiveOptions {
  std::string sky_spec;
  std::optional<std::string> hmd_spec;
  double duration_s = 0;  // 0: until Ctrl-C or the sources end
  double speed = 1;       // replay: specs, times real time
  bool quiet = false;
  std::vector<double> exposures_s;
  capture::BracketOptions bracket;
  bool settle_auto = false;
  capture::ExposureLagOptions lag;  // with settle_auto
  bool sky_is_replay = false;
};

LiveOptions parse_live_options(const Args& args) {
  LiveOptions o;
  args.allow_positionals(0);
  o.sky_spec = args.required("sky");
  o.hmd_spec = args.value("hmd");
  if (o.hmd_spec && !args.value("scene")) throw UsageError("--hmd needs --scene SCENE.json (and --site) to composite");
  o.duration_s = args.number_or("duration", 0, Range::non_negative());
  o.speed = args.number_or("replay-speed", 1, Range::positive());
  o.quiet = args.flag("quiet");
  for (double us : parse_number_list(args.value("exposures-us").value_or("2,40,800,16000,320000"),
                                     "--exposures-us", Range::positive()))
    o.exposures_s.push_back(us * 1e-6);
  capture::BracketOptions& bo = o.bracket;
  bo.exposures_s = o.exposures_s;
  // --settle-frames N | auto: auto measures the sky camera's exposure lag from its images
  // (measure_exposure_lag, at --lag-probe-us or the brackets' geometric mean) each time it is
  // opened, before its first bracket, as `skyshade capture` does.
  const std::optional<std::string> settle_arg = args.value("settle-frames");
  o.settle_auto = settle_arg && *settle_arg == "auto";
  if (args.value("lag-probe-us") && !o.settle_auto) throw UsageError("--lag-probe-us needs --settle-frames auto");
  if (settle_arg && !o.settle_auto)
    bo.settle_frames = static_cast<int>(parse_integer(*settle_arg, "--settle-frames (auto or)", 0, 64));
  bo.validate();
  if (o.settle_auto) {
    o.lag.base_exposure_s = args.value("lag-probe-us") ? args.number("lag-probe-us", Range::positive()) * 1e-6
                                                       : capture::lag_probe_exposure_s(o.exposures_s);
    o.lag.validate();
  }
  o.sky_is_replay = o.sky_spec.rfind("replay:", 0) == 0;
  if (o.settle_auto && o.sky_is_replay) throw UsageError("--settle-frames auto needs a live sky camera, not " + o.sky_spec);
  return o;
}

// The HMD camera is asked for its lens model's imager size (and --hmd-format, e.g. MJPEG).
capture::OpenOptions hmd_open_options(const Args& args, const LiveOptions& o) {
  capture::OpenOptions hmd_open;
  if (o.hmd_spec) {
    if (const auto f = args.value("hmd-format")) hmd_open.pixel_format = capture::pixel_format_from_string(*f);
    std::string hmd_model_path = args.value("hmd-model").value_or("");
    if (hmd_model_path.empty() && args.value("site")) hmd_model_path = calib::load_site_file(*args.value("site")).hmd_camera_model;
    if (!hmd_model_path.empty()) {
      const calib::CameraModel m = calib::CameraModel::load(hmd_model_path);
      hmd_open.width = m.width_px(), hmd_open.height = m.height_px();
    }
  }
  return hmd_open;
}

// The two capture threads and the queue they fill. Capture starts at the first next(); stop()
// ends and joins the threads (called on every way out of the session loop).
class LiveCapture {
 public:
  LiveCapture(const LiveOptions& o, capture::OpenOptions hmd_open) : o_(o), hmd_open_(std::move(hmd_open)) {}

  // The loop's next frame. Capture starts when the loop asks for its first frame: its set-up
  // (sky table, EGL, the compositor's first frame) is then over, and --duration counts capture time.
  std::optional<FeedFrame> next() {
    if (!started_) {
      started_ = true;
      t_start_ = std::chrono::steady_clock::now();
      sky_thread_ = std::thread([this] { sky_loop(); });
      hmd_thread_ = std::thread([this] { hmd_loop(); });
    }
    return queue_.pop(2);
  }

  SourceSummary summary() {
    SourceSummary s;
    s.line = "Live: " + std::to_string(queue_.hmd_dropped()) + " HMD frame(s) dropped because processing fell behind" +
             (g_interrupted.load() ? "; ended by Ctrl-C." : ".");
    s.dropped = queue_.hmd_dropped();
    std::lock_guard lock(events_.m);
    s.events = events_.list;
    return s;
  }

  void stop() {
    stop_.store(true);
    if (sky_thread_.joinable()) sky_thread_.join();
    if (hmd_thread_.joinable()) hmd_thread_.join();
  }

 private:
  bool time_up() const {
    return g_interrupted.load() || stop_.load() ||
           (o_.duration_s > 0 &&
            std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start_).count() > o_.duration_s);
  }

  // Opens a camera, reopening with backoff (0.5 s doubling to 8 s) while it cannot be.
  std::unique_ptr<capture::FrameSource> open_with_backoff(const std::string& spec, const std::string& role) {
    double wait_s = 0.5;
    while (!time_up()) {
      try {
        return sim::open_source(spec, open_options_for(spec, role, o_.speed, role == "hmd" ? hmd_open_ : capture::OpenOptions{}));
      } catch (const Error& e) {
        events_.add(role + " camera " + spec + " cannot be opened: " + e.what() + "; retrying in " + format_value(wait_s) + " s", o_.quiet);
        std::this_thread::sleep_for(std::chrono::duration<double>(wait_s));
        wait_s = std::min(8.0, 2 * wait_s);
      }
    }
    return nullptr;
  }

  // A probe the scene refuses (moving, too dark, clipping) is said, and the brackets keep the
  // settle they had: a live session goes on.
  void measure_sky_lag(capture::FrameSource& src, capture::BracketController& brackets) {
    try {
      const capture::ExposureLagResult lag = capture::measure_exposure_lag(src, o_.lag);
      brackets.set_settle_frames(lag.settle_frames);
      events_.add("sky camera exposure lag " + std::to_string(lag.lag_frames) + " frame(s) at " +
                      format_value(o_.lag.base_exposure_s * 1e6) + " us (" +
                      (lag.software_trigger ? "software trigger" : "free-running") + "): settle " +
                      std::to_string(lag.settle_frames) + " frame(s)",
                  o_.quiet);
    } catch (const Error& e) {  // (a camera lost meanwhile fails its first bracket next, and is reopened)
      events_.add(std::string("sky camera exposure lag not measured: ") + e.what() + "; settle stays " +
                      std::to_string(o_.bracket.settle_frames) + " frame(s)",
                  o_.quiet);
    }
  }

  // One opened sky camera until time is up (or it fails).
  void capture_sky(capture::FrameSource& src) {
    if (o_.sky_is_replay) {
      // A recording's brackets, as recorded (the bracket controller has nothing to set).
      src.start();
      while (!time_up()) {
        std::optional<capture::Frame> f = src.next(std::chrono::milliseconds(200));
        if (f) queue_.push({false, std::move(*f)});
      }
    } else {
      capture::BracketController brackets(src, o_.bracket);
      src.start();
      if (o_.settle_auto) measure_sky_lag(src, brackets);
      while (!time_up())
        for (capture::Frame& f : brackets.next_bracket()) queue_.push({false, std::move(f)});
    }
    src.stop();
  }

  void sky_loop() {
    while (!time_up()) {
      std::unique_ptr<capture::FrameSource> src = open_with_backoff(o_.sky_spec, "sky");
      if (!src) break;
      try {
        capture_sky(*src);
      } catch (const capture::EndOfStream&) {
        break;  // a replay ran out
      } catch (const Error& e) {
        // A lost camera (cable pulled, stalled): said at once; the loop holds the last sky.
        events_.add(std::string("sky camera lost: ") + e.what() + "; reopening", o_.quiet);
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
      }
    }
    queue_.producer_done();
  }

  void hmd_loop() {
    while (o_.hmd_spec && !time_up()) {
      std::unique_ptr<capture::FrameSource> src = open_with_backoff(*o_.hmd_spec, "hmd");
      if (!src) break;
      try {
        src->start();
        while (!time_up()) {
          std::optional<capture::Frame> f = src->next(std::chrono::milliseconds(200));
          if (!f) continue;
          // A replayed frame arrives when its pacing releases it: that moment is its capture
          // time as the loop sees it (a camera's own stamp), so latency counts from there.
          if (hmd_is_replay_) f->t.host_monotonic_ns = capture::monotonic_now_ns();
          queue_.push({true, std::move(*f)});
        }
        src->stop();
      } catch (const capture::EndOfStream&) {
        break;
      } catch (const Error& e) {
        events_.add(std::string("HMD camera lost: ") + e.what() + "; reopening", o_.quiet);
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
      }
    }
    queue_.producer_done();
  }

  const LiveOptions& o_;
  const capture::OpenOptions hmd_open_;
  const bool hmd_is_replay_ = o_.hmd_spec && o_.hmd_spec->rfind("replay:", 0) == 0;
  FrameQueue queue_;
  Events events_;
  std::atomic<bool> stop_{false};
  std::chrono::steady_clock::time_point t_start_ = std::chrono::steady_clock::now();
  bool started_ = false;
  std::thread sky_thread_, hmd_thread_;
};

SessionFeed live_feed(const LiveOptions& o, LiveCapture& cameras) {
  SessionFeed feed;
  feed.command = "live";
  feed.title = "Live session: sky " + o.sky_spec + (o.hmd_spec ? ", HMD " + *o.hmd_spec : std::string());
  feed.hmd_half = o.hmd_spec.has_value();
  feed.bracket_size = o.exposures_s.size();
  feed.live = true;  // latency from each frame's arrival (a replay's: when its pacing released it)
  feed.next = [&cameras]() { return cameras.next(); };
  feed.summary = [&cameras]() { return cameras.summary(); };
  return feed;
}

}  // namespace

int run_live(const Argv& argv) {
  const Args args(argv, session_value_options({"sky", "hmd", "exposures-us", "duration", "replay-speed", "settle-frames",
                                               "lag-probe-us", "hmd-format"}),
                  session_flags());
  const LiveOptions o = parse_live_options(args);

  g_interrupted.store(false);
  const auto previous = std::signal(SIGINT, on_live_sigint);
  LiveCapture cameras(o, hmd_open_options(args, o));
  SessionFeed feed = live_feed(o, cameras);
  int rc = 1;
  try {
    rc = run_session(args, feed, std::string());
  } catch (...) {
    cameras.stop();
    std::signal(SIGINT, previous);
    throw;
  }
  cameras.stop();
  std::signal(SIGINT, previous);
  return rc;
}

}  // namespace skyshade::cli
