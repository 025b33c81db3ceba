// Radiance's Tregenza / Reinhart patches as dome cells, and the sky vector written and read
// (docs/LUMINANCE.md "Radiance sky vectors"). The geometry and order are checked against
// Radiance's own definitions re-expressed here: genskyvec.pl's patch sampler (the rcalc
// program `rhcal`, from reinhartb.cal: alpha, tnaz, rnaz, raccum, Rrow, Rcol, Razi, Ralt, Romega).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <functional>
#include <random>
#include <sstream>
#include <tuple>
#include <array>
#include <algorithm>
#include <string>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/radiance_skyvec.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::luminance {
namespace {

using Eigen::Vector3d;
constexpr double kPi = M_PI;
constexpr double kDeg = kPi / 180;

// ---- Radiance's definitions (genskyvec.pl rev. 2.3, its rhcal) ------------------------------
struct Rhcal {
  int mf;
  double alpha_deg() const { return 90.0 / (mf * 7 + 0.5); }
  static int tnaz(int r) { return std::array<int, 7>{30, 30, 24, 24, 18, 12, 6}[static_cast<std::size_t>(r - 1)]; }  // select(r, ...)
  int rnaz(int r) const { return r > 7 * mf - 0.5 ? 1 : mf * tnaz(static_cast<int>(std::floor((r + 0.5) / mf)) + 1); }
  int raccum(int r) const { return r > 0.5 ? rnaz(r - 1) + raccum(r - 1) : 0; }
  int row_max() const { return 7 * mf + 1; }
  int rmax() const { return raccum(row_max()); }
  int find_row(int r, int rem) const { return rem - rnaz(r) > 0.5 ? find_row(r + 1, rem - rnaz(r)) : r; }
  int row(int bin) const { return bin > rmax() - 0.5 ? row_max() - 1 : find_row(0, bin); }
  // Direction of bin (>= 1) at the patch coordinates x1 (elevation), x2 (azimuth) in [0, 1].
  Vector3d dir(int bin, double x1, double x2) const {
    const int r = row(bin), c = bin - raccum(r) - 1;
    const double width = 2 * kPi / rnaz(r), rah = alpha_deg() * kDeg;
    const double azi = (c + x2 - 0.5) * width, alt = (r + x1) * rah;
    return {std::sin(azi) * std::cos(alt), std::cos(azi) * std::cos(alt), std::sin(alt)};
  }
  double omega(int bin) const {
    const int r = row(bin);
    const double rah = alpha_deg() * kDeg;
    return bin > rmax() - 0.5 ? 2 * kPi * (1 - std::cos(rah / 2))
                              : 2 * kPi / rnaz(r) * (std::sin(rah * (r + 1)) - std::sin(rah * r));
  }
};

TEST(RadianceDome, TregenzaIsRadiancesTable) {
  const Dome dome = Dome::from_spec("tregenza");
  EXPECT_EQ(dome.spec(), "tregenza");
  EXPECT_EQ(Dome::from_spec("reinhart:1").spec(), "tregenza");
  EXPECT_EQ(dome.kind(), DomeKind::kRadiance);
  ASSERT_EQ(dome.size(), 145u);
  // Tregenza's rows: base elevations 0, 12, ..., 72 with 30, 30, 24, 24, 18, 12, 6 patches, then
  // the cap from 84 deg (Radiance: alpha = 90 / 7.5 = 12 deg, the cap alpha / 2 across).
  const int counts[] = {30, 30, 24, 24, 18, 12, 6, 1};
  std::size_t i = 0;
  for (int r = 0; r < 8; ++r) {
    for (int c = 0; c < counts[r]; ++c, ++i) {
      const DomeBand& b = *dome.cell(i).band;
      EXPECT_NEAR(b.elevation_lo_rad / kDeg, 12.0 * r, 1e-12) << i;
      EXPECT_NEAR(b.elevation_hi_rad / kDeg, r == 7 ? 90.0 : 12.0 * (r + 1), 1e-12) << i;
      EXPECT_NEAR((b.azimuth_hi_rad - b.azimuth_lo_rad) / kDeg, 360.0 / counts[r], 1e-12) << i;
    }
  }
}

class ReinhartAt : public testing::TestWithParam<int> {};

TEST_P(ReinhartAt, RowsCountsAndSolidAnglesAreRadiances) {
  const int mf = GetParam();
  const Dome dome = Dome::reinhart(mf);
  const Rhcal rh{mf};
  EXPECT_EQ(dome.spec(), mf == 1 ? "tregenza" : "reinhart:" + std::to_string(mf));
  EXPECT_EQ(dome.size(), static_cast<std::size_t>(144 * mf * mf + 1));
  ASSERT_EQ(static_cast<int>(dome.size()), rh.rmax()) << "Radiance's bins without its ground";
  double total = 0;
  for (int bin = 1; bin <= rh.rmax(); ++bin) {
    const DomeCell& cell = dome.cell(static_cast<std::size_t>(bin - 1));
    const int r = rh.row(bin);
    ASSERT_TRUE(cell.band);
    EXPECT_NEAR(cell.band->elevation_lo_rad / kDeg, r * rh.alpha_deg(), 1e-12) << bin;
    EXPECT_NEAR(cell.solid_angle_sr, rh.omega(bin), 1e-15) << bin;
    EXPECT_NEAR((cell.dir_enu - rh.dir(bin, 0.5, 0.5)).norm(), 0, 1e-15) << "the light is the patch centre, bin " << bin;
    total += cell.solid_angle_sr;
  }
  EXPECT_NEAR(total, 2 * kPi, 1e-12);
}

TEST_P(ReinhartAt, EveryDirectionOfABinIsInItsCell) {
  const Dome dome = Dome::reinhart(GetParam());
  const Rhcal rh{GetParam()};
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0.001, 0.999);
  for (int bin = 1; bin <= rh.rmax(); ++bin) {
    for (int k = 0; k < 8; ++k) {
      // genskyvec samples the cap with x1 in [0, 1], past the zenith; half of it is the cap.
      const double x1 = bin == rh.rmax() ? 0.5 * u(rng) : u(rng);
      const Vector3d d = rh.dir(bin, x1, u(rng));
      ASSERT_EQ(dome.cell_of(d), bin - 1) << "bin " << bin << " at " << d.transpose();
      ASSERT_EQ(dome.cell_of_brute_force(d), bin - 1) << "bin " << bin;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Mf, ReinhartAt, testing::Values(1, 2, 3, 4));

TEST(RadianceDome, NamedDirections) {
  const Dome dome = Dome::from_spec("tregenza");
  auto at = [](double az_deg, double el_deg) {
    return Vector3d(std::sin(az_deg * kDeg) * std::cos(el_deg * kDeg), std::cos(az_deg * kDeg) * std::cos(el_deg * kDeg),
                    std::sin(el_deg * kDeg));
  };
  EXPECT_EQ(dome.cell_of(at(0, 6)), 0) << "north, lowest row: Radiance's bin 1";
  EXPECT_EQ(dome.cell_of(at(359, 1)), 0) << "patch 0 straddles north";
  EXPECT_EQ(dome.cell_of(at(80, 6)), 7) << "80 deg / 12 deg per patch, rounded";
  EXPECT_EQ(dome.cell_of(at(84, 3)), 7) << "east-north-east";
  EXPECT_EQ(dome.cell_of(at(180, 11)), 15) << "south";
  EXPECT_EQ(dome.cell_of(at(0, 12)), 30) << "a parallel belongs to the row above";
  EXPECT_EQ(dome.cell_of(at(0, 78)), 138);
  EXPECT_EQ(dome.cell_of(Vector3d(0, 0, 1)), 144) << "zenith: the cap, Radiance's bin 145";
  EXPECT_EQ(dome.cell_of(Vector3d(0, -1, 0)), 15) << "the horizon is in the dome";
  EXPECT_EQ(dome.cell_of(Vector3d(1, 0, -1e-12)), -1);
  EXPECT_EQ(dome.cell_of(Vector3d(0, 0, 0)), -1);
  EXPECT_EQ(dome.cell_of(Vector3d(NAN, 0, 1)), -1);
}

TEST(RadianceDome, RefusesBadSpecs) {
  for (const char* spec : {"reinhart:0", "reinhart:-1", "reinhart:17", "reinhart:", "reinhart:2x", "reinhart:1.5",
                           "Tregenza", "tregenza:1", "reinhart"}) {
    EXPECT_THROW(Dome::from_spec(spec), InvalidArgument) << spec;
  }
  try {
    Dome::from_spec("reinhart:40");
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("reinhart:40"), std::string::npos) << e.what();
  }
}

// distance_to_boundary_rad: a circle of that radius stays in the cell, a slightly larger one
// leaves it (when below the 1 deg cap).
TEST(RadianceDome, DistanceToBoundaryIsExact) {
  const Dome dome = Dome::reinhart(2);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  int tight = 0;
  for (int k = 0; k < 400; ++k) {
    const double z = u(rng), a = 2 * kPi * u(rng), r = std::sqrt(1 - z * z);
    const Vector3d d(r * std::sin(a), r * std::cos(a), z);
    const int cell = dome.cell_of(d);
    const double dist = dome.distance_to_boundary_rad(d, cell);
    const Vector3d e1 = (std::abs(d.z()) < 0.9 ? Vector3d::UnitZ() : Vector3d::UnitX()).cross(d).normalized(), e2 = d.cross(e1);
    bool left = false;
    for (int j = 0; j < 720; ++j) {
      const double psi = 2 * kPi * j / 720;
      const Vector3d side = std::cos(psi) * e1 + std::sin(psi) * e2;
      const Vector3d inner = std::cos(0.999 * dist) * d + std::sin(0.999 * dist) * side;
      ASSERT_EQ(dome.cell_of(inner), cell) << "a point within the distance left the cell";
      const Vector3d outer = std::cos(1.01 * dist + 1e-9) * d + std::sin(1.01 * dist + 1e-9) * side;
      left = left || dome.cell_of(outer) != cell;
    }
    if (dist < 0.99 * kDeg) {
      EXPECT_TRUE(left) << "the distance is not tight at " << d.transpose();
      ++tight;
    }
  }
  EXPECT_GT(tight, 100);
}

// ---- Values from a simulated sky ------------------------------------------------------------

// Gauss-Legendre nodes and weights on [-1, 1] (Newton on P_n).
void gauss_legendre(int n, std::vector<double>& x, std::vector<double>& w) {
  x.resize(static_cast<std::size_t>(n)), w.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    double t = std::cos(kPi * (i + 0.75) / (n + 0.5)), dp = 0;
    for (int it = 0; it < 100; ++it) {
      double p0 = 1, p1 = t;
      for (int k = 2; k <= n; ++k) std::tie(p0, p1) = std::pair(p1, ((2 * k - 1) * t * p1 - (k - 1) * p0) / k);
      dp = n * (t * p1 - p0) / (t * t - 1);
      const double step = p1 / dp;
      t -= step;
      if (std::abs(step) < 1e-16) break;
    }
    x[static_cast<std::size_t>(i)] = t, w[static_cast<std::size_t>(i)] = 2 / ((1 - t * t) * dp * dp);
  }
}

