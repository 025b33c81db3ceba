// skyshade sky simulate: a bracket of a simulated sky through a real mrcal model, with the
// exact truth (S_i per dome cell, the sun, horizontal illuminance) beside it.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <set>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "sky_timelapse.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::cli {
namespace {

using Eigen::Vector3d;
constexpr double kDeg = std::numbers::pi / 180;

nlohmann::ordered_json vec(const Vector3d& v) { return {v.x(), v.y(), v.z()}; }

int parse_int(const std::string& text, const std::string& what, int lo, int hi) {
  return static_cast<int>(parse_integer(text, what, lo, hi));
}

void write_json(const std::string& path, const nlohmann::ordered_json& j) {
  write_file_replacing(path, json_text(j, 1) + "\n", "JSON output");
}

double elevation_deg(const Vector3d& d) { return std::asin(std::clamp(d.z(), -1.0, 1.0)) / kDeg; }
double azimuth_deg(const Vector3d& d) {
  if (std::hypot(d.x(), d.y()) < 1e-12) return 0;
  const double a = std::atan2(d.x(), d.y()) / kDeg;
  return a < 0 ? a + 360 : a;
}

// Progress on stderr, only when it is a terminal-sized job (a line per 10 %).
class Progress {
 public:
  explicit Progress(const char* what) : what_(what) {}
  void operator()(double fraction) {
    const int step = static_cast<int>(fraction * 10);
    if (step > last_) {
      last_ = step;
      std::fprintf(stderr, "\rsky: %s %3d%%", what_, step * 10);
      if (step == 10) std::fprintf(stderr, "\n");
      std::fflush(stderr);
    }
  }

