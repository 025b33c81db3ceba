#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <string>

#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::luminance {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

using Eigen::Vector3d;
constexpr double kDeg = M_PI / 180;

// A 200 deg stereographic all-sky lens looking up (camera x = east, y = north, z = up).
calib::CameraModel all_sky_lens(int size_px) {
  const double f = size_px / (4 * std::tan(200.0 * kDeg / 4));
  return calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, (size_px - 1) / 2.0, (size_px - 1) / 2.0},
                                             size_px, size_px);
}

// A 12-bit all-sky camera at scale 1 (DN = L t): black 64, saturation 4095, the sensor of a
// SensorNoise spec ("realistic", "none": noise-free frames).
SimulatedCamera twelve_bit_camera(int size_px, const char* noise) {
  SimulatedCamera camera{all_sky_lens(size_px)};
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  camera.radiometry.scale = 1;
  apply_sensor_noise(camera, SensorNoise::from_spec(noise));
  return camera;
}

// Mean radiance over each pixel footprint, by n x n point samples (denser near `hot`).
ImageF render(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam,
              const std::function<Vector3d(const Vector3d&)>& radiance, int n = 3,
              const Vector3d& hot = Vector3d::Zero(), double hot_radius_rad = 0, int hot_n = 32) {
  ImageF image(model.width_px(), model.height_px(), 3);
  std::vector<double> q, v;
  for (int y = 0; y < model.height_px(); ++y) {
    for (int x = 0; x < model.width_px(); ++x) {
      double c[3] = {double(x), double(y), 0}, dc[3];
      std::vector<calib::PointStatus> st(1);
      model.unproject(c, 1, dc, st.data());
      if (!calib::has_value(st[0])) continue;
      const Vector3d centre = R_enu_cam * Vector3d(dc[0], dc[1], dc[2]);
      const int m = (hot_radius_rad > 0 && std::acos(std::clamp(centre.dot(hot), -1.0, 1.0)) < hot_radius_rad) ? hot_n : n;
      q.clear();
      for (int j = 0; j < m; ++j)
        for (int i = 0; i < m; ++i) q.insert(q.end(), {x - 0.5 + (i + 0.5) / m, y - 0.5 + (j + 0.5) / m});
      v.resize(q.size() / 2 * 3);
      std::vector<calib::PointStatus> s(q.size() / 2);
      model.unproject(q.data(), s.size(), v.data(), s.data());
      Vector3d sum = Vector3d::Zero();
      for (std::size_t k = 0; k < s.size(); ++k)
        if (calib::has_value(s[k])) sum += radiance(R_enu_cam * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2]));
      const Vector3d mean = sum / double(s.size());
      for (int ch = 0; ch < 3; ++ch) image.pixel(x, y)[ch] = static_cast<float>(mean[ch]);
    }
  }
  return image;
}

// Integral of f over a dome cell by recursive subdivision of its fan triangles.
double integrate_cell(const DomeCell& cell, const std::function<double(const Vector3d&)>& f, int depth = 6) {
  std::function<double(const Vector3d&, const Vector3d&, const Vector3d&, int)> tri =
      [&](const Vector3d& a, const Vector3d& b, const Vector3d& c, int d) -> double {
    if (d == 0) {
      const double area = 2 * std::atan2(std::abs(a.dot(b.cross(c))), 1 + a.dot(b) + b.dot(c) + c.dot(a));
      return area * f((a + b + c).normalized());
    }
    const Vector3d ab = (a + b).normalized(), bc = (b + c).normalized(), ca = (c + a).normalized();
    return tri(a, ab, ca, d - 1) + tri(ab, b, bc, d - 1) + tri(ca, bc, c, d - 1) + tri(ab, bc, ca, d - 1);
  };
  Vector3d centre = Vector3d::Zero();
  for (const auto& v : cell.polygon) centre += v;
  centre.normalize();
  double sum = 0;
  for (std::size_t k = 0; k < cell.polygon.size(); ++k)
    sum += tri(centre, cell.polygon[k], cell.polygon[(k + 1) % cell.polygon.size()], depth);
  return sum;
}

Vector3d calib_direction(double azimuth_deg, double elevation_deg) {
  const double a = azimuth_deg * kDeg, e = elevation_deg * kDeg;
  return {std::sin(a) * std::cos(e), std::cos(a) * std::cos(e), std::sin(e)};
}

Vector3d smooth_sky(const Vector3d& d) {
  const double L = 1000 * (1 + 0.5 * d.x() + 0.3 * d.z() * d.z() + 0.2 * std::exp(-3 * std::acos(std::clamp(d.dot(Vector3d(0.3, -0.5, 0.81).normalized()), -1.0, 1.0))));
  return Vector3d(0.9 * L, L, 1.2 * L);
}

TEST(SkyTable, SeenSolidAnglesMatchTheCells) {
  const Dome dome = Dome::geodesic(4);
  const SkyTable table = SkyTable::build(all_sky_lens(256), Eigen::Matrix3d::Identity(), dome);
  double total = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    total += table.seen_solid_angle_sr()[i];
    EXPECT_NEAR(table.coverage(i), 1.0, 2e-3) << "cell " << i << " at elevation "
                                              << std::asin(dome.cell(i).dir_enu.z()) / kDeg;
  }
  EXPECT_NEAR(total, 2 * M_PI, 2 * M_PI * 2e-4) << "the whole hemisphere is in view";
  EXPECT_GT(table.stats().boundary_samples, 0u);
  EXPECT_LT(table.stats().boundary_samples, table.stats().samples / 2);
}

TEST(SkyTable, SmoothSkyPerCellAccuracy) {
  const Dome dome = Dome::geodesic(4);
  const auto model = all_sky_lens(384);
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const ImageF image = render(model, Eigen::Matrix3d::Identity(), smooth_sky);
  const SkyMeasurement m = measure_sky(table, image);
  EXPECT_FALSE(m.sun.visible) << "no sun in this sky";
  double sum_sq = 0, worst = 0;
  int counted = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;  // the criterion
    const double truth = integrate_cell(dome.cell(i), [](const Vector3d& d) { return smooth_sky(d).y(); });
    const double rel = m.S_rgb[i].y() / truth - 1;
    sum_sq += rel * rel, worst = std::max(worst, std::abs(rel)), ++counted;
  }
  const double rms = std::sqrt(sum_sq / counted);
  EXPECT_LT(rms, 1e-3) << "0.1 % RMS";
  EXPECT_LT(worst, 5e-3) << "0.5 % worst";
  // SH9 DC term: the integral of L * Y00 over the hemisphere.
  double integral = 0;
  for (std::size_t i = 0; i < dome.size(); ++i)
    integral += integrate_cell(dome.cell(i), [](const Vector3d& d) { return smooth_sky(d).y(); });
  EXPECT_NEAR(m.sh9[0].y(), 0.282095 * integral, 0.282095 * integral * 2e-3);
}

TEST(SkyTable, StrideTwoCostsLittle) {
  const Dome dome = Dome::geodesic(4);
  const auto model = all_sky_lens(384);
  SkyTableOptions options;
  options.stride_px = 2;
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome, options);
  const SkyMeasurement m = measure_sky(table, render(model, Eigen::Matrix3d::Identity(), smooth_sky, 2));
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
    const double truth = integrate_cell(dome.cell(i), [](const Vector3d& d) { return smooth_sky(d).y(); });
    EXPECT_NEAR(m.S_rgb[i].y() / truth, 1.0, 5e-3) << "cell " << i;
  }
}

