#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <random>
#include <string>
#include <thread>
#include <tuple>

#include "skyshade/calib/sun.hpp"
#include "skyshade/error.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "test_paths.hpp"

namespace skyshade::luminance {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

using Eigen::Vector3d;
constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180;

double lum(const Vector3d& c) { return 0.2126 * c.x() + 0.7152 * c.y() + 0.0722 * c.z(); }
Vector3d dir(double azimuth_deg, double elevation_deg) {
  return calib::enu_from_azimuth_elevation(azimuth_deg, elevation_deg);
}

// A small 200-degree all-sky camera (splined stereographic, no distortion), 256 x 256. With
// 16 x 12 knots the spline's domain ends inside the imager (a rim of invalid pixels); 16 x 16
// covers it all.
calib::CameraModel small_fisheye(int size = 256, int knots_y = 12) {
  const std::string lens = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=" + std::to_string(knots_y) + "_fov_x_deg=200";
  const double f = size / (4 * std::tan(100 * kDeg / 2));
  std::vector<double> intrinsics = {f, f, (size - 1) / 2.0 + 0.3, (size - 1) / 2.0 - 0.2};
  intrinsics.resize(4 + 2 * 16 * static_cast<std::size_t>(knots_y), 0.0);
  return calib::CameraModel::from_parameters(lens, intrinsics, size, size);
}

SimulatedCamera test_camera(int size = 256, int knots_y = 12) {
  SimulatedCamera camera{small_fisheye(size, knots_y)};
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  camera.radiometry.scale = 5000 * 1e-3 / 2000;  // the zenith at 1 ms near 2000 DN
  camera.radiometry.read_noise_dn = 2;
  camera.radiometry.gain_e_per_dn = 1;
  camera.supersample = 2;
  return camera;
}

SkyScene clear_sky(double azimuth = 135, double elevation = 40) {
  SkyScene s;
  s.cie_type = 12;
  s.sun_dir_enu = dir(azimuth, elevation);
  return s;
}

// Iterated Gauss-Legendre over [lo, hi] split in `pieces`.
template <typename F>
double integrate_1d(double lo, double hi, int pieces, F&& f) {
  static constexpr double x[8] = {-0.9602898564975363, -0.7966664774136267, -0.5255324099163290, -0.1834346424956498,
                                  0.1834346424956498,  0.5255324099163290,  0.7966664774136267,  0.9602898564975363};
  static constexpr double w[8] = {0.1012285362903763, 0.2223810344533745, 0.3137066458778873, 0.3626837833783620,
                                  0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763};
  double sum = 0;
  const double h = (hi - lo) / pieces;
  for (int p = 0; p < pieces; ++p)
    for (int i = 0; i < 8; ++i) sum += 0.5 * h * w[i] * f(lo + (p + 0.5) * h + 0.5 * h * x[i]);
  return sum;
}

// --- CIE sky ---------------------------------------------------------------------------------

TEST(CieSky, CheckValuesFromTheStandard) {
  // Sun at zenith 50 deg; element at zenith 60 deg, same azimuth (chi = 10 deg) and opposite.
  const auto at = [](int type, double daz_deg) {
    const double z = 60 * kDeg, zs = 50 * kDeg;
    const double chi = std::acos(std::cos(z) * std::cos(zs) + std::sin(z) * std::sin(zs) * std::cos(daz_deg * kDeg));
    return cie_relative_luminance(CieSkyParameters::of_type(type), z, chi, zs);
  };
  EXPECT_NEAR(at(1, 0), 0.6652, 1e-4);
  EXPECT_NEAR(at(7, 0), 2.7832, 1e-4);
  EXPECT_NEAR(at(12, 0), 6.8744, 1e-4);
  EXPECT_NEAR(at(15, 0), 10.1619, 1e-4);
  EXPECT_NEAR(at(12, 180), 0.9402, 1e-4);
  // The same through a scene, by direction: sun at azimuth 30, element at azimuth 30 / 210.
  for (const auto& [type, daz, expected] : {std::tuple{1, 0, 0.6652}, {7, 0, 2.7832}, {12, 0, 6.8744},
                                            {15, 0, 10.1619}, {12, 180, 0.9402}}) {
    SkyScene s;
    s.cie_type = type;
    s.sun_dir_enu = dir(30, 40);
    s.zenith_luminance_cd_m2 = 1000;
    const SkyEvaluator ev(s);
    EXPECT_NEAR(ev.open_sky_luminance(dir(30 + daz, 30)) / 1000, expected, 1e-4) << "type " << type;
    EXPECT_NEAR(ev.open_sky_luminance(Vector3d::UnitZ()), 1000, 1e-9) << "zenith is L_z";
  }
}

TEST(CieSky, HorizonIsTheLimitAndEveryTypeIsPositive) {
  for (int type = 1; type <= 15; ++type) {
    const CieSkyParameters p = CieSkyParameters::of_type(type);
    const double zs = 30 * kDeg;
    const double at_horizon = cie_relative_luminance(p, kPi / 2, 1.0, zs);
    EXPECT_NEAR(at_horizon, cie_relative_luminance(p, kPi / 2 - 1e-9, 1.0, zs), 1e-12);
    for (double chi = 0; chi <= kPi; chi += 0.01) EXPECT_GT(cie_relative_luminance(p, 1.0, chi, zs), 0) << type;
  }
  EXPECT_THROW(CieSkyParameters::of_type(0), InvalidArgument);
  EXPECT_THROW(CieSkyParameters::of_type(16), InvalidArgument);
}

TEST(CieSky, EveryTypeIntegratesToAFinitePositiveHorizontalIlluminance) {
  const Dome dome = Dome::geodesic(4);
  double overcast = 0, clear = 0;
  for (int type = 1; type <= 15; ++type) {
    SkyScene s = clear_sky(135, 35);
    s.cie_type = type;
    const SkyTruth t = sky_truth(s, dome);
    EXPECT_TRUE(std::isfinite(t.horizontal_illuminance_sky_lux));
    EXPECT_GT(t.horizontal_illuminance_sky_lux, 0) << "type " << type;
    // L_z pi is a uniform sky's; the CIE skies are within a small factor of it.
    EXPECT_GT(t.horizontal_illuminance_sky_lux, 0.3 * kPi * 5000) << "type " << type;
    EXPECT_LT(t.horizontal_illuminance_sky_lux, 5.0 * kPi * 5000) << "type " << type;
    EXPECT_NEAR(t.horizontal_illuminance_lux, t.horizontal_illuminance_sky_lux + 80000 * std::sin(35 * kDeg), 1e-6 * t.horizontal_illuminance_lux);
    for (std::size_t i = 0; i < dome.size(); ++i) {
      EXPECT_TRUE(std::isfinite(t.S[i]) && t.S[i] > 0) << "type " << type << " cell " << i;
    }
    if (type == 5) {
      EXPECT_NEAR(t.horizontal_illuminance_sky_lux, kPi * 5000, 1e-9 * kPi * 5000) << "uniform sky: pi L";
    }
    if (type == 1) overcast = t.horizontal_illuminance_sky_lux;
    if (type == 12) clear = t.horizontal_illuminance_sky_lux;
  }
  EXPECT_GT(overcast, 0);
  EXPECT_GT(clear, 0);
}

// --- Sun disc --------------------------------------------------------------------------------

TEST(SunDisc, NormalisedToTheIlluminance) {
  SkyScene s = clear_sky(200, 50);
  const SkyEvaluator ev(s);
  // Independent: integrate L cos over the disc on a polar grid about the sun.
  const Vector3d sun = ev.sun_dir();
  const Vector3d e1 = Vector3d::UnitZ().cross(sun).normalized(), e2 = sun.cross(e1);
  const double R = s.sun_radius_deg * kDeg;
  const double E = integrate_1d(0, R, 64, [&](double theta) {
    return integrate_1d(0, 2 * kPi, 4, [&](double psi) {
      const Vector3d d = std::cos(theta) * sun + std::sin(theta) * (std::cos(psi) * e1 + std::sin(psi) * e2);
      return lum(ev.sun_radiance(d.normalized())) * std::cos(theta) * std::sin(theta);
    });
  });
  EXPECT_NEAR(E, 80000, 80000 * 2e-5);  // the square-root limb limits the grid, not the model
  // FACTS: ~6.8e-5 sr, 80 klx -> ~1.2e9 cd/m^2 mean; limb darkening 0.6 makes the centre 1/0.8 of it.
  const double omega = 2 * kPi * (1 - std::cos(R));
  EXPECT_NEAR(omega, 6.8e-5, 0.1e-5);
  EXPECT_NEAR(ev.sun_centre_luminance_cd_m2() * (1 - 0.6 / 3), 80000 / omega, 80000 / omega * 1e-4);
  // Without limb darkening the normalisation is analytic: E = L pi sin^2 R.
  s.limb_darkening = 0;
  EXPECT_NEAR(SkyEvaluator(s).sun_centre_luminance_cd_m2(), 80000 / (kPi * std::sin(R) * std::sin(R)), 1e-6);
  // Outside the disc: nothing; edge darker than the centre by 1 - u.
  s.limb_darkening = 0.6;
  const SkyEvaluator ev2(s);
  EXPECT_EQ(ev2.sun_radiance(((std::cos(1.01 * R) * sun + std::sin(1.01 * R) * e1)).normalized()).norm(), 0);
  const double edge = lum(ev2.sun_radiance((std::cos(0.99999 * R) * sun + std::sin(0.99999 * R) * e1).normalized()));
  EXPECT_NEAR(edge / ev2.sun_centre_luminance_cd_m2(), 0.4, 0.01);
}

TEST(Scene, ColoursAreScaledToUnitLuminance) {
  SkyScene s = clear_sky();
  s.sky_rgb = Vector3d(2, 1, 0.5);
  s.sun_rgb = Vector3d(1, 0.9, 0.7);
  const SkyEvaluator ev(s);
  const Vector3d d = dir(10, 60);
  const Vector3d L = ev.sky_radiance(d);
  EXPECT_NEAR(lum(L), ev.open_sky_luminance(d), 1e-9 * lum(L));
  EXPECT_NEAR(L.x() / L.y(), 2, 1e-12);
  const Vector3d sun = ev.sun_radiance(ev.sun_dir());
  EXPECT_NEAR(lum(sun), ev.sun_centre_luminance_cd_m2(), 1e-6 * lum(sun));
  EXPECT_NEAR(sun.z() / sun.x(), 0.7, 1e-12);
  EXPECT_EQ(ev.radiance(dir(0, -1)).norm(), 0) << "below the horizon";
  // The per-call API agrees with the evaluator and normalises its argument.
  EXPECT_NEAR((s.sky_radiance(3 * d) - L).norm(), 0, 1e-9 * L.norm());
}

// --- Truth -----------------------------------------------------------------------------------

SkyScene obstructed_sky() {
  SkyScene s = clear_sky(135, 40);
  // A skyline from 0 to 25 deg with kinks, and a grey-green obstruction.
  s.horizon_elevation_deg = {5, 12, 25, 18, 3, 0, 8, 15, 10, 22, 6, 2};
  s.obstruction_rgb_cd_m2 = Vector3d(300, 500, 200);
  return s;
}

TEST(Truth, CellsMatchABruteForceGrid) {
  const Dome dome = Dome::geodesic(3);
  const SkyScene s = obstructed_sky();
  const SkyTruth truth = sky_truth(s, dome);
  const SkyEvaluator ev(s);
  // Midpoint grid in (azimuth, elevation), every sample binned into its cell by the dome's own
  // lookup: independent of the quadrature's geometry and of its skyline cutting.
  const int na = 3600, ne = 900;
  std::vector<Vector3d> S(dome.size(), Vector3d::Zero());
  std::vector<double> horizontal(1, 0);
  for (int j = 0; j < ne; ++j) {
    const double el = (j + 0.5) * 90.0 / ne;
    const double dA = (2 * kPi / na) * (kPi / 2 / ne) * std::cos(el * kDeg);
    for (int i = 0; i < na; ++i) {
      const Vector3d d = dir((i + 0.5) * 360.0 / na, el);
      const int c = dome.cell_of(d);
      const Vector3d L = ev.sky_radiance(d);
      S[static_cast<std::size_t>(c)] += L * dA;
      horizontal[0] += lum(L) * d.z() * dA;
    }
  }
  double worst = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const double rel = std::abs(lum(S[i]) / truth.S[i] - 1);
    worst = std::max(worst, rel);
    EXPECT_LT(rel, 2e-3) << "cell " << i;
    EXPECT_LT((S[i] - truth.S_rgb[i]).cwiseAbs().maxCoeff(), 2e-3 * truth.S_rgb[i].maxCoeff()) << "cell " << i;
  }
  EXPECT_NEAR(horizontal[0], truth.horizontal_illuminance_sky_lux, 1e-4 * truth.horizontal_illuminance_sky_lux);
  std::printf("  brute-force grid %dx%d: worst cell |S_grid / S_truth - 1| = %.2e\n", na, ne, worst);
}