 private:
  const char* what_;
  int last_ = -1;
};

// Camera: default looking straight up (camera x = east, y = north, z = up: the identity).
sim::SimulatedCamera parse_camera(const Args& args, const std::string& model_path) {
  sim::SimulatedCamera camera{calib::CameraModel::load(model_path)};
  if (const auto r = args.value("R-enu-cam")) camera.R_enu_cam = parse_rotation(*r);
  if (const auto b = args.value("bit-depth")) camera.bit_depth = parse_int(*b, "--bit-depth", 8, 16);
  if (const auto s = args.value("seed")) {
    camera.seed = parse_unsigned(*s, "--seed");
  }
  if (const auto s = args.value("supersample")) camera.supersample = parse_int(*s, "--supersample", 1, 64);
  camera.bayer = args.flag("bayer");
  return camera;
}

// The sky scene and where its sun came from (null for --sun-azimuth-deg/--sun-elevation-deg).
struct SceneSetup {
  sim::SkyScene scene;
  nlohmann::ordered_json sun_source;
  double sun_elevation = 0;
  double sun_azimuth = 0;
};

SceneSetup parse_scene(const Args& args) {
  SceneSetup ss;
  sim::SkyScene& scene = ss.scene;
  if (const auto t = args.value("cie-type")) scene.cie_type = parse_int(*t, "--cie-type", 1, 15);
  scene.zenith_luminance_cd_m2 = args.number_or("zenith-luminance", 5000, Range::non_negative());
  scene.sun_illuminance_lux = args.number_or("sun-illuminance", 80000, Range::non_negative());
  if (const auto h = args.value("horizon-deg")) scene.horizon_elevation_deg = parse_number_list(*h, "--horizon-deg");
  const bool by_angles = args.value("sun-azimuth-deg") || args.value("sun-elevation-deg");
  const bool by_time = args.value("time") || args.value("lat") || args.value("lon");
  if (by_angles && by_time)
    throw UsageError("give the sun as --sun-azimuth-deg/--sun-elevation-deg or as --lat/--lon/--time, not both");
  if (by_time) {
    calib::SunOptions o;
    o.latitude_deg = args.number("lat");
    o.longitude_deg = args.number("lon");
    o.height_m = args.number_or("height", 0);
    const calib::CivilTime time = calib::parse_iso8601(args.required("time"));
    const calib::SunPosition sun = calib::sun_position(calib::julian_day_ut(time), o);
    scene.sun_dir_enu = sun.dir_enu;
    ss.sun_source = {{"time", calib::format_iso8601(time)}, {"latitude_deg", o.latitude_deg},
                     {"longitude_deg", o.longitude_deg}, {"height_m", o.height_m}, {"spa_zenith_deg", sun.zenith_deg}};
  } else {
    const double az = args.number_or("sun-azimuth-deg", 135, Range::between(-360, 360));
    const double el = args.number_or("sun-elevation-deg", 45, Range::between(-90, 90));
    scene.sun_dir_enu = calib::enu_from_azimuth_elevation(az, el);
  }
  ss.sun_elevation = elevation_deg(scene.sun_dir_enu);
  ss.sun_azimuth = azimuth_deg(scene.sun_dir_enu);
  // ISO 15469's skies are defined for the sun above the horizon; below it they would be an
  // extrapolation nobody measured.
  if (ss.sun_elevation < 0)
    throw InvalidArgument("the sun is below the horizon (elevation " + format_value(ss.sun_elevation) +
                          " deg); the CIE skies need it above");
  scene.validate();
  return ss;
}

std::vector<double> parse_sky_exposures(const Args& args) {
  std::vector<double> exposures_s;
  const std::vector<double> us = parse_number_list(args.value("exposures-us").value_or("10,100,1000,10000,100000"), "--exposures-us");
  std::set<double> seen;
  for (double t : us) {
    if (!(t > 0)) throw UsageError("--exposures-us: exposures must be > 0, got " + format_value(t));
    if (!seen.insert(t).second) throw UsageError("--exposures-us: duplicate exposure " + format_value(t));
    exposures_s.push_back(t / 1e6);
  }
  if (exposures_s.empty()) throw UsageError("--exposures-us: no exposures");
  return exposures_s;
}

// Radiometry for simulation: a 12-bit machine-vision sensor (black 64, saturation 4095; both
// scaled by 2^(bits - 12) for other depths), the --noise sensor's gain and read noise in DN
// (realistic: 10 000 e- over 4031 DN = 2.48 e-/DN, 5 e- = 2.0 DN read noise), and
// `scale` chosen so that the zenith sits mid-range in the middle exposure:
// L_z t_mid / scale = (saturation - black) / 2. Returns t_mid.
double set_simulation_radiometry(const Args& args, const sim::SkyScene& scene, const std::vector<double>& exposures_s,
                                 sim::SimulatedCamera& camera) {
  luminance::RadiometricModel& rm = camera.radiometry;
  const double depth_scale = std::ldexp(1.0, camera.bit_depth - 12);
  rm.black_level_dn = 64 * depth_scale;
  rm.saturation_dn = std::ldexp(1.0, camera.bit_depth) - 1;
  sim::apply_sensor_noise(camera, parse_noise(args));
  std::vector<double> sorted = exposures_s;
  std::sort(sorted.begin(), sorted.end());
  const double t_mid = sorted[sorted.size() / 2];
  const double scale_luminance = scene.zenith_luminance_cd_m2 > 0 ? scene.zenith_luminance_cd_m2 : 5000;
  rm.scale = scale_luminance * t_mid / ((rm.saturation_dn - rm.black_level_dn) / 2);
  // --scale (cd/m^2 per DN/s) overrides it, e.g. to keep the disc unclipped in the shortest
  // exposure of an ordinary ladder (the disc is ~3e5 x the zenith).
  if (args.value("scale")) {
    rm.scale = args.number("scale", Range::positive());
  }
  return t_mid;
}

void write_radiometry_json(const std::string& out_dir, const sim::SimulatedCamera& camera) {
  const luminance::RadiometricModel& rm = camera.radiometry;
  nlohmann::ordered_json radiometry;
  radiometry["format_version"] = luminance::RadiometricModel::kFormatVersion;
  radiometry["black_level_dn"] = rm.black_level_dn;
  radiometry["saturation_dn"] = rm.saturation_dn;
  radiometry["scale"] = rm.scale;
  radiometry["read_noise_dn"] = rm.read_noise_dn;
  radiometry["gain_e_per_dn"] = rm.gain_e_per_dn;
  radiometry["nd_transmittance"] = rm.nd_transmittance;
  radiometry["cfa"] = camera.bayer ? "RGGB" : "none";
  write_json(out_dir + "/radiometry.json", radiometry);
}

nlohmann::ordered_json scene_json(const SceneSetup& ss) {
  const sim::SkyScene& scene = ss.scene;
  nlohmann::ordered_json sj;
  sj["cie_type"] = scene.cie_type;
  sj["sun_dir_enu"] = vec(scene.sun_dir_enu);
  if (!ss.sun_source.is_null()) sj["sun_from"] = ss.sun_source;
  sj["zenith_luminance_cd_m2"] = scene.zenith_luminance_cd_m2;
  sj["sky_rgb"] = vec(scene.sky_rgb);
  sj["sun_visible"] = scene.sun_visible;
  sj["sun_illuminance_lux"] = scene.sun_illuminance_lux;
  sj["sun_radius_deg"] = scene.sun_radius_deg;
  sj["limb_darkening"] = scene.limb_darkening;
  sj["sun_rgb"] = vec(scene.sun_rgb);
  sj["horizon_elevation_deg"] = scene.horizon_elevation_deg;
  sj["obstruction_rgb_cd_m2"] = vec(scene.obstruction_rgb_cd_m2);
  return sj;
}

nlohmann::ordered_json camera_json(const std::string& model_path, const sim::SimulatedCamera& camera,
                                   const std::vector<double>& exposures_s) {
  nlohmann::ordered_json cj;
  cj["model"] = model_path;
  cj["lensmodel"] = camera.model.lensmodel_name();
  cj["imager"] = {camera.model.width_px(), camera.model.height_px()};
  cj["R_enu_cam"] = nlohmann::ordered_json::array();
  for (int k = 0; k < 9; ++k) cj["R_enu_cam"].push_back(camera.R_enu_cam(k / 3, k % 3));
  cj["exposures_s"] = exposures_s;
  cj["gain"] = camera.gain;
  cj["bit_depth"] = camera.bit_depth;
  cj["shot_noise"] = camera.shot_noise;
  cj["read_noise"] = camera.read_noise;
  cj["dark_current_e_per_s"] = camera.dark_current_e_per_s;
  cj["full_well_e"] = camera.radiometry.gain_e_per_dn * (camera.radiometry.saturation_dn - camera.radiometry.black_level_dn);
  cj["bayer"] = camera.bayer;
  cj["supersample"] = camera.supersample;
  cj["seed"] = camera.seed;
  return cj;
}

// truth.json: S_i per cell, the sun, the horizontal illuminance, the scene and the camera.
nlohmann::ordered_json truth_json(const luminance::Dome& dome, const sim::SkyTruth& truth, const SceneSetup& ss,
                                  nlohmann::ordered_json camera) {
  nlohmann::ordered_json j;
  j["format"] = "skyshade-sky-truth";
  j["format_version"] = 1;
  j["dome"] = dome.spec();
  nlohmann::ordered_json cells = nlohmann::ordered_json::array(), S = nlohmann::ordered_json::array(),
                         S_rgb = nlohmann::ordered_json::array();
  for (std::size_t i = 0; i < dome.size(); ++i) {
    cells.push_back({{"dir_enu", vec(dome.cell(i).dir_enu)}, {"solid_angle_sr", dome.cell(i).solid_angle_sr}});
    S.push_back(truth.S[i]);
    S_rgb.push_back(vec(truth.S_rgb[i]));
  }
  j["cells"] = cells;
  j["S"] = S;
  j["S_rgb"] = S_rgb;
  j["sun"] = {{"dir_enu", vec(truth.sun_dir_enu)},
              {"azimuth_deg", ss.sun_azimuth},
              {"elevation_deg", ss.sun_elevation},
              {"illuminance", truth.sun_illuminance_lux},
              {"visible", truth.sun_visible}};
  j["horizontal_illuminance_lux"] = truth.horizontal_illuminance_lux;
  j["horizontal_illuminance_sky_lux"] = truth.horizontal_illuminance_sky_lux;
  j["convergence"] = {{"max_relative_error_estimate", truth.max_relative_error_estimate}, {"triangles", truth.triangles}};
  j["scene"] = scene_json(ss);
  j["camera"] = std::move(camera);
  return j;
}

// Wall-clock seconds of the two stages.
struct SkyTimes {
  double render_s = 0;
  double truth_s = 0;
};

void print_sky_summary(const std::string& model_path, const std::string& out_dir, const sim::SimulatedCamera& camera,
                       const SceneSetup& ss, double t_mid, const std::vector<luminance::BracketFrame>& frames,
                       const luminance::Dome& dome, const sim::SkyTruth& truth, const SkyTimes& times) {
  const sim::SkyScene& scene = ss.scene;
  const luminance::RadiometricModel& rm = camera.radiometry;
  std::printf("sky               CIE type %d, zenith %g cd/m^2; sun az %.3f el %.3f deg, %g lx normal (%s)\n",
              scene.cie_type, scene.zenith_luminance_cd_m2, ss.sun_azimuth, ss.sun_elevation, truth.sun_illuminance_lux,
              truth.sun_visible ? "visible" : "hidden");
  std::printf("camera            %s, %dx%d, %d-bit%s%s\n", model_path.c_str(), camera.model.width_px(),
              camera.model.height_px(), camera.bit_depth, camera.bayer ? ", RGGB" : "", camera.shot_noise ? "" : ", no noise");
  if (camera.shot_noise)
    std::printf("noise             %.0f e- full well (%.3g e-/DN), read %.3g e- (%.3g DN), dark %.3g e-/s%s\n",
                rm.gain_e_per_dn * (rm.saturation_dn - rm.black_level_dn), rm.gain_e_per_dn,
                rm.read_noise_dn * rm.gain_e_per_dn, rm.read_noise_dn, camera.dark_current_e_per_s,
                camera.dark_black_clamp ? " (mean clamped)" : "");
  std::printf("radiometry        black %g, saturation %g DN, scale %.6g (zenith mid-range at %g us)\n", rm.black_level_dn,
              rm.saturation_dn, rm.scale, t_mid * 1e6);
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const auto& d = frames[k].image.data;
    const std::size_t clipped = static_cast<std::size_t>(std::count(d.begin(), d.end(), static_cast<std::uint16_t>(rm.saturation_dn)));
    std::printf("frame_%zu.png       %10g us, %zu values saturated (%.2f%%)\n", k, frames[k].exposure_s * 1e6, clipped,
                100.0 * static_cast<double>(clipped) / static_cast<double>(d.size()));
  }
  std::printf("truth             %s: %zu cells; horizontal %.6g lx (sky %.6g lx); converged to %.1e\n", dome.spec().c_str(),
              dome.size(), truth.horizontal_illuminance_lux, truth.horizontal_illuminance_sky_lux,
              truth.max_relative_error_estimate);
  std::printf("time              render %.2f s, truth %.2f s\n", times.render_s, times.truth_s);
  std::printf("wrote             %s/{frame_*.png, bracket.csv, radiometry.json, truth.json}\n", out_dir.c_str());
}

}  // namespace

