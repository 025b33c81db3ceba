// skyshade replay: a recorded session through the per-frame sky loop. Frames of the sky camera
// are grouped into brackets by bracket_id, each bracket -> S_i and the sun -> alpha per plane
// (runtime::SessionEngine), with the skips and faults said per bracket, and a report.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <optional>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "args.hpp"
#include "skyshade/base/read_file.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "session_loop.hpp"
#include "dome_plot.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/hmd_view.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/runtime/session.hpp"
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include "svg.hpp"

namespace skyshade::cli {

// The colour filter array a raw pixel format implies ("none" for mono and RGB).
std::string cfa_of(capture::PixelFormat f) {
  switch (f) {
    case capture::PixelFormat::BayerRG8: case capture::PixelFormat::BayerRG16: return "RGGB";
    case capture::PixelFormat::BayerGR8: case capture::PixelFormat::BayerGR16: return "GRBG";
    case capture::PixelFormat::BayerGB8: case capture::PixelFormat::BayerGB16: return "GBRG";
    case capture::PixelFormat::BayerBG8: case capture::PixelFormat::BayerBG16: return "BGGR";
    default: return "none";
  }
}

// A recorded frame as one exposure of a bracket (raw values kept: 8-bit widened, 16-bit as is).
luminance::BracketFrame bracket_frame_of(const capture::Frame& f) {
  luminance::BracketFrame b;
  b.exposure_s = f.exposure_readback_s > 0 ? f.exposure_readback_s : f.exposure_requested_s;
  b.gain = std::pow(10.0, f.gain_db / 20);
  b.path = f.camera_id + "#" + std::to_string(f.sequence);
  const int bpp = capture::bytes_per_pixel(f.format);
  const bool rgb = f.format == capture::PixelFormat::Rgb8;
  if (f.format == capture::PixelFormat::Mjpeg || f.format == capture::PixelFormat::Yuyv)
    throw InvalidArgument("frame " + b.path + ": " + capture::to_string(f.format) +
                          " is not raw sensor data; a sky camera must record mono, Bayer or RGB");
  const std::size_t n = static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height);
  if (f.width <= 0 || f.height <= 0 || f.data.size() != n * static_cast<std::size_t>(bpp))
    throw InvalidArgument("frame " + b.path + ": " + std::to_string(f.data.size()) + " bytes for " +
                          std::to_string(f.width) + "x" + std::to_string(f.height) + " " + capture::to_string(f.format));
  b.image = luminance::Image16(f.width, f.height, rgb ? 3 : 1);
  if (bpp == 2) {
    for (std::size_t p = 0; p < n; ++p)
      b.image.data[p] = static_cast<std::uint16_t>(f.data[2 * p] | (f.data[2 * p + 1] << 8));
  } else {
    for (std::size_t p = 0; p < f.data.size(); ++p) b.image.data[p] = f.data[p];
  }
  return b;
}

// A recorded HMD frame as RGB: MJPEG decoded, RGB8 as is, Mono8 repeated. InvalidArgument for
// what cannot be a view (wrong size for the lens model, an undecodable JPEG, other formats).
runtime::RgbImage rgb_of(const capture::Frame& f, int width, int height) {
  runtime::RgbImage out;
  const std::string what = f.camera_id + "#" + std::to_string(f.sequence);
  cv::Mat rgb;
  if (f.format == capture::PixelFormat::Mjpeg) {
    cv::Mat bgr;
    try {
      bgr = cv::imdecode(cv::Mat(1, static_cast<int>(f.data.size()), CV_8UC1, const_cast<std::uint8_t*>(f.data.data())),
                         cv::IMREAD_COLOR);
    } catch (const cv::Exception& e) {
      throw InvalidArgument("frame " + what + ": JPEG not decodable: " + e.what());
    }
    if (bgr.empty()) throw InvalidArgument("frame " + what + ": JPEG not decodable");
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  } else if (f.format == capture::PixelFormat::Yuyv) {
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * 2)
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const cv::Mat m(f.height, f.width, CV_8UC2, const_cast<std::uint8_t*>(f.data.data()));
    cv::cvtColor(m, rgb, cv::COLOR_YUV2RGB_YUY2);
  } else if (f.format == capture::PixelFormat::Mono16) {
    // The sensor's value in the low bits_per_sample bits: its top 8 bits as the grey view.
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * 2)
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const int shift = std::clamp(f.bits_per_sample > 0 ? f.bits_per_sample - 8 : 8, 0, 8);
    cv::Mat g(f.height, f.width, CV_8UC1);
    for (std::size_t p = 0; p < g.total(); ++p)
      g.data[p] = static_cast<std::uint8_t>(std::min(255, (f.data[2 * p] | (f.data[2 * p + 1] << 8)) >> shift));
    cv::cvtColor(g, rgb, cv::COLOR_GRAY2RGB);
  } else if (f.format == capture::PixelFormat::Rgb8 || f.format == capture::PixelFormat::Mono8) {
    const int channels = f.format == capture::PixelFormat::Rgb8 ? 3 : 1;
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * static_cast<std::size_t>(channels))
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const cv::Mat m(f.height, f.width, channels == 3 ? CV_8UC3 : CV_8UC1, const_cast<std::uint8_t*>(f.data.data()));
    if (channels == 3) rgb = m.clone();
    else cv::cvtColor(m, rgb, cv::COLOR_GRAY2RGB);
  } else {
    throw InvalidArgument("frame " + what + ": " + capture::to_string(f.format) + " is not an HMD view format (MJPEG, YUYV, RGB8, Mono8, Mono16)");
  }
  if (rgb.cols != width || rgb.rows != height)
    throw InvalidArgument("frame " + what + " is " + std::to_string(rgb.cols) + "x" + std::to_string(rgb.rows) +
                          ", the HMD model's imager " + std::to_string(width) + "x" + std::to_string(height));
  out.width = rgb.cols, out.height = rgb.rows;
  out.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
  return out;
}

namespace {

using nlohmann::ordered_json;

ordered_json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

struct TruthLine {
  std::vector<double> S;
  bool sun_visible = false;
  Eigen::Vector3d sun_dir = Eigen::Vector3d::UnitZ();
  double sun_lux = 0;
};

// Each non-empty line of a JSONL file to `fn`; a missing file is no lines. ParseError names the
// file and line of a bad one.
void for_each_json_line(const std::string& path, const std::function<void(const nlohmann::json&)>& fn) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return;
  std::istringstream in(read_regular_file(path, 1ull << 30, "JSON lines file"));
  std::string line;
  std::size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty()) continue;
    try {
      fn(nlohmann::json::parse(line));
    } catch (const nlohmann::json::exception& e) {
      throw ParseError(path + ":" + std::to_string(number) + ": " + e.what());
    }
  }
}

std::map<std::uint64_t, TruthLine> read_truth(const std::string& path) {
  std::map<std::uint64_t, TruthLine> out;
  for_each_json_line(path, [&](const nlohmann::json& j) {
    TruthLine t;
    t.S = j.at("S").get<std::vector<double>>();
    t.sun_visible = j.at("sun").at("visible").get<bool>();
    const auto& d = j.at("sun").at("dir_enu");
    t.sun_dir = {d.at(0).get<double>(), d.at(1).get<double>(), d.at(2).get<double>()};
    t.sun_lux = j.at("sun").at("illuminance").get<double>();
    out[j.at("bracket_id").get<std::uint64_t>()] = t;
  });
  return out;
}