TEST(Truth, ConvergedToTheStatedTolerance) {
  const Dome dome = Dome::geodesic(8);
  for (const SkyScene& s : {clear_sky(135, 40), obstructed_sky()}) {
    SkyScene sharp = s;
    sharp.cie_type = 15;  // the steepest circumsolar peak
    const auto t0 = std::chrono::steady_clock::now();
    const SkyTruth truth = sky_truth(sharp, dome);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (s.horizon_elevation_deg.empty()) {  // the easy case: the estimate only
      EXPECT_LE(truth.max_relative_error_estimate, 1e-6);
      std::printf("  open: %zu cells, %zu triangles, %.3f s; estimate %.1e\n", dome.size(), truth.triangles, seconds,
                  truth.max_relative_error_estimate);
      continue;
    }
    SkyTruthOptions tight;
    tight.relative_tolerance = 3e-8;
    const SkyTruth reference = sky_truth(sharp, dome, tight);
    EXPECT_LE(truth.max_relative_error_estimate, 1e-6);
    double worst = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) worst = std::max(worst, std::abs(truth.S[i] / reference.S[i] - 1));
    EXPECT_LE(worst, 1e-6);
    std::printf("  skyline: %zu cells, %zu triangles, %.3f s; estimate %.1e, actual vs 3e-8 run %.1e (that run: %.1e)\n",
                dome.size(), truth.triangles, seconds,
                truth.max_relative_error_estimate, worst, reference.max_relative_error_estimate);
  }
}