// The exact integral over a lat-long patch: dOmega = d(azimuth) d(sin elevation), Gauss-Legendre
// in both (the sky is smooth; without the sun nothing else is needed).
Vector3d integrate_band(const DomeBand& b, const std::function<Vector3d(const Vector3d&)>& f) {
  static std::vector<double> x, w;
  if (x.empty()) gauss_legendre(24, x, w);
  const double z0 = std::sin(b.elevation_lo_rad), z1 = std::sin(b.elevation_hi_rad);
  const double a0 = b.azimuth_lo_rad, a1 = b.azimuth_hi_rad;
  Vector3d sum = Vector3d::Zero();
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double a = a0 + (x[i] + 1) * 0.5 * (a1 - a0);
    for (std::size_t j = 0; j < x.size(); ++j) {
      const double z = z0 + (x[j] + 1) * 0.5 * (z1 - z0), r = std::sqrt(std::max(0.0, 1 - z * z));
      sum += w[i] * w[j] * f(Vector3d(r * std::sin(a), r * std::cos(a), z));
    }
  }
  return sum * 0.25 * (a1 - a0) * (z1 - z0);
}

calib::CameraModel all_sky_lens(int size_px) {
  const double f = size_px / (4 * std::tan(200.0 * kDeg / 4));
  return calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, (size_px - 1) / 2.0, (size_px - 1) / 2.0},
                                             size_px, size_px);
}