// A progress line on stderr written over the one before it (\r), padded to the widest line so
// far so that no tail of a longer earlier line shows; `newline` keeps it (a note) and starts the next.
__attribute__((format(printf, 2, 3))) void progress_line(bool newline, const char* format, ...) {
  static int widest = 0;
  char text[512];
  va_list args;
  va_start(args, format);
  const int n = std::vsnprintf(text, sizeof text, format, args);
  va_end(args);
  const int width = std::min(n < 0 ? 0 : n, static_cast<int>(sizeof text) - 1);
  std::fprintf(stderr, "\r%-*s%s", std::max(widest, width), text, newline ? "\n" : "");
  widest = newline ? 0 : std::max(widest, width);
}

// A sky state's tick in the timing plot: its colour, and how bad it is (a plot bin shows the
// worst of its brackets).
struct StateTick {
  int severity;
  const char* colour;
};
StateTick state_tick(runtime::SkyState s) {
  switch (s) {
    case runtime::SkyState::Measured: return {0, "#2a2"};
    case runtime::SkyState::Unchanged: return {1, "#88f"};
    case runtime::SkyState::Held: return {2, "#e90"};
    case runtime::SkyState::Stale: return {3, "#d22"};
    case runtime::SkyState::None: break;
  }
  return {4, "#555"};
}

// The caption's line when the plot bins its samples ("" when it does not).
std::string binned_note(std::size_t samples, std::size_t bins, const char* what, const char* each) {
  if (bins >= samples) return "";
  char s[160];
  std::snprintf(s, sizeof s, "%zu %s in %zu bins: each %s", samples, what, bins, each);
  return s;
}

// Per-bracket time of the two stages (and the states as coloured ticks), as an SVG chart. A long
// session is drawn in plot_bins: per bin its slowest bracket, and the worst state among its ticks.
void write_timing_svg(const std::string& path, const std::vector<runtime::SessionFrame>& frames) {
  const double W = 720, H = 300, left = 60, right = 20, top = 30, bottom = 40;
  const auto work = [](const runtime::SessionFrame& f) { return f.ms_sky + f.ms_recombine; };
  double tmax = 1;
  for (const auto& f : frames) tmax = std::max(tmax, work(f));
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "per bracket: S_i + sun (blue), recombination (orange), ms; ticks: state", "font-size:13px");
  if (bins.size() < frames.size())
    svg.text(left, H - 20, binned_note(frames.size(), bins.size(), "brackets", "its slowest, and its worst state"), "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const std::size_t n = std::max<std::size_t>(bins.size(), 2);
  auto x = [&](std::size_t k) { return left + (W - left - right) * static_cast<double>(k) / static_cast<double>(n - 1); };
  auto y = [&](double ms) { return top + (H - top - bottom) * (1 - ms / tmax); };
  const double tick_w = std::clamp((W - left - right) / static_cast<double>(n) - 1, 1.0, 4.0);
  std::vector<std::pair<double, double>> sky, total;
  for (std::size_t k = 0; k < bins.size(); ++k) {
    std::size_t slowest = bins[k].first, worst = bins[k].first;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i) {
      if (work(frames[i]) > work(frames[slowest])) slowest = i;
      if (state_tick(frames[i].state).severity > state_tick(frames[worst].state).severity) worst = i;
    }
    sky.emplace_back(x(k), y(frames[slowest].ms_sky));
    total.emplace_back(x(k), y(work(frames[slowest])));
    svg.rect(x(k) - tick_w / 2, H - bottom + 4, tick_w, 10, std::string("fill:") + state_tick(frames[worst].state).colour);
  }
  svg.polyline(sky, "fill:none;stroke:#36c;stroke-width:2");
  svg.polyline(total, "fill:none;stroke:#e80;stroke-width:2");
  char label[64];
  std::snprintf(label, sizeof label, "%.0f ms", tmax);
  svg.text(4, top + 10, label);
  svg.text(4, H - bottom, "0");
  svg.text(left, H - 6, "green measured, blue unchanged (skipped), orange held, red stale, grey none", "font-size:11px");
  svg.save(path);
}


void write_png(const std::string& path, const runtime::RgbImage& im) {
  const cv::Mat rgb(im.height, im.width, CV_8UC3, const_cast<std::uint8_t*>(im.rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  bool ok = false;
  try {
    ok = cv::imwrite(path, bgr, {cv::IMWRITE_PNG_COMPRESSION, 1});
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + path + "'");
}

struct HmdTruth {
  Eigen::Isometry3d T_enu_hmd = Eigen::Isometry3d::Identity();
};

std::map<std::uint64_t, HmdTruth> read_hmd_truth(const std::string& path) {
  std::map<std::uint64_t, HmdTruth> out;
  for_each_json_line(path, [&](const nlohmann::json& j) {
    HmdTruth t;
    const auto& m = j.at("T_enu_hmd");
    Eigen::Matrix4d T;
    for (int k = 0; k < 16; ++k) T(k / 4, k % 4) = m.at(static_cast<std::size_t>(k)).get<double>();
    t.T_enu_hmd.matrix() = T;
    out[j.at("sequence").get<std::uint64_t>()] = t;
  });
  return out;
}

// Per HMD frame: the work the frame needed, stacked (ms), and the pose's residual.
struct HmdFrameRecord {
  std::uint64_t sequence = 0;
  bool composited = false, pose_ok = false;
  double ms_sky = 0, ms_recombine = 0, ms_shade = 0, ms_composite = 0, ms_locate = 0;
  double pose_rms_px = 0;
  double latency_ms = -1;  // live only
};

// A long session is drawn in plot_bins: per bin its slowest frame's stack, and the red tick
// where any of the bin's frames had no pose; the pose plot, per bin its largest RMS.
void write_hmd_timing_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames, double budget_ms) {
  const double W = 720, H = 320, left = 60, right = 20, top = 30, bottom = 40;
  const auto work = [](const HmdFrameRecord& f) { return f.ms_sky + f.ms_recombine + f.ms_shade + f.ms_composite; };
  double tmax = budget_ms * 1.2;
  for (const auto& f : frames) tmax = std::max(tmax, work(f));
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "per HMD frame, ms: S_i+sun (blue), recombination (orange), shading (green), composite (grey)",
           "font-size:12px");
  if (bins.size() < frames.size())
    svg.text(left, H - 20, binned_note(frames.size(), bins.size(), "frames", "its slowest; red if any lost the pose"),
             "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const double bw = (W - left - right) / static_cast<double>(std::max<std::size_t>(bins.size(), 1));
  const double gap = bw > 3 ? 1 : 0;
  auto y = [&](double ms) { return top + (H - top - bottom) * (1 - ms / tmax); };
  for (std::size_t k = 0; k < bins.size(); ++k) {
    std::size_t slowest = bins[k].first;
    bool pose_lost = false;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i) {
      if (work(frames[i]) > work(frames[slowest])) slowest = i;
      pose_lost = pose_lost || !frames[i].pose_ok;
    }
    const HmdFrameRecord& f = frames[slowest];
    double base = 0;
    const std::pair<double, const char*> parts[] = {
        {f.ms_sky, "#36c"}, {f.ms_recombine, "#e80"}, {f.ms_shade, "#2a2"}, {f.ms_composite, "#888"}};
    const double x0 = left + bw * static_cast<double>(k) + gap, w = std::max(bw - 2 * gap, 0.5);
    for (const auto& [ms, colour] : parts) {
      if (ms > 0) svg.rect(x0, y(base + ms), w, y(base) - y(base + ms), std::string("fill:") + colour);
      base += ms;
    }
    if (pose_lost) svg.rect(x0, H - bottom + 4, w, 8, "fill:#d22");
  }
  svg.polyline({{left, y(budget_ms)}, {W - right, y(budget_ms)}}, "fill:none;stroke:#d22;stroke-dasharray:4 3");
  char label[64];
  std::snprintf(label, sizeof label, "%.0f ms", tmax);
  svg.text(4, top + 10, label);
  std::snprintf(label, sizeof label, "%.0f ms budget", budget_ms);
  svg.text(W - right - 110, y(budget_ms) - 4, label, "font-size:11px;fill:#d22");
  svg.text(4, H - bottom, "0");
  svg.text(left, H - 6, "red ticks: no pose (no surveyed tag in view)", "font-size:11px");
  svg.save(path);
}

