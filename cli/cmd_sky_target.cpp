// skyshade sky target: what a technician shoots to calibrate the sky camera (docs/LUMINANCE.md
// "Radiometric calibration in the field"), simulated with known truth: flat-field views (an
// integrating sphere, or an overcast sky with a gradient at evenly spaced headings), a
// ColorChecker bracket with its chart file, and a scene with and without an ND filter.
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/sim/calibration_targets.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::cli {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

std::vector<double> list_or(const Args& args, const std::string& name, std::vector<double> fallback, std::size_t n = 0) {
  const auto v = args.value(name);
  if (!v) return fallback;
  std::vector<double> out = parse_number_list(*v, "--" + name);
  if (n && out.size() != n) throw UsageError("--" + name + " takes " + std::to_string(n) + " numbers");
  return out;
}

nlohmann::ordered_json vec(const Vector3d& v) { return {v[0], v[1], v[2]}; }

}  // namespace

int run_sky_target(const Argv& argv) {
  const Args args(argv, {"out", "size", "views", "gradient", "vignetting", "vignetting-r", "vignetting-g", "vignetting-b",
                          "camera-to-rgb", "nd", "nd-colour", "noise", "seed"},
                  {});
  args.allow_positionals(0);
  const std::string out = args.required("out");
  const std::vector<double> size = list_or(args, "size", {640, 480}, 2);
  const int W = static_cast<int>(size[0]), H = static_cast<int>(size[1]);
  if (!(W >= 64 && H >= 64 && W <= 8192 && H <= 8192 && W == size[0] && H == size[1]))
    throw UsageError("--size W,H: integers in [64, 8192]");
  const int views = args.int_or("views", 4, 1, 64);
  const std::vector<double> g = list_or(args, "gradient", {0, 0}, 2);
  const std::vector<double> m = list_or(args, "camera-to-rgb", {1.55, -0.40, -0.15, -0.25, 1.45, -0.20, 0.05, -0.45, 1.40}, 9);
  const std::vector<double> ndc = list_or(args, "nd-colour", {1.04, 1.0, 0.93}, 3);

  sim::SimulatedCamera camera{calib::CameraModel::from_parameters("LENSMODEL_PINHOLE", {0.8 * W, 0.8 * W, (W - 1) / 2.0, (H - 1) / 2.0}, W, H)};
  luminance::RadiometricModel& rm = camera.radiometry;
  rm.black_level_dn = 64;
  rm.saturation_dn = 4095;
  rm.scale = 1;
  if (const auto s = args.value("seed")) camera.seed = parse_unsigned(*s, "--seed");
  sim::apply_sensor_noise(camera, sim::SensorNoise::from_spec(args.value("noise").value_or("realistic")));
  // What the technician starts from: levels and noise (the response calibration's output).
  luminance::RadiometricModel start = rm;
  rm.vignetting.centre_px = {(W - 1) / 2.0, (H - 1) / 2.0};
  rm.vignetting.radius_px = rm.vignetting.centre_px.norm();
  rm.vignetting.coefficients = list_or(args, "vignetting", {-0.35, 0.06});
  // A lens whose falloff differs by colour: each channel's own (all three or none).
  const int given = (args.value("vignetting-r") ? 1 : 0) + (args.value("vignetting-g") ? 1 : 0) + (args.value("vignetting-b") ? 1 : 0);
  if (given != 0 && given != 3) throw UsageError("--vignetting-r, --vignetting-g and --vignetting-b go together (each A1,A2,..)");
  if (given == 3) {
    const char* names[] = {"vignetting-r", "vignetting-g", "vignetting-b"};
    for (int c = 0; c < 3; ++c) rm.vignetting.channel_coefficients[std::size_t(c)] = parse_number_list(*args.value(names[c]), std::string("--") + names[c]);
  }
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) rm.camera_to_rgb(r, k) = m[std::size_t(3 * r + k)];
  rm.validate();
  const double nd = args.number_or("nd", 0.01, Range{0, 1, true});
  const Vector3d nd_colour(ndc[0], ndc[1], ndc[2]);

  namespace fs = std::filesystem;
  fs::create_directories(out);
  start.save(out + "/radiometry.json");
  // Flat field: each view one exposure at ~half scale in the centre, the gradient turned.
  const Vector3d level_rgb = rm.camera_to_rgb * Vector3d(2000, 1800, 1500);
  for (int k = 0; k < views; ++k) {
    sim::SimulatedCamera c = camera;
    c.seed = camera.seed + 1000 + static_cast<std::uint64_t>(k);
    const luminance::ImageF L = sim::flat_field_radiance(W, H, level_rgb, Vector2d(g[0], g[1]), 360.0 * k / views);
    char name[32];
    std::snprintf(name, sizeof name, "/flat/view_%02d", k);
    luminance::write_bracket(out + name, sim::expose_bracket(L, c, {1.0}));
  }
  // The chart: 4 x 6 patches over the middle of the image, lit at white = 2500 cd/m^2 per channel.
  const double patch = std::min(W / 6.0, H / 4.0) * 0.7, gap = patch * 0.15;
  const Vector2d origin((W - 6 * patch - 5 * gap) / 2, (H - 4 * patch - 3 * gap) / 2);
  const std::vector<luminance::ChartPatch> patches = sim::chart_layout(origin, patch, gap);
  const luminance::ImageF chart = sim::chart_radiance(W, H, patches, Vector3d::Constant(2500), Vector3d::Constant(250));
  luminance::write_bracket(out + "/chart", sim::expose_bracket(chart, camera, {0.25, 1.0}));
  const Vector2d far = origin + Vector2d(6 * patch + 5 * gap, 4 * patch + 3 * gap);
  nlohmann::ordered_json cj;
  cj["grid"] = {{"corners_px", {{origin.x(), origin.y()}, {far.x(), origin.y()}, {far.x(), far.y()}, {origin.x(), far.y()}}},
                {"rows", 4},
                {"cols", 6}};
  write_file_replacing(out + "/chart.json", cj.dump(2) + "\n", "chart");
  // ND: the chart scene without the filter, and with it at 1 / nd times the exposures.
  luminance::write_bracket(out + "/nd/without", sim::expose_bracket(chart, camera, {0.25, 1.2}));
  sim::SimulatedCamera filtered = camera;
  filtered.seed = camera.seed + 7;
  filtered.radiometry.nd_transmittance = nd;
  filtered.radiometry.nd_colour = nd_colour;
  luminance::write_bracket(out + "/nd/with", sim::expose_bracket(chart, filtered, {0.25 / nd, 1.2 / nd}));
  nlohmann::ordered_json truth;
  truth["vignetting"] = {{"centre_px", {rm.vignetting.centre_px.x(), rm.vignetting.centre_px.y()}},
                         {"radius_px", rm.vignetting.radius_px},
                         {"coefficients", rm.vignetting.coefficients}};
  if (rm.vignetting.per_channel())
    truth["vignetting"]["channel_coefficients"] = {rm.vignetting.channel_coefficients[0], rm.vignetting.channel_coefficients[1],
                                                   rm.vignetting.channel_coefficients[2]};
  truth["camera_to_rgb"] = {{m[0], m[1], m[2]}, {m[3], m[4], m[5]}, {m[6], m[7], m[8]}};
  truth["nd_transmittance_rgb"] = vec(nd * nd_colour);
  truth["noise"] = sim::SensorNoise::from_spec(args.value("noise").value_or("realistic")).spec();
  write_file_replacing(out + "/truth.json", truth.dump(2) + "\n", "truth");
  std::printf("wrote %s/{radiometry.json (levels only), flat/view_*/, chart/, chart.json, nd/with/, nd/without/, truth.json}\n",
              out.c_str());
  return 0;
}

}  // namespace skyshade::cli