// Mean radiance over each pixel footprint by n x n point samples.
ImageF render(const calib::CameraModel& model, const std::function<Vector3d(const Vector3d&)>& radiance, int n) {
  ImageF image(model.width_px(), model.height_px(), 3);
  std::vector<double> q, v;
  for (int y = 0; y < model.height_px(); ++y) {
    q.clear();
    for (int x = 0; x < model.width_px(); ++x)
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) q.insert(q.end(), {x - 0.5 + (i + 0.5) / n, y - 0.5 + (j + 0.5) / n});
    std::vector<calib::PointStatus> s(q.size() / 2);
    v.resize(3 * s.size());
    model.unproject(q.data(), s.size(), v.data(), s.data());
    for (int x = 0; x < model.width_px(); ++x) {
      Vector3d sum = Vector3d::Zero();
      for (int k = 0; k < n * n; ++k) {
        const std::size_t p = static_cast<std::size_t>(x * n * n + k);
        if (calib::has_value(s[p])) sum += radiance(Vector3d(v[3 * p], v[3 * p + 1], v[3 * p + 2]).normalized());
      }
      const Vector3d mean = sum / double(n * n);
      for (int ch = 0; ch < 3; ++ch) image.pixel(x, y)[ch] = static_cast<float>(mean[ch]);
    }
  }
  return image;
}