void write_pose_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames) {
  const double W = 720, H = 220, left = 60, right = 20, top = 30, bottom = 30;
  double vmax = 0.5;
  for (const auto& f : frames) if (f.pose_ok) vmax = std::max(vmax, f.pose_rms_px * 1.2);
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "HMD pose from surveyed tags: corner reprojection RMS per frame (px)", "font-size:12px");
  if (bins.size() < frames.size())
    svg.text(left, H - 8, binned_note(frames.size(), bins.size(), "frames", "its largest RMS"), "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const std::size_t n = std::max<std::size_t>(bins.size(), 2);
  std::vector<std::pair<double, double>> pts;
  for (std::size_t k = 0; k < bins.size(); ++k) {
    double worst = -1;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i)
      if (frames[i].pose_ok) worst = std::max(worst, frames[i].pose_rms_px);
    if (worst >= 0)
      pts.emplace_back(left + (W - left - right) * static_cast<double>(k) / static_cast<double>(n - 1),
                       top + (H - top - bottom) * (1 - worst / vmax));
  }
  svg.polyline(pts, "fill:none;stroke:#36c;stroke-width:2");
  char label[64];
  std::snprintf(label, sizeof label, "%.2f px", vmax);
  svg.text(4, top + 10, label);
  svg.text(4, H - bottom, "0");
  svg.save(path);
}

}  // namespace

std::set<std::string> session_value_options(std::initializer_list<const char*> extra) {
  std::set<std::string> o{"sky-model", "site", "R-enu-cam", "radiometry", "basis", "out", "stride", "threads", "unchanged",
                          "max-sky-age-s", "scene", "hmd-model", "albedo", "budget-ms", "supersample", "poses"};
  for (const char* e : extra) o.insert(e);
  return o;
}
std::set<std::string> session_flags(std::initializer_list<const char*> extra) {
  std::set<std::string> o{"json", "quiet", "no-skip", "no-frames"};
  for (const char* e : extra) o.insert(e);
  return o;
}

namespace {

// The sky camera's model path: --sky-model, else the site file's.
std::string sky_model_path(const Args& args) {
  if (auto m = args.value("sky-model")) return *m;
  if (auto site = args.value("site")) {
    std::string path = calib::load_site_file(*site).sky_camera_model;
    if (path.empty()) throw InvalidArgument(*site + ": the site file names no sky camera model");
    return path;
  }
  throw UsageError("give the sky camera's model: --sky-model FILE or --site SITE.json");
}

luminance::RadiometricModel load_radiometry(const Args& args, const std::string& dir) {
  if (!args.value("radiometry") && dir.empty()) throw UsageError("give the sky camera's radiometric model: --radiometry FILE");
  const std::string radiometry_path = args.value("radiometry").value_or(dir + "/radiometry.json");
  return luminance::RadiometricModel::load(radiometry_path);
}

runtime::SessionOptions session_options(const Args& args) {
  runtime::SessionOptions so;
  // --stride N, or auto (the default): the largest of 1, 2, 4 that keeps samples <= 0.6 deg apart.
  so.sky_table.stride_px = args.value("stride").value_or("auto") == "auto"
                               ? -1
                               : static_cast<int>(parse_integer(*args.value("stride"), "--stride (auto or)", 1, 64));
  so.measure.threads = args.threads_or("threads", 1);
  so.sky_unchanged_relative = args.number_or("unchanged", so.sky_unchanged_relative, Range::between(0, 1));
  so.max_sky_age_s = args.number_or("max-sky-age-s", so.max_sky_age_s, Range::non_negative());
  if (args.flag("no-skip")) so.sky_unchanged_relative = so.sun_unchanged_relative = so.sun_unchanged_deg = 0;
  return so;
}

// Per HMD stage over the composited frames (ms).
struct StageStats {
  double mean = 0, p95 = 0, max = 0;
};

template <class Get>
StageStats stage_stats(const std::vector<HmdFrameRecord>& hmd_frames, Get get) {
  std::vector<double> v;
  for (const auto& f : hmd_frames)
    if (f.composited) v.push_back(get(f));
  StageStats st;
  if (v.empty()) return st;
  for (double x : v) st.mean += x / static_cast<double>(v.size());
  std::sort(v.begin(), v.end());
  st.p95 = v[std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(0.95 * static_cast<double>(v.size()))) - 1)];
  st.max = v.back();
  return st;
}

// The HMD half's totals for the report.
struct HmdStats {
  StageStats sky, recombine, shade, composite, work, locate, latency;
  std::uint64_t composited = 0;
};

HmdStats hmd_stats(const std::vector<HmdFrameRecord>& hmd_frames) {
  HmdStats h;
  h.sky = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_sky; });
  h.recombine = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_recombine; });
  h.shade = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_shade; });
  h.composite = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_composite; });
  h.work = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_sky + f.ms_recombine + f.ms_shade + f.ms_composite; });
  h.locate = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_locate; });
  h.latency = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.latency_ms; });
  for (const auto& f : hmd_frames) h.composited += f.composited ? 1 : 0;
  return h;
}

// Each run of brackets with the same state and note is one line, and at most kNoteLines of
// them (a camera that fails every bracket of a long session would fill the report);
// frames.jsonl has every bracket's.
void write_bracket_notes(std::ostringstream& md, const std::vector<runtime::SessionFrame>& frames) {
  constexpr std::size_t kNoteLines = 200;
  std::size_t note_lines = 0, notes_left_out = 0;
  for (std::size_t k = 0; k < frames.size();) {
    std::size_t end = k + 1;
    while (end < frames.size() && frames[end].state == frames[k].state && frames[end].note == frames[k].note) ++end;
    if (!frames[k].note.empty()) {
      if (note_lines++ < kNoteLines) {
        md << "- bracket" << (end - k > 1 ? "s " + std::to_string(k) + "-" + std::to_string(end - 1) : " " + std::to_string(k))
           << " (" << runtime::to_string(frames[k].state) << "): " << frames[k].note << "\n";
      } else {
        notes_left_out += end - k;
      }
    }
    k = end;
  }
  if (notes_left_out > 0) md << "- ... and the notes of " << notes_left_out << " more brackets, in frames.jsonl\n";
}

