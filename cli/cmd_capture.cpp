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
  std::vector<double> us = parse_number_list(text, "--exposures-us");
  std::vector<double> s;
  for (double v : us) {
    if (!(v > 0) || !std::isfinite(v)) throw UsageError("--exposures-us: " + std::to_string(v) + " is not > 0");
    s.push_back(v * 1e-6);
  }
  if (s.empty()) throw UsageError("--exposures-us needs at least one exposure");
  return s;
}

}  // namespace

int run_capture(const Argv& argv) {
  const Args args(argv,
                  {"camera", "frames", "duration", "exposures-us", "pixel-format", "out", "width",
                   "height", "exposure-us", "speed", "durability", "min-free-mb", "png-compression",
                   "queue-frames", "settle-frames", "lag-probe-us"},
                  {"json", "quiet", "realtime"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  const std::string spec = args.required("camera");
  const std::string out = args.required("out");
  if (spec.rfind("replay:", 0) == 0) refuse_out_inside_input(out, spec.substr(7));  // recording into its source
  const double frames_d = args.number_or("frames", 0);
  const double duration_s = args.number_or("duration", 0);
  // 0 is refused, not taken as "no limit": leaving the option out means that (until Ctrl-C).
  if (args.value("frames") && (frames_d < 1 || frames_d != std::floor(frames_d)))
    throw UsageError("--frames must be a whole number >= 1 (leave it out to record until Ctrl-C), got " +
                     *args.value("frames"));
  if (args.value("duration") && !(duration_s > 0))
    throw UsageError("--duration must be > 0 s (leave it out to record until Ctrl-C), got " + *args.value("duration"));
  const auto max_frames = static_cast<std::uint64_t>(frames_d);

  capture::OpenOptions oo;
  oo.width = static_cast<int>(args.number_or("width", 0));
  oo.height = static_cast<int>(args.number_or("height", 0));
  if (auto pf = args.value("pixel-format")) oo.pixel_format = capture::pixel_format_from_string(*pf);
  oo.exposure_s = args.number_or("exposure-us", 0) * 1e-6;
  if (args.flag("realtime")) oo.replay.pacing = capture::ReplayPacing::RealTime;
  oo.replay.speed = args.number_or("speed", 1.0);
  if (args.value("speed")) oo.replay.pacing = capture::ReplayPacing::RealTime;

  capture::RecorderOptions ro;
  if (auto d = args.value("durability")) {
    if (*d == "full") ro.durability = capture::Durability::Full;
    else if (*d == "kernel") ro.durability = capture::Durability::Kernel;
    else throw UsageError("--durability must be full or kernel, not '" + *d + "'");
  }
  ro.min_free_bytes = static_cast<std::uint64_t>(args.number_or("min-free-mb", 256) * 1048576.0);
  ro.png_compression = static_cast<int>(args.number_or("png-compression", ro.png_compression));
  ro.queue_frames = static_cast<std::size_t>(args.number_or("queue-frames", static_cast<double>(ro.queue_frames)));
  ro.validate();

  std::vector<double> exposures_s;
  if (auto e = args.value("exposures-us")) {
#ifdef SKYSHADE_CAPTURE_BRACKETS
    exposures_s = parse_exposures_us(*e);
#else
    (void)parse_exposures_us;
    throw UsageError("--exposures-us needs the bracket controller, which this build does not have");
#endif
  }

  // --settle-frames N | auto: frames discarded after each exposure change; auto measures the
  // camera's lag from its images first (measure_exposure_lag), at --lag-probe-us.
  const std::optional<std::string> settle_arg = args.value("settle-frames");
  const bool settle_auto = settle_arg && *settle_arg == "auto";
  if ((settle_arg || args.value("lag-probe-us")) && exposures_s.empty())
    throw UsageError("--settle-frames and --lag-probe-us need --exposures-us");
  if (args.value("lag-probe-us") && !settle_auto) throw UsageError("--lag-probe-us needs --settle-frames auto");
  int settle_frames = -1;
  if (settle_arg && !settle_auto) {
    char* end = nullptr;
    const long v = std::strtol(settle_arg->c_str(), &end, 10);
    if (settle_arg->empty() || *end != '\0' || v < 0 || v > 64)
      throw UsageError("--settle-frames must be auto or a whole number 0..64, not '" + *settle_arg + "'");
    settle_frames = static_cast<int>(v);
  }

  std::unique_ptr<capture::FrameSource> source = sim::open_source(spec, oo);
  bool started = false;
  nlohmann::ordered_json lag_json;
#ifdef SKYSHADE_CAPTURE_BRACKETS
  std::unique_ptr<capture::BracketController> bracket;
  if (!exposures_s.empty()) {
    capture::BracketOptions bo;
    bo.exposures_s = exposures_s;
    bracket = std::make_unique<capture::BracketController>(*source, bo);
    if (settle_frames >= 0) bracket->set_settle_frames(settle_frames);
    if (settle_auto) {
      // Before the recording exists, so a scene the probe refuses leaves no empty recording.
      capture::ExposureLagOptions lo;
      lo.base_exposure_s = args.value("lag-probe-us") ? args.number_or("lag-probe-us", 0) * 1e-6
                                                      : capture::lag_probe_exposure_s(exposures_s);
      source->start();
      started = true;
      if (!args.flag("quiet"))
        std::cerr << "capture: measuring the exposure lag at " << lo.base_exposure_s * 1e6 << " and "
                  << lo.base_exposure_s * lo.ratio * 1e6 << " us (hold the camera still)\n";
      const capture::ExposureLagResult lag = capture::measure_exposure_lag(*source, lo);
      bracket->set_settle_frames(lag.settle_frames);
      std::string steps;
      for (int l : lag.step_lags) steps += (steps.empty() ? "" : " ") + std::to_string(l);
      if (!args.flag("quiet"))
        std::cerr << "capture: exposure lag " << lag.lag_frames << " frame(s) (steps: " << steps << "; levels "
                  << lag.low_level * 100 << " % / " << lag.high_level * 100 << " %, "
                  << (lag.software_trigger ? "software trigger" : "free-running") << "): settle "
                  << lag.settle_frames << " frame(s)\n";
      lag_json = {{"lag_frames", lag.lag_frames}, {"step_lags", lag.step_lags},
                  {"low_level", lag.low_level}, {"high_level", lag.high_level},
                  {"software_trigger", lag.software_trigger}, {"frames", lag.frames},
                  {"base_exposure_s", lo.base_exposure_s}};
    }
  }
#endif
  capture::Recorder recorder(out, ro);
  std::map<std::string, std::string> settings = {{"spec", spec}};
  if (oo.pixel_format) settings["pixel_format"] = capture::to_string(*oo.pixel_format);
  if (oo.width > 0) settings["width"] = std::to_string(oo.width);
  if (oo.height > 0) settings["height"] = std::to_string(oo.height);
  if (oo.exposure_s > 0) settings["exposure_s"] = std::to_string(oo.exposure_s);
  if (!exposures_s.empty()) {
    std::string list;
    for (double s : exposures_s) list += (list.empty() ? "" : ",") + std::to_string(s);
    settings["bracket_exposures_s"] = list;
#ifdef SKYSHADE_CAPTURE_BRACKETS
    settings["bracket_settle_frames"] = std::to_string(bracket->settle_frames());
    settings["bracket_trigger"] = bracket->uses_software_trigger() ? "software" : "free-running";
    if (!lag_json.is_null()) settings["exposure_lag_frames"] = std::to_string(lag_json["lag_frames"].get<int>());
#endif
  }
  const int cam = recorder.add_camera(source->info(), settings);

  struct sigaction sa {};
  sa.sa_handler = on_sigint;
  sigemptyset(&sa.sa_mask);
  struct sigaction old_int {};
  struct sigaction old_term {};
  sigaction(SIGINT, &sa, &old_int);
  sigaction(SIGTERM, &sa, &old_term);
  g_interrupted = 0;

  if (!started) source->start();
  const bool quiet = args.flag("quiet");
  const bool tty = isatty(STDERR_FILENO) != 0;
  capture::Stopwatch clock;
  std::uint64_t seen = 0;
  std::uint64_t not_good = 0;
  double last_saturation = -1;
  std::int64_t last_report_ns = 0;
  std::uint64_t last_report_frames = 0;
  std::string stopped_by;
  std::string error_text;

  auto report = [&](bool final_line) {
    const std::int64_t now = clock.elapsed_ns();
    if (quiet || (!final_line && now - last_report_ns < (tty ? 500'000'000 : 2'000'000'000))) return;
    const double dt = static_cast<double>(now - last_report_ns) * 1e-9;
    const double fps = dt > 0 ? static_cast<double>(seen - last_report_frames) / dt : 0;
    const capture::RecorderStats rs = recorder.stats();
    const capture::SourceStats ss = source->stats();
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
                  last_saturation < 0 ? "n/a" : (std::to_string(last_saturation * 100).substr(0, 5) + "%").c_str());
    std::cerr << (tty ? "\r" : "") << buf << (tty && !final_line ? "" : "\n") << std::flush;
    last_report_ns = now;
    last_report_frames = seen;
  };

  auto take = [&](capture::Frame f) {
    ++seen;
    if (f.status != capture::FrameStatus::Good) ++not_good;
    last_saturation = saturation_fraction(f);
    recorder.push(cam, std::move(f));
  };

  try {
    for (;;) {
      if (g_interrupted) {
        stopped_by = "interrupt";
        break;
      }
      if (max_frames > 0 && seen >= max_frames) {
        stopped_by = "frames";
        break;
      }
      if (duration_s > 0 && clock.elapsed_s() >= duration_s) {
        stopped_by = "duration";
        break;
      }
      if (recorder.stats().stopped) {
        stopped_by = "recorder";
        break;
      }
#ifdef SKYSHADE_CAPTURE_BRACKETS
      if (bracket) {
        for (auto& f : bracket->next_bracket()) take(std::move(f));
        report(false);
        continue;
      }
#endif
      if (auto f = source->next(std::chrono::milliseconds(200))) take(std::move(*f));
      report(false);
    }
  } catch (const capture::EndOfStream&) {
    stopped_by = "end of stream";
  } catch (const skyshade::Error& e) {
    stopped_by = "source error";
    error_text = e.what();
  }
  try {
    source->stop();
  } catch (const skyshade::Error& e) {
    if (error_text.empty()) error_text = e.what();
  }
  sigaction(SIGINT, &old_int, nullptr);
  sigaction(SIGTERM, &old_term, nullptr);
  const capture::RecorderStats rs = recorder.close();
  report(true);
  const capture::SourceStats ss = source->stats();
  const double elapsed = clock.elapsed_s();
  if (rs.stopped) std::cerr << "capture: recording stopped early: " << rs.stop_reason << "\n";
  if (!error_text.empty()) std::cerr << "capture: source failed: " << error_text << "\n";

  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["out"] = out;
    j["camera"] = spec;
    j["camera_id"] = source->info().camera_id;
    j["stopped_by"] = stopped_by;
    j["frames_seen"] = seen;
    j["frames_written"] = rs.frames_written;
    j["frames_not_good"] = not_good;
    j["dropped_queue_full"] = rs.dropped_queue_full;
    j["dropped_stopped"] = rs.dropped_stopped;
    j["unindexed_removed"] = rs.unindexed_removed;
    j["sequence_gaps"] = ss.sequence_gaps;
    j["bytes_written"] = rs.bytes_written;
    j["elapsed_s"] = elapsed;
    j["fps"] = elapsed > 0 ? static_cast<double>(seen) / elapsed : 0.0;
    j["recorder_stopped"] = rs.stopped;
    j["stop_reason"] = rs.stop_reason;
    j["source_error"] = error_text;
#ifdef SKYSHADE_CAPTURE_BRACKETS
    if (bracket) j["settle_frames"] = bracket->settle_frames();
#endif
    if (!lag_json.is_null()) j["exposure_lag"] = lag_json;
    std::cout << json_text(j) << "\n";
  } else {
    std::cout << "recorded " << rs.frames_written << " of " << seen << " frames to " << out << " ("
              << stopped_by << ")\n";
  }
  return (rs.stopped || !error_text.empty()) ? 1 : 0;
}

}  // namespace skyshade::cli
