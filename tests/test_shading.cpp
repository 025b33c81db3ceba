// Shading from the sky (runtime/shading): SH9 irradiance against brute-force integrals of CIE
// skies, the six-light fits, the sun's self-shadowing, the sky JSON, and the stress cases.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <string>

#include "skyshade/error.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/sky.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/shading.hpp"

namespace skyshade::runtime {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

constexpr double kPi = std::numbers::pi;

// Midpoint quadrature of the upper hemisphere: directions and solid angles.
struct Quadrature {
  std::vector<Eigen::Vector3d> dir;
  std::vector<double> w;
};
Quadrature hemisphere(int n_theta, int n_phi) {
  Quadrature q;
  const double dt = 0.5 * kPi / n_theta, dp = 2 * kPi / n_phi;
  for (int i = 0; i < n_theta; ++i) {
    const double t = (i + 0.5) * dt;
    // exact solid angle of the ring band, split evenly in phi
    const double band = (std::cos(i * dt) - std::cos((i + 1) * dt)) * dp;
    for (int k = 0; k < n_phi; ++k) {
      const double p = (k + 0.5) * dp;
      q.dir.emplace_back(std::sin(t) * std::sin(p), std::sin(t) * std::cos(p), std::cos(t));
      q.w.push_back(band);
    }
  }
  return q;
}

// A CIE sky (without its sun) integrated: truth irradiance per normal, SH9 by projection, and
// S_i per cell of a dome (exact, luminance's sky_truth).
struct KnownSky {
  SkyLighting light;
  std::vector<Eigen::Vector3d> normals;
  std::vector<double> truth;  // G channel irradiance, sky only
  double mean = 0;
};
KnownSky known_sky(int cie_type, int n_normals) {
  sim::SkyScene scene;
  scene.cie_type = cie_type;
  scene.sun_visible = false;
  const sim::SkyEvaluator sky(scene);
  const Quadrature q = hemisphere(192, 768);
  KnownSky k;
  std::vector<double> L(q.dir.size());
  for (std::size_t s = 0; s < q.dir.size(); ++s) {
    L[s] = sky.sky_radiance(q.dir[s]).y();
    const std::array<double, 9> y = sh9_basis(q.dir[s]);
    for (std::size_t c = 0; c < 9; ++c) k.light.sh9_sky[c] += Eigen::Vector3d::Constant(L[s] * y[c] * q.w[s]);
  }
  const luminance::Dome dome = luminance::Dome::geodesic(8);
  const sim::SkyTruth t = sim::sky_truth(scene, dome);
  for (std::size_t i = 0; i < dome.size(); ++i) {
    k.light.cell_dir_enu.push_back(dome.cell(i).dir_enu);
    k.light.cell_S_rgb.push_back(Eigen::Vector3d::Constant(t.S[i]));
  }
  k.normals = fibonacci_sphere(n_normals);
  for (const auto& n : k.normals) {
    double e = 0;
    for (std::size_t s = 0; s < q.dir.size(); ++s) e += L[s] * std::max(0.0, n.dot(q.dir[s])) * q.w[s];
    k.truth.push_back(e);
    k.mean += e / n_normals;
  }
  return k;
}

double rms_error_percent(const KnownSky& k, const Shader& shader) {
  double s2 = 0;
  for (std::size_t i = 0; i < k.normals.size(); ++i) {
    const double d = shader.irradiance(k.normals[i]).y() - k.truth[i];
    s2 += d * d;
  }
  return 100 * std::sqrt(s2 / static_cast<double>(k.normals.size())) / k.mean;
}

TEST(Shading, Sh9BasisIsLuminancesOrderAndOrthonormal) {
  // Order Y00, Y1-1 (y), Y10 (z), Y11 (x), Y2-2 (xy), Y2-1 (yz), Y20, Y21 (xz), Y22 (x^2 - y^2).
  const auto ex = sh9_basis({1, 0, 0}), ey = sh9_basis({0, 1, 0}), ez = sh9_basis({0, 0, 1});
  EXPECT_NEAR(ex[3], 0.488603, 1e-6);
  EXPECT_NEAR(ey[1], 0.488603, 1e-6);
  EXPECT_NEAR(ez[2], 0.488603, 1e-6);
  EXPECT_NEAR(ez[6], 2 * 0.315392, 1e-6);
  EXPECT_NEAR(ex[8], 0.546274, 1e-6);
  EXPECT_NEAR(ey[8], -0.546274, 1e-6);
  const auto d = sh9_basis(Eigen::Vector3d(1, 1, 1).normalized());
  EXPECT_NEAR(d[4], 1.092548 / 3, 1e-6);
  EXPECT_NEAR(d[5], 1.092548 / 3, 1e-6);
  EXPECT_NEAR(d[7], 1.092548 / 3, 1e-6);
  // Orthonormal over the sphere (two hemispheres of the quadrature).
  Quadrature q = hemisphere(128, 512);
  const std::size_t half = q.dir.size();
  for (std::size_t s = 0; s < half; ++s) q.dir.push_back(-q.dir[s]), q.w.push_back(q.w[s]);
  for (int a = 0; a < 9; ++a)
    for (int b = 0; b < 9; ++b) {
      double g = 0;
      for (std::size_t s = 0; s < q.dir.size(); ++s) {
        const auto y = sh9_basis(q.dir[s]);
        g += y[static_cast<std::size_t>(a)] * y[static_cast<std::size_t>(b)] * q.w[s];
      }
      EXPECT_NEAR(g, a == b ? 1.0 : 0.0, 1e-4) << a << "," << b;
    }
}

TEST(Shading, ConstantSkyGivesPiLForEveryNormal) {
  const double L = 1234.5;
  std::array<Eigen::Vector3d, 9> sh = zero_sh9();
  sh[0] = Eigen::Vector3d(L, 2 * L, 0.5 * L) * std::sqrt(4 * kPi);  // integral of L * Y00 over the sphere
  for (const auto& n : fibonacci_sphere(1000)) {
    const Eigen::Vector3d e = sh9_irradiance(sh, n);
    EXPECT_NEAR(e.x(), kPi * L, 1e-12 * kPi * L);
    EXPECT_NEAR(e.y(), 2 * kPi * L, 2e-12 * kPi * L);
    EXPECT_NEAR(e.z(), 0.5 * kPi * L, 1e-12 * kPi * L);
  }
}

TEST(Shading, Sh9MatchesBruteForceIrradianceOfCieSkies) {
  ShadingOptions o;
  o.method = ShadingMethod::kSunSH9;  // no sun in these skies: SH9 alone
  // Measured: overcast (CIE 1) 0.38 %, clear (CIE 12 without its disc, sun 30 deg from the
  // zenith) 0.71 % RMS of the mean over the sphere of normals; bounds at about twice that.
  const KnownSky overcast = known_sky(1, 400);
  EXPECT_LT(rms_error_percent(overcast, Shader(overcast.light, o)), 0.8);
  const KnownSky clear = known_sky(12, 400);
  EXPECT_LT(rms_error_percent(clear, Shader(clear.light, o)), 1.5);
  // The cells as point lights, the fit's target, are close to the integral (geodesic:8):
  // measured 0.19 %.
  double s2 = 0;
  for (std::size_t i = 0; i < clear.normals.size(); ++i) {
    const double d = clear.light.cells_irradiance(clear.normals[i], false).y() - clear.truth[i];
    s2 += d * d;
  }
  EXPECT_LT(100 * std::sqrt(s2 / 400) / clear.mean, 0.4);
}

TEST(Shading, SixLightsLeastSquaresIsOptimalAndBeatsNaive) {
  KnownSky k = known_sky(12, 300);
  k.light.sun_visible = true;
  k.light.sun_dir_enu = Eigen::Vector3d(0, -0.5, std::sqrt(0.75));
  k.light.sun_rgb_lux = Eigen::Vector3d::Constant(80000);
  const SixLights naive = fit_six_lights_naive(k.light);
  // Naive is exact on the axes by construction.
  for (std::size_t a = 0; a < 6; ++a)
    EXPECT_NEAR(naive.irradiance(SixLights::axes()[a]).y(), k.light.cells_irradiance(SixLights::axes()[a], true).y(),
                1e-9 * naive.intensity_rgb[a].y() + 1e-9);
  const int n = 2000;
  const SixLights lsq = fit_six_lights_lsq(k.light, n);
  const auto normals = fibonacci_sphere(n);
  const auto residual = [&](const SixLights& s) {
    double r = 0;
    for (const auto& nn : normals) {
      const double d = s.irradiance(nn).y() - k.light.cells_irradiance(nn, true).y();
      r += d * d;
    }
    return r;
  };
  const double r_lsq = residual(lsq), r_naive = residual(naive);
  EXPECT_LT(r_lsq, 0.5 * r_naive);
  // KKT: no single intensity moved (within the non-negative set) lowers the residual.
  for (std::size_t a = 0; a < 6; ++a) {
    EXPECT_GE(lsq.intensity_rgb[a].minCoeff(), 0);
    for (const double step : {-1e-3, 1e-3}) {
      SixLights p = lsq;
      const double base = std::max(1.0, lsq.intensity_rgb[a].y());
      p.intensity_rgb[a].y() = std::max(0.0, lsq.intensity_rgb[a].y() + step * base);
      EXPECT_GE(residual(p), r_lsq * (1 - 1e-12)) << "axis " << a;
    }
  }
}

// A 2 m box floating 1-3 m over the origin, the sun straight up: the ground under it is dark.
TEST(Shading, SunSelfShadowFromARayCast) {
  const Mesh box = box_mesh({-1, -1, 1}, {1, 1, 3});
  const RayCaster rc(box);
  SkyLighting l;
  l.sun_visible = true;
  l.sun_dir_enu = Eigen::Vector3d(0.6, 0, 0.8);
  l.sun_rgb_lux = {1000, 2000, 3000};
  const Shader shader(l);
  // Under the box, along the sun: (x - 0.6/0.8 * z) must hit [-1, 1] at z in [1, 3].
  const std::vector<Eigen::Vector3f> pts = {{-2.0f, 0, 0}, {-1.4f, 0, 0}, {3.5f, 0, 0}, {0.8f, 0, 0}, {0, 1.5f, 0}};
  const std::vector<Eigen::Vector3f> ns(pts.size(), Eigen::Vector3f(0, 0, 1));
  std::vector<Eigen::Vector3f> e;
  ShadingStats st;
  shader.shade(pts, ns, &rc, &e, &st);
  // x=-2: ray reaches z=1 at x=-1.25, z=3 at x=0.25: hits. x=-1.4: z=1 at -0.65: hits.
  // x=3.5: z=1 at 4.25: free. x=0.8: z=1 at 1.55: free. y=1.5: beside the box: free.
  EXPECT_EQ(e[0].x(), 0.0f);
  EXPECT_EQ(e[1].z(), 0.0f);
  EXPECT_NEAR(e[2].x(), 800, 1e-3);
  EXPECT_NEAR(e[3].y(), 1600, 1e-3);
  EXPECT_NEAR(e[4].z(), 2400, 1e-3);
  EXPECT_EQ(st.sun_rays, 5u);
  EXPECT_EQ(st.sun_shadowed, 2u);
  // Without a caster, no shadow.
  shader.shade(pts, ns, nullptr, &e);
  EXPECT_NEAR(e[0].x(), 800, 1e-3);
}

TEST(Shading, ShadedMeshBoxOnGround) {
  Mesh m = box_mesh({-1, -1, 0}, {1, 1, 2});
  Mesh ground;  // a 10 m square at z = 0, two triangles, facing up
  ground.vertices = {{-5, -5, 0}, {5, -5, 0}, {5, 5, 0}, {-5, 5, 0}};
  ground.triangles = {{{0, 1, 2}}, {{0, 2, 3}}};
  m.append(ground);
  const RayCaster rc(m);
  SkyLighting l;
  l.sun_visible = true;
  l.sun_dir_enu = Eigen::Vector3d(0, 0, 1);
  l.sun_rgb_lux = Eigen::Vector3d::Constant(1000);
  l.sh9_sky[0] = Eigen::Vector3d::Constant(10 * std::sqrt(4 * kPi));  // uniform 10 cd/m^2
  const ShadedMesh s = shade_mesh(m, Shader(l), &rc);
  ASSERT_EQ(s.positions.size(), 3 * m.triangles.size());
  for (std::size_t k = 0; k < s.positions.size(); ++k) {
    ASSERT_TRUE(s.irradiance_rgb[k].allFinite());
    const float nz = s.normals[k].z();
    if (nz > 0.99f)  // the box top and the ground (its corners are outside the box): sun + sky
      EXPECT_NEAR(s.irradiance_rgb[k].x(), 1000 + 10 * kPi, 1e-2);
    else if (std::abs(nz) < 1e-6f)  // walls: no sun (grazing), sky only
      EXPECT_NEAR(s.irradiance_rgb[k].x(), 10 * kPi, 1e-2);
    else  // the box bottom faces the ground, down
      EXPECT_NEAR(s.irradiance_rgb[k].x(), 10 * kPi, 1e-2);
  }
}

TEST(Shading, NightSkyIsZeroEverywhere) {
  SkyLighting l;
  l.cell_dir_enu = {Eigen::Vector3d::UnitZ()};
  l.cell_S_rgb = {Eigen::Vector3d::Zero()};
  for (const ShadingMethod m : {ShadingMethod::kSunSH9, ShadingMethod::kSH9, ShadingMethod::kSixLightsLsq,
                                ShadingMethod::kSixLightsNaive}) {
    ShadingOptions o;
    o.method = m;
    const Shader s(l, o);
    for (const auto& n : fibonacci_sphere(50)) EXPECT_EQ(s.irradiance(n), Eigen::Vector3d::Zero()) << to_string(m);
  }
}

TEST(Shading, NonFiniteOrNegativeLightIsRefused) {
  SkyLighting l;
  l.cell_dir_enu = {Eigen::Vector3d::UnitZ()};
  l.cell_S_rgb = {Eigen::Vector3d(std::numeric_limits<double>::quiet_NaN(), 1, 1)};
  EXPECT_THROW(Shader{l}, InvalidArgument);
  l.cell_S_rgb = {Eigen::Vector3d(-1, 1, 1)};
  EXPECT_THROW(Shader{l}, InvalidArgument);
  l.cell_S_rgb = {Eigen::Vector3d(1, 1, 1)};
  l.sh9_sky[4].x() = std::numeric_limits<double>::infinity();
  EXPECT_THROW(Shader{l}, InvalidArgument);
  l.sh9_sky[4].x() = 0;
  l.sun_visible = true;
  l.sun_dir_enu = {0, 0, 2};
  EXPECT_THROW(Shader{l}, InvalidArgument);
  // And through the JSON: luminance's validation refuses negative S.
  const std::string bad = R"({"format":"skyshade-sky","format_version":1,"dome":"geodesic:1","sun":{"visible":false},
    "S_rgb":[[1,1,1],[1,-1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1]]})";
  EXPECT_THROW(luminance::parse_sky_json(bad, "bad.json"), InvalidArgument);
}

