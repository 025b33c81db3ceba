// skyshade replay: a recorded session through the per-frame sky loop. Frames of the sky camera
// are grouped into brackets by bracket_id, each bracket -> S_i and the sun -> alpha per plane
// (runtime::SessionEngine), with the skips and faults said per bracket, and a report.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "dome_plot.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/session.hpp"
#include "svg.hpp"

namespace skyshade::cli {
namespace {

using nlohmann::ordered_json;

ordered_json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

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

struct TruthLine {
  std::vector<double> S;
  bool sun_visible = false;
  Eigen::Vector3d sun_dir = Eigen::Vector3d::UnitZ();
  double sun_lux = 0;
};

std::map<std::uint64_t, TruthLine> read_truth(const std::string& path) {
  std::map<std::uint64_t, TruthLine> out;
  std::ifstream in(path);
  if (!in) return out;
  std::string line;
  std::size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty()) continue;
    try {
      const nlohmann::json j = nlohmann::json::parse(line);
      TruthLine t;
      t.S = j.at("S").get<std::vector<double>>();
      t.sun_visible = j.at("sun").at("visible").get<bool>();
      const auto& d = j.at("sun").at("dir_enu");
      t.sun_dir = {d.at(0).get<double>(), d.at(1).get<double>(), d.at(2).get<double>()};
      t.sun_lux = j.at("sun").at("illuminance").get<double>();
      out[j.at("bracket_id").get<std::uint64_t>()] = t;
    } catch (const nlohmann::json::exception& e) {
      throw ParseError(path + ":" + std::to_string(number) + ": " + e.what());
    }
  }
  return out;
}

