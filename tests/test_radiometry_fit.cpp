// The field calibration fits (luminance/radiometry_fit.hpp) against the simulator's known truth:
// flat fields, a ColorChecker, an ND filter, a luxmeter under a clear and an overcast sky.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <string>

#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry_fit.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/sim/calibration_targets.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::luminance {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;
constexpr double kDeg = M_PI / 180;

// A 12-bit camera through the realistic sensor noise (10 000 e-, 5 e- read, 20 e-/s dark).
sim::SimulatedCamera bench_camera(int w, int h, std::uint64_t seed = 1) {
  sim::SimulatedCamera camera{calib::CameraModel::from_parameters("LENSMODEL_PINHOLE", {0.8 * w, 0.8 * w, (w - 1) / 2.0, (h - 1) / 2.0}, w, h)};
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  camera.radiometry.scale = 1;
  camera.seed = seed;
  sim::apply_sensor_noise(camera, sim::SensorNoise::from_spec("realistic"));
  return camera;
}

// The fitting side's model: the camera's levels and noise, nothing else known.
RadiometricModel levels_of(const sim::SimulatedCamera& camera) {
  RadiometricModel m;
  m.black_level_dn = camera.radiometry.black_level_dn;
  m.saturation_dn = camera.radiometry.saturation_dn;
  m.read_noise_dn = camera.radiometry.read_noise_dn;
  m.gain_e_per_dn = camera.radiometry.gain_e_per_dn;
  return m;
}

double poly(const std::vector<double>& a, double r) {
  double v = 1, p = 1;
  for (double c : a) p *= r * r, v += c * p;
  return v;
}

Vignetting truth_vignetting(int w, int h) {
  Vignetting v;
  v.centre_px = {(w - 1) / 2.0, (h - 1) / 2.0};
  v.radius_px = std::hypot((w - 1) / 2.0, (h - 1) / 2.0);
  v.coefficients = {-0.35, 0.06};
  return v;
}

// Views of a flat field, each one exposure (its own noise seed), the gradient turned by heading.
std::vector<std::vector<BracketFrame>> flat_views(int n, const Vector2d& gradient, double level_dn = 2000, int w = 256,
                                                  int h = 256, bool bayer = false, const Vignetting* truth = nullptr,
                                                  std::uint64_t seed = 100) {
  std::vector<std::vector<BracketFrame>> views;
  for (int k = 0; k < n; ++k) {
    sim::SimulatedCamera camera = bench_camera(w, h, seed + static_cast<std::uint64_t>(k));
    camera.bayer = bayer;
    camera.radiometry.vignetting = truth ? *truth : truth_vignetting(w, h);
    const ImageF L = sim::flat_field_radiance(w, h, Vector3d(1.0, 0.8, 0.6) * level_dn, gradient, 360.0 * k / n);
    views.push_back(sim::expose_bracket(L, camera, {1.0}));
    views.back().front().path = "view" + std::to_string(k) + ".png";
  }
  return views;
}

double worst_vignetting_error(const FlatFieldFit& fit, const Vignetting& truth) {
  double worst = 0;
  for (int s = 0; s <= 100; ++s) {
    const double r = fit.r_max * s / 100;
    const double px = r * fit.vignetting.radius_px;
    worst = std::max(worst, std::abs(fit.vignetting.at(fit.vignetting.centre_px.x() + px, fit.vignetting.centre_px.y()) /
                                         truth.at(truth.centre_px.x() + px, truth.centre_px.y()) - 1));
  }
  return worst;
}

