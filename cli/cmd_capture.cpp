// skyshade capture: any source (aravis:, v4l2:, replay:, v4l2-fake: for tests) into a crash-safe
// recording (docs/CAPTURE.md). Ctrl-C sets a flag; the loop sees it, the recorder drains and
// closes, and what was captured stays a complete recording.
#include <signal.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <iostream>
#include <memory>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/open_source.hpp"
#include "skyshade/sim/fake_uvc_device.hpp"
#include "skyshade/capture/recording.hpp"
#if __has_include("skyshade/capture/bracket.hpp")
#include "skyshade/capture/bracket.hpp"
#define SKYSHADE_CAPTURE_BRACKETS 1
#endif

namespace skyshade::cli {
namespace {

volatile sig_atomic_t g_interrupted = 0;
extern "C" void on_sigint(int) { g_interrupted = 1; }

// Fraction of samples at the format's maximum (clipped); -1 where it cannot be told (MJPEG).
double saturation_fraction(const capture::Frame& f) {
  using capture::PixelFormat;
  if (f.data.empty() || f.format == PixelFormat::Mjpeg) return -1;
  std::size_t clipped = 0;
  std::size_t n = 0;
  const int bpp = capture::bytes_per_pixel(f.format);
  if (f.format == PixelFormat::Yuyv) {
    for (std::size_t i = 0; i < f.data.size(); i += 2, ++n) clipped += f.data[i] == 255;
  } else if (bpp == 2) {
    const int bits = std::clamp(f.bits_per_sample, 1, 16);
    const unsigned max = (1U << bits) - 1;
    for (std::size_t i = 0; i + 1 < f.data.size(); i += 2, ++n)
      clipped += static_cast<unsigned>(f.data[i] | (f.data[i + 1] << 8)) >= max;
  } else {
    for (std::uint8_t v : f.data) {
      clipped += v == 255;
      ++n;
    }
  }
  return n == 0 ? -1 : static_cast<double>(clipped) / static_cast<double>(n);
}

std::vector<double> parse_exposures_us(const std::string& text) {
  std::vector<double> s;
  for (double v : parse_number_list(text, "--exposures-us", Range::positive())) s.push_back(v * 1e-6);
  return s;
}

// The command line, validated, in the order the options were always checked.
struct CaptureOptions {
  std::string spec;
  std::string out;
  std::uint64_t max_frames = 0;  // 0: no limit
  double duration_s = 0;         // 0: no limit
  capture::OpenOptions open;
  capture::RecorderOptions recorder;
  std::vector<double> exposures_s;  // empty: no bracket
  bool settle_auto = false;
  int settle_frames = -1;  // -1: the bracket controller's default
  bool quiet = false;
  bool json = false;
};

capture::OpenOptions parse_open_options(const Args& args) {
  capture::OpenOptions oo;
  oo.width = args.int_or("width", 0, 0, 65535);  // 0: the camera's default
  oo.height = args.int_or("height", 0, 0, 65535);
  if (auto pf = args.value("pixel-format")) oo.pixel_format = capture::pixel_format_from_string(*pf);
  oo.exposure_s = args.number_or("exposure-us", 0, Range::positive()) * 1e-6;
  if (args.flag("realtime")) oo.replay.pacing = capture::ReplayPacing::RealTime;
  oo.replay.speed = args.number_or("speed", 1.0, Range::positive());
  if (args.value("speed")) oo.replay.pacing = capture::ReplayPacing::RealTime;
  return oo;
}

capture::RecorderOptions parse_recorder_options(const Args& args) {
  capture::RecorderOptions ro;
  if (auto d = args.value("durability")) {
    if (*d == "full") ro.durability = capture::Durability::Full;
    else if (*d == "kernel") ro.durability = capture::Durability::Kernel;
    else throw UsageError("--durability must be full or kernel, not '" + *d + "'");
  }
  ro.min_free_bytes = static_cast<std::uint64_t>(args.integer_or("min-free-mb", 256, 0, 1 << 30)) * 1048576u;
  ro.png_compression = args.int_or("png-compression", ro.png_compression, 0, 9);
  ro.queue_frames = static_cast<std::size_t>(
      args.integer_or("queue-frames", static_cast<std::int64_t>(ro.queue_frames), 1, 1 << 20));
  ro.validate();
  return ro;
}

// --settle-frames N | auto: frames discarded after each exposure change; auto measures the
// camera's lag from its images first (measure_exposure_lag), at --lag-probe-us.
void parse_settle_options(const Args& args, CaptureOptions& o) {
  const std::optional<std::string> settle_arg = args.value("settle-frames");
  o.settle_auto = settle_arg && *settle_arg == "auto";
  if ((settle_arg || args.value("lag-probe-us")) && o.exposures_s.empty())
    throw UsageError("--settle-frames and --lag-probe-us need --exposures-us");
  if (args.value("lag-probe-us") && !o.settle_auto) throw UsageError("--lag-probe-us needs --settle-frames auto");
  if (settle_arg && !o.settle_auto) {
    o.settle_frames = static_cast<int>(parse_integer(*settle_arg, "--settle-frames (auto or)", 0, 64));
  }
}

CaptureOptions parse_capture_options(const Args& args) {
  CaptureOptions o;
  args.allow_positionals(0);
  o.spec = args.required("camera");
  o.out = args.required("out");
  if (o.spec.rfind("replay:", 0) == 0) refuse_out_inside_input(o.out, o.spec.substr(7));  // recording into its source
  // 0 is refused, not taken as "no limit": leaving the option out means that (until Ctrl-C).
  o.max_frames = static_cast<std::uint64_t>(
      args.integer_or("frames", 0, 1, std::numeric_limits<std::int64_t>::max()));
  o.duration_s = args.number_or("duration", 0, Range::positive());
  o.open = parse_open_options(args);
  o.recorder = parse_recorder_options(args);
  if (auto e = args.value("exposures-us")) {
#ifdef SKYSHADE_CAPTURE_BRACKETS
    o.exposures_s = parse_exposures_us(*e);
#else
    (void)parse_exposures_us;
    throw UsageError("--exposures-us needs the bracket controller, which this build does not have");
#endif
  }
  parse_settle_options(args, o);
  o.quiet = args.flag("quiet");
  o.json = args.flag("json");
  return o;
}

#ifdef SKYSHADE_CAPTURE_BRACKETS
// --settle-frames auto: starts the source and measures its exposure lag before the recording
// exists, so a scene the probe refuses leaves no empty recording. Returns the lag as JSON.
// --lag-probe-us is read here, after the source is open, as it always was.
nlohmann::ordered_json measure_lag(const Args& args, const CaptureOptions& o, capture::FrameSource& source,
                                   capture::BracketController& bracket) {
  capture::ExposureLagOptions lo;
  lo.base_exposure_s = args.value("lag-probe-us") ? args.number("lag-probe-us", Range::positive()) * 1e-6
                                                  : capture::lag_probe_exposure_s(o.exposures_s);
  source.start();
  if (!o.quiet)
    std::cerr << "capture: measuring the exposure lag at " << lo.base_exposure_s * 1e6 << " and "
              << lo.base_exposure_s * lo.ratio * 1e6 << " us (hold the camera still)\n";
  const capture::ExposureLagResult lag = capture::measure_exposure_lag(source, lo);
  bracket.set_settle_frames(lag.settle_frames);
  std::string steps;
  for (int l : lag.step_lags) {  // appended, not " " + std::string&& (GCC 12 -Wrestrict, bug 105329)
    if (!steps.empty()) steps += ' ';
    steps += std::to_string(l);
  }
  if (!o.quiet)
    std::cerr << "capture: exposure lag " << lag.lag_frames << " frame(s) (steps: " << steps << "; levels "
              << lag.low_level * 100 << " % / " << lag.high_level * 100 << " %, "
              << (lag.software_trigger ? "software trigger" : "free-running") << "): settle "
              << lag.settle_frames << " frame(s)\n";
  return {{"lag_frames", lag.lag_frames}, {"step_lags", lag.step_lags},
          {"low_level", lag.low_level}, {"high_level", lag.high_level},
          {"software_trigger", lag.software_trigger}, {"frames", lag.frames},
          {"base_exposure_s", lo.base_exposure_s}};
}
#endif

// The open source and, with --exposures-us, its bracket controller (after any lag probe).
struct CaptureSource {
  std::unique_ptr<capture::FrameSource> source;
  bool started = false;  // the lag probe started it
  nlohmann::ordered_json lag_json;
#ifdef SKYSHADE_CAPTURE_BRACKETS
  std::unique_ptr<capture::BracketController> bracket;
#endif
};

CaptureSource open_capture_source([[maybe_unused]] const Args& args, const CaptureOptions& o) {
  CaptureSource cs;
  cs.source = sim::open_source(o.spec, o.open);
#ifdef SKYSHADE_CAPTURE_BRACKETS
  if (!o.exposures_s.empty()) {
    capture::BracketOptions bo;
    bo.exposures_s = o.exposures_s;
    cs.bracket = std::make_unique<capture::BracketController>(*cs.source, bo);
    if (o.settle_frames >= 0) cs.bracket->set_settle_frames(o.settle_frames);
    if (o.settle_auto) {
      cs.started = true;  // measure_lag starts the source
      cs.lag_json = measure_lag(args, o, *cs.source, *cs.bracket);
    }
  }
#endif
  return cs;
}

// The camera's settings as the recording stores them.
std::map<std::string, std::string> recording_settings(const CaptureOptions& o, const CaptureSource& cs) {
  std::map<std::string, std::string> settings = {{"spec", o.spec}};
  if (o.open.pixel_format) settings["pixel_format"] = capture::to_string(*o.open.pixel_format);
  if (o.open.width > 0) settings["width"] = std::to_string(o.open.width);
  if (o.open.height > 0) settings["height"] = std::to_string(o.open.height);
  if (o.open.exposure_s > 0) settings["exposure_s"] = std::to_string(o.open.exposure_s);
  if (!o.exposures_s.empty()) {
    std::string list;
    for (double s : o.exposures_s) {  // appended, not "," + std::string&& (GCC 12 -Wrestrict, bug 105329)
      if (!list.empty()) list += ',';
      list += std::to_string(s);
    }
    settings["bracket_exposures_s"] = list;
#ifdef SKYSHADE_CAPTURE_BRACKETS
    settings["bracket_settle_frames"] = std::to_string(cs.bracket->settle_frames());
    settings["bracket_trigger"] = cs.bracket->uses_software_trigger() ? "software" : "free-running";
    if (!cs.lag_json.is_null()) settings["exposure_lag_frames"] = std::to_string(cs.lag_json["lag_frames"].get<int>());
#else
    (void)cs;
#endif
  }
  return settings;
}

// Ctrl-C and SIGTERM set g_interrupted between install() and restore().
class InterruptHandlers {
 public:
  void install() {
    struct sigaction sa {};
    sa.sa_handler = on_sigint;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, &old_int_);
    sigaction(SIGTERM, &sa, &old_term_);
    g_interrupted = 0;
  }
  void restore() {
    sigaction(SIGINT, &old_int_, nullptr);
    sigaction(SIGTERM, &old_term_, nullptr);
  }