// The photon floor at every stride. A uniform sky (CIE 5, no sun) in one exposure of x = 1000 DN
// through the realistic sensor (10 000 e-, 5 e-, 20 e-/s): each channel's DN variance is
// v = read^2 + (x + dark) / (e-/DN) + 1/12, the same in every pixel, so cell i's relative sigma is
//   sigma_i = sqrt(sum_c Y_c^2) sqrt(v) / x * sqrt(sum_p sr_p^2) / sr_i
// over the pixels p whose centre is in the cell (every pixel used once, at its own solid angle).
// Over 8 seeds x the cells above 5 deg (~700 errors) the measured RMS estimates the floor's to
// ~3 %: every pixel (stride 1) and the footprint means at strides 2 and 4 must sit within 12 % of
// it (the goal: 1.1x the every-pixel result); point samples at stride 4 throw away 15 of
// 16 pixels and sit near 4x (checked > 2.5x, so the test can tell them apart).
TEST(SkyTable, NoisyBracketsSitOnThePhotonFloorAtEveryStride) {
  const Dome dome = Dome::geodesic(4);
  SimulatedCamera camera = twelve_bit_camera(512, "realistic");
  SkyScene scene;
  scene.cie_type = 5;
  scene.sun_visible = false;
  scene.zenith_luminance_cd_m2 = 5000;
  const double x_dn = 1000, t = x_dn / scene.zenith_luminance_cd_m2;  // scale 1: DN = L t
  const ImageF radiance = render_radiance(scene, camera);
  // The floor, from the pixels' solid angles and centre rays.
  const PixelRays rays(camera.model, camera.R_enu_cam);
  std::vector<double> sum_sr2(dome.size(), 0);
  for (int y = 0; y < 512; ++y)
    for (int x = 0; x < 512; ++x) {
      Vector3d d;
      if (!rays.pixel_valid(x, y) || !rays.ray(x, y, &d)) continue;
      const int cell = dome.cell_of(d);
      const double sr = rays.pixel_solid_angle_sr(x, y);
      if (cell >= 0) sum_sr2[static_cast<std::size_t>(cell)] += sr * sr;
    }
  const RadiometricModel& rm = camera.radiometry;
  const double v = rm.read_noise_dn * rm.read_noise_dn + (x_dn + 20 * t / rm.gain_e_per_dn) / rm.gain_e_per_dn + 1.0 / 12;
  const double kY = std::sqrt(0.2126 * 0.2126 + 0.7152 * 0.7152 + 0.0722 * 0.0722);
  double floor2 = 0;
  int cells = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
    const double sigma = kY * std::sqrt(v) / x_dn * std::sqrt(sum_sr2[i]) / dome.cell(i).solid_angle_sr;
    floor2 += sigma * sigma, ++cells;
  }
  const double floor_rms = std::sqrt(floor2 / cells);
  ASSERT_GT(floor_rms, 1e-4) << "the noise must dominate the geometry for this test to mean anything";
  // Block means (the default) at every stride; point samples, alone and as footprint means
  // (BracketMeasureOptions::block_sums), for comparison.
  enum Mode { kBlocks, kPoints, kFootprintMeans };
  struct Case {
    int stride;
    Mode mode;
    double lo, hi;  // measured RMS / floor
  };
  const char* names[] = {"blocks", "points", "footprint means"};
  for (const Case c : {Case{1, kBlocks, 0.88, 1.12}, Case{2, kBlocks, 0.88, 1.12}, Case{3, kBlocks, 0.88, 1.12},
                       Case{4, kBlocks, 0.88, 1.12}, Case{8, kBlocks, 0.88, 1.12}, Case{4, kFootprintMeans, 0.88, 1.12},
                       Case{4, kPoints, 2.5, 6.0}}) {
    SkyTableOptions to;
    to.stride_px = c.stride;
    to.sampling = c.mode == kBlocks ? Sampling::Blocks : Sampling::Points;
    const SkyTable table = SkyTable::build(camera.model, camera.R_enu_cam, dome, to);
    BracketMeasureOptions bo;
    bo.block_sums = c.mode == kFootprintMeans;
    double sum2 = 0;
    int n = 0;
    for (std::uint64_t seed = 1; seed <= 8; ++seed) {
      camera.seed = seed;
      const SkyMeasurement m = measure_sky_bracket(table, expose_bracket(radiance, camera, {t}), rm, bo);
      for (std::size_t i = 0; i < dome.size(); ++i) {
        if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
        const double rel = m.S[i] / (scene.zenith_luminance_cd_m2 * dome.cell(i).solid_angle_sr) - 1;
        sum2 += rel * rel, ++n;
      }
    }
    const double ratio = std::sqrt(sum2 / n) / floor_rms;
    std::printf("stride %d %s: S rms %.4f %% = %.3f x the photon floor %.4f %%\n", c.stride, names[c.mode],
                100 * std::sqrt(sum2 / n), ratio, 100 * floor_rms);
    EXPECT_GT(ratio, c.lo) << "stride " << c.stride << " " << names[c.mode] << ", floor " << floor_rms;
    EXPECT_LT(ratio, c.hi) << "stride " << c.stride << " " << names[c.mode] << ", floor " << floor_rms;
  }
}

// Raw Bayer brackets with realistic noise (3 exposures, the sun in the sky): block means at
// stride 2 keep every raw pixel's light, so they sit with the every-superpixel path (the goal:
// within 1.1x of its S_i RMS); point superpixels at stride 2 read a quarter of them, ~2x, over
// every cell bar the sun's (those near the sun included: the sun, ~1 px here, is found and taken
// out whichever quad it is on, BayerPointsAtStride2FindTheSunOnAnyQuad). Stride 4 of 512 px
// superpixels is a 3 deg block, beyond what auto_stride_px picks (bench_luminance --bayer-blocks
// measures stride 4 at 2048 px: 1.09x).
TEST(SkyTable, NoisyBayerBlocksSitWithTheEverySuperpixelPath) {
  const Dome dome = Dome::geodesic(4);
  SimulatedCamera camera = twelve_bit_camera(512, "realistic");
  camera.bayer = true;
  SkyScene scene;
  scene.cie_type = 7;
  scene.sun_dir_enu = Vector3d(0.4, -0.5, 0.77).normalized();
  scene.zenith_luminance_cd_m2 = 5000;
  const SkyTruth truth = sky_truth(scene, dome);
  const ImageF radiance = render_radiance(scene, camera);
  const std::vector<double> exposures = {2e-6, 2e-4, 0.1};
  const Sampling kinds[] = {Sampling::Points, Sampling::Blocks, Sampling::Points};
  const int strides[] = {1, 2, 2};
  std::vector<SkyTable> tables;
  for (int k = 0; k < 3; ++k) {
    SkyTableOptions o;
    o.cfa = Cfa::RGGB;
    o.stride_px = strides[k];
    o.sampling = kinds[k];
    tables.push_back(SkyTable::build(camera.model, camera.R_enu_cam, dome, o));
  }
  // Squared relative errors over the cells above 5 deg bar the sun's.
  double sum2[3] = {}, n = 0;
  for (std::uint64_t seed = 1; seed <= 6; ++seed) {
    camera.seed = seed;
    const std::vector<BracketFrame> frames = expose_bracket(radiance, camera, exposures);
    for (int k = 0; k < 3; ++k) {
      const SkyMeasurement m = measure_sky_bracket(tables[k], frames, camera.radiometry);
      for (std::size_t i = 0; i < dome.size(); ++i) {
        if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg) || static_cast<int>(i) == dome.cell_of(scene.sun_dir_enu)) continue;
        const double rel = m.S[i] / truth.S[i] - 1;
        sum2[k] += rel * rel;
        if (k == 0) n += 1;
      }
    }
  }
  auto rms = [&](int k) { return std::sqrt(sum2[k] / n); };
  std::printf("every superpixel %.4f %%, blocks 2 %.4f %% (%.3fx), points 2 %.4f %% (%.2fx)\n", 100 * rms(0),
              100 * rms(1), rms(1) / rms(0), 100 * rms(2), rms(2) / rms(0));
  EXPECT_LT(rms(1), 1.1 * rms(0)) << "blocks 2 against every superpixel";
  EXPECT_GT(rms(0), 3e-4) << "the noise must dominate the geometry for this test to mean anything";
  EXPECT_GT(rms(2), 1.5 * rms(0)) << "point samples at stride 2 read a quarter of the light";
  EXPECT_LT(rms(2), 2.5 * rms(0)) << "point samples at stride 2: a cell near the sun is off (the sun left in it?)";
}