TEST(FlatField, SphereRecoversTheVignettingWithinHalfAPercent) {
  const auto views = flat_views(3, Vector2d::Zero());
  const RadiometricModel m = levels_of(bench_camera(256, 256));
  const FlatFieldFit fit = fit_flat_field(views, m);
  const Vignetting truth = truth_vignetting(256, 256);
  std::printf("sphere: worst vignetting error %.4f %%, rms ring residual %.4f %%\n", 100 * worst_vignetting_error(fit, truth),
              100 * fit.rms_residual);
  EXPECT_NEAR(fit.r_max, 1.0, 1e-9);  // the farthest lit pixel: the corner
  EXPECT_LT(worst_vignetting_error(fit, truth), 0.005);
  EXPECT_LT(fit.rms_residual, 0.002);
  EXPECT_LT(fit.nonuniformity, 0.005);
  EXPECT_NEAR(fit.edge_falloff, poly(truth.coefficients, 1.0), 0.005);
  for (int c = 0; c < 3; ++c) EXPECT_LT(fit.channel_deviation[c], 0.005);
  ASSERT_EQ(fit.frame_level.size(), 3u);
  EXPECT_NEAR(fit.frame_level[2], 1.0, 0.005);
  RadiometricModel updated = m;
  apply(fit, updated);
  EXPECT_NO_THROW(updated.validate());
}

// A real lens falls off differently per colour (here R 5 % more than B at the corner): each
// channel's falloff is fitted and stored (Vignetting::channel_coefficients), and a flat view
// merged through the fitted model is flat in every channel; one falloff for all leaves the colour
// error at the edge. RGB and raw Bayer views; the model's file keeps the channels.
TEST(FlatField, EachChannelsFalloffIsRecoveredAndApplied) {
  Vignetting truth = truth_vignetting(256, 256);
  truth.channel_coefficients = {std::vector<double>{-0.40, 0.07}, std::vector<double>{-0.35, 0.06},
                                std::vector<double>{-0.31, 0.05}};
  // Edge over centre per channel of a flat view merged through `model`.
  // A raw view is read as the sky table reads it: 2x2 superpixels, the model in their coordinates.
  auto edge_over_centre = [](const std::vector<BracketFrame>& view, const RadiometricModel& model) {
    const bool raw = model.cfa != "none";
    const MergeResult merged = raw ? merge_bracket(bin_bayer(view, Cfa::RGGB), binned_radiometry(model))
                                   : merge_bracket(view, model);
    const ImageF& L = merged.radiance;
    const double cx = (L.width - 1) / 2.0, cy = (L.height - 1) / 2.0, R = std::hypot(cx, cy);
    Vector3d edge = Vector3d::Zero(), centre = Vector3d::Zero();
    int ne = 0, nc = 0;
    for (int y = 0; y < L.height; ++y)
      for (int x = 0; x < L.width; ++x) {
        const double r = std::hypot(x - cx, y - cy) / R;
        const float* p = L.pixel(x, y);
        if (r > 0.9) edge += Vector3d(p[0], p[1], p[2]), ++ne;
        if (r < 0.2) centre += Vector3d(p[0], p[1], p[2]), ++nc;
      }
    return Vector3d((edge / ne).cwiseQuotient(centre / nc));
  };
  for (const bool bayer : {false, true}) {
    const char* what = bayer ? "Bayer" : "RGB";
    RadiometricModel m = levels_of(bench_camera(256, 256));
    if (bayer) m.cfa = "RGGB";
    const auto views = flat_views(3, Vector2d::Zero(), 2000, 256, 256, bayer, &truth);
    const FlatFieldFit fit = fit_flat_field(views, m);
    ASSERT_TRUE(fit.vignetting.per_channel()) << what;
    double worst[3] = {0, 0, 0};
    for (int s = 0; s <= 100; ++s) {
      const double px = fit.r_max * s / 100 * fit.vignetting.radius_px;
      for (int c = 0; c < 3; ++c)
        worst[c] = std::max(worst[c], std::abs(fit.vignetting.at(fit.vignetting.centre_px.x() + px, fit.vignetting.centre_px.y(), c) /
                                                   truth.at(truth.centre_px.x() + px, truth.centre_px.y(), c) - 1));
    }
    std::printf("%s: worst per-channel falloff error R %.4f G %.4f B %.4f %%; channels off the mean by %.2f %.2f %.2f %%\n",
                what, 100 * worst[0], 100 * worst[1], 100 * worst[2], 100 * fit.channel_deviation[0],
                100 * fit.channel_deviation[1], 100 * fit.channel_deviation[2]);
    for (int c = 0; c < 3; ++c) EXPECT_LT(worst[c], 0.005) << what << " channel " << c;
    EXPECT_GT(fit.channel_deviation[0], 0.015) << what << ": the case must have colour in its falloff";
    // A new flat view through the fitted model: flat per channel; with the mean falloff only, not.
    const auto check = flat_views(1, Vector2d::Zero(), 2000, 256, 256, bayer, &truth, 900);
    RadiometricModel per = m, common = m;
    apply(fit, per);
    FlatFieldOptions one_falloff;
    one_falloff.per_channel = false;
    apply(fit_flat_field(views, m, one_falloff), common);
    EXPECT_FALSE(common.vignetting.per_channel());
    const Vector3d flat_per = edge_over_centre(check.front(), per), flat_common = edge_over_centre(check.front(), common);
    std::printf("%s: edge / centre of a flat view, per channel R %.4f G %.4f B %.4f; one falloff %.4f %.4f %.4f\n", what,
                flat_per[0], flat_per[1], flat_per[2], flat_common[0], flat_common[1], flat_common[2]);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(flat_per[c], 1.0, 0.005) << what << " channel " << c;
    EXPECT_GT(std::abs(flat_common[0] / flat_common[2] - 1), 0.02) << what << ": R against B at the edge, one falloff";
    // The model's file keeps every channel's falloff.
    const std::string path = testing::TempDir() + "/per-channel-radiometry.json";
    per.save(path);
    const RadiometricModel back = RadiometricModel::load(path);
    for (int c = 0; c < 3; ++c)
      EXPECT_EQ(back.vignetting.channel_coefficients[std::size_t(c)], per.vignetting.channel_coefficients[std::size_t(c)]);
  }
}