TEST(Shading, HugeSkyScalesLinearly) {
  KnownSky k = known_sky(1, 50);
  k.light.sun_visible = true;
  k.light.sun_dir_enu = Eigen::Vector3d(0.6, 0, 0.8);
  k.light.sun_rgb_lux = Eigen::Vector3d::Constant(5e4);
  SkyLighting big = k.light;
  for (auto& c : big.sh9_sky) c *= 1e9;
  for (auto& s : big.cell_S_rgb) s *= 1e9;
  big.sun_rgb_lux *= 1e9;
  for (const ShadingMethod m : {ShadingMethod::kSunSH9, ShadingMethod::kSH9, ShadingMethod::kSixLightsLsq,
                                ShadingMethod::kSixLightsNaive}) {
    ShadingOptions o;
    o.method = m;
    o.lsq_normals = 500;
    const Shader a(k.light, o), b(big, o);
    for (const auto& n : k.normals) {
      const Eigen::Vector3d ea = a.irradiance(n), eb = b.irradiance(n) / 1e9;
      ASSERT_TRUE(eb.allFinite());
      EXPECT_NEAR(eb.y(), ea.y(), 1e-9 * (1 + ea.y())) << to_string(m);
    }
  }
}

TEST(Shading, DegenerateNormalsGiveZeroAndAreCounted) {
  SkyLighting l;
  l.sh9_sky[0] = Eigen::Vector3d::Constant(std::sqrt(4 * kPi));
  const Shader s(l);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(s.irradiance(Eigen::Vector3d::Zero()), Eigen::Vector3d::Zero());
  EXPECT_EQ(s.irradiance(Eigen::Vector3d(std::nan(""), 0, 1)), Eigen::Vector3d::Zero());
  EXPECT_NEAR(s.irradiance(Eigen::Vector3d(0, 0, 1e-20)).x(), kPi, 1e-9);  // tiny but valid: normalised
  std::vector<Eigen::Vector3f> out;
  ShadingStats st;
  s.shade({{0, 0, 0}, {0, 0, 0}, {nan, 0, 0}, {0, 0, 0}}, {{0, 0, 0}, {nan, 0, 1}, {0, 0, 1}, {0, 0, 1}}, nullptr, &out,
          &st);
  EXPECT_EQ(st.degenerate, 3u);
  EXPECT_EQ(out[0], Eigen::Vector3f::Zero());
  EXPECT_NEAR(out[3].x(), kPi, 1e-5);
  // A zero-area triangle in a mesh: shaded 0, not NaN.
  Mesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}};
  m.triangles = {{{0, 1, 2}}};
  const ShadedMesh sm = shade_mesh(m, s, nullptr);
  EXPECT_EQ(sm.stats.degenerate, 3u);
  for (const auto& e : sm.irradiance_rgb) EXPECT_EQ(e, Eigen::Vector3f::Zero());
  EXPECT_THROW(s.shade({{0, 0, 0}}, {}, nullptr, &out), InvalidArgument);
}