// Raw Bayer point samples at stride 2, noise-free, the sun (~1.4 raw px) centred on a quad of
// each parity in turn: one time in four the sun's quad is a sample, otherwise only the R or B of
// a neighbour sample sees it (9:3:3:1 interpolation) and a peak search on G missed the sun,
// leaving that light in the cells (+590 % in the sun's cell, +66 % in its neighbour 9.3 deg
// away). Every cell (the sun's included) within 1 %, and the sun as from every superpixel.
TEST(SkyTable, BayerPointsAtStride2FindTheSunOnAnyQuad) {
  const Dome dome = Dome::geodesic(4);
  SimulatedCamera camera = twelve_bit_camera(512, "none");
  camera.bayer = true;
  std::vector<SkyTable> tables;
  for (const int s : {1, 2}) {
    SkyTableOptions o;
    o.cfa = Cfa::RGGB, o.stride_px = s, o.sampling = Sampling::Points;
    tables.push_back(SkyTable::build(camera.model, camera.R_enu_cam, dome, o));
  }
  for (int parity = 0; parity < 4; ++parity) {
    // Quad (152 + px, 96 + py) of the 256 x 256 superpixels (samples at stride 2: odd x and y),
    // at its centre in imager pixels.
    const int qx = 152 + (parity & 1), qy = 96 + (parity >> 1);
    const std::vector<Vector3d> v = camera.model.unproject({Eigen::Vector2d(2 * qx + 0.5, 2 * qy + 0.5)});
    SkyScene scene;
    scene.cie_type = 7;
    scene.sun_dir_enu = (camera.R_enu_cam * v[0]).normalized();
    scene.zenith_luminance_cd_m2 = 5000;
    const SkyTruth truth = sky_truth(scene, dome);
    const std::vector<BracketFrame> frames = expose_bracket(render_radiance(scene, camera), camera, {2e-6, 2e-4, 0.1});
    const SkyMeasurement every = measure_sky_bracket(tables[0], frames, camera.radiometry);
    const SkyMeasurement points = measure_sky_bracket(tables[1], frames, camera.radiometry);
    ASSERT_TRUE(every.sun.visible) << "quad " << qx << ", " << qy;
    EXPECT_TRUE(points.sun.visible) << "quad " << qx << ", " << qy << ": the sun missed at stride 2";
    // (The disc's threshold follows the mean sky, which the two samplings weigh differently.)
    EXPECT_NEAR(points.sun.illuminance_lux / every.sun.illuminance_lux, 1.0, 1e-3) << "quad " << qx << ", " << qy;
    EXPECT_NEAR(points.sun.centroid_px.x(), every.sun.centroid_px.x(), 0.05) << "quad " << qx << ", " << qy;
    EXPECT_NEAR(points.sun.centroid_px.y(), every.sun.centroid_px.y(), 0.05) << "quad " << qx << ", " << qy;
    double worst = 0;
    int worst_cell = -1;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
      const double rel = std::abs(points.S[i] / truth.S[i] - 1);
      if (rel > worst) worst = rel, worst_cell = static_cast<int>(i);
    }
    std::printf("quad %d, %d: worst cell %d (sun's %d) %.3f %%\n", qx, qy, worst_cell, dome.cell_of(scene.sun_dir_enu),
                100 * worst);
    EXPECT_LT(worst, 0.01) << "quad " << qx << ", " << qy << ": cell " << worst_cell;
  }
}

TEST(SkyTable, SunIsMeasuredAndTakenOut) {
  const Dome dome = Dome::geodesic(4);
  const auto model = all_sky_lens(1024);  // 0.2 deg per pixel: the disc spans about 3 px
  const Vector3d sun_dir = Vector3d(0.35, -0.42, 0.84).normalized();
  const double sun_radius = 0.2666 * kDeg, sun_sr = 2 * M_PI * (1 - std::cos(sun_radius));
  const double E_sun = 80000;  // lux, normal
  const double L_sun = E_sun / sun_sr;  // uniform disc (cos factor ~1)
  auto sky_and_sun = [&](const Vector3d& d) -> Vector3d {
    Vector3d L = smooth_sky(d);
    if (std::acos(std::clamp(d.dot(sun_dir), -1.0, 1.0)) < sun_radius) L += Vector3d::Constant(L_sun);
    return L;
  };
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const ImageF image = render(model, Eigen::Matrix3d::Identity(), sky_and_sun, 2, sun_dir, 2 * kDeg, 48);
  const SkyMeasurement m = measure_sky(table, image);
  ASSERT_TRUE(m.sun.visible);
  EXPECT_FALSE(m.sun.clipped);
  EXPECT_LT(std::acos(std::clamp(m.sun.dir_enu.dot(sun_dir), -1.0, 1.0)) / kDeg, 0.05) << "sun direction";
  EXPECT_NEAR(m.sun.illuminance_lux / E_sun, 1.0, 0.02) << "sun illuminance within 2 %";
  const int behind = dome.cell_of(sun_dir);
  const double truth = integrate_cell(dome.cell(behind), [](const Vector3d& d) { return smooth_sky(d).y(); });
  EXPECT_NEAR(m.S_rgb[behind].y() / truth, 1.0, 0.01) << "the cell behind the sun, sky filled in";
  EXPECT_GT(m.sun.filled_sr, sun_sr);
  const double horizontal_truth = E_sun * sun_dir.z();
  EXPECT_NEAR(m.horizontal_illuminance_lux - m.horizontal_illuminance_sky_lux, horizontal_truth, 0.02 * horizontal_truth);
}

// The sun where geometry is awkward: the zenith, on a cell edge, at a Voronoi vertex, low.
class SunPlacement : public testing::TestWithParam<int> {};

TEST_P(SunPlacement, AccurateAnywhere) {
  const Dome dome = Dome::geodesic(4);
  Vector3d sun_dir;
  switch (GetParam()) {
    case 0: sun_dir = Vector3d(0, 0, 1); break;                                                // zenith
    case 1: sun_dir = (dome.cell(7).polygon[0] + dome.cell(7).polygon[1]).normalized(); break;  // edge
    case 2: sun_dir = dome.cell(12).polygon[2]; break;                                         // vertex
    default: sun_dir = calib_direction(100, 4); break;                                          // low
  }
  const auto model = all_sky_lens(768);
  const double sun_radius = 0.2666 * kDeg, sun_sr = 2 * M_PI * (1 - std::cos(sun_radius));
  const double E_sun = 80000, L_sun = E_sun / sun_sr;
  auto sky = [&](const Vector3d& d) -> Vector3d { return d.z() < 0 ? Vector3d::Zero() : smooth_sky(d); };
  auto sky_and_sun = [&](const Vector3d& d) -> Vector3d {
    Vector3d L = sky(d);
    if (d.z() >= 0 && std::acos(std::clamp(d.dot(sun_dir), -1.0, 1.0)) < sun_radius) L += Vector3d::Constant(L_sun);
    return L;
  };
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const SkyMeasurement m = measure_sky(table, render(model, Eigen::Matrix3d::Identity(), sky_and_sun, 2, sun_dir, 2 * kDeg, 40));
  ASSERT_TRUE(m.sun.visible);
  EXPECT_LT(std::acos(std::clamp(m.sun.dir_enu.dot(sun_dir), -1.0, 1.0)) / kDeg, 0.05);
  EXPECT_NEAR(m.sun.illuminance_lux / E_sun, 1.0, 0.02);
  // Every cell the exclusion zone touches keeps its sky within 1 %.
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (std::acos(std::clamp(dome.cell(i).dir_enu.dot(sun_dir), -1.0, 1.0)) > dome.cell(i).radius_rad + 1 * kDeg) continue;
    const double truth = integrate_cell(dome.cell(i), [&](const Vector3d& d) { return sky(d).y(); });
    EXPECT_NEAR(m.S_rgb[i].y() / truth, 1.0, 0.01) << "cell " << i;
  }
}

INSTANTIATE_TEST_SUITE_P(Places, SunPlacement, testing::Values(0, 1, 2, 3));