TEST(FlatField, OvercastHeadingsCancelALinearGradient) {
  // 0.0008 / px: the sky 20 % brighter at one edge than at the other; four headings 90 deg apart.
  const Vector2d gradient(0.0008, 0.0003);
  const FlatFieldFit fit = fit_flat_field(flat_views(4, gradient), levels_of(bench_camera(256, 256)));
  EXPECT_LT(worst_vignetting_error(fit, truth_vignetting(256, 256)), 0.005);
  std::printf("4 headings: worst vignetting error %.4f %%, nonuniformity %.4f %%\n",
              100 * worst_vignetting_error(fit, truth_vignetting(256, 256)), 100 * fit.nonuniformity);
  // One heading alone: the gradient is left in, and refused as not uniform.
  FlatFieldOptions one;
  one.min_frames = 1;
  try {
    fit_flat_field(flat_views(1, gradient), levels_of(bench_camera(256, 256)), one);
    FAIL() << "a single view of a gradient was accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("not uniform"), std::string::npos) << e.what();
  }
}

TEST(FlatField, RefusesTooFewFramesAndClippedFrames) {
  const RadiometricModel m = levels_of(bench_camera(256, 256));
  try {
    fit_flat_field(flat_views(2, Vector2d::Zero()), m);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("2 view(s), at least 3"), std::string::npos) << e.what();
  }
  // View 1 with a bright spot that clips (a lamp in the sphere's port): named and refused.
  auto views = flat_views(3, Vector2d::Zero());
  for (int y = 100; y < 140; ++y)
    for (int x = 30; x < 70; ++x) views[1].front().image.pixel(x, y)[0] = 4095;
  try {
    fit_flat_field(views, m);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("'view1.png' is clipped"), std::string::npos) << e.what();
  }
  // Overexposed everywhere: the centre itself is clipped.
  EXPECT_THROW(fit_flat_field(flat_views(3, Vector2d::Zero(), 6000), m), InvalidArgument);
}

// Raw RGGB frames (the sky camera's own): fitted on 2x2 superpixels, the result in imager pixels.
TEST(FlatField, RawBayerViewsGiveTheVignettingInImagerPixels) {
  RadiometricModel m = levels_of(bench_camera(256, 256));
  m.cfa = "RGGB";
  FlatFieldOptions o;
  o.radius_px = truth_vignetting(256, 256).radius_px;
  const FlatFieldFit fit = fit_flat_field(flat_views(3, Vector2d::Zero(), 2000, 256, 256, true), m, o);
  EXPECT_NEAR(fit.vignetting.centre_px.x(), 127.5, 1e-9);
  EXPECT_NEAR(fit.vignetting.radius_px, o.radius_px, 1e-9);
  EXPECT_LT(worst_vignetting_error(fit, truth_vignetting(256, 256)), 0.005);
}