sim::SkyScene cie_sky_without_sun() {
  sim::SkyScene scene;
  scene.cie_type = 7;
  scene.sun_dir_enu = Vector3d(-0.4, 0.55, 0.73).normalized();
  scene.sky_rgb = Vector3d(0.8, 1.0, 1.3);
  scene.sun_visible = false;
  return scene;
}

TEST(RadianceSky, SimulatorTruthIsThePatchIntegral) {
  // sky_truth integrates over the patch's outline polygon (within 1e-6 of the patch).
  const sim::SkyScene scene = cie_sky_without_sun();
  const sim::SkyEvaluator ev(scene);
  for (const char* spec : {"tregenza", "reinhart:2"}) {
    const Dome dome = Dome::from_spec(spec);
    const sim::SkyTruth truth = sim::sky_truth(scene, dome);
    double worst = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      const Vector3d exact = integrate_band(*dome.cell(i).band, [&](const Vector3d& d) { return ev.sky_radiance(d); });
      worst = std::max(worst, (truth.S_rgb[i] - exact).cwiseAbs().maxCoeff() / exact.maxCoeff());
    }
    EXPECT_LT(worst, 3e-6) << spec;
  }
}

// The measured patch values against the exact integral, every patch and channel. Rendered twice:
// with the ground a mirror of the sky (smooth across the horizon), and with a black ground,
// where the pixels straddling the horizon mix ground into the lowest row (docs/LUMINANCE.md).
TEST(RadianceSky, PatchValuesMatchTheExactIntegral) {
  const sim::SkyScene scene = cie_sky_without_sun();
  const sim::SkyEvaluator ev(scene);
  const auto model = all_sky_lens(640);  // 0.31 deg per pixel
  const Dome dome = Dome::from_spec("tregenza");
  const SkyTable table = SkyTable::build(model, Eigen::Matrix3d::Identity(), dome);
  const auto mirrored = [&](const Vector3d& d) { return ev.sky_radiance(Vector3d(d.x(), d.y(), std::abs(d.z()))); };
  const auto black_ground = [&](const Vector3d& d) { return ev.sky_radiance(d); };
  std::vector<Vector3d> exact;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    EXPECT_NEAR(table.coverage(i), 1.0, 2e-3) << "the 200 deg lens sees every patch whole, " << i;
    exact.push_back(integrate_band(*dome.cell(i).band, black_ground));
  }
  for (const bool mirror : {true, false}) {
    const SkyMeasurement m = mirror ? measure_sky(table, render(model, mirrored, 3)) : measure_sky(table, render(model, black_ground, 3));
    ASSERT_FALSE(m.sun.visible);
    double worst = 0, worst_horizon_row = 0, sum_sq = 0;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      for (int c = 0; c < 3; ++c) {
        const double rel = m.S_rgb[i][c] / exact[i][c] - 1;
        if (i < 30) worst_horizon_row = std::max(worst_horizon_row, std::abs(rel));
        else worst = std::max(worst, std::abs(rel));
        sum_sq += rel * rel;
      }
    }
    const double rms = std::sqrt(sum_sq / (3.0 * static_cast<double>(dome.size())));
    EXPECT_LT(worst, 1e-3) << "every patch above the horizon row, every channel, within 0.1 %";
    if (mirror) {
      EXPECT_LT(worst_horizon_row, 1e-3) << "the horizon row too when the ground continues the sky";
      EXPECT_LT(rms, 3e-4);
    } else {
      // Half a pixel of black ground in the straddling pixels: -0.3 % measured at 0.31 deg/px.
      EXPECT_LT(worst_horizon_row, 5e-3);
      EXPECT_GT(worst_horizon_row, 1e-3) << "the mixing this test documents has gone: update docs/LUMINANCE.md";
    }
    std::printf("%s ground: patches above the horizon row worst %.5f %%, horizon row worst %.4f %%, rms %.4f %%\n",
                mirror ? "mirrored" : "black", 100 * worst, 100 * worst_horizon_row, 100 * rms);
  }
}