TEST(SkyTable, SunAtTheHorizon) {
  // Half the disc below the horizon: still found, no NaN, the visible half measured.
  const Dome dome = Dome::geodesic(4);
  const Vector3d sun_dir = calib_direction(250, 0.05);
  const auto model = all_sky_lens(768);
  const double sun_radius = 0.2666 * kDeg, L_sun = 80000 / (2 * M_PI * (1 - std::cos(sun_radius)));
  auto sky_and_sun = [&](const Vector3d& d) -> Vector3d {
    if (d.z() < 0) return Vector3d::Zero();
    return smooth_sky(d) + (std::acos(std::clamp(d.dot(sun_dir), -1.0, 1.0)) < sun_radius ? Vector3d::Constant(L_sun) : Vector3d::Zero());
  };
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const SkyMeasurement m = measure_sky(table, render(model, Eigen::Matrix3d::Identity(), sky_and_sun, 2, sun_dir, 2 * kDeg, 40));
  ASSERT_TRUE(m.sun.visible);
  EXPECT_LT(std::acos(std::clamp(m.sun.dir_enu.dot(sun_dir), -1.0, 1.0)) / kDeg, 0.3);
  EXPECT_GT(m.sun.illuminance_lux, 0.3 * 80000);
  EXPECT_LT(m.sun.illuminance_lux, 0.7 * 80000);
  for (double s : m.S) EXPECT_TRUE(std::isfinite(s));
  EXPECT_TRUE(std::isfinite(m.horizontal_illuminance_lux));
}

TEST(SkyTable, ClippedSunIsFlaggedAndEstimated) {
  const Dome dome = Dome::geodesic(3);
  const auto model = all_sky_lens(512);
  const Vector3d sun_dir = Vector3d(-0.2, 0.3, 0.9).normalized();
  auto sky_and_sun = [&](const Vector3d& d) -> Vector3d {
    return std::acos(std::clamp(d.dot(sun_dir), -1.0, 1.0)) < 0.8 * kDeg ? Vector3d::Constant(2e6) : smooth_sky(d);
  };
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const ImageF image = render(model, Eigen::Matrix3d::Identity(), sky_and_sun, 2);
  std::vector<std::uint8_t> clipped(image.pixel_count(), 0);
  for (std::size_t p = 0; p < clipped.size(); ++p) clipped[p] = image.data[3 * p + 1] >= 2e6f;
  const SkyMeasurement m = measure_sky(table, image, &clipped);
  ASSERT_TRUE(m.sun.visible);
  EXPECT_TRUE(m.sun.clipped);
  EXPECT_TRUE(m.sun.estimated);
  EXPECT_NEAR(m.sun.illuminance_lux, clear_sky_direct_normal_lux(std::asin(m.sun.dir_enu.z()) / kDeg), 1e-6 * m.sun.illuminance_lux + 1);
  EXPECT_LT(std::acos(std::clamp(m.sun.dir_enu.dot(sun_dir), -1.0, 1.0)) / kDeg, 0.2);
  for (double s : m.S) EXPECT_TRUE(std::isfinite(s));
}

TEST(SkyTable, CameraPointingDownSeesNoSky) {
  const Dome dome = Dome::geodesic(3);
  Eigen::Matrix3d down = Eigen::Matrix3d::Identity();
  down(1, 1) = -1, down(2, 2) = -1;  // rotation by pi about x: z_cam points down
  const auto model = all_sky_lens(128);
  const SkyTable table = SkyTable::build(model, down, dome);
  // Pointing down, the image corners (118 deg off-axis) still see a band above the horizon,
  // never the sky above 28 deg.
  for (std::size_t i = 0; i < dome.size(); ++i) {
    double lowest = 90;
    for (const auto& v : dome.cell(i).polygon) lowest = std::min(lowest, std::asin(v.z()) / kDeg);
    if (lowest > 29) {
      EXPECT_EQ(table.coverage(i), 0) << "cell " << i;
    }
  }
  EXPECT_EQ(table.coverage(0), 0) << "the zenith is behind the camera";
  const SkyMeasurement m = measure_sky(table, render(model, down, smooth_sky, 1));
  for (std::size_t i = 0; i < dome.size(); ++i) {
    EXPECT_TRUE(std::isfinite(m.S[i]));
    if (m.coverage[i] == 0) {
      EXPECT_EQ(m.S[i], 0);
    }
  }
}

// Bright things that are not the sun: a disc below the horizon seen by a camera pointing down
// (found once as a "sun" at -4.5 deg elevation, flooded through ground pixels), and a bright
// patch far larger than any sun. Neither may be reported, and the cells stay as measured.
TEST(SkyTable, BrightThingsThatAreNotTheSun) {
  const Dome dome = Dome::geodesic(3);
  const auto model = all_sky_lens(256);
  Eigen::Matrix3d down = Eigen::Matrix3d::Identity();
  down(1, 1) = -1, down(2, 2) = -1;
  const Vector3d ground_spot = Vector3d(0.6, 0.0, -0.05).normalized();  // 2.9 deg below the horizon
  auto with_spot = [&](const Vector3d& d) -> Vector3d {
    Vector3d L = smooth_sky(d);
    if (std::acos(std::clamp(d.dot(ground_spot), -1.0, 1.0)) < 2 * kDeg) L += Vector3d::Constant(1e7);
    return L;
  };
  const SkyTable down_table = SkyTable::build(model, down, dome);
  const SkyMeasurement m_down = measure_sky(down_table, render(model, down, with_spot, 1));
  EXPECT_FALSE(m_down.sun.visible) << "a sun at elevation " << std::asin(m_down.sun.dir_enu.z()) / kDeg;
  for (double S : m_down.S) EXPECT_TRUE(std::isfinite(S));

  const Vector3d patch = Vector3d(0.3, 0.2, 0.93).normalized();
  auto with_patch = [&](const Vector3d& d) -> Vector3d {
    Vector3d L = smooth_sky(d);
    if (std::acos(std::clamp(d.dot(patch), -1.0, 1.0)) < 12 * kDeg) L *= 1000;
    return L;
  };
  const SkyTable up_table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const SkyMeasurement m_up = measure_sky(up_table, render(model, Eigen::Matrix3d::Identity(), with_patch, 1));
  EXPECT_FALSE(m_up.sun.visible) << "a 12 deg patch taken for the sun";
  // With no sun taken out, each cell is the plain integral of what it sees.
  const int cell = dome.cell_of(patch);
  const double truth = integrate_cell(dome.cell(cell), [&](const Vector3d& d) { return with_patch(d).y(); });
  EXPECT_NEAR(m_up.S_rgb[cell].y() / truth, 1.0, 0.02);
}

// The case that found it: a clear-sky bracket measured with the camera's R_enu_cam flipped (the
// rig mounted upside down in the site file). Only a thin band at the image rim sees sky; the
// sun's image lies in the ground. It was reported at -4.5 deg elevation after a 1.5 s flood.
TEST(SkyTable, UpsideDownRegistrationFindsNoSunInTheGround) {
  SkyScene scene;
  scene.cie_type = 12;
  scene.sun_dir_enu = Vector3d(0.541675220419702, -0.541675220419702, 0.6427876096865394);
  SimulatedCamera camera{all_sky_lens(512)};
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  camera.radiometry.scale = 0.0024807740014884646;  // as `skyshade sky simulate` picks
  camera.radiometry.gain_e_per_dn = 2.5;
  const std::vector<BracketFrame> frames = render_bracket(scene, camera, {1e-5, 1e-4, 1e-3, 1e-2, 1e-1});
  Eigen::Matrix3d flipped = Eigen::Matrix3d::Identity();
  flipped(1, 1) = -1, flipped(2, 2) = -1;
  const SkyTable table = SkyTable::build(camera.model, flipped, Dome::geodesic(4));
  const SkyMeasurement m = measure_sky_bracket(table, frames, camera.radiometry);
  if (m.sun.visible) {
    EXPECT_GE(std::asin(m.sun.dir_enu.z()) / kDeg, -0.5) << "a sun below the horizon";
  }
  for (double S : m.S) EXPECT_TRUE(std::isfinite(S));
}

