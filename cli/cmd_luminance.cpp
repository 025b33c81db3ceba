// skyshade luminance: a sky bracket -> S_i per dome cell, the sun as its own light, SH9.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <optional>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/base/read_file.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "dome_plot.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiance_skyvec.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sky.hpp"
#include "skyshade/luminance/sky_cells.hpp"

namespace skyshade::cli {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

nlohmann::ordered_json vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// Without --radiometry and --saturation the saturation is the 16-bit maximum. Right for a sensor
// that clips at 65535; for one that clips lower (12-bit data: 4095) its clipped pixels are merged
// as measurements without a word: a clipped sun reads ~1,000 lux instead of its ~80,000 estimate.
// Legal (16-bit sensors have black levels too), so a warning, not a refusal; and a second one when
// the frames show it: no value reaches the saturation cut, and many pixels sit at the largest.
std::vector<std::string> saturation_warnings(const Args& args, const luminance::RadiometricModel& radiometry,
                                             const std::vector<luminance::BracketFrame>& frames,
                                             const luminance::MergeOptions& merge) {
  std::vector<std::string> out;
  if (args.value("radiometry") || args.value("saturation")) return out;
  if (args.value("black-level"))
    out.push_back("--black-level without --saturation: the saturation is taken as " +
                  format_value(radiometry.saturation_dn) +
                  " DN (the 16-bit maximum); give --saturation unless the frames really clip there");
  std::uint16_t top = 0;
  for (const auto& f : frames)
    for (const std::uint16_t v : f.image.data) top = std::max(top, v);
  std::size_t at_top = 0, pixels = 0;
  std::string where;
  for (const auto& f : frames) {
    const auto n = static_cast<std::size_t>(std::count(f.image.data.begin(), f.image.data.end(), top));
    if (n > at_top) at_top = n, pixels = f.image.data.size(), where = f.path;
  }
  const double cut = radiometry.saturation_dn - merge.saturation_margin * (radiometry.saturation_dn - radiometry.black_level_dn);
  if (top < cut && at_top >= std::max<std::size_t>(16, pixels / 10000))
    out.push_back("no value reaches the saturation cut (" + std::to_string(static_cast<long>(std::floor(cut))) +
                  " DN): the largest is " + std::to_string(top) + " DN, held by " + std::to_string(at_top) +
                  " pixel values of '" + where +
                  "'; if the sensor clips there, clipped pixels are merged as measurements (the sun and S_i too "
                  "low): give --saturation " + std::to_string(top) + " or --radiometry");
  return out;
}

luminance::RadiometricModel parse_radiometry(const Args& args) {
  luminance::RadiometricModel radiometry;
  if (auto file = args.value("radiometry")) {
    if (args.value("black-level") || args.value("saturation"))
      throw UsageError("give --radiometry FILE or --black-level/--saturation, not both");
    radiometry = luminance::RadiometricModel::load(*file);
  } else {
    radiometry.black_level_dn = args.number_or("black-level", 0);
    radiometry.saturation_dn = args.number_or("saturation", 65535);
    radiometry.validate();
  }
  return radiometry;
}

void check_bracket_size(const std::vector<luminance::BracketFrame>& frames, const calib::CameraModel& model) {
  if (frames[0].image.width != model.width_px() || frames[0].image.height != model.height_px())
    throw InvalidArgument("bracket frames are " + std::to_string(frames[0].image.width) + "x" +
                          std::to_string(frames[0].image.height) + " but the camera model's imager is " +
                          std::to_string(model.width_px()) + "x" + std::to_string(model.height_px()));
}

luminance::SkyTableOptions parse_table_options(const Args& args, const calib::CameraModel& model,
                                               const luminance::RadiometricModel& radiometry) {
  luminance::SkyTableOptions options;
  // The colour filter array: --cfa, else the radiometric model's (a mosaic read as mono would
  // mix the channels without a word).
  options.cfa = luminance::cfa_from_string(args.value("cfa").value_or(radiometry.cfa));
  // --stride N, or auto (the default): the largest of 1, 2, 4 that keeps samples <= 0.6 deg apart.
  const std::string stride = args.value("stride").value_or("auto");
  options.stride_px = stride == "auto" ? luminance::auto_stride_px(model, options.cfa)
                                       : static_cast<int>(parse_integer(stride, "--stride (auto or)", 1, 64));
  // --sampling blocks (the default: each sample is its whole block's mean, every pixel's light)
  // or points (one pixel per block, the old, faster-to-merge and noisier way).
  options.sampling = luminance::sampling_from_string(args.value("sampling").value_or("blocks"));
  options.min_elevation_deg = args.number_or("min-elevation-deg", 0, Range::between(-90, 90));
  if (auto skyline = args.value("skyline-deg")) options.horizon_elevation_deg = parse_number_list(*skyline, "--skyline-deg");
  return options;
}

// The sun's direction by SPA at the frame's time, where the place and time are given: the
// check that the camera's orientation (R_enu_cam) and the detection agree. Null without them;
// spa_angle_deg is set when the measured sun is visible.
nlohmann::ordered_json spa_sun_json(const Args& args, const luminance::SkyMeasurement& m,
                                    std::optional<double>& spa_angle_deg) {
  if (!(args.value("time") || args.value("lat") || args.value("lon"))) return nullptr;
  calib::SunOptions o;
  o.latitude_deg = args.number("lat");
  o.longitude_deg = args.number("lon");
  o.height_m = args.number_or("height", 0);
  const calib::CivilTime when = calib::parse_iso8601(args.required("time"));
  const calib::SunPosition spa = calib::sun_position(calib::julian_day_ut(when), o);
  nlohmann::ordered_json s = {{"dir_enu", vec(spa.dir_enu)},
                              {"azimuth_deg", spa.azimuth_deg},
                              {"elevation_deg", spa.elevation_deg},
                              {"time", calib::format_iso8601(when)}};
  if (m.sun.visible) {
    spa_angle_deg = std::acos(std::clamp(spa.dir_enu.dot(m.sun.dir_enu), -1.0, 1.0)) * 180 / M_PI;
    s["angle_to_measured_deg"] = *spa_angle_deg;
  } else {
    s["angle_to_measured_deg"] = nullptr;
  }
  return s;
}

// Errors against a simulator's truth.json (skyshade sky simulate): cells above 5 deg. Prints
// them too.
nlohmann::ordered_json errors_vs_truth(const std::string& truth_path, const luminance::Dome& dome,
                                       const luminance::SkyMeasurement& m) {
  const std::string text = read_regular_file(truth_path, 256u << 20, "truth file");
  nlohmann::json truth;
  try {
    truth = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(truth_path + ": " + e.what());
  }
  if (truth.value("dome", std::string()) != dome.spec() || truth["S"].size() != dome.size())
    throw InvalidArgument(truth_path + ": truth is for dome " + truth.value("dome", std::string("?")) +
                          ", not " + dome.spec());
  double sum_sq = 0, worst = 0;
  int n = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * M_PI / 180)) continue;
    const double rel = m.S[i] / truth["S"][i].get<double>() - 1;
    sum_sq += rel * rel, worst = std::max(worst, std::abs(rel)), ++n;
  }
  nlohmann::ordered_json errors;
  errors["S_rms"] = std::sqrt(sum_sq / std::max(n, 1));
  errors["S_worst"] = worst;
  const auto& ts = truth["sun"];
  if (m.sun.visible && ts.value("visible", false)) {
    const Eigen::Vector3d d(ts["dir_enu"][0].get<double>(), ts["dir_enu"][1].get<double>(), ts["dir_enu"][2].get<double>());
    errors["sun_direction_deg"] = std::acos(std::clamp(d.normalized().dot(m.sun.dir_enu), -1.0, 1.0)) * 180 / M_PI;
    errors["sun_illuminance"] = m.sun.illuminance_lux / ts["illuminance"].get<double>() - 1;
  }
  errors["horizontal_illuminance"] = m.horizontal_illuminance_lux / truth["horizontal_illuminance_lux"].get<double>() - 1;
  std::printf("vs truth          S rms %.3f %%, worst %.3f %% (cells above 5 deg); horizontal %+.3f %%\n",
              100 * errors["S_rms"].get<double>(), 100 * worst, 100 * errors["horizontal_illuminance"].get<double>());
  if (errors.contains("sun_direction_deg"))
    std::printf("                  sun %.4f deg off, illuminance %+.2f %%\n", errors["sun_direction_deg"].get<double>(),
                100 * errors["sun_illuminance"].get<double>());
  return errors;
}