// The session loop's state: the sky half (brackets -> engine) and the HMD half (frames -> pose
// -> shading -> composite), their per-frame records and the totals for the report. Members in
// the order the loop first set them up (and so tears them down).
class SessionLoop {
 public:
  SessionLoop(const Args& args, SessionFeed& feed);
  SessionLoop(const SessionLoop&) = delete;
  SessionLoop& operator=(const SessionLoop&) = delete;
  int run();

 private:
  void open_outputs();
  void open_hmd_half();
  // Brackets: consecutive frames with one bracket_id.
  void flush_bracket();
  runtime::SkyBracket assemble_bracket();
  void start_engine();
  void compare_with_truth(std::uint64_t bracket_id, const runtime::SessionFrame& f, ordered_json& j);
  void bracket_progress(const runtime::SessionFrame& f) const;
  // One HMD frame: pose from tags -> planes in view (refresh stale ones) -> shading when the sky
  // changed -> composite. The frame's work counts the sky work done since the previous frame.
  void hmd_step(const capture::Frame& frame);
  runtime::HmdPose hmd_pose(const capture::Frame& frame, const runtime::RgbImage& rgb);
  void compare_pose_with_truth(const capture::Frame& frame, const runtime::HmdPose& pose, ordered_json& j);
  runtime::RgbImage shade_and_composite(const capture::Frame& frame, const runtime::RgbImage& rgb,
                                        const runtime::HmdPose& pose, HmdFrameRecord& rec, ordered_json& j);
  // After the last frame.
  std::vector<std::string> write_sky_outputs() const;
  void write_report(const SourceSummary& rr, const HmdStats& h) const;
  void print_summary(const SourceSummary& rr, const HmdStats& h, const std::vector<std::string>& written,
                     double wall_s) const;
  int failure_status() const;

  const Args& args_;
  SessionFeed& feed_;
  const std::string dir_;
  const std::filesystem::path out_;
  const std::chrono::steady_clock::time_point t_total_;
  const calib::CameraModel model_;
  // The sky camera's orientation (from `skyshade register`); default: looking straight up.
  const Eigen::Matrix3d R_enu_cam_;
  luminance::RadiometricModel radiometry_;
  const runtime::BasisStore basis_;
  const bool hmd_half_;
  const std::size_t bracket_size_;
  runtime::SessionOptions so_;
  const bool no_skip_;  // the naive loop: every bracket recombined, every plane
  const std::map<std::uint64_t, TruthLine> truth_;
  std::ofstream frames_out_;

  // The HMD half: scene, site survey, lens, compositor.
  std::optional<runtime::HmdView> view_;
  std::optional<runtime::Scene> scene_;
  std::map<std::uint64_t, HmdTruth> hmd_truth_, pose_stream_;
  std::ofstream hmd_out_;
  std::filesystem::path frames_dir_;
  bool write_frames_ = true;
  double budget_ms_ = 33;
  std::vector<HmdFrameRecord> hmd_frames_;
  std::uint64_t hmd_pose_lost_ = 0, hmd_no_sky_ = 0, hmd_refused_ = 0, hmd_planes_skipped_ = 0, hmd_planes_total_ = 0;
  std::uint64_t hmd_shaded_ = 0;
  double pending_ms_sky_ = 0, pending_ms_recombine_ = 0;  // sky work since the last HMD frame
  double worst_pose_m_ = 0, worst_pose_deg_ = 0;
  std::optional<Eigen::Isometry3d> last_pose_;
  std::int64_t last_sky_wall_ns_ = 0;  // the last bracket measured (held skies keep the older one)
  std::uint64_t hmd_sky_stale_ = 0;
  std::uint64_t shaded_sky_version_ = 0;
  std::vector<std::uint64_t> uploaded_version_;

  std::optional<runtime::SessionEngine> engine_;
  std::vector<runtime::SessionFrame> frames_;
  std::vector<Eigen::Vector3d> sun_track_;
  double worst_S_rms_ = 0;
  std::size_t compared_ = 0, expected_size_ = 0;
  std::vector<capture::Frame> pending_;
};

SessionLoop::SessionLoop(const Args& args, SessionFeed& feed)
    : args_(args),
      feed_(feed),
      dir_(feed.data_dir),
      out_(args.required("out")),
      t_total_(std::chrono::steady_clock::now()),
      model_(calib::CameraModel::load(sky_model_path(args))),
      R_enu_cam_(args.value("R-enu-cam") ? parse_rotation(*args.value("R-enu-cam")) : Eigen::Matrix3d::Identity()),
      radiometry_(load_radiometry(args, dir_)),
      basis_(runtime::BasisStore::open(args.required("basis"))),
      hmd_half_(feed.hmd_half),
      bracket_size_(feed.bracket_size),
      so_(session_options(args)),
      no_skip_(args.flag("no-skip")),
      truth_(read_truth(args.value("truth").value_or(dir_.empty() ? std::string() : dir_ + "/truth.jsonl"))) {
  open_outputs();
}

void SessionLoop::open_outputs() {
  std::error_code ec;
  std::filesystem::create_directories(out_, ec);
  if (ec) throw IoError("cannot create '" + out_.string() + "': " + ec.message());
  frames_out_.open(out_ / "frames.jsonl");
  if (!frames_out_) throw IoError("cannot write '" + (out_ / "frames.jsonl").string() + "'");
  frames_dir_ = out_ / "frames";
  write_frames_ = !args_.flag("no-frames");
  budget_ms_ = args_.number_or("budget-ms", 33, Range::positive());
  if (hmd_half_) open_hmd_half();
}

void SessionLoop::open_hmd_half() {
  if (!args_.value("site")) throw UsageError("--scene needs --site SITE.json (the surveyed tags)");
  const calib::SiteFile site = calib::load_site_file(*args_.value("site"));
  std::string hmd_model_path = args_.value("hmd-model").value_or(site.hmd_camera_model);
  if (hmd_model_path.empty()) throw InvalidArgument(*args_.value("site") + ": the site file names no HMD camera model; give --hmd-model");
  const calib::CameraModel hmd_model = calib::CameraModel::load(hmd_model_path);
  scene_.emplace(runtime::read_scene(*args_.value("scene")));
  std::vector<runtime::ShadowPlane> planes;
  for (std::size_t j = 0; j < basis_.planes(); ++j) planes.push_back(basis_.plane(j).plane);
  runtime::HmdViewOptions vo;
  vo.albedo = args_.number_or("albedo", vo.albedo, Range::between(0, 1));
  vo.compositor.supersample = args_.number_or("supersample", vo.compositor.supersample, Range::between(0.25, 8));
  view_.emplace(hmd_model, *scene_, planes, calib::surveyed_corners(site), vo);
  if (!dir_.empty()) hmd_truth_ = read_hmd_truth(dir_ + "/hmd_truth.jsonl");
  if (const auto p = args_.value("poses")) {
    // An external pose stream (tracker, motion capture): T_enu_hmd per HMD frame sequence.
    if (!std::filesystem::exists(*p)) throw IoError("cannot open pose stream '" + *p + "'");
    pose_stream_ = read_hmd_truth(*p);
    if (pose_stream_.empty()) throw InvalidArgument("pose stream '" + *p + "' holds no poses");
  }
  hmd_out_.open(out_ / "hmd.jsonl");
  if (!hmd_out_) throw IoError("cannot write '" + (out_ / "hmd.jsonl").string() + "'");
  if (write_frames_) {
    std::error_code ec;
    std::filesystem::create_directories(frames_dir_, ec);
    if (ec) throw IoError("cannot create '" + frames_dir_.string() + "': " + ec.message());
  }
}