// Raw Bayer brackets (RGGB, as the simulator writes them) through a superpixel table against the
// exact truth, next to the same scene rendered as RGB: S_i, the sun and the colour.
TEST(SkyTable, BayerSuperpixelsMatchTheTruth) {
  SkyScene scene;
  scene.cie_type = 7;
  scene.sun_dir_enu = Vector3d(-0.4, 0.55, 0.73).normalized();
  scene.sky_rgb = Vector3d(0.8, 1.0, 1.3);  // bluish: the channels must not be mixed up
  const Dome dome = Dome::geodesic(4);
  const SkyTruth truth = sky_truth(scene, dome);
  const std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2, 3.2e-1};
  auto run = [&](bool bayer) {
    SimulatedCamera camera{all_sky_lens(768)};
    camera.radiometry.black_level_dn = 64;
    camera.radiometry.saturation_dn = 4095;
    camera.radiometry.scale = 1;  // the disc (~1.5e9 cd/m^2) stays below saturation at 2 us
    camera.bayer = bayer;
    const std::vector<BracketFrame> frames = render_bracket(scene, camera, exposures);
    SkyTableOptions options;
    if (bayer) options.cfa = Cfa::RGGB;
    const SkyTable table = SkyTable::build(camera.model, Eigen::Matrix3d::Identity(), dome, options);
    if (bayer) {
      EXPECT_EQ(table.width_px(), 384);
    }
    return measure_sky_bracket(table, frames, camera.radiometry);
  };
  const SkyMeasurement rgb = run(false), raw = run(true);
  auto errors = [&](const SkyMeasurement& m, const char* what) {
    double sum_sq = 0, worst = 0;
    int n = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
      for (int c = 0; c < 3; ++c) {
        const double rel = m.S_rgb[i][c] / truth.S_rgb[i][c] - 1;
        sum_sq += rel * rel, worst = std::max(worst, std::abs(rel)), ++n;
      }
    }
    EXPECT_TRUE(m.sun.visible) << what;
    // At 768 px over 200 deg the disc is 2 px wide, one superpixel: its centroid is good to a
    // fraction of a superpixel only (0.52 deg). At 2048 px the Bayer path is within 0.01 deg
    // (tests/cli_contract_test.py).
    const double max_deg = std::string(what) == "Bayer" ? 0.2 : 0.05;
    EXPECT_LT(std::acos(std::clamp(m.sun.dir_enu.dot(truth.sun_dir_enu), -1.0, 1.0)) / kDeg, max_deg) << what;
    EXPECT_NEAR(m.sun.illuminance_lux / truth.sun_illuminance_lux, 1.0, 0.02) << what;
    return std::pair{std::sqrt(sum_sq / n), worst};
  };
  const auto [rgb_rms, rgb_worst] = errors(rgb, "RGB");
  const auto [raw_rms, raw_worst] = errors(raw, "Bayer");
  EXPECT_LT(raw_rms, 2e-3) << "per-channel S_i RMS, Bayer superpixels (RGB: " << rgb_rms << ")";
  EXPECT_LT(raw_worst, 1e-2) << "worst channel of a cell, Bayer (RGB: " << rgb_worst << ")";
  // The sun's centroid is reported in imager pixels in both.
  EXPECT_LT((raw.sun.centroid_px - rgb.sun.centroid_px).norm(), 1.0);
}

// Block means of a raw Bayer bracket (the default at stride > 1): each block's R and B pixels sit
// half a raw pixel off its centre, which a sky's gradient turns into an error the every-
// superpixel path (R and B interpolated 9:3:3:1 to the quad's centre) does not have; the merged
// R and B block means are therefore moved back to the centre (SkyTableOptions::
// centre_bayer_blocks). Noise-free frames of a steep sky (CIE 12, the sun at 30 deg), so the
// geometry is all there is, mosaicked from the same RGB render for every CFA layout (each moves
// R and B to a different side). Per channel and cell against the exact truth. Measured at 512 px
// (RGGB): every superpixel 0.027 % rms, |R - B| 0.022 %; stride-2 blocks centred 0.056 / 0.010 %,
// uncentred 0.289 / 0.571 %; RGB blocks over the same 4 x 4 raw pixels (stride 4) 0.043 %.
TEST(SkyTable, BayerBlockMeansAreCentredLikeTheSuperpixels) {
  SkyScene scene;
  scene.cie_type = 12;
  scene.sun_dir_enu = Vector3d(0.5, -0.6, 0.5).normalized();
  scene.sky_rgb = Vector3d(0.8, 1.0, 1.3);
  const Dome dome = Dome::geodesic(6);
  const SkyTruth truth = sky_truth(scene, dome);
  SimulatedCamera camera = twelve_bit_camera(512, "none");
  const std::vector<BracketFrame> rgb = render_bracket(scene, camera, {2e-6, 4e-5, 8e-4, 1.6e-2, 3.2e-1});
  // Per-channel relative error over the cells above 5 deg: {rms, mean |R - B|}.
  auto errors = [&](const SkyMeasurement& m) {
    double sum2 = 0, rb = 0;
    int n = 0, cells = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
      Vector3d rel;
      for (int c = 0; c < 3; ++c) rel[c] = m.S_rgb[i][c] / truth.S_rgb[i][c] - 1, sum2 += rel[c] * rel[c], ++n;
      rb += std::abs(rel[0] - rel[2]), ++cells;
    }
    return std::pair{std::sqrt(sum2 / n), rb / cells};
  };
  SkyTableOptions rgb_options;
  rgb_options.stride_px = 4;
  const double rgb_rms = errors(measure_sky_bracket(SkyTable::build(camera.model, camera.R_enu_cam, dome, rgb_options),
                                                    rgb, camera.radiometry)).first;
  for (const Cfa cfa : {Cfa::RGGB, Cfa::GRBG, Cfa::GBRG, Cfa::BGGR}) {
    // The mosaic: each raw pixel takes its CFA colour's channel of the RGB frame.
    // Channel at quad position dx + 2 dy (R 0, G 1, B 2).
    const std::array<int, 4> channel_at = cfa == Cfa::RGGB   ? std::array<int, 4>{0, 1, 1, 2}
                                          : cfa == Cfa::GRBG ? std::array<int, 4>{1, 0, 2, 1}
                                          : cfa == Cfa::GBRG ? std::array<int, 4>{1, 2, 0, 1}
                                                             : std::array<int, 4>{2, 1, 1, 0};
    std::vector<BracketFrame> raw = rgb;
    for (std::size_t k = 0; k < rgb.size(); ++k) {
      raw[k].image = Image16(512, 512, 1);
      for (int y = 0; y < 512; ++y)
        for (int x = 0; x < 512; ++x) *raw[k].image.pixel(x, y) = rgb[k].image.pixel(x, y)[channel_at[x % 2 + 2 * (y % 2)]];
    }
    auto measure = [&](int stride, Sampling sampling, bool centre, int threads = 1) {
      SkyTableOptions options;
      options.cfa = cfa;
      options.stride_px = stride;
      options.sampling = sampling;
      options.centre_bayer_blocks = centre;
      BracketMeasureOptions bo;
      bo.threads = threads;
      return measure_sky_bracket(SkyTable::build(camera.model, camera.R_enu_cam, dome, options), raw, camera.radiometry, bo);
    };
    const auto [exact_rms, exact_rb] = errors(measure(1, Sampling::Points, true));
    const SkyMeasurement centred = measure(2, Sampling::Blocks, true);
    const auto [centred_rms, centred_rb] = errors(centred);
    const auto [plain_rms, plain_rb] = errors(measure(2, Sampling::Blocks, false));
    const std::string name = to_string(cfa);
    std::printf("%s: every superpixel rms %.4f %%, |R - B| %.4f %%; stride-2 blocks centred %.4f / %.4f %%, "
                "uncentred %.4f / %.4f %%; RGB stride-4 blocks %.4f %%\n",
                name.c_str(), 100 * exact_rms, 100 * exact_rb, 100 * centred_rms, 100 * centred_rb, 100 * plain_rms,
                100 * plain_rb, 100 * rgb_rms);
    EXPECT_GT(plain_rb, 10 * exact_rb) << name << ": the case must show the half-pixel shift to mean anything";
    EXPECT_LT(centred_rb, exact_rb) << name << ": R against B, centred blocks against every superpixel";
    EXPECT_LT(centred_rms, 0.25 * plain_rms) << name;
    EXPECT_LT(centred_rms, 1.5 * rgb_rms) << name << ": against RGB blocks over the same raw pixels";
    // Bands of rows on two threads give the same values as one.
    const SkyMeasurement two = measure(2, Sampling::Blocks, true, 2);
    for (std::size_t i = 0; i < dome.size(); ++i) EXPECT_EQ(two.S_rgb[i], centred.S_rgb[i]) << name << " cell " << i;
  }
}

