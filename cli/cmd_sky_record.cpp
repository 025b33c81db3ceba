// skyshade sky record: a simulated sky time-lapse written as a capture recording (the format
// `skyshade capture` writes and `skyshade replay` reads), raw RGGB frames as a sky camera gives
// them, with the exact truth of every bracket beside it. The sun follows SPA over the site.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "sky_timelapse.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/sky_simulator.hpp"

namespace skyshade::cli {
namespace {

nlohmann::ordered_json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  if (!out) throw IoError("cannot write '" + path + "'");
  out << text;
  if (!out) throw IoError("error writing '" + path + "'");
}

}  // namespace

std::vector<TimelapseBracket> record_sky_timelapse(capture::Recorder& recorder, const SkyTimelapse& tl,
                                                   std::string* truth_jsonl) {
  luminance::SimulatedCamera camera = tl.camera;
  const luminance::Dome dome = luminance::Dome::from_spec(tl.dome_spec);
  capture::SourceInfo info;
  info.camera_id = "sim:sky";
  info.vendor = "skyshade";
  info.model = "sky simulator";
  info.serial = std::to_string(camera.seed);
  info.kind = "simulated";
  std::string exposure_list;
  for (double t : tl.exposures_s) exposure_list += (exposure_list.empty() ? "" : ",") + format_value(t);
  const int cam = recorder.add_camera(info, {{"pixel_format", "BayerRG16"},
                                            {"bits_per_sample", "12"},
                                            {"role", "sky"},
                                            {"exposures_s", exposure_list},
                                            {"camera_model", tl.camera_model_path}});
  const double jd0 = calib::julian_day_ut(tl.start);
  const std::int64_t t0_wall_ns = static_cast<std::int64_t>(std::llround((jd0 - 2440587.5) * 86400.0 * 1e9));
  std::vector<TimelapseBracket> out;
  std::uint64_t sequence = 0;
  const int brackets = tl.brackets;
  for (int k = 0; k < brackets; ++k) {
    const int sky_index = (tl.repeat_every > 0 && k % tl.repeat_every == tl.repeat_every - 1) ? k - 1 : k;
    const double t_s = sky_index * tl.interval_s;
    const calib::SunPosition sun = calib::sun_position(jd0 + t_s / 86400.0, tl.site);
    luminance::SkyScene scene;
    scene.cie_type = tl.cie_types[std::min(tl.cie_types.size() - 1, static_cast<std::size_t>(sky_index) * tl.cie_types.size() /
                                                                        static_cast<std::size_t>(brackets))];
    scene.sun_dir_enu = sun.dir_enu;
    scene.sun_visible = scene.cie_type >= 7 && sun.elevation_deg > 0;  // overcast types: no disc
    scene.zenith_luminance_cd_m2 = tl.zenith_luminance_cd_m2;
    scene.sun_illuminance_lux = tl.sun_illuminance_lux;
    if (sun.elevation_deg < 0)
      throw InvalidArgument("the sun is below the horizon at bracket " + std::to_string(k) + " (elevation " +
                            format_value(sun.elevation_deg) + " deg)");
    camera.seed += 1;  // new noise every bracket
    const std::vector<luminance::BracketFrame> frames = luminance::render_bracket(scene, camera, tl.exposures_s);
    const std::int64_t bracket_t_ns = static_cast<std::int64_t>(std::llround(k * tl.interval_s * 1e9));
    std::int64_t offset_ns = 0;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      capture::Frame f;
      f.camera_id = info.camera_id;
      f.sequence = sequence++;
      f.format = capture::PixelFormat::BayerRG16;
      f.width = frames[i].image.width;
      f.height = frames[i].image.height;
      f.bits_per_sample = 12;
      f.data.resize(frames[i].image.data.size() * 2);
      for (std::size_t p = 0; p < frames[i].image.data.size(); ++p) {
        f.data[2 * p] = static_cast<std::uint8_t>(frames[i].image.data[p] & 0xff);
        f.data[2 * p + 1] = static_cast<std::uint8_t>(frames[i].image.data[p] >> 8);
      }
      f.exposure_requested_s = f.exposure_readback_s = tl.exposures_s[i];
      f.bracket_index = static_cast<int>(i);
      f.bracket_id = static_cast<std::uint64_t>(k);
      f.t.host_monotonic_ns = bracket_t_ns + offset_ns;
      f.t.wall_ns = t0_wall_ns + bracket_t_ns + offset_ns;
      f.t.device_ns = f.t.host_monotonic_ns;
      offset_ns += static_cast<std::int64_t>(std::llround(tl.exposures_s[i] * 1e9)) + 20'000'000;  // + 20 ms readout
      if (recorder.push(cam, std::move(f)) != capture::PushResult::Queued) {
        // The queue is bounded: wait for the writer rather than lose a simulated frame.
        throw IoError("recorder dropped a frame of bracket " + std::to_string(k) + ": " + recorder.stats().stop_reason);
      }
    }
    const luminance::SkyTruth truth = luminance::sky_truth(scene, dome);
    nlohmann::ordered_json line;
    line["bracket_id"] = k;
    line["wall_ns"] = t0_wall_ns + bracket_t_ns;
    line["cie_type"] = scene.cie_type;
    line["dome"] = dome.spec();
    line["S"] = truth.S;
    line["sun"] = {{"visible", truth.sun_visible}, {"dir_enu", vec3(truth.sun_dir_enu)},
                   {"illuminance", truth.sun_illuminance_lux}, {"azimuth_deg", sun.azimuth_deg},
                   {"elevation_deg", sun.elevation_deg}};
    line["horizontal_illuminance_lux"] = truth.horizontal_illuminance_lux;
    if (truth_jsonl) *truth_jsonl += json_text(line) + "\n";
    out.push_back({scene, t0_wall_ns + bracket_t_ns, offset_ns});
    std::fprintf(stderr, "\rsky record: bracket %d/%d", k + 1, brackets);
  }
  std::fprintf(stderr, "\n");
  return out;
}