// The pending frames as one bracket, with what is wrong with it said in its problem.
runtime::SkyBracket SessionLoop::assemble_bracket() {
  runtime::SkyBracket b;
  b.t_ns = pending_.front().t.wall_ns;
  expected_size_ = std::max(expected_size_, pending_.size());
  for (std::size_t i = 0; i < pending_.size(); ++i) {
    const capture::Frame& f = pending_[i];
    if (f.status != capture::FrameStatus::Good) {
      b.complete = false;
      b.problem += "frame " + std::to_string(f.sequence) + " " + capture::to_string(f.status) + "; ";
      continue;
    }
    if (f.bracket_index != static_cast<int>(i)) {
      b.complete = false;
      b.problem += "exposure " + std::to_string(i) + " missing; ";
    }
    try {
      b.frames.push_back(bracket_frame_of(f));
    } catch (const Error& e) {
      b.complete = false;
      b.problem += std::string(e.what()) + "; ";
    }
  }
  if (pending_.size() < expected_size_) {
    b.complete = false;
    b.problem += std::to_string(expected_size_ - pending_.size()) + " exposure(s) missing; ";
  }
  return b;
}

// The engine, on the first bracket: its pixel format says the CFA.
void SessionLoop::start_engine() {
  const std::string cfa = cfa_of(pending_.front().format);
  if (cfa != "none") {
    radiometry_.cfa = cfa;
    so_.sky_table.cfa = luminance::cfa_from_string(cfa);
  } else {
    so_.sky_table.cfa = luminance::cfa_from_string(radiometry_.cfa);
  }
  if (so_.sky_table.stride_px < 0) so_.sky_table.stride_px = luminance::auto_stride_px(model_, so_.sky_table.cfa);
  if (!args_.flag("quiet")) std::fprintf(stderr, "%s: building the sky table (%s) ...\n", feed_.command.c_str(), basis_.dome_spec().c_str());
  engine_.emplace(model_, R_enu_cam_, radiometry_, basis_, so_);
}

void SessionLoop::compare_with_truth(std::uint64_t bracket_id, const runtime::SessionFrame& f, ordered_json& j) {
  const auto t = truth_.find(bracket_id);
  if (t == truth_.end() || !(f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged)) return;
  const luminance::SkyMeasurement& m = engine_->measurement();
  const luminance::Dome& dome = engine_->table().dome();
  double sum = 0;
  int n = 0;
  for (std::size_t i = 0; i < dome.size() && i < t->second.S.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * M_PI / 180) || !(t->second.S[i] > 0)) continue;
    const double rel = m.S[i] / t->second.S[i] - 1;
    sum += rel * rel, ++n;
  }
  ordered_json e;
  e["S_rms"] = n ? std::sqrt(sum / n) : 0.0;
  worst_S_rms_ = std::max(worst_S_rms_, e["S_rms"].get<double>());
  ++compared_;
  if (m.sun.visible && t->second.sun_visible) {
    e["sun_direction_deg"] = std::acos(std::clamp(m.sun.dir_enu.dot(t->second.sun_dir), -1.0, 1.0)) * 180 / M_PI;
    e["sun_illuminance"] = m.sun.illuminance_lux / t->second.sun_lux - 1;
  }
  e["sun_found"] = m.sun.visible;
  e["sun_expected"] = t->second.sun_visible;
  j["errors_vs_truth"] = e;
}

void SessionLoop::bracket_progress(const runtime::SessionFrame& f) const {
  if (args_.flag("quiet")) return;
  // Why a bracket gave no new sky, on its own line whenever the state changes to it: the
  // progress line alone would only say "none" or "held" over and over.
  const bool fresh = f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged;
  if (!fresh && !f.note.empty() && (frames_.empty() || frames_.back().state != f.state))
    progress_line(true, "%s: bracket %zu %s: %s", feed_.command.c_str(), frames_.size() + 1, runtime::to_string(f.state),
                  f.note.c_str());
  progress_line(false, "%s: bracket %zu %-9s %6.1f ms", feed_.command.c_str(), frames_.size() + 1, runtime::to_string(f.state),
                f.ms_sky + f.ms_recombine);
}

void SessionLoop::flush_bracket() {
  if (pending_.empty()) return;
  const runtime::SkyBracket b = assemble_bracket();
  const std::uint64_t id = pending_.front().bracket_id;
  if (!engine_) start_engine();
  runtime::SessionFrame f = engine_->process(b);
  if (f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged) last_sky_wall_ns_ = b.t_ns;
  pending_ms_sky_ += f.ms_sky;
  pending_ms_recombine_ += f.ms_recombine;
  ordered_json j;
  j["bracket_id"] = id;
  j["wall_ns"] = f.t_ns;
  j["state"] = runtime::to_string(f.state);
  j["note"] = f.note;
  j["sun"] = {{"visible", f.sun_visible}, {"dir_enu", vec3(f.sun_dir_enu)}, {"illuminance", f.sun_illuminance_lux}};
  j["horizontal_illuminance_lux"] = f.horizontal_illuminance_lux;
  j["change"] = {{"S_relative", f.sky_change_relative}, {"sun_relative", f.sun_change_relative}, {"sun_deg", f.sun_change_deg}};
  j["ms"] = {{"sky", f.ms_sky}, {"recombine", f.ms_recombine}};
  j["skipped"] = {{"cells_negligible", f.recombine.cells_skipped_negligible},
                  {"cells_below_horizon", f.recombine.cells_below_horizon},
                  {"tiles_empty", f.recombine.tiles_empty},
                  {"tiles_empty_kept", f.recombine.tiles_empty_kept},
                  {"planes_out_of_view", f.recombine.planes_skipped_view}};
  compare_with_truth(id, f, j);
  frames_out_ << json_text(j) << "\n";
  frames_out_.flush();
  if (f.sun_visible) sun_track_.push_back(f.sun_dir_enu);
  bracket_progress(f);
  frames_.push_back(std::move(f));
  pending_.clear();
}

// The frame's pose: from its tags, or from the pose stream when one was given.
runtime::HmdPose SessionLoop::hmd_pose(const capture::Frame& frame, const runtime::RgbImage& rgb) {
  runtime::HmdPose pose;
  if (pose_stream_.empty()) {
    pose = view_->locate(rgb, last_pose_);
  } else if (const auto ps = pose_stream_.find(frame.sequence); ps != pose_stream_.end()) {
    pose.result.status = calib::RegistrationStatus::kOk;
    pose.result.T_enu_hmd = ps->second.T_enu_hmd;
    pose.result.rms_px = 0;
    pose.result.message = "from the pose stream";
  } else {
    pose.result.status = calib::RegistrationStatus::kTooFewInputs;
    pose.result.message = "no pose in the stream for this frame";
  }
  return pose;
}