int run_sky(const Argv& argv) {
  if (!argv.empty() && argv[0] == "record") return run_sky_record(Argv(argv.begin() + 1, argv.end()));
  if (!argv.empty() && argv[0] == "target") return run_sky_target(Argv(argv.begin() + 1, argv.end()));
  const Args args(argv,
                  {"model", "R-enu-cam", "cie-type", "sun-azimuth-deg", "sun-elevation-deg", "lat", "lon", "height",
                   "time", "zenith-luminance", "sun-illuminance", "exposures-us", "bit-depth", "seed", "dome", "scale",
                   "horizon-deg", "supersample", "noise", "out"},
                  {"no-noise", "bayer"});
  if (args.positionals().empty()) throw UsageError("sky: missing the action (simulate, record, target)");
  if (args.positionals()[0] != "simulate") throw UsageError("sky: unknown action '" + args.positionals()[0] + "'");
  if (args.positionals().size() > 1) throw UsageError("unexpected argument '" + args.positionals()[1] + "'");
  const std::string model_path = args.required("model");
  const std::string out_dir = args.required("out");

  sim::SimulatedCamera camera = parse_camera(args, model_path);
  const SceneSetup ss = parse_scene(args);
  const std::vector<double> exposures_s = parse_sky_exposures(args);
  const double t_mid = set_simulation_radiometry(args, ss.scene, exposures_s, camera);
  const luminance::Dome dome = luminance::Dome::from_spec(args.value("dome").value_or("geodesic:8"));

  const auto t0 = std::chrono::steady_clock::now();
  Progress progress("rendering");
  const std::vector<luminance::BracketFrame> frames =
      sim::render_bracket(ss.scene, camera, exposures_s, [&](double f) { progress(f); });
  const auto t1 = std::chrono::steady_clock::now();
  const sim::SkyTruth truth = sim::sky_truth(ss.scene, dome);
  const auto t2 = std::chrono::steady_clock::now();

  std::filesystem::create_directories(out_dir);
  luminance::write_bracket(out_dir, frames);
  write_radiometry_json(out_dir, camera);
  write_json(out_dir + "/truth.json", truth_json(dome, truth, ss, camera_json(model_path, camera, exposures_s)));

  const auto seconds = [](auto a, auto b) { return std::chrono::duration<double>(b - a).count(); };
  print_sky_summary(model_path, out_dir, camera, ss, t_mid, frames, dome, truth, {seconds(t0, t1), seconds(t1, t2)});
  return 0;
}

}  // namespace skyshade::cli