// Milliseconds of each stage.
struct LuminanceTimes {
  double read_ms = 0;
  double table_ms = 0;
  double measure_ms = 0;
};

void print_luminance_summary(const luminance::Dome& dome, const luminance::SkyTable& table,
                             const luminance::SkyMeasurement& m, const nlohmann::ordered_json& j,
                             const std::optional<double>& spa_angle_deg, const LuminanceTimes& times,
                             const std::vector<std::string>& written) {
  std::printf("cells             %zu (%s), sky seen %.1f %% of the dome\n", dome.size(), dome.spec().c_str(),
              100.0 * [&] { double s = 0; for (double c : table.seen_solid_angle_sr()) s += c; return s / (2 * M_PI); }());
  if (m.sun.visible) {
    std::printf("sun               az %.3f el %.3f deg, %.0f lux%s%s\n",
                std::fmod(std::atan2(m.sun.dir_enu.x(), m.sun.dir_enu.y()) * 180 / M_PI + 360, 360.0),
                std::asin(m.sun.dir_enu.z()) * 180 / M_PI, m.sun.illuminance_lux, m.sun.clipped ? " (clipped" : "",
                m.sun.clipped ? (m.sun.estimated ? ", estimated)" : ")") : "");
  } else {
    std::printf("sun               not visible\n");
  }
  if (j.contains("sun")) {
    std::printf("sun by SPA        az %.3f el %.3f deg%s", j["sun"]["spa"]["azimuth_deg"].get<double>(),
                j["sun"]["spa"]["elevation_deg"].get<double>(), spa_angle_deg ? "" : "\n");
    if (spa_angle_deg) std::printf(", %.3f deg from the measured sun\n", *spa_angle_deg);
  }
  std::printf("horizontal        %.1f lux (sky %.1f)\n", m.horizontal_illuminance_lux, m.horizontal_illuminance_sky_lux);
  std::printf("time              per frame %.1f ms (merge+reduce %.1f, sun %.1f); table %.0f ms once per pose\n",
              times.measure_ms, m.reduce_ms, m.sun_ms, times.table_ms);
  for (const auto& path : written) std::printf("wrote             %s\n", path.c_str());
}