void SessionLoop::compare_pose_with_truth(const capture::Frame& frame, const runtime::HmdPose& pose, ordered_json& j) {
  const auto t = hmd_truth_.find(frame.sequence);
  if (t == hmd_truth_.end()) return;
  const double dp = (pose.result.T_enu_hmd.translation() - t->second.T_enu_hmd.translation()).norm();
  const double dr = Eigen::AngleAxisd(pose.result.T_enu_hmd.rotation().transpose() * t->second.T_enu_hmd.rotation()).angle() * 180 / M_PI;
  worst_pose_m_ = std::max(worst_pose_m_, dp), worst_pose_deg_ = std::max(worst_pose_deg_, dr);
  j["pose_error_vs_truth"] = {{"position_m", dp}, {"rotation_deg", dr}};
}

// A located frame on a sky: planes in view (refresh stale ones), shading when the sky changed,
// the composite.
runtime::RgbImage SessionLoop::shade_and_composite(const capture::Frame& frame, const runtime::RgbImage& rgb,
                                                   const runtime::HmdPose& pose, HmdFrameRecord& rec,
                                                   ordered_json& j) {
  // The sky's age at this frame: a lost sky camera leaves the last sky in use, flagged.
  const double sky_age_s = static_cast<double>(frame.t.wall_ns - last_sky_wall_ns_) * 1e-9;
  j["sky_age_s"] = sky_age_s;
  if (sky_age_s > so_.max_sky_age_s) {
    j["sky_stale"] = true;
    ++hmd_sky_stale_;
  }
  std::vector<bool> visible = view_->planes_in_view(pose.result.T_enu_hmd);
  if (no_skip_) visible.assign(visible.size(), true);
  std::size_t shown = 0;
  for (bool v : visible) shown += v ? 1 : 0;
  hmd_planes_total_ += visible.size();
  hmd_planes_skipped_ += visible.size() - shown;
  engine_->set_plane_visible(visible);
  rec.ms_recombine += engine_->refresh_planes(visible);
  if (engine_->sky_version() != shaded_sky_version_ || no_skip_) {
    // Lit by the sky the shadows were made from (luminance's value: SH9, the sun, cells).
    const luminance::Sky& sky = engine_->measured_sky();
    rec.ms_shade = view_->set_light(runtime::SkyLighting::from(sky), sky.horizontal_illuminance_lux.value_or(0));
    shaded_sky_version_ = engine_->sky_version();
    ++hmd_shaded_;
  }
  uploaded_version_.resize(engine_->alpha().size(), 0);
  const auto t_comp = std::chrono::steady_clock::now();
  for (std::size_t p = 0; p < engine_->alpha().size(); ++p)
    if (engine_->plane_version(p) != uploaded_version_[p] || no_skip_) {
      view_->set_plane_alpha(p, engine_->alpha()[p]);
      uploaded_version_[p] = engine_->plane_version(p);
    }
  runtime::CompositorTimings ct;
  runtime::RgbImage composite = view_->render(rgb, pose.result.T_enu_hmd, &ct);
  rec.ms_composite = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_comp).count();
  rec.composited = true;
  j["composite_ms"] = {{"upload", ct.ms_upload}, {"draw", ct.ms_draw}, {"warp", ct.ms_warp}, {"readback", ct.ms_readback}};
  ordered_json planes = ordered_json::array();
  for (std::size_t p = 0; p < visible.size(); ++p) planes.push_back(visible[p]);
  j["planes_in_view"] = planes;
  return composite;
}

void SessionLoop::hmd_step(const capture::Frame& frame) {
  HmdFrameRecord rec;
  rec.sequence = frame.sequence;
  ordered_json j;
  j["sequence"] = frame.sequence;
  j["wall_ns"] = frame.t.wall_ns;
  std::string note;
  std::optional<runtime::RgbImage> rgb;
  if (frame.status != capture::FrameStatus::Good) {
    note = std::string("frame ") + capture::to_string(frame.status);
  } else {
    try {
      rgb = rgb_of(frame, view_->camera().width_px(), view_->camera().height_px());
    } catch (const Error& e) {
      note = e.what();
    }
  }
  if (!rgb) {
    ++hmd_refused_;
    j["state"] = "refused";
    j["note"] = note;
    hmd_out_ << json_text(j) << "\n";
    hmd_out_.flush();
    hmd_frames_.push_back(rec);
    return;
  }
  const auto t_locate = std::chrono::steady_clock::now();
  const runtime::HmdPose pose = hmd_pose(frame, *rgb);
  rec.ms_locate = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_locate).count();
  rec.pose_ok = pose.ok();
  j["pose"] = {{"status", std::string(calib::to_string(pose.result.status))}, {"message", pose.result.message},
               {"tags", pose.tags_surveyed}, {"corners_used", pose.result.used},
               {"rms_px", pose.ok() ? ordered_json(pose.result.rms_px) : ordered_json(nullptr)},
               {"ms_detect", pose.ms_detect}, {"ms_pose", pose.ms_pose}};
  runtime::RgbImage composite = *rgb;
  std::string state;
  if (!pose.ok()) {
    ++hmd_pose_lost_;
    last_pose_.reset();
    state = "pose_lost";  // the frame passes through unaltered: no pose, no overlay
  } else {
    last_pose_ = pose.result.T_enu_hmd;
    rec.pose_rms_px = pose.result.rms_px;
    compare_pose_with_truth(frame, pose, j);
    if (!engine_ || !engine_->has_alpha()) {
      ++hmd_no_sky_;
      state = "no_sky";
    } else {
      composite = shade_and_composite(frame, *rgb, pose, rec, j);
      state = "composited";
    }
  }
  if (feed_.live) {
    // Capture to composite: the frame's host clock stamp to now (both CLOCK_MONOTONIC).
    const double latency_ms = static_cast<double>(capture::monotonic_now_ns() - frame.t.host_monotonic_ns) * 1e-6;
    j["latency_ms"] = latency_ms;
    rec.latency_ms = latency_ms;
  }
  rec.ms_sky = pending_ms_sky_;
  rec.ms_recombine += pending_ms_recombine_;
  pending_ms_sky_ = pending_ms_recombine_ = 0;
  j["state"] = state;
  j["ms"] = {{"sky", rec.ms_sky}, {"recombine", rec.ms_recombine}, {"shade", rec.ms_shade},
             {"composite", rec.ms_composite}, {"work", rec.ms_sky + rec.ms_recombine + rec.ms_shade + rec.ms_composite},
             {"locate", rec.ms_locate}};
  if (write_frames_) {
    char name[64];
    std::snprintf(name, sizeof name, "%06llu.png", static_cast<unsigned long long>(frame.sequence));
    write_png((frames_dir_ / name).string(), composite);
    j["out"] = std::string("frames/") + name;
  }
  hmd_out_ << json_text(j) << "\n";
  hmd_out_.flush();
  if (!args_.flag("quiet"))
    progress_line(false, "%s: HMD frame %zu %-10s work %5.1f ms", feed_.command.c_str(), hmd_frames_.size() + 1, state.c_str(),
                  rec.ms_sky + rec.ms_recombine + rec.ms_shade + rec.ms_composite);
  hmd_frames_.push_back(rec);
}