// ---- The sky vector -------------------------------------------------------------------------

Sky test_sky(const std::string& spec, bool sun) {
  const Dome dome = Dome::from_spec(spec);
  Sky s;
  s.dome_spec = dome.spec();
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const DomeCell& c = dome.cell(i);
    s.cell_dir_enu.push_back(c.dir_enu);
    s.cell_solid_angle_sr.push_back(c.solid_angle_sr);
    const double L = 3000 + 2000 * c.dir_enu.z() + 500 * c.dir_enu.x();
    s.S_rgb.push_back(Vector3d(0.9 * L, L, 1.2 * L) * c.solid_angle_sr);
    s.S.push_back(s.S_rgb.back().dot(Vector3d(0.2126, 0.7152, 0.0722)));
  }
  if (sun) {
    s.sun.visible = true;
    s.sun.dir_enu = Vector3d(0.5, -0.4, 0.7).normalized();
    s.sun.illuminance_lux = 80000;
  }
  s.horizontal_illuminance_lux = 95000;
  return s;
}

TEST(RadianceSkyvec, ColourConversionKeepsLuminance) {
  for (const Vector3d& c : {Vector3d(1, 1, 1), Vector3d(1, 0, 0), Vector3d(0, 1, 0), Vector3d(0, 0, 1), Vector3d(0.3, 0.9, 2)}) {
    const Vector3d r = radiance_rgb_from_rec709(c);
    // Radiance's luminance: 179 (0.265 R + 0.670 G + 0.065 B) (its color.h, to its 3 digits).
    const double y_radiance = 179 * (0.2651 * r.x() + 0.6701 * r.y() + 0.0648 * r.z());
    EXPECT_NEAR(y_radiance, c.dot(Vector3d(0.2126, 0.7152, 0.0722)), 2e-3 * c.norm()) << c.transpose();
    EXPECT_NEAR((rec709_from_radiance_rgb(r) - c).norm(), 0, 1e-13);
  }
  const Vector3d white = radiance_rgb_from_rec709(Vector3d(179, 179, 179));
  EXPECT_LT(white.x(), white.z()) << "D65 white is bluish against Radiance's equal-energy white";
}