// Per-channel vignetting (Vignetting::channel_coefficients: a lens whose red falls off faster
// than its blue) is undone on every path, before the colour matrix: the every-pixel merge, block
// means, point samples (undone after their merge, through the matrix), raw Bayer superpixels and
// blocks. Each path measures the vignetted frames through the model that knows the falloffs as it
// measures frames without vignetting; with only the channels' mean falloff, R and B stay off.
// Measured (worst channel of a cell): RGB 0.018-0.024 %, Bayer superpixels 0.049 %, Bayer blocks
// 0.083 % (0.197 % before their R and B falloff was undone at the R and B centroids,
// Vignetting::channel_shift_px); the mean falloff alone leaves 4.1 %.
TEST(SkyTable, PerChannelVignettingIsUndoneOnEveryPath) {
  SkyScene scene;
  scene.cie_type = 7;
  scene.sun_dir_enu = Vector3d(0.5, -0.6, 0.5).normalized();
  scene.sky_rgb = Vector3d(0.8, 1.0, 1.3);
  const Dome dome = Dome::geodesic(4);
  SimulatedCamera camera = twelve_bit_camera(512, "none");
  camera.radiometry.camera_to_rgb << 1.2, -0.15, -0.05, -0.1, 1.15, -0.05, 0.0, -0.2, 1.2;  // not diagonal
  Vignetting v;
  v.centre_px = {255.5, 255.5};
  v.radius_px = 256;
  v.coefficients = {-0.35, 0.06};
  v.channel_coefficients = {std::vector<double>{-0.42, 0.08}, std::vector<double>{-0.35, 0.06}, std::vector<double>{-0.29, 0.04}};
  const std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2, 3.2e-1};
  struct Path {
    const char* name;
    bool bayer;
    int stride;
    Sampling sampling;
  };
  for (const Path& p : {Path{"RGB every pixel", false, 1, Sampling::Blocks}, Path{"RGB blocks 2", false, 2, Sampling::Blocks},
                        Path{"RGB points 2", false, 2, Sampling::Points}, Path{"Bayer superpixels", true, 1, Sampling::Points},
                        Path{"Bayer blocks 2", true, 2, Sampling::Blocks}}) {
    SimulatedCamera plain = camera, vignetted = camera;
    plain.bayer = vignetted.bayer = p.bayer;
    vignetted.radiometry.vignetting = v;
    RadiometricModel common = vignetted.radiometry;
    common.vignetting.channel_coefficients = {};
    SkyTableOptions o;
    if (p.bayer) o.cfa = Cfa::RGGB;
    o.stride_px = p.stride;
    o.sampling = p.sampling;
    const SkyTable table = SkyTable::build(camera.model, camera.R_enu_cam, dome, o);
    const SkyMeasurement ref = measure_sky_bracket(table, render_bracket(scene, plain, exposures), plain.radiometry);
    const std::vector<BracketFrame> frames = render_bracket(scene, vignetted, exposures);
    const SkyMeasurement per = measure_sky_bracket(table, frames, vignetted.radiometry);
    const SkyMeasurement one = measure_sky_bracket(table, frames, common);
    double worst_per = 0, worst_one = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg)) continue;
      for (int c = 0; c < 3; ++c) {
        worst_per = std::max(worst_per, std::abs(per.S_rgb[i][c] / ref.S_rgb[i][c] - 1));
        worst_one = std::max(worst_one, std::abs(one.S_rgb[i][c] / ref.S_rgb[i][c] - 1));
      }
    }
    std::printf("%s: worst channel of a cell against no vignetting: per-channel model %.4f %%, mean falloff %.3f %%\n",
                p.name, 100 * worst_per, 100 * worst_one);
    EXPECT_LT(worst_per, 1.2e-3) << p.name;
    EXPECT_GT(worst_one, 0.02) << p.name << ": the mean falloff must leave the colour error for the test to mean anything";
    EXPECT_LT(std::abs(per.horizontal_illuminance_lux / ref.horizontal_illuminance_lux - 1), 2e-3) << p.name;
  }
}

TEST(SkyTable, BayerRefusals) {
  EXPECT_EQ(cfa_from_string("GRBG"), Cfa::GRBG);
  EXPECT_THROW(cfa_from_string("RGBG"), InvalidArgument);
  BracketFrame rgb;
  rgb.image = Image16(8, 8, 3);
  rgb.exposure_s = 1e-3;
  EXPECT_THROW(bin_bayer({rgb}, Cfa::RGGB), InvalidArgument) << "a 3-channel frame is not a mosaic";
  BracketFrame raw;
  raw.image = Image16(8, 6, 1);
  raw.exposure_s = 1e-3;
  EXPECT_THROW(bin_bayer({raw}, Cfa::None), InvalidArgument);
  EXPECT_THROW(bin_bayer({raw}, Cfa::RGGB, 0, 0, 5, 3), InvalidArgument) << "outside the 4x3 superpixels";
  // Binning: R, mean G (rounded alternately), B of each quad, for each pattern.
  for (int k = 0; k < 48; ++k) raw.image.data[static_cast<std::size_t>(k)] = static_cast<std::uint16_t>(100 + k);
  // Row k holds 100 + 8k .. 107 + 8k: a linear ramp, so every channel at an interior quad's
  // centre is the ramp there, 100 + (x + 0.5) + 8 (y + 0.5).
  for (Cfa cfa : {Cfa::RGGB, Cfa::GRBG, Cfa::GBRG, Cfa::BGGR}) {
    const std::vector<BracketFrame> bq = bin_bayer({raw}, cfa);
    ASSERT_EQ(bq[0].image.width, 4);
    ASSERT_EQ(bq[0].image.height, 3);
    const std::uint16_t* q = bq[0].image.pixel(1, 1);  // quad at (2, 2): centre 122.5
    EXPECT_NEAR(q[0], 122.5, 0.5) << to_string(cfa);
    EXPECT_EQ(q[1], 122) << to_string(cfa);  // (119 + 126) / 2, rounded down on an even superpixel
    EXPECT_NEAR(q[2], 122.5, 0.5) << to_string(cfa);
  }
  EXPECT_EQ(bin_bayer({raw}, Cfa::RGGB)[0].image.pixel(0, 1)[1], 121) << "rounded up on an odd superpixel";
  // A clipped neighbour makes the value clipped.
  BracketFrame hot = raw;
  hot.image.data[2 * 8 + 4] = 4095;  // R at (4, 2)
  EXPECT_EQ(bin_bayer({hot}, Cfa::RGGB, 0, 0, 0, 0, 4095)[0].image.pixel(1, 1)[0], 4095);
  // A Bayer table takes raw frames only.
  const auto model = all_sky_lens(64);
  SkyTableOptions options;
  options.cfa = Cfa::RGGB;
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), Dome::geodesic(2), options);
  BracketFrame wrong;
  wrong.image = Image16(64, 64, 3, 1000);
  wrong.exposure_s = 1e-3;
  RadiometricModel radiometry;
  radiometry.saturation_dn = 4095;
  EXPECT_THROW(measure_sky_bracket(table, {wrong}, radiometry), InvalidArgument);
  EXPECT_THROW(measure_sky(table, ImageF(64, 64, 3)), InvalidArgument) << "merged frames must be binned";
}