// The last good sky's planes, its dome plot with the sun's track, the timing chart. Returns the
// planes' paths.
std::vector<std::string> SessionLoop::write_sky_outputs() const {
  std::vector<std::string> written;
  if (engine_->has_alpha())
    for (std::size_t j = 0; j < engine_->alpha().size(); ++j) {
      const std::string path = (out_ / (basis_.plane(j).plane.name + ".exr")).string();
      write_alpha_exr(path, engine_->alpha()[j]);
      written.push_back(path);
    }
  const luminance::Dome& dome = engine_->table().dome();
  DomePlot plot;
  const bool any_sky = engine_->summary().measured > 0;  // else the measurement is empty
  plot.title = any_sky ? "S_i of the last measured sky, " + dome.spec() + "; the sun's measured track"
                       : "No sky was measured in this session; " + dome.spec() + ", cells by solid angle";
  plot.track_enu = sun_track_;
  plot.values = any_sky ? &engine_->measurement().S : nullptr;
  plot.value_unit = "lux";
  if (!sun_track_.empty()) plot.marker_enu = sun_track_.back();
  write_dome_svg(dome, (out_ / "sky.svg").string(), plot);
  write_timing_svg((out_ / "timing.svg").string(), frames_);
  return written;
}

// report.md (and, with the HMD half, its two plots).
void SessionLoop::write_report(const SourceSummary& rr, const HmdStats& h) const {
  const runtime::SessionSummary& s = engine_->summary();
  std::ostringstream md;
  md << "# " << feed_.title << "\n\n"
     << "| brackets | measured | unchanged (recombination skipped) | held | stale | none | refused | time went back |\n"
     << "| --- | --- | --- | --- | --- | --- | --- | --- |\n"
     << "| " << s.brackets << " | " << s.measured << " | " << s.unchanged << " | " << s.held << " | " << s.stale << " | "
     << s.none << " | " << s.refused << " | " << s.time_went_backwards << " |\n\n"
     << rr.line << "\n\n"
     << "Time: S_i + sun " << s.ms_sky_total << " ms, recombination " << s.ms_recombine_total << " ms in all.\n\n";
  if (compared_) md << "Against the recording's truth: worst S_i RMS over " << compared_ << " brackets " << 100 * worst_S_rms_ << " %.\n\n";
  md << "![per-bracket time](timing.svg)\n\n![S_i of the last sky, the sun's track](sky.svg)\n\n";
  // The HMD half: what each frame cost, what it skipped, how well its pose was found.
  if (hmd_half_) {
    write_hmd_timing_svg((out_ / "hmd_timing.svg").string(), hmd_frames_, budget_ms_);
    write_pose_svg((out_ / "hmd_pose.svg").string(), hmd_frames_);
    char row[512];
    md << "## HMD frames\n\n"
       << "| frames | composited | pose lost (no surveyed tag) | before the first sky | refused | planes skipped (out of view) | model re-shaded | on a stale sky |\n"
       << "| --- | --- | --- | --- | --- | --- | --- | --- |\n"
       << "| " << hmd_frames_.size() << " | " << h.composited << " | " << hmd_pose_lost_ << " | " << hmd_no_sky_ << " | "
       << hmd_refused_ << " | " << hmd_planes_skipped_ << " of " << hmd_planes_total_ << " | " << hmd_shaded_ << " | "
       << hmd_sky_stale_ << " |\n\n"
       << "Per composited frame (ms; the sky's work counted on the first frame after its bracket):\n\n"
       << "| stage | mean | p95 | max |\n| --- | --- | --- | --- |\n";
    const std::pair<const char*, StageStats> rows[] = {{"S_i + sun", h.sky},     {"recombination", h.recombine},
                                                       {"shading", h.shade},     {"composite", h.composite},
                                                       {"**work**", h.work},     {"pose (tags, not in the work)", h.locate},
                                                       {"latency, capture to composite (live)", h.latency}};
    for (const auto& [name, v] : rows) {
      if (&v == &rows[6].second && !feed_.live) continue;  // latency: only from live cameras
      std::snprintf(row, sizeof row, "| %s | %.2f | %.2f | %.2f |\n", name, v.mean, v.p95, v.max);
      md << row;
    }
    md << "\nBudget " << budget_ms_ << " ms per frame.";
    if (!hmd_truth_.empty())
      md << " Pose against the recording's truth: worst position " << worst_pose_m_ * 1000 << " mm, worst rotation "
         << worst_pose_deg_ << " deg.";
    md << "\n\n![per HMD frame time](hmd_timing.svg)\n\n![pose residuals](hmd_pose.svg)\n\n";
  }
  md << "## Events\n\n";
  for (const auto& e : rr.events) md << "- " << e << "\n";
  write_bracket_notes(md, frames_);
  std::ofstream r(out_ / "report.md");
  if (!(r << md.str())) throw IoError("cannot write '" + (out_ / "report.md").string() + "'");
}

// The summary on stdout: JSON with --json, else a few lines.
void SessionLoop::print_summary(const SourceSummary& rr, const HmdStats& h, const std::vector<std::string>& written,
                                double wall_s) const {
  const runtime::SessionSummary& s = engine_->summary();
  if (args_.flag("json")) {
    ordered_json j;
    j["brackets"] = s.brackets;
    j["measured"] = s.measured;
    j["unchanged"] = s.unchanged;
    j["held"] = s.held;
    j["stale"] = s.stale;
    j["none"] = s.none;
    j["refused"] = s.refused;
    j["time_went_backwards"] = s.time_went_backwards;
    j["frames_damaged"] = rr.damaged;
    j["frames_dropped"] = rr.dropped;
    j["worst_S_rms"] = compared_ ? ordered_json(worst_S_rms_) : ordered_json(nullptr);
    j["timings_ms"] = {{"sky_total", s.ms_sky_total}, {"recombine_total", s.ms_recombine_total}, {"wall", wall_s * 1e3}};
    j["written"] = written;
    if (hmd_half_) {
      auto js = [](const StageStats& v) { return ordered_json{{"mean", v.mean}, {"p95", v.p95}, {"max", v.max}}; };
      j["hmd"] = {{"frames", hmd_frames_.size()}, {"composited", h.composited}, {"pose_lost", hmd_pose_lost_},
                  {"no_sky", hmd_no_sky_}, {"refused", hmd_refused_}, {"planes_skipped", hmd_planes_skipped_},
                  {"planes_total", hmd_planes_total_}, {"reshaded", hmd_shaded_}, {"sky_stale", hmd_sky_stale_},
                  {"ms", {{"sky", js(h.sky)}, {"recombine", js(h.recombine)}, {"shade", js(h.shade)},
                          {"composite", js(h.composite)}, {"work", js(h.work)}, {"locate", js(h.locate)},
                          {"latency", feed_.live ? js(h.latency) : ordered_json(nullptr)}}},
                  {"worst_pose_error", hmd_truth_.empty() ? ordered_json(nullptr)
                                                          : ordered_json{{"position_m", worst_pose_m_}, {"rotation_deg", worst_pose_deg_}}},
                  {"renderer", view_->gl_renderer()}};
    }
    std::cout << json_text(j) << "\n";
  } else {
    std::printf("brackets          %llu: %llu measured, %llu unchanged (skipped), %llu held, %llu stale, %llu none\n",
                static_cast<unsigned long long>(s.brackets), static_cast<unsigned long long>(s.measured),
                static_cast<unsigned long long>(s.unchanged), static_cast<unsigned long long>(s.held),
                static_cast<unsigned long long>(s.stale), static_cast<unsigned long long>(s.none));
    if (compared_) std::printf("vs truth          worst S RMS %.3f %% over %zu brackets\n", 100 * worst_S_rms_, compared_);
    if (hmd_half_)
      std::printf("HMD frames        %zu: %llu composited, %llu pose lost, %llu before the first sky; work mean %.1f ms, p95 %.1f ms\n",
                  hmd_frames_.size(), static_cast<unsigned long long>(h.composited), static_cast<unsigned long long>(hmd_pose_lost_),
                  static_cast<unsigned long long>(hmd_no_sky_), h.work.mean, h.work.p95);
    std::printf("wrote             %s (report.md, frames.jsonl, timing.svg, sky.svg, %zu planes%s)\n", out_.string().c_str(),
                written.size(), hmd_half_ ? ", hmd.jsonl, frames/" : "");
  }
}