TEST(RadianceSkyvec, WriteReadRoundTrip) {
  for (const char* spec : {"tregenza", "reinhart:2"}) {
    const Sky sky = test_sky(spec, true);
    const std::string text = format_radiance_skyvec(sky);
    EXPECT_EQ(text.rfind("#?RADIANCE\n", 0), 0u);
    const std::size_t rows = sky.cells() + 1;
    EXPECT_NE(text.find("\nNROWS=" + std::to_string(rows) + "\nNCOLS=1\nNCOMP=3\nFORMAT=ascii\n\n"), std::string::npos);
    EXPECT_NE(text.find("SKYSHADE_SUN=separate\n"), std::string::npos);
    // Row 0: the ground, 0.2 x horizontal illuminance / pi, grey.
    const std::size_t data = text.find("\n\n") + 2;
    std::istringstream in(text.substr(data));
    Vector3d ground;
    in >> ground.x() >> ground.y() >> ground.z();
    EXPECT_NEAR(rec709_from_radiance_rgb(ground).y(), 0.2 * 95000 / kPi, 1e-6 * 95000);
    const Sky back = parse_radiance_skyvec(text, "mem.skyvec");
    ASSERT_EQ(back.dome_spec, sky.dome_spec);
    ASSERT_EQ(back.cells(), sky.cells());
    for (std::size_t i = 0; i < sky.cells(); ++i)
      for (int c = 0; c < 3; ++c) EXPECT_NEAR(back.S_rgb[i][c], sky.S_rgb[i][c], 1e-8 * sky.S_rgb[i][c]) << i;
    ASSERT_TRUE(back.sun.visible);
    EXPECT_NEAR((back.sun.dir_enu - sky.sun.dir_enu).norm(), 0, 1e-15);
    EXPECT_NEAR(back.sun.illuminance_lux, 80000, 1e-7 * 80000);
    EXPECT_TRUE(back.sh9_projected);
  }
}

TEST(RadianceSkyvec, SunInPatchesAsGenskyvec) {
  const Sky sky = test_sky("tregenza", true);
  RadianceSkyvecOptions o;
  o.sun = RadianceSunMode::kInPatches;
  const std::string text = format_radiance_skyvec(sky, o);
  EXPECT_NE(text.find("SKYSHADE_SUN=in-patches\n"), std::string::npos);
  const Sky with = parse_radiance_skyvec(text, "in.skyvec");
  EXPECT_FALSE(with.sun.visible) << "the sun is in the patches now";
  // The sun's energy (direct normal lux) went into 3 patches, the nearest the most.
  std::vector<std::pair<double, std::size_t>> added;
  double total = 0;
  for (std::size_t i = 0; i < sky.cells(); ++i) {
    const double d = with.S[i] - sky.S[i];
    if (d > 1e-6 * sky.S[i]) added.emplace_back(d, i);
    total += d;
  }
  ASSERT_EQ(added.size(), 3u);
  EXPECT_NEAR(total, 80000, 1e-6 * 80000);
  std::sort(added.rbegin(), added.rend());
  const Dome dome = Dome::from_spec("tregenza");
  std::size_t nearest = 0;
  for (std::size_t i = 0; i < dome.size(); ++i)
    if (dome.cell(i).dir_enu.dot(sky.sun.dir_enu) > dome.cell(nearest).dir_enu.dot(sky.sun.dir_enu)) nearest = i;
  EXPECT_EQ(added[0].second, nearest) << "the patch centre nearest the sun gets the largest share";
  // genskyvec's weights: 1 / (angle + 0.02), normalised.
  double wsum = 0;
  for (const auto& [d, i] : added) wsum += 1 / (std::acos(dome.cell(i).dir_enu.dot(sky.sun.dir_enu)) + 0.02);
  for (const auto& [d, i] : added)
    EXPECT_NEAR(d / 80000, 1 / (std::acos(dome.cell(i).dir_enu.dot(sky.sun.dir_enu)) + 0.02) / wsum, 1e-6) << i;
}