// The hemisphere integral by iterated Gauss-Legendre in (azimuth, elevation): the skyline is
// piecewise linear in azimuth there, so splitting at its knots makes every piece smooth.
Vector3d hemisphere_integral(const SkyScene& s, double* horizontal) {
  const SkyEvaluator ev(s);
  const auto& h = s.horizon_elevation_deg;
  const int knots = std::max<int>(1, static_cast<int>(h.size()));
  const double sun_az = std::atan2(ev.sun_dir().x(), ev.sun_dir().y());
  Vector3d total = Vector3d::Zero();
  double horiz = 0;
  // Azimuth pieces between knots (and at the sun's azimuth, where the indicatrix has a cusp).
  std::vector<double> breaks;
  for (int k = 0; k <= knots; ++k) breaks.push_back(2 * kPi * k / knots);
  breaks.push_back(sun_az < 0 ? sun_az + 2 * kPi : sun_az);
  std::sort(breaks.begin(), breaks.end());
  const double sun_el = std::asin(ev.sun_dir().z());
  for (std::size_t b = 0; b + 1 < breaks.size(); ++b) {
    if (breaks[b + 1] - breaks[b] < 1e-12) continue;
    const auto column = [&](double az, int what) {
      const double skyline = h.empty() ? 0.0 : std::max(0.0, ev.skyline_elevation_deg(az / kDeg) * kDeg);
      const auto f = [&](double el) {
        const Vector3d d(std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), std::sin(el));
        const Vector3d L = ev.sky_radiance(d);
        return (what < 3 ? L[what] : lum(L) * d.z()) * std::cos(el);
      };
      double sum = 0;
      if (skyline > 0) sum += integrate_1d(0, skyline, 8, f);
      if (sun_el > skyline) {
        sum += integrate_1d(skyline, sun_el, 24, f) + integrate_1d(sun_el, kPi / 2, 24, f);
      } else {
        sum += integrate_1d(skyline, kPi / 2, 24, f);
      }
      return sum;
    };
    for (int what = 0; what < 4; ++what) {
      const double v = integrate_1d(breaks[b], breaks[b + 1], 16, [&](double az) { return column(az, what); });
      if (what < 3) total[what] += v;
      else horiz += v;
    }
  }
  *horizontal = horiz;
  return total;
}

TEST(Truth, CellsSumToTheHemisphereIntegral) {
  for (const SkyScene& s : {clear_sky(135, 40), obstructed_sky()}) {
    const Dome dome = Dome::geodesic(6);
    const SkyTruth truth = sky_truth(s, dome);
    Vector3d sum = Vector3d::Zero();
    for (const auto& c : truth.S_rgb) sum += c;
    double horizontal = 0;
    const Vector3d reference = hemisphere_integral(s, &horizontal);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(sum[c], reference[c], 2e-6 * reference[c]) << "channel " << c;
    EXPECT_NEAR(truth.horizontal_illuminance_sky_lux, horizontal, 2e-6 * horizontal);
    std::printf("  %s: sum S / hemisphere - 1 = %.2e, horizontal %.2e\n", s.horizon_elevation_deg.empty() ? "open" : "skyline",
                lum(sum) / lum(reference) - 1, truth.horizontal_illuminance_sky_lux / horizontal - 1);
  }
}

TEST(Truth, CellsBelowTheSkylineHoldTheObstruction) {
  SkyScene s = obstructed_sky();
  const Dome dome = Dome::geodesic(6);
  s.horizon_elevation_deg.assign(24, 14.0);  // a flat skyline: every cell wholly below is exact
  const SkyTruth flat = sky_truth(s, dome);
  int below = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    double top = -90;
    for (const auto& v : dome.cell(i).polygon) top = std::max(top, std::asin(v.z()) / kDeg);
    // The top of a cell may be on an edge's crest above its vertices; keep a margin.
    if (top + 0.5 < 14) {
      ++below;
      const Vector3d expected = s.obstruction_rgb_cd_m2 * dome.cell(i).solid_angle_sr;
      EXPECT_NEAR((flat.S_rgb[i] - expected).norm(), 0, 1e-9 * expected.norm()) << "cell " << i;
    }
  }
  EXPECT_GT(below, 10);
  // The sun behind the skyline is not visible, in the truth and in the radiance.
  s.sun_dir_enu = dir(100, 10);
  const SkyTruth hidden = sky_truth(s, dome);
  EXPECT_FALSE(hidden.sun_visible);
  EXPECT_EQ(hidden.sun_illuminance_lux, 0);
  EXPECT_EQ(SkyEvaluator(s).sun_radiance(s.sun_dir_enu).norm(), 0);
  EXPECT_EQ(lum(SkyEvaluator(s).radiance(s.sun_dir_enu)), lum(s.obstruction_rgb_cd_m2));
  // Half behind: the disc's centre on a flat skyline leaves about half of it.
  s.sun_dir_enu = dir(100, 14);
  const SkyTruth half = sky_truth(s, dome);
  EXPECT_TRUE(half.sun_visible);
  EXPECT_NEAR(half.sun_illuminance_lux / 80000, 0.5, 0.01);
}