// Brackets came, but none gave a sky: the session failed, though its report says why.
int SessionLoop::failure_status() const {
  const runtime::SessionSummary& s = engine_->summary();
  if (s.measured > 0) return 0;
  std::string last_note;
  for (auto f = frames_.rbegin(); f != frames_.rend() && last_note.empty(); ++f) last_note = f->note;
  std::fprintf(stderr, "%s: no bracket gave a sky (%llu brackets, %llu none, %llu refused); the last one's note: %s\n",
               feed_.title.c_str(), static_cast<unsigned long long>(s.brackets), static_cast<unsigned long long>(s.none),
               static_cast<unsigned long long>(s.refused), last_note.empty() ? "(none)" : last_note.c_str());
  return 1;
}

int SessionLoop::run() {
  while (true) {
    std::optional<FeedFrame> f = feed_.next();
    if (!f) break;
    if (f->hmd) {
      if (!hmd_half_) continue;
      // A bracket whose exposures are all in is complete: measure it before this view.
      if (!pending_.empty() && bracket_size_ > 0 && pending_.size() >= bracket_size_) flush_bracket();
      hmd_step(f->frame);
      continue;
    }
    if (f->frame.bracket_index < 0) continue;  // not part of a bracket: not sky data for S_i
    if (!pending_.empty() && f->frame.bracket_id != pending_.front().bracket_id) flush_bracket();
    pending_.push_back(std::move(f->frame));
  }
  flush_bracket();
  if (!args_.flag("quiet")) std::fprintf(stderr, "\n");
  if (!engine_) throw InvalidArgument(feed_.title + ": no bracketed sky frames came");

  const std::vector<std::string> written = write_sky_outputs();
  const SourceSummary rr = feed_.summary();
  const HmdStats h = hmd_stats(hmd_frames_);
  write_report(rr, h);
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_total_).count();
  print_summary(rr, h, written, wall_s);
  return failure_status();
}

}  // namespace

int run_session_loop(const Args& args, SessionFeed& feed) { return SessionLoop(args, feed).run(); }

int run_replay(const Argv& argv) {
  const Args args(argv, session_value_options({"camera", "hmd-camera", "truth"}), session_flags());
  if (args.positionals().size() != 1) throw UsageError("replay: expected one recording directory");
  const std::string dir = args.positionals()[0];
  refuse_out_inside_input(args.required("out"), dir);  // it would write into the recording it reads
  // The cameras' roles: the sky camera (--camera, else the one whose settings say role=sky,
  // else cam0) and, with --scene, the HMD camera (--hmd-camera, else role=hmd).
  const capture::RecordingIndex index = capture::read_recording_index(dir);
  auto find_camera = [&](const std::string& name_or_role, bool by_role) -> const capture::CameraIndex* {
    for (const auto& c : index.cameras) {
      if (by_role) {
        const auto r = c.settings.find("role");
        if (r != c.settings.end() && r->second == name_or_role) return &c;
      } else if (c.dir == name_or_role || c.info.camera_id == name_or_role) {
        return &c;
      }
    }
    return nullptr;
  };
  const capture::CameraIndex* sky_cam = args.value("camera") ? find_camera(*args.value("camera"), false) : find_camera("sky", true);
  if (!sky_cam && !args.value("camera")) sky_cam = find_camera("cam0", false);
  if (!sky_cam) throw InvalidArgument("recording '" + dir + "' has no sky camera '" + args.value("camera").value_or("cam0") + "'");
  const bool hmd_half = args.value("scene").has_value();
  const capture::CameraIndex* hmd_cam = nullptr;
  if (hmd_half) {
    hmd_cam = args.value("hmd-camera") ? find_camera(*args.value("hmd-camera"), false) : find_camera("hmd", true);
    if (!hmd_cam)
      throw InvalidArgument("recording '" + dir + "' has no HMD camera (" +
                            (args.value("hmd-camera") ? "'" + *args.value("hmd-camera") + "'" : std::string("no role=hmd")) +
                            "); give --hmd-camera camN");
  }
  const std::string sky_id = sky_cam->info.camera_id, hmd_id = hmd_cam ? hmd_cam->info.camera_id : std::string();
  std::size_t bracket_size = 0;  // exposures per bracket, from the recorded settings when said
  if (const auto e = sky_cam->settings.find("exposures_s"); e != sky_cam->settings.end())
    bracket_size = static_cast<std::size_t>(std::count(e->second.begin(), e->second.end(), ',')) + 1;

  capture::ReplayOptions ro;
  ro.camera = hmd_half ? std::string() : sky_cam->dir;
  capture::ReplaySource source(dir, ro);
  SessionFeed feed;
  feed.title = "Replay of " + dir;
  feed.data_dir = dir;
  feed.hmd_half = hmd_half;
  feed.bracket_size = bracket_size;
  source.start();
  feed.next = [&]() -> std::optional<FeedFrame> {
    while (true) {
      std::optional<capture::Frame> f;
      try {
        f = source.next(std::chrono::seconds(1));
      } catch (const capture::EndOfStream&) {
        return std::nullopt;
      }
      if (!f) continue;
      if (hmd_half && f->camera_id == hmd_id) return FeedFrame{true, std::move(*f)};
      if (f->camera_id == sky_id) return FeedFrame{false, std::move(*f)};
    }
  };
  feed.summary = [&]() {
    const capture::ReplayReport& r = source.report();
    SourceSummary out;
    out.line = "Recording: " + std::to_string(r.indexed) + " frames indexed, " + std::to_string(r.good) + " good, " +
               std::to_string(r.damaged) + " damaged, " + std::to_string(r.sequence_gaps) + " missing by sequence, " +
               std::to_string(r.reorders) + " reordered.";
    out.damaged = r.damaged;
    for (const auto& e : r.events) out.events.push_back(e.camera + " line " + std::to_string(e.line) + ": " + e.what);
    return out;
  };
  const int rc = run_session_loop(args, feed);
  source.stop();
  return rc;
}

}  // namespace skyshade::cli