TEST(Shading, SkyJsonGivesCellsSunAndSh9) {
  std::string json = R"({"format":"skyshade-sky","format_version":1,"dome":"geodesic:1",
    "S_rgb":[[1,2,3],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0]],
    "sun":{"visible":true,"dir_enu":[0,0.6,0.8],"illuminance":5000,"clipped":true},
    "sh9":[[1,1,1],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[2,2,2]]})";
  const luminance::Sky in = luminance::parse_sky_json(json, "sky.json");
  EXPECT_FALSE(in.sh9_projected);
  EXPECT_TRUE(in.sun.clipped);
  EXPECT_EQ(in.sh9[8], Eigen::Vector3d(2, 2, 2));
  ASSERT_EQ(in.cell_dir_enu.size(), 6u);  // from the dome spec (no "cells")
  const SkyLighting l = SkyLighting::from(in);
  EXPECT_EQ(l.sun_rgb_lux, Eigen::Vector3d::Constant(5000));
  EXPECT_EQ(l.cell_S_rgb[0], Eigen::Vector3d(1, 2, 3));
  const SkyFrame f = SkyFrame::of(in);  // recombination's view of the same sky
  EXPECT_EQ(f.S_rgb[0][2], 3);
  EXPECT_EQ(f.sun_illuminance_lux, 5000);
  // Without sh9: projected from the cells as point lights (cell 0 is the zenith).
  json = R"({"format":"skyshade-sky","format_version":1,"dome":"geodesic:1","sun":{"visible":false},
    "S_rgb":[[1,2,3],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0]]})";
  const luminance::Sky p = luminance::parse_sky_json(json, "sky.json");
  EXPECT_TRUE(p.sh9_projected);
  const auto y = sh9_basis(p.cell_dir_enu[0]);
  EXPECT_NEAR(p.sh9[2].z(), 3 * y[2], 1e-12);
  EXPECT_THROW(parse_sky(R"({"format":"skyshade-sky","format_version":1,"dome":"geodesic:1","sun":{"visible":false},
    "S_rgb":[[1,2,3],[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,0]],"sh9":[[1,1]]})", "x"),
               ParseError);
  EXPECT_THROW(parse_sky("{not json", "x"), ParseError);
  EXPECT_THROW(read_sky("/nonexistent/sky.json"), IoError);
}