// --- Rendering -------------------------------------------------------------------------------

TEST(PixelRays, InterpolationErrorIsBelowAMicroradian) {
  const calib::CameraModel model = calib::CameraModel::load(test::fixtures_dir() + "/camera-models/fisheye200-splined.cameramodel");
  const PixelRays rays(model, Eigen::Matrix3d::Identity(), 8);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-0.5, 2047.5);
  std::vector<double> q;
  std::vector<Vector3d> interpolated;
  while (interpolated.size() < 20000) {
    const double x = u(rng), y = u(rng);
    Vector3d r;
    if (!rays.ray(x, y, &r)) continue;
    q.push_back(x), q.push_back(y);
    interpolated.push_back(r);
  }
  std::vector<double> v(3 * interpolated.size());
  std::vector<calib::PointStatus> status(interpolated.size());
  model.unproject(q.data(), interpolated.size(), v.data(), status.data());
  double worst = 0;
  for (std::size_t k = 0; k < interpolated.size(); ++k) {
    ASSERT_TRUE(calib::has_value(status[k]));
    const Vector3d exact(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
    worst = std::max(worst, 2 * std::asin(0.5 * (exact - interpolated[k]).norm()));
  }
  EXPECT_LT(worst, 1e-6);
  EXPECT_EQ(rays.stride_px(), 8);
  std::printf("  fisheye200 2048^2, stride %d (measured %.1e), cubic: worst interpolation error %.2e rad over %zu points\n",
              rays.stride_px(), rays.measured_error_rad(), worst, interpolated.size());
}

TEST(PixelRays, RimOfTheValidRegionUsesExactCorners) {
  // The small lens's 16 x 12 knots leave a rim inside the imager; there PixelRays falls back to
  // exact corners at every pixel (cubic between them where it can, bilinear at the very edge).
  const calib::CameraModel model = small_fisheye();
  const PixelRays rays(model, Eigen::Matrix3d::Identity(), 8);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-0.5, 255.5);
  constexpr int kPoints = 12000;
  std::vector<double> q(2 * kPoints), v(3 * kPoints);
  std::vector<calib::PointStatus> statuses(kPoints);
  for (double& c : q) c = u(rng);
  model.unproject(q.data(), kPoints, v.data(), statuses.data());
  double worst_interior = 0, worst_rim = 0;
  int rim = 0, none = 0;
  for (int k = 0; k < kPoints; ++k) {
    const double x = q[2 * k], y = q[2 * k + 1];
    const double* exact = &v[3 * static_cast<std::size_t>(k)];
    const calib::PointStatus status = statuses[static_cast<std::size_t>(k)];
    Vector3d r;
    const bool ok = rays.ray(x, y, &r);
    if (!calib::has_value(status)) {
      EXPECT_FALSE(ok) << x << "," << y;
      ++none;
      continue;
    }
    if (!ok) continue;  // valid point in an all-invalid block (a sliver at the very edge)
    const double err = 2 * std::asin(0.5 * (Vector3d(exact[0], exact[1], exact[2]) - r).norm());
    bool interior = true;  // far from any invalid pixel
    for (int dy = -20; dy <= 20 && interior; dy += 4)
      for (int dx = -20; dx <= 20 && interior; dx += 4)
        interior = rays.pixel_valid(std::clamp(static_cast<int>(x) + dx, 0, 255), std::clamp(static_cast<int>(y) + dy, 0, 255));
    if (interior) worst_interior = std::max(worst_interior, err);
    else worst_rim = std::max(worst_rim, err), ++rim;
  }
  EXPECT_GT(rim, 300);
  EXPECT_GT(none, 300);
  EXPECT_LT(worst_interior, 1e-6);
  EXPECT_LT(worst_rim, 1e-6);
  EXPECT_LT(rays.stride_px(), 8) << "a 54 px/rad lens needs a finer grid than 8 px";
  std::printf("  256^2 fisheye (54 px/rad): stride %d (measured %.1e); worst interior %.2e rad, rim %.2e rad\n",
              rays.stride_px(), rays.measured_error_rad(), worst_interior, worst_rim);
}

TEST(Render, UniformSkyGivesItsRadianceInEveryPixel) {
  SkyScene s;
  s.cie_type = 5;  // phi = f = 1: uniform
  s.sun_visible = false;
  s.zenith_luminance_cd_m2 = 4000;
  s.sky_rgb = Vector3d(0.8, 1.0, 1.3);
  const SimulatedCamera camera = test_camera();
  const ImageF image = render_radiance(s, camera);
  const PixelRays rays(camera.model, camera.R_enu_cam, camera.ray_grid_stride_px);
  const Vector3d expected = 4000 * s.sky_rgb / lum(s.sky_rgb);
  int above = 0, below = 0;
  for (int y = 0; y < image.height; ++y) {
    for (int x = 0; x < image.width; ++x) {
      const float* p = image.pixel(x, y);
      for (int c = 0; c < 3; ++c) ASSERT_TRUE(std::isfinite(p[c]));
      Vector3d corner[4];
      bool valid = true;
      double zmin = 1, zmax = -1;
      for (int k = 0; k < 4; ++k) {
        valid = valid && rays.corner_ray(x + (k & 1), y + (k >> 1), &corner[k]);
        zmin = std::min(zmin, corner[k].z()), zmax = std::max(zmax, corner[k].z());
      }
      if (valid && zmin > 0) {
        ++above;
        for (int c = 0; c < 3; ++c) EXPECT_NEAR(p[c], expected[c], 1e-5 * expected[c]) << x << "," << y;
      } else if (!valid && !rays.pixel_valid(x, y) && std::abs(x - 127.5) + std::abs(y - 127.5) > 200) {
        EXPECT_EQ(p[0] + p[1] + p[2], 0) << "corner pixels see no valid ray";
      } else if (valid && zmax < 0) {
        ++below;
        EXPECT_EQ(p[0] + p[1] + p[2], 0) << "below the horizon";
      }
    }
  }
  EXPECT_GT(above, 30000);
  EXPECT_GT(below, 1000);
}