// --- Colour chart ----------------------------------------------------------------------------

Eigen::Matrix3d truth_matrix() {
  Eigen::Matrix3d M;
  M << 1.55, -0.40, -0.15, -0.25, 1.45, -0.20, 0.05, -0.45, 1.40;
  return M;
}

std::vector<BracketFrame> chart_bracket(const std::vector<ChartPatch>& patches, double white = 2500, int w = 256,
                                        int h = 192) {
  sim::SimulatedCamera camera = bench_camera(w, h, 7);
  camera.radiometry.camera_to_rgb = truth_matrix();
  camera.radiometry.vignetting = truth_vignetting(w, h);
  const ImageF L = sim::chart_radiance(w, h, patches, Vector3d::Constant(white), Vector3d::Constant(0.1 * white));
  return sim::expose_bracket(L, camera, {0.25, 1.0});
}

TEST(ColourChart, RecoversTheMatrixOfAColorChecker) {
  const auto patches = sim::chart_layout({12, 20}, 30, 8);
  Chart chart{patches};
  RadiometricModel m = levels_of(bench_camera(256, 192));
  m.vignetting = truth_vignetting(256, 192);  // fitted first, from the flat field
  const ColourFit fit = fit_colour_matrix(chart_bracket(patches), chart, m);
  ASSERT_EQ(fit.patches.size(), 24u);
  // The direction of the matrix is the truth's; its size keeps the patches' luminance of the
  // previous (identity) matrix.
  const Eigen::Matrix3d T = truth_matrix();
  EXPECT_LT((fit.camera_to_rgb / fit.camera_to_rgb.norm() - T / T.norm()).cwiseAbs().maxCoeff(), 0.003);
  EXPECT_LT(fit.rms_delta_e, 0.5);
  EXPECT_LT(fit.max_delta_e, 1.5);
  std::printf("chart: rms dE %.3f, max dE %.3f, matrix direction error %.5f\n", fit.rms_delta_e, fit.max_delta_e,
              (fit.camera_to_rgb / fit.camera_to_rgb.norm() - T / T.norm()).cwiseAbs().maxCoeff());
  double y_old = 0, y_new = 0;
  for (const auto& p : fit.patches) {
    y_old += 0.2126 * p.camera[0] + 0.7152 * p.camera[1] + 0.0722 * p.camera[2];
    const Vector3d rgb = fit.camera_to_rgb * p.camera;
    y_new += 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2];
  }
  EXPECT_NEAR(y_new / y_old, 1.0, 1e-9);
  // White balance constrained: the neutral patches' mean lands exactly; the fit stays close.
  ChartOptions wb;
  wb.white_balance = true;
  const ColourFit balanced = fit_colour_matrix(chart_bracket(patches), chart, m, wb);
  EXPECT_TRUE(balanced.white_balanced);
  EXPECT_LT(balanced.rms_delta_e, 0.6);
}

TEST(ColourChart, RawBayerChartFitsOnSuperpixels) {
  const auto patches = sim::chart_layout({12, 20}, 30, 8);
  sim::SimulatedCamera camera = bench_camera(256, 192, 9);
  camera.bayer = true;
  camera.radiometry.camera_to_rgb = truth_matrix();
  const ImageF L = sim::chart_radiance(256, 192, patches, Vector3d::Constant(2500), Vector3d::Constant(250));
  RadiometricModel m = levels_of(camera);
  m.cfa = "RGGB";
  const ColourFit fit = fit_colour_matrix(sim::expose_bracket(L, camera, {0.25, 1.0}), Chart{patches}, m);
  const Eigen::Matrix3d T = truth_matrix();
  EXPECT_LT((fit.camera_to_rgb / fit.camera_to_rgb.norm() - T / T.norm()).cwiseAbs().maxCoeff(), 0.005);
  EXPECT_LT(fit.rms_delta_e, 0.8);
}