// --radiance-skyvec and its companions: the options, checked before the table is built.
std::optional<luminance::RadianceSkyvecOptions> parse_radiance_options(const Args& args, const luminance::Dome& dome) {
  const bool any = args.value("radiance-sun") || args.flag("radiance-sun-in-patches") ||
                   args.value("ground-reflectance") || args.value("ground-radiance");
  if (!args.value("radiance-skyvec")) {
    if (any) throw UsageError("--radiance-sun, --radiance-sun-in-patches, --ground-reflectance and --ground-radiance go with --radiance-skyvec");
    return std::nullopt;
  }
  // The patches are Radiance's own cells, measured with exact footprints; a geodesic dome's cells
  // straddle them, and resampling would blur what the table measured exactly.
  if (dome.kind() != luminance::DomeKind::kRadiance)
    throw UsageError("--radiance-skyvec needs --dome tregenza or reinhart:MF (Radiance's patches), not " + dome.spec());
  luminance::RadianceSkyvecOptions o;
  if (args.flag("radiance-sun-in-patches")) {
    if (args.value("radiance-sun")) throw UsageError("--radiance-sun writes the sun apart; --radiance-sun-in-patches puts it in the patches: give one");
    o.sun = luminance::RadianceSunMode::kInPatches;
  }
  o.ground_reflectance = args.number_or("ground-reflectance", o.ground_reflectance);
  if (auto g = args.value("ground-radiance")) {
    if (args.value("ground-reflectance")) throw UsageError("give --ground-reflectance or --ground-radiance, not both");
    const std::vector<double> v = parse_number_list(*g, "--ground-radiance");
    if (v.size() != 3) throw UsageError("--ground-radiance takes R,G,B (cd/m^2, Rec. 709), got " + std::to_string(v.size()) + " numbers");
    o.ground_radiance_rgb = Eigen::Vector3d(v[0], v[1], v[2]);
  }
  o.provenance = "skyshade luminance";
  o.validate();
  return o;
}

}  // namespace