TEST(Render, PixelSolidAnglesTileAPinholesView) {
  // Pinhole looking up, 90 x 70 deg: the view's solid angle is 4 asin(sin a sin b) (a, b the
  // half-angles), and a uniform sky's rendered image integrates to L times that.
  const int W = 160, H = 120;
  const double fx = (W / 2.0) / std::tan(45 * kDeg), fy = (H / 2.0) / std::tan(35 * kDeg);
  SimulatedCamera camera{calib::CameraModel::from_parameters("LENSMODEL_PINHOLE", {fx, fy, (W - 1) / 2.0, (H - 1) / 2.0}, W, H)};
  // Identity: camera x = east, y = north, z (forward) = up.
  SkyScene s;
  s.cie_type = 5;
  s.sun_visible = false;
  const ImageF image = render_radiance(s, camera);
  const PixelRays rays(camera.model, camera.R_enu_cam, camera.ray_grid_stride_px);
  double omega = 0, seen = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      omega += rays.pixel_solid_angle_sr(x, y);
      seen += luminance_of(image.pixel(x, y)) * rays.pixel_solid_angle_sr(x, y);
    }
  const double expected = 4 * std::asin(std::sin(45 * kDeg) * std::sin(35 * kDeg));
  EXPECT_NEAR(omega, expected, 1e-9 * expected);
  EXPECT_NEAR(seen, 5000 * expected, 1e-6 * 5000 * expected);
  EXPECT_NEAR(rays.solid_angle_image().pixel(80, 60)[0], rays.pixel_solid_angle_sr(80, 60), 1e-6 * rays.pixel_solid_angle_sr(80, 60));
}

TEST(Render, SmoothSkyMatchesThePixelCentreRadiance) {
  const SimulatedCamera camera = test_camera();
  SkyScene s = clear_sky(135, 40);
  s.sun_visible = false;
  const ImageF image = render_radiance(s, camera);
  const PixelRays rays(camera.model, camera.R_enu_cam);
  const SkyEvaluator ev(s);
  // Far from the sun, the mean over a pixel is its centre's radiance to second order.
  int checked = 0;
  for (int y = 20; y < 236; y += 7) {
    for (int x = 20; x < 236; x += 7) {
      Vector3d d;
      if (!rays.ray(x, y, &d) || d.z() < 0.2 || d.dot(ev.sun_dir()) > std::cos(20 * kDeg)) continue;
      const double expected = lum(ev.sky_radiance(d));
      EXPECT_NEAR(luminance_of(image.pixel(x, y)), expected, 2e-3 * expected) << x << "," << y;
      ++checked;
    }
  }
  EXPECT_GT(checked, 300);
}

// sum over pixels of (rendered radiance - rendered sky alone) * pixel solid angle.
double rendered_sun_illuminance(const SkyScene& s, const SimulatedCamera& camera) {
  SkyScene no_sun = s;
  no_sun.sun_visible = false;
  const ImageF a = render_radiance(s, camera);
  const ImageF b = s.zenith_luminance_cd_m2 > 0 ? render_radiance(no_sun, camera) : ImageF(a.width, a.height, 3);
  const PixelRays rays(camera.model, camera.R_enu_cam, camera.ray_grid_stride_px);
  double E = 0;
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x) {
      const double diff = luminance_of(a.pixel(x, y)) - luminance_of(b.pixel(x, y));
      if (diff != 0) E += diff * rays.pixel_solid_angle_sr(x, y);
    }
  return E;
}

TEST(Render, SunEnergyMatchesTheTruth) {
  const Dome dome = Dome::geodesic(2);
  // The last is cut by the horizon: the truth's visible fraction and the image's must agree.
  for (const auto& [az, el] : {std::pair{135.0, 45.0}, {20.0, 70.0}, {290.0, 12.0}, {0.0, 90.0}, {90.0, 0.1}}) {
    SkyScene s = clear_sky(az, el);
    if (az != 135) s.zenith_luminance_cd_m2 = 0;  // the sun alone (the first case subtracts the sky)
    SimulatedCamera camera = test_camera(256, 16);  // sees the horizon all round
    camera.supersample = 1;
    const double E = rendered_sun_illuminance(s, camera);
    const double truth = sky_truth(s, dome).sun_illuminance_lux;
    EXPECT_NEAR(E / truth, 1, 0.005) << "sun at " << az << "/" << el;
    std::printf("  256^2 fisheye, sun at %5.1f/%4.1f: rendered sun E / truth - 1 = %+.2e\n", az, el, E / truth - 1);
  }
}

TEST(Render, FullSizeFixtureSunEnergy) {
  SimulatedCamera camera{calib::CameraModel::load(test::fixtures_dir() + "/camera-models/fisheye200-splined.cameramodel")};
  camera.supersample = 1;
  SkyScene s = clear_sky(135, 45);
  s.zenith_luminance_cd_m2 = 0;  // the sun alone: the image's integral is its illuminance
  const auto t0 = std::chrono::steady_clock::now();
  const ImageF image = render_radiance(s, camera);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const ImageF omega = PixelRays(camera.model, camera.R_enu_cam, camera.ray_grid_stride_px).solid_angle_image();
  double E = 0;
  for (std::size_t k = 0; k < omega.data.size(); ++k)
    E += luminance_of(&image.data[3 * k]) * static_cast<double>(omega.data[k]);
  EXPECT_NEAR(E / 80000, 1, 0.005);
  std::printf("  2048^2 fixture, supersample 1: render %.2f s (%u threads); sun E / truth - 1 = %+.2e\n", seconds,
              std::thread::hardware_concurrency(), E / 80000 - 1);
}

TEST(Render, IsDeterministicAcrossThreadCounts) {
  SimulatedCamera camera = test_camera(128);
  const SkyScene s = obstructed_sky();
  camera.threads = 1;
  const ImageF a = render_radiance(s, camera);
  camera.threads = 3;
  const ImageF b = render_radiance(s, camera);
  EXPECT_EQ(a.data, b.data);
}

TEST(Render, SkylineShowsInTheImage) {
  const SimulatedCamera camera = test_camera();
  SkyScene s = obstructed_sky();
  s.horizon_elevation_deg.assign(8, 30.0);
  const ImageF image = render_radiance(s, camera);
  const PixelRays rays(camera.model, camera.R_enu_cam);
  int checked = 0;
  for (int y = 0; y < 256; y += 5) {
    for (int x = 0; x < 256; x += 5) {
      Vector3d d;
      if (!rays.pixel_valid(x, y) || !rays.ray(x, y, &d)) continue;
      const double el = std::asin(d.z()) / kDeg;
      if (el > 0.5 && el < 29) {
        EXPECT_NEAR(image.pixel(x, y)[1], 500, 1e-3) << "obstruction below the skyline";
        ++checked;
      }
    }
  }
  EXPECT_GT(checked, 100);
}