 private:
  struct sigaction old_int_ {};
  struct sigaction old_term_ {};
};

// Frames from the source (or its brackets) into the recorder until a limit, Ctrl-C, the end of
// the stream, a source error or the recorder stopping; a progress line on stderr as it goes.
class CaptureLoop {
 public:
  // Constructed once the source is started: the clock runs from here.
  CaptureLoop(const CaptureOptions& o, CaptureSource& cs, capture::Recorder& recorder, int cam)
      : o_(o), cs_(cs), recorder_(recorder), cam_(cam), tty_(isatty(STDERR_FILENO) != 0) {}

  // Runs until a stop; sets stopped_by and, for a source error, error_text.
  void run() {
    try {
      for (;;) {
        if (const char* why = stop_reason()) {
          stopped_by = why;
          break;
        }
#ifdef SKYSHADE_CAPTURE_BRACKETS
        if (cs_.bracket) {
          for (auto& f : cs_.bracket->next_bracket()) take(std::move(f));
          report(false);
          continue;
        }
#endif
        if (auto f = cs_.source->next(std::chrono::milliseconds(200))) take(std::move(*f));
        report(false);
      }
    } catch (const capture::EndOfStream&) {
      stopped_by = "end of stream";
    } catch (const skyshade::Error& e) {
      stopped_by = "source error";
      error_text = e.what();
    }
  }