// The one SH9 basis from both ends: luminance projects a known sky through its pixel->cell table
// (measure_sky), runtime's shading evaluates that projection; both agree with the known
// function's own SH9 irradiance (same basis, projected by quadrature), and shading's value is
// luminance's sh9_irradiance of the measured coefficients.
TEST(Shading, LuminanceProjectionThenShadingEvaluationOfAKnownSky) {
  const int size = 256;
  const double f = size / (4 * std::tan(200.0 * kPi / 180 / 4));
  const calib::CameraModel lens = calib::CameraModel::from_parameters(
      "LENSMODEL_STEREOGRAPHIC", {f, f, (size - 1) / 2.0, (size - 1) / 2.0}, size, size);
  auto radiance = [](const Eigen::Vector3d& d) -> Eigen::Vector3d { return Eigen::Vector3d(1000, 800, 600) * (1 + 0.5 * d.z() + 0.3 * d.x()); };
  luminance::ImageF image(size, size, 3);
  std::vector<double> px, ray;
  std::vector<calib::PointStatus> st;
  for (int y = 0; y < size; ++y)
    for (int x = 0; x < size; ++x) px.insert(px.end(), {double(x), double(y)});
  ray.resize(px.size() / 2 * 3), st.resize(px.size() / 2);
  lens.unproject(px.data(), st.size(), ray.data(), st.data());
  for (std::size_t k = 0; k < st.size(); ++k) {
    if (!calib::has_value(st[k])) continue;
    const Eigen::Vector3d L = radiance(Eigen::Vector3d(ray[3 * k], ray[3 * k + 1], ray[3 * k + 2]).normalized());
    for (int c = 0; c < 3; ++c)
      image.pixel(static_cast<int>(k % size), static_cast<int>(k / size))[c] = static_cast<float>(L[c]);
  }
  // geodesic:8: the table takes each cell's mean radiance times the cell's integral of Y_k, a
  // piecewise-constant sky good to ~(cell size)^2 (0.4 % of c_0 on geodesic:4's cells).
  const luminance::Dome dome = luminance::Dome::geodesic(8);
  const luminance::SkyTable table = luminance::SkyTable::build(lens, Eigen::Matrix3d::Identity(), dome);
  const luminance::Sky sky = luminance::sky_of(luminance::measure_sky(table, image), dome);
  ASSERT_FALSE(sky.sun.visible);
  // The known sky's SH9 (upper hemisphere, the ground 0) by quadrature with the same basis.
  const Quadrature q = hemisphere(192, 768);
  luminance::Sh9Rgb truth = zero_sh9();
  for (std::size_t s = 0; s < q.dir.size(); ++s) {
    const std::array<double, 9> y = sh9_basis(q.dir[s]);
    for (std::size_t k = 0; k < 9; ++k) truth[k] += y[k] * q.w[s] * radiance(q.dir[s]);
  }
  for (std::size_t k = 0; k < 9; ++k)
    EXPECT_NEAR((sky.sh9[k] - truth[k]).norm(), 0, 2e-3 * truth[0].norm()) << "coefficient " << k;
  ShadingOptions o;
  o.method = ShadingMethod::kSH9;
  o.clamp_negative = false;
  const Shader shader(SkyLighting::from(sky), o);
  for (const auto& n : fibonacci_sphere(200)) {
    const Eigen::Vector3d e = shader.irradiance(n), expected = sh9_irradiance(truth, n);
    EXPECT_NEAR((e - expected).norm(), 0, 3e-3 * sh9_irradiance(truth, {0, 0, 1}).norm()) << n.transpose();
    EXPECT_NEAR((e - luminance::sh9_irradiance(sky.sh9, n)).norm(), 0, 1e-12 * e.norm() + 1e-9);
  }
}

}  // namespace
}  // namespace skyshade::runtime