// --- Bracket ---------------------------------------------------------------------------------

TEST(Bracket, DeterministicForASeedAndDifferentForAnother) {
  SimulatedCamera camera = test_camera(64);
  const SkyScene s = clear_sky();
  const std::vector<double> exposures = {1e-4, 1e-3};
  const auto a = render_bracket(s, camera, exposures);
  const auto b = render_bracket(s, camera, exposures);
  ASSERT_EQ(a.size(), 2u);
  EXPECT_EQ(a[0].image.data, b[0].image.data);
  EXPECT_EQ(a[1].image.data, b[1].image.data);
  EXPECT_EQ(a[1].exposure_s, 1e-3);
  EXPECT_EQ(a[1].gain, 1);
  EXPECT_TRUE(a[1].path.empty());
  EXPECT_EQ(a[1].image.channels, 3);
  camera.seed = 2;
  const auto c = render_bracket(s, camera, exposures);
  EXPECT_NE(a[1].image.data, c[1].image.data);
  camera.threads = 1;
  camera.seed = 1;
  EXPECT_EQ(render_bracket(s, camera, exposures)[1].image.data, a[1].image.data) << "thread count does not matter";
}

TEST(Bracket, NoiseFreeValuesFollowTheChainAndClip) {
  SimulatedCamera camera = test_camera(64);
  camera.shot_noise = camera.read_noise = false;
  camera.radiometry.vignetting.centre_px = {31.5, 31.5};
  camera.radiometry.vignetting.radius_px = 40;
  camera.radiometry.vignetting.coefficients = {-0.3};
  camera.radiometry.nd_transmittance = 0.5;
  camera.gain = 2;
  const SkyScene s = clear_sky();
  const ImageF radiance = render_radiance(s, camera);
  const auto frames = expose_bracket(radiance, camera, {1e-4, 1e-2});
  const RadiometricModel& rm = camera.radiometry;
  int saturated = 0, checked = 0;
  for (int y = 0; y < 64; ++y) {
    for (int x = 0; x < 64; ++x) {
      const double r2 = ((x - 31.5) * (x - 31.5) + (y - 31.5) * (y - 31.5)) / 1600;
      for (std::size_t f = 0; f < 2; ++f) {
        for (int c = 0; c < 3; ++c) {
          const double linear = static_cast<double>(radiance.pixel(x, y)[c]) / rm.scale * frames[f].exposure_s * 2 * (1 - 0.3 * r2) * 0.5;
          const double expected = std::min(4095.0, std::floor(linear + 64 + 0.5));
          EXPECT_EQ(frames[f].image.pixel(x, y)[c], expected) << x << "," << y;
          saturated += expected == 4095;
          ++checked;
        }
      }
    }
  }
  EXPECT_GT(saturated, 100);
  EXPECT_LT(saturated, checked);
  EXPECT_EQ(frames[1].gain, 2);
  // 8 bits: clipped at 255 even though saturation_dn is 4095.
  camera.bit_depth = 8;
  const auto bright = expose_bracket(radiance, camera, {1.0});
  for (std::size_t k = 0; k < radiance.data.size(); ++k)
    EXPECT_EQ(bright[0].image.data[k], radiance.data[k] > 0 ? 255 : 64) << "saturated, or black outside the lens";
}

TEST(Bracket, ShotNoiseVarianceScalesWithSignal) {
  SimulatedCamera camera = test_camera(128);
  camera.read_noise = false;
  camera.radiometry.gain_e_per_dn = 2;
  SkyScene s;
  s.cie_type = 5;
  s.sun_visible = false;
  const ImageF radiance = render_radiance(s, camera);
  // Signals ~100 and ~1000 DN above black.
  const double per_s = 5000 / camera.radiometry.scale;
  const auto frames = expose_bracket(radiance, camera, {100 / per_s, 1000 / per_s});
  for (std::size_t f = 0; f < 2; ++f) {
    double sum = 0, sum2 = 0;
    int n = 0;
    for (int y = 34; y < 94; ++y)
      for (int x = 34; x < 94; ++x)
        for (int c = 0; c < 3; ++c) {
          const double v = frames[f].image.pixel(x, y)[c] - 64.0;
          sum += v, sum2 += v * v, ++n;
        }
    const double mean = sum / n, var = sum2 / n - mean * mean;
    const double signal = f == 0 ? 100 : 1000;
    EXPECT_NEAR(mean, signal, 0.01 * signal);
    // Electrons = DN * 2: variance in DN^2 = signal / 2, plus 1/12 from rounding.
    EXPECT_NEAR(var, signal / 2 + 1.0 / 12, 0.05 * signal / 2) << "signal " << signal;
  }
}

TEST(Bracket, ReadNoiseAndQuantisation) {
  SimulatedCamera camera = test_camera(128);
  camera.shot_noise = false;
  camera.radiometry.read_noise_dn = 3;
  SkyScene s;
  s.cie_type = 5;
  s.sun_visible = false;
  s.zenith_luminance_cd_m2 = 1;  // ~0 DN of signal
  const auto frames = render_bracket(s, camera, {1e-6});
  double sum = 0, sum2 = 0;
  int n = 0;
  for (auto v : frames[0].image.data) sum += v - 64.0, sum2 += (v - 64.0) * (v - 64.0), ++n;
  EXPECT_NEAR(sum / n, 0, 0.05);
  EXPECT_NEAR(std::sqrt(sum2 / n), std::sqrt(9 + 1.0 / 12), 0.05);
}

// --- Sensor noise in electrons ------------------------------------------------------------------

// A flat field: every pixel the same radiance, so each frame is N = 128^2 x 3 draws of one
// distribution. Model (DN): mean = black + x (+ d without the clamp), variance = read^2 +
// (x + d) / (e-/DN) + 1/12 (rounding), x = signal, d = dark electrons in DN. Tolerances: 5 sigma
// of the sample mean (sqrt(var / N)) and of the sample variance (var sqrt(2 / (N - 1)), nearly
// Gaussian at these counts); a model missing any term fails them by far more.
struct FlatStats {
  double mean = 0, var = 0;
  std::size_t n = 0;
};
FlatStats flat_stats(const BracketFrame& f) {
  FlatStats st;
  double sum = 0, sum2 = 0;
  for (std::uint16_t v : f.image.data) sum += v, sum2 += double(v) * v;
  st.n = f.image.data.size();
  st.mean = sum / double(st.n);
  st.var = (sum2 - sum * st.mean) / double(st.n - 1);
  return st;
}