// Per-bracket time of the two stages (and the states as coloured ticks), as an SVG chart.
void write_timing_svg(const std::string& path, const std::vector<runtime::SessionFrame>& frames) {
  const double W = 720, H = 300, left = 60, right = 20, top = 30, bottom = 40;
  double tmax = 1;
  for (const auto& f : frames) tmax = std::max(tmax, f.ms_sky + f.ms_recombine);
  Svg svg(W, H);
  svg.text(left, 18, "per bracket: S_i + sun (blue), recombination (orange), ms; ticks: state", "font-size:13px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const std::size_t n = std::max<std::size_t>(frames.size(), 2);
  auto x = [&](std::size_t k) { return left + (W - left - right) * static_cast<double>(k) / static_cast<double>(n - 1); };
  auto y = [&](double ms) { return top + (H - top - bottom) * (1 - ms / tmax); };
  std::vector<std::pair<double, double>> sky, total;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    sky.emplace_back(x(k), y(frames[k].ms_sky));
    total.emplace_back(x(k), y(frames[k].ms_sky + frames[k].ms_recombine));
    const char* colour = "#2a2";
    switch (frames[k].state) {
      case runtime::SkyState::Measured: colour = "#2a2"; break;
      case runtime::SkyState::Unchanged: colour = "#88f"; break;
      case runtime::SkyState::Held: colour = "#e90"; break;
      case runtime::SkyState::Stale: colour = "#d22"; break;
      case runtime::SkyState::None: colour = "#555"; break;
    }
    svg.rect(x(k) - 2, H - bottom + 4, 4, 10, std::string("fill:") + colour);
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

}  // namespace

int run_replay(const Argv& argv) {
  const Args args(argv,
                  {"sky-model", "site", "R-enu-cam", "radiometry", "basis", "out", "camera", "stride", "threads",
                   "unchanged", "max-sky-age-s", "truth"},
                  {"json", "quiet"});
  if (args.positionals().size() != 1) throw UsageError("replay: expected one recording directory");
  const std::string dir = args.positionals()[0];
  const std::filesystem::path out = args.required("out");
  const auto t_total = std::chrono::steady_clock::now();

  std::string model_path;
  if (auto m = args.value("sky-model")) {
    model_path = *m;
  } else if (auto site = args.value("site")) {
    model_path = calib::load_site_file(*site).sky_camera_model;
    if (model_path.empty()) throw InvalidArgument(*site + ": the site file names no sky camera model");
  } else {
    throw UsageError("give the sky camera's model: --sky-model FILE or --site SITE.json");
  }
  const calib::CameraModel model = calib::CameraModel::load(model_path);
  // The sky camera's orientation (from `skyshade register`); default: looking straight up.
  const Eigen::Matrix3d R_enu_cam = args.value("R-enu-cam") ? parse_rotation(*args.value("R-enu-cam")) : Eigen::Matrix3d::Identity();
  const std::string radiometry_path = args.value("radiometry").value_or(dir + "/radiometry.json");
  luminance::RadiometricModel radiometry = luminance::RadiometricModel::load(radiometry_path);
  const runtime::BasisStore basis = runtime::BasisStore::open(args.required("basis"));

  capture::ReplayOptions ro;
  ro.camera = args.value("camera").value_or("cam0");
  capture::ReplaySource source(dir, ro);
  runtime::SessionOptions so;
  // --stride N, or auto (the default): the largest of 1, 2, 4 that keeps samples <= 0.6 deg apart.
  so.sky_table.stride_px = args.value("stride").value_or("auto") == "auto"
                               ? -1
                               : static_cast<int>(args.number_or("stride", 1));
  so.measure.threads = static_cast<int>(args.number_or("threads", 1));
  so.sky_unchanged_relative = args.number_or("unchanged", so.sky_unchanged_relative);
  so.max_sky_age_s = args.number_or("max-sky-age-s", so.max_sky_age_s);
  const auto truth = read_truth(args.value("truth").value_or(dir + "/truth.jsonl"));

  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) throw IoError("cannot create '" + out.string() + "': " + ec.message());
  std::ofstream frames_out(out / "frames.jsonl");
  if (!frames_out) throw IoError("cannot write '" + (out / "frames.jsonl").string() + "'");

  std::optional<runtime::SessionEngine> engine;
  std::vector<runtime::SessionFrame> frames;
  std::vector<Eigen::Vector3d> sun_track;
  double worst_S_rms = 0;
  std::size_t compared = 0, expected_size = 0;

  // Brackets: consecutive frames with one bracket_id.
  std::vector<capture::Frame> pending;
  auto flush = [&]() {
    if (pending.empty()) return;
    runtime::SkyBracket b;
    b.t_ns = pending.front().t.wall_ns;
    const std::uint64_t id = pending.front().bracket_id;
    expected_size = std::max(expected_size, pending.size());
    for (std::size_t i = 0; i < pending.size(); ++i) {
      const capture::Frame& f = pending[i];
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
    if (pending.size() < expected_size) {
      b.complete = false;
      b.problem += std::to_string(expected_size - pending.size()) + " exposure(s) missing; ";
    }
    if (!engine) {
      const std::string cfa = cfa_of(pending.front().format);
      if (cfa != "none") {
        radiometry.cfa = cfa;
        so.sky_table.cfa = luminance::cfa_from_string(cfa);
      } else {
        so.sky_table.cfa = luminance::cfa_from_string(radiometry.cfa);
      }
      if (so.sky_table.stride_px < 0) so.sky_table.stride_px = luminance::auto_stride_px(model, so.sky_table.cfa);
      if (!args.flag("quiet")) std::fprintf(stderr, "replay: building the sky table (%s) ...\n", basis.dome_spec().c_str());
      engine.emplace(model, R_enu_cam, radiometry, basis, so);
    }
    runtime::SessionFrame f = engine->process(b);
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
                    {"planes_out_of_view", f.recombine.planes_skipped_view}};
    const auto t = truth.find(id);
    if (t != truth.end() && (f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged)) {
      const luminance::SkyMeasurement& m = engine->measurement();
      const luminance::Dome& dome = engine->table().dome();
      double sum = 0;
      int n = 0;
      for (std::size_t i = 0; i < dome.size() && i < t->second.S.size(); ++i) {
        if (dome.cell(i).dir_enu.z() < std::sin(5 * M_PI / 180) || !(t->second.S[i] > 0)) continue;
        const double rel = m.S[i] / t->second.S[i] - 1;
        sum += rel * rel, ++n;
      }
      ordered_json e;
      e["S_rms"] = n ? std::sqrt(sum / n) : 0.0;
      worst_S_rms = std::max(worst_S_rms, e["S_rms"].get<double>());
      ++compared;
      if (m.sun.visible && t->second.sun_visible) {
        e["sun_direction_deg"] = std::acos(std::clamp(m.sun.dir_enu.dot(t->second.sun_dir), -1.0, 1.0)) * 180 / M_PI;
        e["sun_illuminance"] = m.sun.illuminance_lux / t->second.sun_lux - 1;
      }
      e["sun_found"] = m.sun.visible;
      e["sun_expected"] = t->second.sun_visible;
      j["errors_vs_truth"] = e;
    }
    frames_out << j.dump() << "\n";
    frames_out.flush();
    if (f.sun_visible) sun_track.push_back(f.sun_dir_enu);
    if (!args.flag("quiet"))
      std::fprintf(stderr, "\rreplay: bracket %zu %-9s %6.1f ms", frames.size() + 1, runtime::to_string(f.state),
                   f.ms_sky + f.ms_recombine);
    frames.push_back(std::move(f));
    pending.clear();
  };
  source.start();
  while (true) {
    std::optional<capture::Frame> f;
    try {
      f = source.next(std::chrono::seconds(1));
    } catch (const capture::EndOfStream&) {
      break;
    }
    if (!f) continue;
    if (f->bracket_index < 0) continue;  // not part of a bracket: not sky data for S_i
    if (!pending.empty() && f->bracket_id != pending.front().bracket_id) flush();
    pending.push_back(std::move(*f));
  }
  flush();
  source.stop();
  if (!args.flag("quiet")) std::fprintf(stderr, "\n");
  if (!engine) throw InvalidArgument("recording '" + dir + "' holds no bracketed sky frames");

  // The last good sky's planes, its dome plot with the sun's track, the timing chart, the report.
  std::vector<std::string> written;
  if (engine->has_alpha())
    for (std::size_t j = 0; j < engine->alpha().size(); ++j) {
      const std::string path = (out / (basis.plane(j).plane.name + ".exr")).string();
      write_alpha_exr(path, engine->alpha()[j]);
      written.push_back(path);
    }
  const luminance::Dome& dome = engine->table().dome();
  DomePlot plot;
  plot.title = "S_i of the last measured sky, " + dome.spec();
  plot.values = &engine->measurement().S;
  plot.value_unit = "lux";
  if (!sun_track.empty()) plot.marker_enu = sun_track.back();
  write_dome_svg(dome, (out / "sky.svg").string(), plot);
  write_timing_svg((out / "timing.svg").string(), frames);

  const runtime::SessionSummary& s = engine->summary();
  const capture::ReplayReport& rr = source.report();
  std::ostringstream md;
  md << "# Replay of " << dir << "\n\n"
     << "| brackets | measured | unchanged (recombination skipped) | held | stale | none | refused | time went back |\n"
     << "| --- | --- | --- | --- | --- | --- | --- | --- |\n"
     << "| " << s.brackets << " | " << s.measured << " | " << s.unchanged << " | " << s.held << " | " << s.stale << " | "
     << s.none << " | " << s.refused << " | " << s.time_went_backwards << " |\n\n"
     << "Recording: " << rr.indexed << " frames indexed, " << rr.good << " good, " << rr.damaged << " damaged, "
     << rr.sequence_gaps << " missing by sequence, " << rr.reorders << " reordered.\n\n"
     << "Time: S_i + sun " << s.ms_sky_total << " ms, recombination " << s.ms_recombine_total << " ms in all.\n\n";
  if (compared) md << "Against the recording's truth: worst S_i RMS over " << compared << " brackets " << 100 * worst_S_rms << " %.\n\n";
  md << "![per-bracket time](timing.svg)\n\n![S_i of the last sky and the sun](sky.svg)\n\n## Events\n\n";
  for (const auto& e : rr.events) md << "- " << e.camera << " line " << e.line << ": " << e.what << "\n";
  for (std::size_t k = 0; k < frames.size(); ++k)
    if (!frames[k].note.empty()) md << "- bracket " << k << " (" << runtime::to_string(frames[k].state) << "): " << frames[k].note << "\n";
  {
    std::ofstream r(out / "report.md");
    if (!(r << md.str())) throw IoError("cannot write '" + (out / "report.md").string() + "'");
  }
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_total).count();
  if (args.flag("json")) {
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
    j["worst_S_rms"] = compared ? ordered_json(worst_S_rms) : ordered_json(nullptr);
    j["timings_ms"] = {{"sky_total", s.ms_sky_total}, {"recombine_total", s.ms_recombine_total}, {"wall", wall_s * 1e3}};
    j["written"] = written;
    std::cout << j.dump() << "\n";
  } else {
    std::printf("brackets          %llu: %llu measured, %llu unchanged (skipped), %llu held, %llu stale, %llu none\n",
                static_cast<unsigned long long>(s.brackets), static_cast<unsigned long long>(s.measured),
                static_cast<unsigned long long>(s.unchanged), static_cast<unsigned long long>(s.held),
                static_cast<unsigned long long>(s.stale), static_cast<unsigned long long>(s.none));
    if (compared) std::printf("vs truth          worst S RMS %.3f %% over %zu brackets\n", 100 * worst_S_rms, compared);
    std::printf("wrote             %s (report.md, frames.jsonl, timing.svg, sky.svg, %zu planes)\n", out.string().c_str(),
                written.size());
  }
  return 0;
}

}  // namespace skyshade::cli
