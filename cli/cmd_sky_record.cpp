// skyshade sky record: a simulated sky time-lapse written as a capture recording (the format
// `skyshade capture` writes and `skyshade replay` reads), raw RGGB frames as a sky camera gives
// them, with the exact truth of every bracket beside it. The sun follows SPA over the site.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "sky_timelapse.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::cli {
namespace {

void write_text(const std::string& path, const std::string& text) {
  write_file_replacing(path, text, "sky recording file");
}

}  // namespace

sim::SensorNoise parse_noise(const Args& args) {
  const auto spec = args.value("noise");
  if (spec && args.flag("no-noise")) throw UsageError("give --noise or --no-noise, not both");
  if (args.flag("no-noise")) return sim::SensorNoise::from_spec("none");
  try {
    return sim::SensorNoise::from_spec(spec.value_or("realistic"));
  } catch (const InvalidArgument& e) {
    throw UsageError(std::string("--noise: ") + e.what());
  }
}

SkyTimelapse sky_timelapse_from_args(const Args& args) {
  SkyTimelapse tl{.camera = sim::SimulatedCamera{calib::CameraModel::load(args.required("model"))}};
  sim::SimulatedCamera& camera = tl.camera;
  tl.camera_model_path = args.required("model");
  camera.bayer = true;  // a sky camera's raw mosaic
  camera.bit_depth = 12;
  if (const auto r = args.value("R-enu-cam")) camera.R_enu_cam = parse_rotation(*r);
  tl.site.latitude_deg = args.number("lat");
  tl.site.longitude_deg = args.number("lon");
  tl.site.height_m = args.number_or("height", 0);
  tl.start = calib::parse_iso8601(args.required("time"));
  tl.interval_s = args.number_or("interval-s", 60, Range::positive());
  tl.sun_time_scale = args.number_or("sun-time-scale", 1, Range::between(1e-3, 1e4));
  tl.brackets = args.int_or("brackets", 4, 1, 100000);
  // Repeat a bracket's sky (new noise, same time) every N brackets: an unchanged sky to skip.
  // Left out: never (0 given is refused rather than read as "never").
  tl.repeat_every = args.int_or("repeat-every", 0, 1, 100000);
  tl.cie_types.clear();
  const std::string cie_types = args.value("cie-types").value_or("12");
  for (std::size_t start = 0; start <= cie_types.size();) {
    const std::size_t comma = std::min(cie_types.find(',', start), cie_types.size());
    tl.cie_types.push_back(static_cast<int>(parse_integer(cie_types.substr(start, comma - start), "--cie-types", 1, 15)));
    start = comma + 1;
  }
  for (double us : parse_number_list(args.value("exposures-us").value_or("2,40,800,16000,320000"),
                                     "--exposures-us", Range::positive()))
    tl.exposures_s.push_back(us * 1e-6);
  luminance::RadiometricModel& rm = camera.radiometry;
  rm.black_level_dn = 64;
  rm.saturation_dn = 4095;
  // The sensor (--noise, default realistic): gain and read noise in DN follow from it (2.48 e-/DN,
  // 2.0 DN), written to radiometry.json beside the recording.
  sim::apply_sensor_noise(camera, parse_noise(args));
  rm.scale = args.number_or("scale", 1, Range::positive());  // 1 cd/m^2 per DN/s keeps the disc unclipped at 2 us
  rm.cfa = "RGGB";
  if (const auto s = args.value("seed")) camera.seed = parse_unsigned(*s, "--seed");
  tl.zenith_luminance_cd_m2 = args.number_or("zenith-luminance", 5000, Range::non_negative());
  tl.sun_illuminance_lux = args.number_or("sun-illuminance", 80000, Range::non_negative());
  tl.dome_spec = args.value("dome").value_or("geodesic:8");
  luminance::Dome::from_spec(tl.dome_spec);  // refuse a bad spec before recording
  return tl;
}

const std::vector<std::string>& sky_timelapse_options() {
  static const std::vector<std::string> o{"model", "R-enu-cam", "lat", "lon", "height", "time", "interval-s", "sun-time-scale", "brackets",
                                          "cie-types", "exposures-us", "scale", "zenith-luminance", "sun-illuminance",
                                          "seed", "dome", "repeat-every", "noise"};
  return o;
}

int run_sky_record(const Argv& argv) {
  std::set<std::string> options(sky_timelapse_options().begin(), sky_timelapse_options().end());
  options.insert("out");
  const Args args(argv, options, {"no-noise"});
  args.allow_positionals(0);
  const std::string out_dir = args.required("out");
  const SkyTimelapse tl = sky_timelapse_from_args(args);
  capture::RecorderOptions recorder_options;
  recorder_options.push_wait = std::chrono::seconds(60);  // wait for the writer: lose nothing
  capture::Recorder recorder(out_dir, recorder_options);
  std::string truth_lines;
  sim::record_sky_timelapse(recorder, tl, &truth_lines, print_sky_record_progress);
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