  // The progress line: at most every 0.5 s on a terminal (2 s otherwise), always when final.
  void report(bool final_line) {
    const std::int64_t now = clock_.elapsed_ns();
    if (o_.quiet || (!final_line && now - last_report_ns_ < (tty_ ? 500'000'000 : 2'000'000'000))) return;
    const double dt = static_cast<double>(now - last_report_ns_) * 1e-9;
    const double fps = dt > 0 ? static_cast<double>(seen - last_report_frames_) / dt : 0;
    const capture::RecorderStats rs = recorder_.stats();
    const capture::SourceStats ss = cs_.source->stats();
    char buf[256];
    std::snprintf(buf, sizeof buf,
                  "capture: %llu frames  %.1f fps  written %llu  drops %llu (queue %llu, sequence gaps %llu)  "
                  "not good %llu  saturation %s",
                  static_cast<unsigned long long>(seen), fps,
                  static_cast<unsigned long long>(rs.frames_written),
                  static_cast<unsigned long long>(rs.dropped_queue_full + ss.sequence_gaps),
                  static_cast<unsigned long long>(rs.dropped_queue_full),
                  static_cast<unsigned long long>(ss.sequence_gaps),
                  static_cast<unsigned long long>(not_good),
                  last_saturation_ < 0 ? "n/a" : (std::to_string(last_saturation_ * 100).substr(0, 5) + "%").c_str());
    std::cerr << (tty_ ? "\r" : "") << buf << (tty_ && !final_line ? "" : "\n") << std::flush;
    last_report_ns_ = now;
    last_report_frames_ = seen;
  }

  double elapsed_s() const { return clock_.elapsed_s(); }

  std::uint64_t seen = 0;
  std::uint64_t not_good = 0;
  std::string stopped_by;
  std::string error_text;

 private:
  // Checked in this order before each frame or bracket.
  const char* stop_reason() const {
    if (g_interrupted) return "interrupt";
    if (o_.max_frames > 0 && seen >= o_.max_frames) return "frames";
    if (o_.duration_s > 0 && clock_.elapsed_s() >= o_.duration_s) return "duration";
    if (recorder_.stats().stopped) return "recorder";
    return nullptr;
  }

  void take(capture::Frame f) {
    ++seen;
    if (f.status != capture::FrameStatus::Good) ++not_good;
    last_saturation_ = saturation_fraction(f);
    recorder_.push(cam_, std::move(f));
  }

  const CaptureOptions& o_;
  CaptureSource& cs_;
  capture::Recorder& recorder_;
  const int cam_;
  const bool tty_;
  capture::Stopwatch clock_;
  double last_saturation_ = -1;
  std::int64_t last_report_ns_ = 0;
  std::uint64_t last_report_frames_ = 0;
};

void print_capture_result(const CaptureOptions& o, const CaptureSource& cs, const CaptureLoop& loop,
                          const capture::RecorderStats& rs, const capture::SourceStats& ss, double elapsed) {
  if (o.json) {
    nlohmann::ordered_json j;
    j["out"] = o.out;
    j["camera"] = o.spec;
    j["camera_id"] = cs.source->info().camera_id;
    j["stopped_by"] = loop.stopped_by;
    j["frames_seen"] = loop.seen;
    j["frames_written"] = rs.frames_written;
    j["frames_not_good"] = loop.not_good;
    j["dropped_queue_full"] = rs.dropped_queue_full;
    j["dropped_stopped"] = rs.dropped_stopped;
    j["unindexed_removed"] = rs.unindexed_removed;
    j["sequence_gaps"] = ss.sequence_gaps;
    j["bytes_written"] = rs.bytes_written;
    j["elapsed_s"] = elapsed;
    j["fps"] = elapsed > 0 ? static_cast<double>(loop.seen) / elapsed : 0.0;
    j["recorder_stopped"] = rs.stopped;
    j["stop_reason"] = rs.stop_reason;
    j["source_error"] = loop.error_text;
#ifdef SKYSHADE_CAPTURE_BRACKETS
    if (cs.bracket) j["settle_frames"] = cs.bracket->settle_frames();
#endif
    if (!cs.lag_json.is_null()) j["exposure_lag"] = cs.lag_json;
    std::cout << json_text(j) << "\n";
  } else {
    std::cout << "recorded " << rs.frames_written << " of " << loop.seen << " frames to " << o.out << " ("
              << loop.stopped_by << ")\n";
  }
}

}  // namespace

int run_capture(const Argv& argv) {
  const Args args(argv,
                  {"camera", "frames", "duration", "exposures-us", "pixel-format", "out", "width",
                   "height", "exposure-us", "speed", "durability", "min-free-mb", "png-compression",
                   "queue-frames", "settle-frames", "lag-probe-us"},
                  {"json", "quiet", "realtime"});
  const CaptureOptions o = parse_capture_options(args);
  CaptureSource cs = open_capture_source(args, o);
  capture::Recorder recorder(o.out, o.recorder);
  const int cam = recorder.add_camera(cs.source->info(), recording_settings(o, cs));

  InterruptHandlers interrupts;
  interrupts.install();
  if (!cs.started) cs.source->start();
  CaptureLoop loop(o, cs, recorder, cam);
  loop.run();
  try {
    cs.source->stop();
  } catch (const skyshade::Error& e) {
    if (loop.error_text.empty()) loop.error_text = e.what();
  }
  interrupts.restore();
  const capture::RecorderStats rs = recorder.close();
  loop.report(true);
  const capture::SourceStats ss = cs.source->stats();
  const double elapsed = loop.elapsed_s();
  if (rs.stopped) std::cerr << "capture: recording stopped early: " << rs.stop_reason << "\n";
  if (!loop.error_text.empty()) std::cerr << "capture: source failed: " << loop.error_text << "\n";
  print_capture_result(o, cs, loop, rs, ss, elapsed);
  return (rs.stopped || !loop.error_text.empty()) ? 1 : 0;
}

}  // namespace skyshade::cli