TEST(SkyTable, TiltedCameraAndSkylineMask) {
  const Dome dome = Dome::geodesic(4);
  const Eigen::Matrix3d tilt = Eigen::AngleAxisd(30 * kDeg, Vector3d::UnitX()).toRotationMatrix();
  const auto model = all_sky_lens(384);
  SkyTableOptions options;
  options.horizon_elevation_deg = {10, 10, 10, 10};  // a 10 deg skyline all round
  const SkyTable table = SkyTable::build(model, tilt, dome, options);
  const SkyMeasurement m = measure_sky(table, render(model, tilt, smooth_sky));
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const double elevation = std::asin(dome.cell(i).dir_enu.z()) / kDeg;
    if (elevation > 25 && m.coverage[i] > 0.999) {
      const double truth = integrate_cell(dome.cell(i), [](const Vector3d& d) { return smooth_sky(d).y(); });
      EXPECT_NEAR(m.S_rgb[i].y() / truth, 1.0, 5e-3) << "cell " << i;
    }
    bool below = true;
    for (const auto& v : dome.cell(i).polygon) below = below && std::asin(v.z()) / kDeg < 9.9;
    if (below) {
      EXPECT_EQ(m.coverage[i], 0) << "cell " << i << " lies under the skyline";
    }
  }
}

// A 12-bit bracket of a rendered radiance image, by hand (linear sensor, no noise).
std::vector<BracketFrame> bracket_of(const ImageF& radiance, const RadiometricModel& r, const std::vector<double>& t) {
  std::vector<BracketFrame> frames;
  for (double exposure : t) {
    BracketFrame f;
    f.exposure_s = exposure;
    f.image = Image16(radiance.width, radiance.height, 3);
    for (int y = 0; y < radiance.height; ++y)
      for (int x = 0; x < radiance.width; ++x)
        for (int c = 0; c < 3; ++c) {
          const double v = r.vignetting.at(x, y);
          const double dn = static_cast<double>(radiance.pixel(x, y)[c]) * exposure * v / r.scale + r.black_level_dn;
          f.image.pixel(x, y)[c] = static_cast<std::uint16_t>(std::clamp(std::round(dn), 0.0, r.saturation_dn));
        }
    frames.push_back(std::move(f));
  }
  return frames;
}

TEST(SkyTable, BracketPathEqualsMergeThenReduce) {
  const Dome dome = Dome::geodesic(4);
  const auto model = all_sky_lens(512);
  const Vector3d sun_dir = calib_direction(200, 35);
  const double sun_radius = 0.6 * kDeg, L_sun = 1e7;
  auto sky_and_sun = [&](const Vector3d& d) -> Vector3d {
    return smooth_sky(d) + (std::acos(std::clamp(d.dot(sun_dir), -1.0, 1.0)) < sun_radius ? Vector3d::Constant(L_sun) : Vector3d::Zero());
  };
  const ImageF radiance = render(model, Eigen::Matrix3d::Identity(), sky_and_sun, 2, sun_dir, 2 * kDeg, 16);
  RadiometricModel r;
  r.black_level_dn = 64;
  r.saturation_dn = 4095;
  r.scale = 1;
  r.vignetting.centre_px = {255.5, 255.5};
  r.vignetting.radius_px = 256;
  r.vignetting.coefficients = {-0.2};
  const auto frames = bracket_of(radiance, r, {2e-4, 4e-3, 8e-2, 1.6});
  // Stride 1: the same per-pixel merge, so to float rounding (1e-5). Block tables (stride 2, 4)
  // merge each block's mean DN, rounded to a whole DN (half to even, so unbiased), and a block
  // with one pixel at the saturation cut of an exposure takes the next shorter one (20x fewer
  // DN, whose rounding on this smooth noise-free sky is correlated from pixel to pixel) where the
  // per-pixel merge still uses the longer one for the block's other pixels: measured 0.8e-4 at
  // stride 2 and 1.0e-4 at stride 4 in the worst cell; 2.5e-4 bounds that DN rounding (a block
  // centre half a pixel off in the vignetting would give ~4e-4, a wrong weight or sun removal
  // 1e-3 or more).
  for (int stride : {1, 2, 4}) {
    const double tolerance = stride == 1 ? 1e-5 : 2.5e-4;
    for (int threads : {1, 2}) {
      SCOPED_TRACE(testing::Message() << "stride " << stride << " threads " << threads);
      SkyTableOptions options;
      options.stride_px = stride;
      const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome, options);
      const MergeResult merged = merge_bracket(frames, r);
      const SkyMeasurement two_stage = measure_sky(table, merged.radiance, &merged.clipped);
      BracketMeasureOptions bo;
      bo.threads = threads;
      BracketWorkspace workspace;
      for (int repeat = 0; repeat < 2; ++repeat) {  // the second run reuses the workspace
        const SkyMeasurement fused = measure_sky_bracket(table, frames, r, bo, &workspace);
        ASSERT_EQ(fused.sun.visible, two_stage.sun.visible);
        EXPECT_LT(std::acos(std::clamp(fused.sun.dir_enu.dot(two_stage.sun.dir_enu), -1.0, 1.0)) / kDeg, 1e-6);
        EXPECT_NEAR(fused.sun.illuminance_lux, two_stage.sun.illuminance_lux, tolerance * two_stage.sun.illuminance_lux);
        EXPECT_NEAR(fused.horizontal_illuminance_lux, two_stage.horizontal_illuminance_lux,
                    tolerance * two_stage.horizontal_illuminance_lux);
        double worst = 0;
        for (std::size_t i = 0; i < dome.size(); ++i) {
          EXPECT_NEAR(fused.S[i], two_stage.S[i], tolerance * two_stage.S[i]) << "cell " << i << " el " << std::asin(dome.cell(i).dir_enu.z()) / kDeg << " from sun " << std::acos(std::clamp(dome.cell(i).dir_enu.dot(sun_dir), -1.0, 1.0)) / kDeg << " coverage " << fused.coverage[i];
          worst = std::max(worst, std::abs(fused.S[i] / two_stage.S[i] - 1));
        }
        if (repeat == 0) std::printf("stride %d, %d threads: fused vs two-stage S within %.2e; sky H %.3f %.3f sun E %.3f %.3f\n", stride, threads, worst, fused.horizontal_illuminance_sky_lux, two_stage.horizontal_illuminance_sky_lux, fused.sun.illuminance_lux, two_stage.sun.illuminance_lux);
      }
    }
  }
}