TEST(SensorNoise, FlatFieldMeanAndVarianceMatchTheModel) {
  SimulatedCamera camera = test_camera(128);
  SensorNoise noise;  // realistic: 10 000 e-, 5 e-, 20 e-/s
  noise.dark_current_e_per_s = 100;  // 500 e- (200 DN) in the 5 s frame: large enough to resolve
  apply_sensor_noise(camera, noise);
  const RadiometricModel& rm = camera.radiometry;
  const double e_per_dn = 10000 / 4031.0;
  ASSERT_DOUBLE_EQ(rm.gain_e_per_dn, e_per_dn);
  ASSERT_DOUBLE_EQ(rm.read_noise_dn, 5 / e_per_dn);
  ImageF flat(128, 128, 3);
  const double L = 0.5;  // DN/s above black: x = L t / scale
  std::fill(flat.data.begin(), flat.data.end(), static_cast<float>(L));
  const std::vector<double> exposures = {0.5 * rm.scale * 200 / L, 0.5 * rm.scale * 2000 / L};
  for (bool clamp : {true, false}) {
    camera.dark_black_clamp = clamp;
    const auto frames = expose_bracket(flat, camera, exposures);
    for (std::size_t k = 0; k < frames.size(); ++k) {
      const double t = exposures[k];
      const double x = L * t / rm.scale, d = 100 * t / e_per_dn;
      const double mean = 64 + x + (clamp ? 0 : d);
      const double var = rm.read_noise_dn * rm.read_noise_dn + (x + d) / e_per_dn + 1.0 / 12;
      const FlatStats st = flat_stats(frames[k]);
      const double n = double(st.n);
      EXPECT_NEAR(st.mean, mean, 5 * std::sqrt(var / n)) << "exposure " << t << " clamp " << clamp;
      EXPECT_NEAR(st.var, var, 5 * var * std::sqrt(2 / (n - 1))) << "exposure " << t << " clamp " << clamp;
    }
  }
  // The dark term is what the tolerance resolves: in the 5 s frame its variance, d / (e-/DN) =
  // 81 DN^2 of 489, is 5x the variance tolerance.
  const double t = exposures[1], x = L * t / rm.scale, d = 100 * t / e_per_dn;
  const double var = rm.read_noise_dn * rm.read_noise_dn + (x + d) / e_per_dn + 1.0 / 12;
  EXPECT_GT(d / e_per_dn, 5 * (5 * var * std::sqrt(2 / (3.0 * 128 * 128 - 1))));
}

TEST(SensorNoise, NoneGivesTheNoiseFreeChainAndSeedsAreDeterministic) {
  SimulatedCamera camera = test_camera(64);
  apply_sensor_noise(camera, SensorNoise::from_spec("none"));
  EXPECT_FALSE(camera.shot_noise);
  EXPECT_FALSE(camera.read_noise);
  EXPECT_EQ(camera.dark_current_e_per_s, 0);
  EXPECT_GT(camera.radiometry.read_noise_dn, 0) << "the merge's noise floor keeps the sensor's read noise";
  ImageF flat(64, 64, 3);
  std::fill(flat.data.begin(), flat.data.end(), 0.25f);
  const double t = camera.radiometry.scale * 1000.4 / 0.25;
  const auto clean = expose_bracket(flat, camera, {t});  // kept: a temporary's element would dangle in the loop
  for (std::uint16_t v : clean[0].image.data) ASSERT_EQ(v, 1064);
  apply_sensor_noise(camera, SensorNoise::from_spec("low-light"));
  camera.seed = 11;
  const auto a = expose_bracket(flat, camera, {t, 3 * t});
  const auto b = expose_bracket(flat, camera, {t, 3 * t});
  EXPECT_EQ(a[0].image.data, b[0].image.data);
  EXPECT_EQ(a[1].image.data, b[1].image.data);
  camera.threads = 1;
  EXPECT_EQ(expose_bracket(flat, camera, {t, 3 * t})[1].image.data, a[1].image.data) << "thread count does not matter";
  camera.seed = 12;
  EXPECT_NE(expose_bracket(flat, camera, {t, 3 * t})[1].image.data, a[1].image.data);
}

TEST(SensorNoise, SpecsParseAndBadOnesNameThemselves) {
  const SensorNoise r = SensorNoise::from_spec("realistic");
  EXPECT_TRUE(r.enabled);
  EXPECT_EQ(r.full_well_e, 10000);
  EXPECT_EQ(r.read_noise_e, 5);
  EXPECT_EQ(r.dark_current_e_per_s, 20);
  EXPECT_EQ(r.spec(), "10000,5,20");
  EXPECT_FALSE(SensorNoise::from_spec("none").enabled);
  EXPECT_EQ(SensorNoise::from_spec("none").spec(), "none");
  EXPECT_EQ(SensorNoise::from_spec("low-light").spec(), "2500,8,100");
  const SensorNoise c = SensorNoise::from_spec("30000,7.5,0");
  EXPECT_EQ(c.full_well_e, 30000);
  EXPECT_EQ(c.read_noise_e, 7.5);
  EXPECT_EQ(c.dark_current_e_per_s, 0);
  for (const char* bad : {"", "loud", "10000,5", "10000,5,20,1", "a,5,20", "10000,,20", "10000,5,20x", "0,5,20",
                          "10000,-1,20", "10000,5,nan", "1e9,5,20"}) {
    try {
      SensorNoise::from_spec(bad);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const InvalidArgument& e) {
      const std::string what = e.what();
      const bool names = what.find(std::string("'") + bad + "'") != std::string::npos ||
                         what.find("SensorNoise:") != std::string::npos;
      EXPECT_TRUE(names) << bad << ": " << what;
    }
  }
  SimulatedCamera camera = test_camera(64);
  camera.radiometry.saturation_dn = 64;
  EXPECT_THROW(apply_sensor_noise(camera, r), InvalidArgument);
  camera = test_camera(64);
  camera.dark_current_e_per_s = -1;
  ImageF flat(64, 64, 3);
  EXPECT_THROW(expose_bracket(flat, camera, {1e-3}), InvalidArgument);
}

