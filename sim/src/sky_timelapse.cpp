// The simulated sky time-lapse as a capture recording (sim/include/skyshade/sim/sky_timelapse.hpp).
#include "skyshade/sim/sky_timelapse.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>

#include "skyshade/calib/sun.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"

namespace skyshade::sim {
namespace {

nlohmann::ordered_json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

}  // namespace

std::vector<TimelapseBracket> record_sky_timelapse(capture::Recorder& recorder, const SkyTimelapse& tl,
                                                   std::string* truth_jsonl, const std::function<void(int, int)>& progress) {
  SimulatedCamera camera = tl.camera;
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
    const double t_s = sky_index * tl.interval_s * tl.sun_time_scale;
    const calib::SunPosition sun = calib::sun_position(jd0 + t_s / 86400.0, tl.site);
    SkyScene scene;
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
    const std::vector<luminance::BracketFrame> frames = render_bracket(scene, camera, tl.exposures_s);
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
    const SkyTruth truth = sky_truth(scene, dome);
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
    if (truth_jsonl) *truth_jsonl += line.dump() + "\n";
    out.push_back({scene, t0_wall_ns + bracket_t_ns, offset_ns});
    if (progress) progress(k + 1, brackets);
  }
  return out;
}


}  // namespace skyshade::sim