// The block means' vector folds (fold_q, the Bayer halving fold; AVX2 and baseline clones)
// against the scalar folds (SKYSHADE_SCALAR_BLOCKS) on a noisy bracket with saturated, zero and
// hot pixels, at odd sizes (partial blocks, block rows whose spans are no multiple of the vector
// width): the means are integers, so everything after them must be identical.
TEST(SkyTable, VectorBlockFoldsEqualTheScalarOnes) {
  SkyScene scene;
  scene.cie_type = 12;
  scene.sun_dir_enu = Vector3d(0.3, -0.4, 0.87).normalized();
  const Dome dome = Dome::geodesic(4);
  const std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2};
  for (const bool bayer : {false, true}) {
    // Odd, non-square imagers (a 200 deg lens centred off the middle).
    const int W = bayer ? 418 : 211, H = bayer ? 362 : 183;
    const double f = (bayer ? 362 : 183) / (4 * std::tan(200.0 * kDeg / 4));
    SimulatedCamera camera{calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, W / 2.0 - 3, H / 2.0 + 2}, W, H)};
    camera.radiometry.black_level_dn = 64;
    camera.radiometry.saturation_dn = 4095;
    camera.radiometry.scale = 1;
    camera.bayer = bayer;
    camera.supersample = 1;
    std::vector<BracketFrame> frames = render_bracket(scene, camera, exposures);
    std::uint32_t state = 12345;
    auto next = [&] { return state = state * 1664525u + 1013904223u; };
    for (BracketFrame& frame : frames)
      for (std::uint16_t& v : frame.image.data) {
        const std::uint32_t r = next() >> 8;
        if (r % 97 == 0) v = 4095;           // saturated
        else if (r % 89 == 0) v = 0;         // dead / below black
        else if (r % 211 == 0) v = 65535;    // above the bit depth (a corrupt value)
      }
    for (const int stride : bayer ? std::vector<int>{1, 2, 3, 4} : std::vector<int>{2, 3, 4, 8}) {
      SkyTableOptions options;
      options.stride_px = stride;
      if (bayer) options.cfa = Cfa::RGGB;
      const SkyTable table = SkyTable::build(camera.model, Eigen::Matrix3d::Identity(), dome, options);
      for (const bool avx2 : {true, false}) {
        for (const int threads : {1, 2}) {
          SCOPED_TRACE(testing::Message() << (bayer ? "Bayer" : "RGB") << " stride " << stride << " avx2 " << avx2
                                          << " threads " << threads);
          if (!avx2) setenv("SKYSHADE_DISABLE_AVX2", "1", 1);
          BracketMeasureOptions bo;
          bo.threads = threads;
          const SkyMeasurement vec = measure_sky_bracket(table, frames, camera.radiometry, bo);
          setenv("SKYSHADE_SCALAR_BLOCKS", "1", 1);
          const SkyMeasurement scalar = measure_sky_bracket(table, frames, camera.radiometry, bo);
          unsetenv("SKYSHADE_SCALAR_BLOCKS");
          unsetenv("SKYSHADE_DISABLE_AVX2");
          ASSERT_EQ(vec.S_rgb.size(), scalar.S_rgb.size());
          for (std::size_t i = 0; i < vec.S_rgb.size(); ++i)
            for (int c = 0; c < 3; ++c) ASSERT_EQ(vec.S_rgb[i][c], scalar.S_rgb[i][c]) << "cell " << i << " channel " << c;
          EXPECT_EQ(vec.samples_clipped, scalar.samples_clipped);
          EXPECT_EQ(vec.sun.visible, scalar.sun.visible);
          EXPECT_EQ(vec.sun.illuminance_lux, scalar.sun.illuminance_lux);
          EXPECT_EQ(vec.horizontal_illuminance_lux, scalar.horizontal_illuminance_lux);
        }
      }
    }
  }
}

TEST(SkyTable, RefusesBadInput) {
  const Dome dome = Dome::geodesic(2);
  const auto model = all_sky_lens(64);
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  ImageF image(64, 64, 3, 100.0f);
  EXPECT_NO_THROW(measure_sky(table, image));
  image.pixel(32, 20)[1] = NAN;
  try {
    measure_sky(table, image);
    ADD_FAILURE() << "NaN radiance accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("(32, 20)"), std::string::npos) << e.what();
  }
  EXPECT_THROW(measure_sky(table, ImageF(63, 64, 3)), InvalidArgument);
  EXPECT_THROW(measure_sky(table, ImageF(64, 64, 1)), InvalidArgument);
  Eigen::Matrix3d not_rotation = Eigen::Matrix3d::Identity() * 2;
  EXPECT_THROW(SkyTable::build(model, not_rotation, dome), InvalidArgument);
  SkyTableOptions bad;
  bad.stride_px = 0;
  EXPECT_THROW(SkyTable::build(model, Eigen::Matrix3d::Identity(), dome, bad), InvalidArgument);
  // Night: an all-zero sky gives zeros, no sun, no NaN.
  const SkyMeasurement night = measure_sky(table, ImageF(64, 64, 3, 0.0f));
  EXPECT_FALSE(night.sun.visible);
  for (double s : night.S) EXPECT_EQ(s, 0);
  // Block tables (the default at stride > 1) refuse the same: NaN in a block, wrong sizes, a
  // bracket frame of another size or channel count.
  SkyTableOptions blocks;
  blocks.stride_px = 4;
  const SkyTable block_table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome, blocks);
  ASSERT_TRUE(block_table.block_sampling());
  EXPECT_THROW(measure_sky(block_table, image), InvalidArgument);  // the NaN at (32, 20)
  EXPECT_THROW(measure_sky(block_table, ImageF(63, 64, 3)), InvalidArgument);
  RadiometricModel r;
  r.black_level_dn = 64;
  r.saturation_dn = 4095;
  BracketFrame f;
  f.exposure_s = 1e-3, f.path = "f.png";
  f.image = Image16(64, 64, 3, 1000);
  EXPECT_NO_THROW(measure_sky_bracket(block_table, {f}, r));
  BracketFrame g = f;
  g.image = Image16(64, 60, 3, 1000);
  EXPECT_THROW(measure_sky_bracket(block_table, {f, g}, r), InvalidArgument);
  g.image = Image16(64, 64, 2, 1000);
  EXPECT_THROW(measure_sky_bracket(block_table, {g}, r), InvalidArgument);
  EXPECT_THROW(measure_sky_bracket(block_table, {}, r), InvalidArgument);
}

// Issue 28: an all-saturated bracket gave 6.3e9 lux without a word, and a radiometric scale of
// 1e308 gave S_rgb null and a NaN horizontal illuminance.
TEST(SkyTable, SaturatedBracketWarnsAndOverflowIsRefused) {
  const Dome dome = Dome::geodesic(2);
  const auto model = all_sky_lens(96);
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const ImageF radiance = render(model, Eigen::Matrix3d::Identity(), smooth_sky, 1);
  RadiometricModel r;
  r.black_level_dn = 64;
  r.saturation_dn = 4095;
  r.scale = 1;
  // Well exposed: nothing clipped, no warning.
  const SkyMeasurement ok = measure_sky_bracket(table, bracket_of(radiance, r, {1e-3, 1e-2, 1e-1}), r);
  EXPECT_GT(ok.samples, 0U);
  EXPECT_EQ(ok.samples_clipped, 0U);
  EXPECT_TRUE(ok.warnings.empty());
  // Every exposure far too long: every sample clipped, a lower bound, and a warning that says so.
  const SkyMeasurement saturated = measure_sky_bracket(table, bracket_of(radiance, r, {10, 20}), r);
  EXPECT_EQ(saturated.samples_clipped, saturated.samples);
  ASSERT_EQ(saturated.warnings.size(), 1U);
  EXPECT_NE(saturated.warnings[0].find("every exposure is saturated at 100.0 % of the sky pixels"), std::string::npos)
      << saturated.warnings[0];
  // A scale the model accepts (finite, > 0: RadiometricModel::load refuses it, validate() does
  // not) but whose radiances overflow: refused, never NaN or null in the output.
  RadiometricModel huge = r;
  huge.scale = 1e308;
  try {
    measure_sky_bracket(table, bracket_of(radiance, r, {1e-3, 1e-2, 1e-1}), huge);
    ADD_FAILURE() << "an overflowing measurement accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("is not finite"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace skyshade::luminance

namespace skyshade::luminance {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

// auto_stride_px keeps samples <= 0.6 deg apart at the image centre: 4 on the 2048-px 200-deg
// fisheye (0.13 deg/px), where bench_luminance measured stride 4 inside every accuracy goal;
// a coarser imager gets less; a CFA's superpixels count twice.
TEST(SkyTable, AutoStrideFollowsThePixelSpacing) {
  const calib::CameraModel fine = calib::CameraModel::load(std::string(SKYSHADE_FIXTURES_DIR) + "/camera-models/fisheye200-splined.cameramodel");
  EXPECT_EQ(auto_stride_px(fine), 4);
  EXPECT_EQ(auto_stride_px(fine, Cfa::RGGB), 2);
  const calib::CameraModel coarse = calib::CameraModel::load(std::string(SKYSHADE_FIXTURES_DIR) + "/camera-models/allsky768-stereographic.cameramodel");
  EXPECT_LT(auto_stride_px(coarse), 4);
  EXPECT_GE(auto_stride_px(coarse), 1);
  EXPECT_EQ(auto_stride_px(fine, Cfa::None, 10.0), 4);
  EXPECT_EQ(auto_stride_px(fine, Cfa::None, 0.01), 1);
  EXPECT_THROW(auto_stride_px(fine, Cfa::None, 0.0), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::luminance