TEST(Bracket, BayerKeepsEachPixelsChannel) {
  SimulatedCamera camera = test_camera(64);
  camera.shot_noise = camera.read_noise = false;
  const SkyScene s = clear_sky();
  const ImageF radiance = render_radiance(s, camera);
  const auto rgb = expose_bracket(radiance, camera, {1e-3});
  camera.bayer = true;
  const auto mosaic = expose_bracket(radiance, camera, {1e-3});
  ASSERT_EQ(mosaic[0].image.channels, 1);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      const int c = (y % 2 == 0) ? (x % 2 == 0 ? 0 : 1) : (x % 2 == 0 ? 1 : 2);
      EXPECT_EQ(mosaic[0].image.pixel(x, y)[0], rgb[0].image.pixel(x, y)[c]);
    }
}

TEST(Bracket, ResponseTableAndColourMatrixAreInverted) {
  SimulatedCamera camera = test_camera(64);
  camera.shot_noise = camera.read_noise = false;
  RadiometricModel& rm = camera.radiometry;
  // A gamma-like response: table knots over [0, 4031] DN above black.
  const int knots = 257;
  for (int i = 0; i < knots; ++i) {
    const double x = 4031.0 * i / (knots - 1);
    rm.inverse_response.push_back(4031.0 * std::pow(x / 4031.0, 2.2));
  }
  rm.camera_to_rgb << 1.2, -0.1, -0.1, -0.05, 1.1, -0.05, 0.0, -0.2, 1.2;
  const SkyScene s = clear_sky();
  const ImageF radiance = render_radiance(s, camera);
  const auto frames = expose_bracket(radiance, camera, {2e-4});
  int checked = 0;
  for (int y = 8; y < 56; y += 3)
    for (int x = 8; x < 56; x += 3) {
      const std::uint16_t* dn = frames[0].image.pixel(x, y);
      if (dn[1] <= 200 || dn[0] >= 4095) continue;
      // Back through the documented chain: table (linear between knots), then the matrix.
      Vector3d cam;
      for (int c = 0; c < 3; ++c) {
        const double xd = dn[c] - 64.0, pos = xd / 4031.0 * (knots - 1);
        const int k = std::min(static_cast<int>(pos), knots - 2);
        cam[c] = rm.inverse_response[k] + (pos - k) * (rm.inverse_response[k + 1] - rm.inverse_response[k]);
      }
      const Vector3d back = rm.camera_to_rgb * cam / 2e-4 * rm.scale;
      const Vector3d truth(radiance.pixel(x, y)[0], radiance.pixel(x, y)[1], radiance.pixel(x, y)[2]);
      EXPECT_NEAR(lum(back), lum(truth), 0.01 * lum(truth)) << x << "," << y;
      ++checked;
    }
  EXPECT_GT(checked, 50);
}

// --- Validation ------------------------------------------------------------------------------

void expect_invalid(const SkyScene& s, const std::string& fragment) {
  try {
    s.validate();
    ADD_FAILURE() << "accepted, expected an error mentioning " << fragment;
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  }
  EXPECT_THROW(sky_truth(s, Dome::geodesic(1)), InvalidArgument);
}

TEST(Validation, BadScenesThrowWithTheValue) {
  SkyScene s;
  s.cie_type = 0;
  expect_invalid(s, "cie_type 0");
  s.cie_type = 16;
  expect_invalid(s, "cie_type 16");
  s = SkyScene{};
  s.sun_dir_enu = Vector3d(NAN, 0, 1);
  expect_invalid(s, "nan");
  s.sun_dir_enu = Vector3d(0, 0, 2);
  expect_invalid(s, "norm 2");
  s = SkyScene{};
  s.sun_illuminance_lux = -5;
  expect_invalid(s, "-5");
  s = SkyScene{};
  s.zenith_luminance_cd_m2 = -1;
  expect_invalid(s, "zenith_luminance_cd_m2 -1");
  s = SkyScene{};
  s.horizon_elevation_deg = {10, 95};
  expect_invalid(s, "95");
  s = SkyScene{};
  s.sky_rgb = Vector3d(0, 0, 0);
  expect_invalid(s, "sky_rgb");
  s = SkyScene{};
  EXPECT_THROW(s.sky_radiance(Vector3d::Zero()), InvalidArgument);

  SimulatedCamera camera = test_camera(32);
  EXPECT_THROW(render_bracket(s, camera, {}), InvalidArgument);
  EXPECT_THROW(render_bracket(s, camera, {-1e-3}), InvalidArgument);
  camera.supersample = 0;
  EXPECT_THROW(render_radiance(s, camera), InvalidArgument);
  camera = test_camera(32);
  camera.R_enu_cam(0, 0) = 2;
  EXPECT_THROW(render_radiance(s, camera), InvalidArgument);
  camera = test_camera(32);
  camera.radiometry.scale = 0;
  EXPECT_THROW(render_bracket(s, camera, {1e-3}), InvalidArgument);
  camera = test_camera(32);
  camera.radiometry.inverse_response = {0, 2, 1};
  EXPECT_THROW(render_bracket(s, camera, {1e-3}), InvalidArgument);
}

TEST(Outputs, NoNaNAnywhere) {
  SkyScene s = obstructed_sky();
  s.sun_dir_enu = dir(45, 0.1);  // the disc cut by the horizon
  s.horizon_elevation_deg = {0, 0, 40, 0};
  const SkyTruth t = sky_truth(s, Dome::geodesic(4));
  for (std::size_t i = 0; i < t.S.size(); ++i) {
    EXPECT_TRUE(std::isfinite(t.S[i]));
    EXPECT_TRUE(t.S_rgb[i].allFinite());
  }
  EXPECT_TRUE(std::isfinite(t.horizontal_illuminance_lux) && std::isfinite(t.sun_illuminance_lux));
  EXPECT_GT(t.sun_illuminance_lux, 0);
  EXPECT_LT(t.sun_illuminance_lux, 80000 * 0.9);  // the disc's lower quarter is cut off
  SimulatedCamera camera = test_camera(96);
  camera.R_enu_cam = Eigen::AngleAxisd(1.2, Vector3d(1, 0.3, 0).normalized()).toRotationMatrix();  // tilted
  const ImageF image = render_radiance(s, camera);
  for (float v : image.data) ASSERT_TRUE(std::isfinite(v) && v >= 0);
  const auto frames = expose_bracket(image, camera, {1e-3});
  EXPECT_EQ(frames[0].image.data.size(), image.data.size());
}

}  // namespace
}  // namespace skyshade::luminance