void expect_refused(const std::function<void()>& f, const std::string& fragment) {
  try {
    f();
    ADD_FAILURE() << "accepted; expected a refusal with '" << fragment << "'";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  }
}

TEST(ColourChart, RefusesAChartNotFoundSaturatedOrTooDark) {
  const auto patches = sim::chart_layout({12, 20}, 30, 8);
  const RadiometricModel m = levels_of(bench_camera(256, 192));
  const auto frames = chart_bracket(patches);
  Chart off{patches};
  for (auto& p : off.patches)
    for (auto& c : p.corners_px) c += Vector2d(40, 0);  // the right column leaves the image
  expect_refused([&] { fit_colour_matrix(frames, off, m); }, "chart not found: patch 'bluish green' has a corner");
  expect_refused([&] { fit_colour_matrix(chart_bracket(patches, 30000), Chart{patches}, m); }, "is saturated");
  expect_refused([&] { fit_colour_matrix(chart_bracket(patches, 40), Chart{patches}, m); }, "is too dark");
  Chart greys{std::vector<ChartPatch>(patches.begin() + 18, patches.end())};
  expect_refused([&] { fit_colour_matrix(frames, greys, m); }, "too alike");
  Chart few{std::vector<ChartPatch>(patches.begin(), patches.begin() + 4)};
  expect_refused([&] { fit_colour_matrix(frames, few, m); }, "4 patches, at least 6");
  // Inside the image but off the patches: shifted by half a patch (each sample across two
  // colours), and turned by 180 deg (every patch on another's colours).
  Chart shifted{patches};
  for (auto& p : shifted.patches)
    for (auto& c : p.corners_px) c += Vector2d(19, 0);
  expect_refused([&] { fit_colour_matrix(frames, shifted, m); }, "is not uniform");
  Chart turned{patches};
  for (std::size_t k = 0; k < patches.size(); ++k) turned.patches[k].corners_px = patches[patches.size() - 1 - k].corners_px;
  expect_refused([&] { fit_colour_matrix(frames, turned, m); }, "miss their reference colours");
  // The right chart's patches are uniform to their photon noise.
  for (const auto& p : fit_colour_matrix(frames, Chart{patches}, m).patches) EXPECT_LT(p.spread, 0.05) << p.name;
}

// --- ND filter -------------------------------------------------------------------------------

TEST(NdFilter, RecoversTheTransmissionPerChannel) {
  const int w = 256, h = 192;
  const auto patches = sim::chart_layout({12, 20}, 30, 8);
  const ImageF scene = sim::chart_radiance(w, h, patches, Vector3d::Constant(3000), Vector3d::Constant(300));
  const Vector3d truth = 0.01 * Vector3d(1.04, 1.0, 0.93);
  sim::SimulatedCamera plain = bench_camera(w, h, 3), filtered = bench_camera(w, h, 4);
  filtered.radiometry.nd_transmittance = 0.01;
  filtered.radiometry.nd_colour = truth / 0.01;
  // Without: 2 exposures, the white clips in the longer one; with: 100x longer.
  const auto without = sim::expose_bracket(scene, plain, {0.25, 1.2});
  const auto with = sim::expose_bracket(scene, filtered, {25, 120});
  const RadiometricModel m = levels_of(plain);
  const NdFit fit = fit_nd_filter(with, without, m);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(fit.transmittance[c] / truth[c], 1.0, 0.003) << c;
  std::printf("nd: transmittance / truth - 1 = %.5f %.5f %.5f\n", fit.transmittance[0] / truth[0] - 1,
              fit.transmittance[1] / truth[1] - 1, fit.transmittance[2] / truth[2] - 1);
  EXPECT_GT(fit.pixels_valid, 40000u);
  EXPECT_LT(fit.spread.maxCoeff(), 0.08);  // per-pixel photon noise of the ratios, mostly
  // The fitted model brings the filtered bracket back onto the plain one.
  RadiometricModel fitted = m;
  apply(fit, fitted);
  const MergeResult a = merge_bracket(with, fitted), b = merge_bracket(without, m);
  Vector3d sa = Vector3d::Zero(), sb = Vector3d::Zero();
  for (std::size_t p = 0; p < a.radiance.pixel_count(); ++p)
    for (int c = 0; c < 3; ++c)
      sa[c] += double(a.radiance.data[3 * p + std::size_t(c)]), sb[c] += double(b.radiance.data[3 * p + std::size_t(c)]);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(sa[c] / sb[c], 1.0, 0.003) << c;
  // nd_colour survives the model file.
  const std::string path = ::testing::TempDir() + "nd_model.json";
  fitted.save(path);
  EXPECT_LT((RadiometricModel::load(path).nd_colour - fitted.nd_colour).norm(), 1e-15);
}