TEST(RadianceSkyvec, WriterRefusesAGeodesicSky) {
  Sky s = test_sky("tregenza", false);
  s.dome_spec = "geodesic:6";
  EXPECT_THROW(format_radiance_skyvec(s), InvalidArgument);
  RadianceSkyvecOptions o;
  o.ground_reflectance = 1.5;
  EXPECT_THROW(format_radiance_skyvec(test_sky("tregenza", false), o), InvalidArgument);
}

TEST(RadianceSkyvec, ReadsGenskyvecsOwnFile) {
  // genskyvec -m 1's layout: its header, no skyshade keys, the sun (if any) in the patches.
  std::string text = "#?RADIANCE\ngenskyvec -m 1\nNROWS=146\nNCOLS=1\nNCOMP=3\nFORMAT=ascii\n\n";
  for (int r = 0; r < 146; ++r) text += "1.5 1.6 1.8\n";
  const Sky s = parse_radiance_skyvec(text, "gen.skyvec");
  EXPECT_EQ(s.dome_spec, "tregenza");
  EXPECT_FALSE(s.sun.visible);
  EXPECT_NEAR(s.S[0], 179 * (0.2651 * 1.5 + 0.6701 * 1.6 + 0.0648 * 1.8) * s.cell_solid_angle_sr[0], 2e-3 * s.S[0]);
}

void expect_refused(const std::string& text, const std::string& needle, const std::string& why) {
  try {
    parse_radiance_skyvec(text, "bad.skyvec");
    ADD_FAILURE() << why << ": accepted";
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << why << ": " << e.what();
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << why << ": " << e.what();
  }
}