SkyTimelapse sky_timelapse_from_args(const Args& args) {
  SkyTimelapse tl{luminance::SimulatedCamera{calib::CameraModel::load(args.required("model"))}, {}, {}, {}, 60, 4, 0, {12}, {}, 5000, 80000, "geodesic:8"};
  luminance::SimulatedCamera& camera = tl.camera;
  tl.camera_model_path = args.required("model");
  camera.bayer = true;  // a sky camera's raw mosaic
  camera.bit_depth = 12;
  camera.shot_noise = camera.read_noise = !args.flag("no-noise");
  if (const auto r = args.value("R-enu-cam")) camera.R_enu_cam = parse_rotation(*r);
  tl.site.latitude_deg = args.number("lat");
  tl.site.longitude_deg = args.number("lon");
  tl.site.height_m = args.number_or("height", 0);
  tl.start = calib::parse_iso8601(args.required("time"));
  tl.interval_s = args.number_or("interval-s", 60);
  const double brackets_d = args.number_or("brackets", 4);
  if (!(tl.interval_s > 0)) throw UsageError("--interval-s must be > 0");
  if (!(brackets_d >= 1 && brackets_d <= 100000 && brackets_d == std::floor(brackets_d)))
    throw UsageError("--brackets must be an integer in [1, 100000]");
  tl.brackets = static_cast<int>(brackets_d);
  // Repeat a bracket's sky (new noise, same time) every N brackets: an unchanged sky to skip.
  tl.repeat_every = static_cast<int>(args.number_or("repeat-every", 0));
  tl.cie_types.clear();
  for (double t : parse_number_list(args.value("cie-types").value_or("12"), "--cie-types")) {
    if (t != std::floor(t) || t < 1 || t > 15) throw UsageError("--cie-types: CIE types are 1..15");
    tl.cie_types.push_back(static_cast<int>(t));
  }
  for (double us : parse_number_list(args.value("exposures-us").value_or("2,40,800,16000,320000"), "--exposures-us")) {
    if (!(us > 0)) throw UsageError("--exposures-us: exposures must be > 0");
    tl.exposures_s.push_back(us * 1e-6);
  }
  luminance::RadiometricModel& rm = camera.radiometry;
  rm.black_level_dn = 64;
  rm.saturation_dn = 4095;
  rm.read_noise_dn = 2;
  rm.gain_e_per_dn = 2.5;
  rm.scale = args.number_or("scale", 1);  // 1 cd/m^2 per DN/s keeps the disc unclipped at 2 us
  rm.cfa = "RGGB";
  if (!(rm.scale > 0)) throw UsageError("--scale must be > 0");
  if (const auto s = args.value("seed")) camera.seed = static_cast<std::uint64_t>(parse_number(*s, "--seed"));
  tl.zenith_luminance_cd_m2 = args.number_or("zenith-luminance", 5000);
  tl.sun_illuminance_lux = args.number_or("sun-illuminance", 80000);
  tl.dome_spec = args.value("dome").value_or("geodesic:8");
  luminance::Dome::from_spec(tl.dome_spec);  // refuse a bad spec before recording
  return tl;
}

const std::vector<std::string>& sky_timelapse_options() {
  static const std::vector<std::string> o{"model", "R-enu-cam", "lat", "lon", "height", "time", "interval-s", "brackets",
                                          "cie-types", "exposures-us", "scale", "zenith-luminance", "sun-illuminance",
                                          "seed", "dome", "repeat-every"};
  return o;
}

int run_sky_record(const Argv& argv) {
  std::set<std::string> options(sky_timelapse_options().begin(), sky_timelapse_options().end());
  options.insert("out");
  const Args args(argv, options, {"no-noise"});
  const std::string out_dir = args.required("out");
  const SkyTimelapse tl = sky_timelapse_from_args(args);
  capture::RecorderOptions recorder_options;
  recorder_options.push_wait = std::chrono::seconds(60);  // wait for the writer: lose nothing
  capture::Recorder recorder(out_dir, recorder_options);
  std::string truth_lines;
  record_sky_timelapse(recorder, tl, &truth_lines);
  const capture::RecorderStats stats = recorder.close();
  if (stats.stopped) throw IoError("recording stopped early: " + stats.stop_reason);
  tl.camera.radiometry.save(out_dir + "/radiometry.json");
  write_text(out_dir + "/truth.jsonl", truth_lines);
  std::printf("recorded          %d brackets x %zu exposures (%llu frames, %.1f MB) to %s\n", tl.brackets,
              tl.exposures_s.size(), static_cast<unsigned long long>(stats.frames_written),
              static_cast<double>(stats.bytes_written) / 1e6, out_dir.c_str());
  std::printf("beside it         radiometry.json, truth.jsonl (exact S per bracket, %s)\n", tl.dome_spec.c_str());
  return 0;
}

}  // namespace skyshade::cli