TEST(NdFilter, RawBayerBracketsGiveEachChannel) {
  const int w = 256, h = 192;
  const ImageF scene = sim::chart_radiance(w, h, sim::chart_layout({12, 20}, 30, 8), Vector3d::Constant(3000), Vector3d::Constant(300));
  const Vector3d truth = 0.01 * Vector3d(1.04, 1.0, 0.93);
  sim::SimulatedCamera plain = bench_camera(w, h, 3), filtered = bench_camera(w, h, 4);
  plain.bayer = filtered.bayer = true;
  filtered.radiometry.nd_transmittance = 0.01;
  filtered.radiometry.nd_colour = truth / 0.01;
  RadiometricModel m = levels_of(plain);
  m.cfa = "RGGB";
  const NdFit fit = fit_nd_filter(sim::expose_bracket(scene, filtered, {25, 120}), sim::expose_bracket(scene, plain, {0.25, 1.2}), m);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(fit.transmittance[c] / truth[c], 1.0, 0.005) << c;
}

TEST(NdFilter, RefusesBracketsThatDoNotOverlapOrAreSwapped) {
  const int w = 128, h = 96;
  const ImageF scene = sim::flat_field_radiance(w, h, Vector3d::Constant(2000), Vector2d(0.005, 0));
  sim::SimulatedCamera plain = bench_camera(w, h, 3), filtered = bench_camera(w, h, 4);
  filtered.radiometry.nd_transmittance = 0.001;
  const auto without = sim::expose_bracket(scene, plain, {1.0});
  const RadiometricModel m = levels_of(plain);
  // The filtered frame exposed as long as the plain one: everything below the noise floor.
  expect_refused([&] { fit_nd_filter(sim::expose_bracket(scene, filtered, {1.0}), without, m); },
                 "do not overlap in valid range");
  expect_refused([&] { fit_nd_filter(without, sim::expose_bracket(scene, filtered, {1000.0}), m); }, "swapped");
}

// --- Luxmeter --------------------------------------------------------------------------------

calib::CameraModel all_sky_lens(int size_px) {
  const double f = size_px / (4 * std::tan(200.0 * kDeg / 4));
  return calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, (size_px - 1) / 2.0, (size_px - 1) / 2.0},
                                             size_px, size_px);
}