TEST(RadianceSkyvec, HostileFiles) {
  const std::string good = format_radiance_skyvec(test_sky("tregenza", true));
  auto replace = [&](const std::string& from, const std::string& to) {
    std::string t = good;
    const std::size_t p = t.find(from);
    EXPECT_NE(p, std::string::npos) << from;
    return t.replace(p, from.size(), to);
  };
  const std::size_t data = good.find("\n\n") + 2;
  const std::string header = good.substr(0, data);
  const std::size_t row5 = [&] { std::size_t p = data; for (int k = 0; k < 5; ++k) p = good.find('\n', p) + 1; return p; }();
  auto with_row5 = [&](const std::string& row) { return good.substr(0, row5) + row + good.substr(good.find('\n', row5)); };
  expect_refused(good.substr(1), "#?RADIANCE", "no magic");
  expect_refused(replace("NROWS=146\n", ""), "NROWS", "no NROWS");
  expect_refused(replace("NROWS=146", "NROWS=145"), "NROWS=145", "wrong NROWS");
  expect_refused(replace("NROWS=146", "NROWS=99999999999999999999"), "NROWS", "absurd NROWS");
  expect_refused(replace("NCOLS=1", "NCOLS=8760"), "NCOLS=8760", "a sky matrix");
  expect_refused(replace("NCOMP=3", "NCOMP=1"), "NCOMP=1", "one component");
  expect_refused(replace("FORMAT=ascii", "FORMAT=float"), "FORMAT=float", "binary");
  expect_refused(replace("FORMAT=ascii\n", ""), "FORMAT", "no format");
  expect_refused(replace("NCOLS=1\n", "NCOLS=1\nNCOLS=1\n"), "twice", "duplicate key");
  EXPECT_NO_THROW(parse_radiance_skyvec(replace("NCOLS=1\n", "NCOLS=1\nSOFTWARE=a\nSOFTWARE=b\n"), "ok.skyvec"))
      << "another tool's key may repeat";
  expect_refused(replace("SKYSHADE_DOME=tregenza", "SKYSHADE_DOME=geodesic:4"), "SKYSHADE_DOME", "not a Radiance dome");
  expect_refused(replace("SKYSHADE_DOME=tregenza", "SKYSHADE_DOME=reinhart:2"), "NROWS=146", "dome and rows differ");
  expect_refused(replace("SKYSHADE_DOME=tregenza", "SKYSHADE_DOME=reinhart:99"), "SKYSHADE_DOME", "bad dome");
  expect_refused(replace("SKYSHADE_SUN=separate", "SKYSHADE_SUN=maybe"), "SKYSHADE_SUN=maybe", "unknown sun mode");
  expect_refused(replace("SKYSHADE_SUN_DIRECTION=", "SKYSHADE_SUN_DIRECTIONX="), "SKYSHADE_SUN_DIRECTION", "no sun direction");
  expect_refused(replace("SKYSHADE_SUN_DIRECTION=", "SKYSHADE_SUN_DIRECTION=2 "), "SKYSHADE_SUN_DIRECTION", "4 numbers");
  expect_refused(header.substr(0, header.size() - 1), "header does not end", "header only, no blank line");
  expect_refused("#?RADIANCE\nNROWS=146\n", "header does not end", "unterminated header");
  expect_refused(with_row5("1 nan 1"), "row 5", "NaN");
  expect_refused(with_row5("1 inf 1"), "row 5", "infinity");
  expect_refused(with_row5("1 1e999 1"), "row 5", "overflow");
  expect_refused(with_row5("1 -0.5 1"), "row 5", "negative");
  expect_refused(with_row5("1 x 1"), "row 5", "not a number");
  expect_refused(with_row5("1 1"), "truncated", "a short row");
  expect_refused(good + "1 1 1\n", "after the last", "extra numbers");
  expect_refused(good.substr(0, good.size() - 1), "newline", "the last number may be cut");
  // Every truncation is refused, never read as a shorter sky.
  for (std::size_t n = 0; n + 1 < good.size(); n += 7) {
    EXPECT_ANY_THROW(parse_radiance_skyvec(good.substr(0, n), "cut.skyvec")) << n;
  }
}

// ---- Bake's sampling of a patch --------------------------------------------------------------

TEST(RadianceDome, BakeSamplesPatchesExactly) {
  const Dome dome = Dome::from_spec("tregenza");
  for (const std::size_t i : {0u, 40u, 120u, 144u}) {
    const runtime::CellSampler sampler(dome.cell(i));
    for (int k = 0; k < 16; ++k)
      for (int j = 0; j < 16; ++j)
        ASSERT_EQ(dome.cell_of(sampler.sample((k + 0.5) / 16, (j + 0.5) / 16)), static_cast<int>(i)) << "cell " << i;
    for (const Vector3d& n : {Vector3d(0, 0, 1), Vector3d(1, 0, 0), Vector3d(0, -1, 0.2).normalized(), Vector3d(0.3, 0.3, -0.9).normalized()}) {
      const double exact = runtime::CellSampler::exact_mean_cosine(dome.cell(i), n);
      EXPECT_NEAR(sampler.mean_cosine(n, 256), exact, 2e-5) << "cell " << i << " n " << n.transpose();
    }
  }
}

}  // namespace
}  // namespace skyshade::luminance