int run_luminance(const Argv& argv) {
  const Args args(argv,
                  {"model", "R-enu-cam", "bracket", "radiometry", "black-level", "saturation", "dome", "json",
                   "stride", "min-elevation-deg", "skyline-deg", "svg", "truth", "threads", "lat", "lon", "height",
                   "time", "cfa", "radiance-skyvec", "radiance-sun", "ground-reflectance", "ground-radiance", "sampling"},
                  {"quiet", "radiance-sun-in-patches", "footprint-means"});
  args.allow_positionals(0);
  const auto t_total = std::chrono::steady_clock::now();
  const calib::CameraModel model = calib::CameraModel::load(args.required("model"));
  const Eigen::Matrix3d R_enu_cam = parse_rotation(args.required("R-enu-cam"));
  const luminance::Dome dome = luminance::Dome::from_spec(args.required("dome"));
  const std::optional<std::string> out_path = args.value("json");
  if (!out_path && !args.value("radiance-skyvec")) throw UsageError("missing --json OUT.json (or --radiance-skyvec OUT)");
  const std::optional<luminance::RadianceSkyvecOptions> radiance = parse_radiance_options(args, dome);
  const luminance::RadiometricModel radiometry = parse_radiometry(args);

  // Every option checked before the bracket is read and the table built (seconds at 2048 px).
  const luminance::SkyTableOptions options = parse_table_options(args, model, radiometry);
  luminance::BracketMeasureOptions measure_options;
  measure_options.threads = args.threads_or("threads", 1);
  // --footprint-means (with --sampling points): each point sample averages its footprint before
  // the merge (issue 25's first try, kept for comparison; docs/LUMINANCE.md).
  measure_options.block_sums = args.flag("footprint-means");
  if (measure_options.block_sums && options.sampling != luminance::Sampling::Points)
    throw UsageError("--footprint-means applies to --sampling points (block sampling already uses every pixel)");

  LuminanceTimes times;
  auto t = std::chrono::steady_clock::now();
  const std::vector<luminance::BracketFrame> frames = luminance::read_bracket_csv(args.required("bracket"));
  times.read_ms = ms_since(t);
  check_bracket_size(frames, model);

  if (!args.flag("quiet")) std::fprintf(stderr, "luminance: building the pixel->cell table for %s ...\n", dome.spec().c_str());
  t = std::chrono::steady_clock::now();
  const luminance::SkyTable table = luminance::SkyTable::build(model, R_enu_cam, dome, options);
  times.table_ms = ms_since(t);
  t = std::chrono::steady_clock::now();
  const luminance::SkyMeasurement m = luminance::measure_sky_bracket(table, frames, radiometry, measure_options);
  times.measure_ms = ms_since(t);
  // Legal but suspicious: on stderr (also with --quiet) and in the JSON's "warnings".
  std::vector<std::string> warnings = saturation_warnings(args, radiometry, frames, measure_options.merge);
  warnings.insert(warnings.end(), m.warnings.begin(), m.warnings.end());
  for (const auto& w : warnings) std::fprintf(stderr, "luminance: warning: %s\n", w.c_str());

  // The sky as luminance's value, written by its writer; the members below are informational
  // extras the format does not define (format_sky_json merges them in after its own).
  const luminance::Sky sky = luminance::sky_of(m, dome);
  nlohmann::ordered_json j = nlohmann::ordered_json::object();
  std::optional<double> spa_angle_deg;
  if (nlohmann::ordered_json spa = spa_sun_json(args, m, spa_angle_deg); !spa.is_null()) j["sun"]["spa"] = std::move(spa);
  j["warnings"] = warnings;
  j["sky_samples"] = {{"merged", m.samples}, {"clipped", m.samples_clipped}};
  j["bracket"] = {{"frames", frames.size()}, {"shortest_s", frames.front().exposure_s}, {"longest_s", frames.back().exposure_s}};
  j["table"] = {{"samples", table.stats().samples},
                {"boundary_samples", table.stats().boundary_samples},
                {"stride_px", options.stride_px},
                {"sampling", luminance::to_string(options.sampling)},
                {"footprint_means", measure_options.block_sums}};
  // Per frame: merge_and_reduce (the fused pass over the sample pixels) + sun (window merge,
  // detection, fill). The table is built once per camera pose.
  j["timings_ms"] = {{"read", times.read_ms},     {"table", times.table_ms}, {"merge_and_reduce", m.reduce_ms},
                     {"sun", m.sun_ms},            {"per_frame", times.measure_ms}, {"total", ms_since(t_total)}};
  if (auto truth_path = args.value("truth")) j["errors_vs_truth"] = errors_vs_truth(*truth_path, dome, m);
  std::vector<std::string> written;
  if (out_path) {
    luminance::write_sky_json(*out_path, sky, json_text(j));  // json_text: file names may not be UTF-8
    written.push_back(*out_path);
  }
  if (radiance) {
    luminance::write_radiance_skyvec(*args.value("radiance-skyvec"), sky, *radiance);
    written.push_back(*args.value("radiance-skyvec"));
    if (auto sun_path = args.value("radiance-sun")) {
      if (!sky.sun.visible) throw InvalidArgument("--radiance-sun: no sun was measured in this sky (the sky vector says SKYSHADE_SUN=none)");
      write_file_replacing(*sun_path, luminance::format_radiance_sun(sky, *radiance), "Radiance sun");
      written.push_back(*sun_path);
    }
  }
  if (auto svg = args.value("svg")) {
    DomePlot plot;
    plot.title = "S_i per cell (sun excluded), " + dome.spec();
    plot.values = &m.S;
    plot.value_unit = "lux";
    if (m.sun.visible) plot.marker_enu = m.sun.dir_enu;
    write_dome_svg(dome, *svg, plot);
  }
  print_luminance_summary(dome, table, m, j, spa_angle_deg, times, written);
  return 0;
}

}  // namespace skyshade::cli