// One luxmeter reading (the simulator's true horizontal illuminance) sets the scale of a model
// that was 1.7x off, within 1 %, under a clear sky with the sun and under an overcast one.
TEST(Luxmeter, OneReadingSetsTheScaleWithinOnePercent) {
  const Dome dome = Dome::geodesic(4);
  for (const bool clear : {true, false}) {
    sim::SimulatedCamera camera{all_sky_lens(512)};
    camera.radiometry.black_level_dn = 64;
    camera.radiometry.saturation_dn = 4095;
    camera.radiometry.scale = 1;
    sim::apply_sensor_noise(camera, sim::SensorNoise::from_spec("realistic"));
    sim::SkyScene scene;
    scene.cie_type = clear ? 12 : 1;
    scene.sun_visible = clear;
    scene.sun_dir_enu = Vector3d(std::cos(45 * kDeg) * std::sin(135 * kDeg), std::cos(45 * kDeg) * std::cos(135 * kDeg), std::sin(45 * kDeg));
    scene.zenith_luminance_cd_m2 = clear ? 4000 : 8000;
    const auto frames = sim::render_bracket(scene, camera, {2e-6, 4e-5, 8e-4, 1.6e-2, 0.32});
    const double truth_lux = sim::sky_truth(scene, dome).horizontal_illuminance_lux;
    RadiometricModel wrong = camera.radiometry;
    wrong.scale = 1.7;
    const SkyTable table = SkyTable::build(camera.model, Eigen::Matrix3d::Identity(), dome);
    const SkyMeasurement m = measure_sky_bracket(table, frames, wrong);
    const LuxmeterFit fit = fit_scale_to_luxmeter(m, dome, wrong.scale, truth_lux);
    EXPECT_NEAR(fit.scale / camera.radiometry.scale, 1.0, 0.01) << (clear ? "clear" : "overcast");
    std::printf("luxmeter %s: %.0f lux true, scale error %.4f %%\n", clear ? "clear" : "overcast", truth_lux,
                100 * (fit.scale / camera.radiometry.scale - 1));
    EXPECT_NEAR(fit.ratio, 1.7, 0.02);
    EXPECT_GT(fit.coverage, 0.999);
    EXPECT_EQ(fit.sun_visible, clear);
    if (clear) {
      EXPECT_GT(fit.frames_sun_lux, 0.5 * fit.frames_lux);
    }
  }
}

TEST(Luxmeter, RefusesDisagreementClippedSunAndIncompleteCoverage) {
  const Dome dome = Dome::geodesic(2);
  SkyMeasurement m;
  m.coverage.assign(dome.size(), 1.0);
  m.horizontal_illuminance_lux = 50000;
  m.horizontal_illuminance_sky_lux = 20000;
  EXPECT_NEAR(fit_scale_to_luxmeter(m, dome, 2.0, 40000).scale, 1.6, 1e-12);
  expect_refused([&] { fit_scale_to_luxmeter(m, dome, 2.0, 50); }, "disagrees with the frames' 50000 lux (factor 1000");
  expect_refused([&] { fit_scale_to_luxmeter(m, dome, 2.0, 0); }, "must be finite and > 0");
  LuxmeterOptions unchecked;
  unchecked.max_factor = 0;  // a first calibration: no prior scale to check against
  EXPECT_NEAR(fit_scale_to_luxmeter(m, dome, 2.0, 50, unchecked).scale, 0.002, 1e-12);
  SkyMeasurement sun = m;
  sun.sun.visible = true;
  sun.sun.clipped = sun.sun.estimated = true;
  expect_refused([&] { fit_scale_to_luxmeter(sun, dome, 2.0, 40000); }, "the sun is clipped in every exposure");
  SkyMeasurement half = m;
  for (std::size_t i = 0; i < dome.size(); ++i)
    if (dome.cell(i).dir_enu.x() > 0.3) half.coverage[i] = 0;
  expect_refused([&] { fit_scale_to_luxmeter(half, dome, 2.0, 40000); }, "coverage incomplete");
}

TEST(ChartFile, ReadsAGridAndRefusesTypos) {
  const std::string dir = ::testing::TempDir();
  const std::string good = dir + "chart_grid.json", bad = dir + "chart_bad.json";
  {
    std::FILE* f = std::fopen(good.c_str(), "w");
    std::fputs(R"({"grid": {"corners_px": [[10, 20], [238, 20], [238, 172], [10, 172]], "rows": 4, "cols": 6}})", f);
    std::fclose(f);
    f = std::fopen(bad.c_str(), "w");
    std::fputs(R"({"grid": {"corners_px": [[10, 20], [238, 20], [238, 172], [10, 172]], "rows": 4, "colums": 6}})", f);
    std::fclose(f);
  }
  const Chart chart = Chart::load(good);
  ASSERT_EQ(chart.patches.size(), 24u);
  EXPECT_EQ(chart.patches[18].name, "white 9.5");
  EXPECT_NEAR(chart.patches[5].corners_px[1].x(), 238, 1e-12);
  EXPECT_NEAR(chart.patches[23].corners_px[2].y(), 172, 1e-12);
  try {
    Chart::load(bad);
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("unknown field 'colums'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace skyshade::luminance
