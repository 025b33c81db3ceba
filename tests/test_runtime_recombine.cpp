#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <mutex>
#include <thread>

#include <Eigen/Geometry>

#include "skyshade/error.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/testing/recombine_probe.hpp"
#include "test_runtime_common.hpp"
// The Recombiner's private worker pool, tested on its own.
#include "skyshade/base/parallel.hpp"

namespace skyshade::runtime {
namespace {

using luminance::Dome;

// One unorm16 output step's worst rounding (PlaneImage).
constexpr double kUnormStep = 0.5 / double(PlaneImage::kUnorm);

// A smooth sky: brighter toward the horizon in the south-east and a broad glow; radiance per
// channel (arbitrary units).
Eigen::Vector3d radiance(const Eigen::Vector3d& d) {
  const double glow = std::exp(3 * (d.dot(Eigen::Vector3d(0.6, -0.5, 0.62).normalized()) - 1));
  return Eigen::Vector3d(1.0 + 0.5 * (1 - d.z()) + 4 * glow, 1.2 + 0.3 * (1 - d.z()) + 3 * glow, 1.8 + 2 * glow);
}

struct Fixture {
  Dome dome = Dome::geodesic(4);
  Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2.5}, 3, 0.125);
  Basis basis;
  BasisStore store;
  Fixture() : basis(make()), store(BasisStore::from_bytes(serialise_basis(basis, Quantisation::u8))) {}
  Basis make() {
    scene.model.append(box_mesh({-0.2, 1.5, 0}, {0.2, 1.9, 1.2}));
    BakeOptions o;
    o.samples_per_cell = 16;
    o.tile_size = 16;
    return bake(scene, dome, o);
  }
  SkyFrame sky_of(const std::function<Eigen::Vector3d(const Eigen::Vector3d&)>& L) const {
    SkyFrame f = test::dark_sky(dome);
    for (std::size_t i = 0; i < dome.size(); ++i) {
      const CellSampler s(dome.cell(i));
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      for (int a = 0; a < 16; ++a)
        for (int b = 0; b < 16; ++b) sum += L(s.sample((a + 0.5) / 16, (b + 0.5) / 16));
      sum *= dome.cell(i).solid_angle_sr / 256;
      f.S_rgb[i] = {sum.x(), sum.y(), sum.z()};
    }
    return f;
  }
};

const Fixture& fixture() {
  static const Fixture f;
  return f;
}

// Brute force: 16384 stratified directions over the hemisphere per texel, each from its own
// point in the texel, radiance-and-cosine weighted.
TEST(Recombine, MatchesBruteForceOverManySkyDirections) {
  const Fixture& fx = fixture();
  Recombiner rec(fx.store);
  const SkyFrame sky = fx.sky_of(radiance);
  const PlaneImage& im = rec.run(sky)[0];
  const RayCaster rc(fx.scene.model_enu());
  const ShadowPlane& p = fx.scene.planes[0];
  constexpr int kSide = 128;  // 128^2 = 16384 directions
  double sq = 0, worst = 0;
  int n = 0;
  for (int r = 2; r < im.rows; r += 5)
    for (int c = 1; c < im.columns; c += 5) {
      double num[3] = {0, 0, 0}, den[3] = {0, 0, 0};
      for (int a = 0; a < kSide; ++a)
        for (int b = 0; b < kSide; ++b) {
          // Uniform on the hemisphere: z uniform in [0, 1), azimuth uniform; the jitter offset
          // by texel so that neighbouring reference texels do not share directions.
          const double u = (a + 0.5) / kSide, v = (b + std::fmod(0.37 * (r * 31 + c), 1.0)) / kSide;
          const double z = u, phi = 2 * M_PI * v, s = std::sqrt(1 - z * z);
          const Eigen::Vector3d d(s * std::cos(phi), s * std::sin(phi), z);
          const Eigen::Vector3d x = p.origin_enu + (c + std::fmod(0.618 * (a + 7 * b), 1.0)) * p.texel_m * p.u_axis +
                                    (r + std::fmod(0.414 * (3 * a + b), 1.0)) * p.texel_m * p.v_axis;
          const bool blocked = rc.occluded((x + 1e-5 * p.normal()).cast<float>(), d.cast<float>());
          const Eigen::Vector3d L = radiance(d) * z;
          for (int ch = 0; ch < 3; ++ch) {
            den[ch] += L[ch];
            if (blocked) num[ch] += L[ch];
          }
        }
      for (int ch = 0; ch < 3; ++ch) {
        const double e = double(im.at(c, r, ch)) - num[ch] / den[ch];
        sq += e * e;
        worst = std::max(worst, std::abs(e));
        ++n;
      }
    }
  const double rms = std::sqrt(sq / n);
  // Sources: sampling noise (16 rays per texel and cell), u8 (<= 0.002), the sky's
  // non-uniformity within a cell (geodesic:4 cells are ~ 15 deg across).
  // Measured: RMS 0.0038, worst 0.019 (about half of each bound).
  EXPECT_LT(rms, 0.008);
  EXPECT_LT(worst, 0.04);
  RecordProperty("alpha_rms", std::to_string(rms));
  RecordProperty("alpha_worst", std::to_string(worst));
}

// alpha is a weighted mean of stored values: quantisation moves it by at most the stated bound.
TEST(Recombine, QuantisedAlphaWithinTheStatedBound) {
  const Fixture& fx = fixture();
  const BasisStore exact = BasisStore::from_bytes(serialise_basis(fx.basis, Quantisation::f32));
  SkyFrame sky = fx.sky_of(radiance);
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(-0.5, 0.3, 0.8).normalized();
  sky.sun_illuminance_lux = 50;  // comparable to the sky's total in these units
  RecombineOptions o;
  o.negligible_relative = 0;
  Recombiner ref(exact, o);
  const std::vector<float> a = ref.run(sky)[0].alpha_float();
  for (const Quantisation q : {Quantisation::u8, Quantisation::u16, Quantisation::fp16}) {
    const BasisStore st = BasisStore::from_bytes(serialise_basis(fx.basis, q));
    Recombiner rec(st, o);
    const std::vector<float> b = rec.run(sky)[0].alpha_float();
    double worst = 0;
    for (std::size_t k = 0; k < a.size(); ++k) worst = std::max(worst, std::abs(double(a[k]) - double(b[k])));
    EXPECT_LE(worst, max_quantisation_error(q) + 2e-6 + kUnormStep) << to_string(q);  // + float sums, output rounding
  }
}

TEST(Recombine, SunShadowEdgeWithinOneTexel) {
  const Dome dome = Dome::geodesic(2);
  const double H = 2.0;
  const Scene scene = test::box_scene({-1, -1, 0}, {1, 1, H}, 6, 0.05);
  BakeOptions o;
  o.samples_per_cell = 1;
  const BasisStore store = BasisStore::from_bytes(serialise_basis(bake(scene, dome, o), Quantisation::u8));
  Recombiner rec(store);
  for (const double elevation_deg : {30.0, 45.0, 63.0}) {
    SkyFrame sky = test::dark_sky(dome);
    const double e = elevation_deg * M_PI / 180;
    sky.sun_visible = true;
    sky.sun_dir_enu = {std::cos(e), 0, std::sin(e)};  // from the east: the shadow falls west
    sky.sun_illuminance_lux = 1e5;
    const PlaneImage& im = rec.run(sky)[0];
    const ShadowPlane& p = scene.planes[0];
    const double edge_x = -1 - H / std::tan(e);
    const int row = static_cast<int>(p.texel_coordinates({0, 0, 0}).y());
    int first = -1;  // first shadowed texel of the row, from the west
    for (int c = 0; c < im.columns && first < 0; ++c)
      if (im.at(c, row, 0) > 0.5f) first = c;
    ASSERT_GE(first, 0);
    const double measured_x = p.origin_enu.x() + first * p.texel_m;  // the texel's west edge
    EXPECT_LE(std::abs(measured_x - edge_x), p.texel_m) << elevation_deg;
    EXPECT_EQ(im.at(first + 3, row, 2), 1.f);
    EXPECT_EQ(im.at(first - 3, row, 2), 0.f);
  }
}

TEST(Recombine, DegenerateSkiesGiveDefinedAlphaInZeroOne) {
  const Fixture& fx = fixture();
  Recombiner rec(fx.store);
  // (alpha is unorm16, so in [0, 1] and never NaN by its type: what is checked is the value.)
  SkyFrame dark = test::dark_sky(fx.dome);
  for (const float v : rec.run(dark)[0].alpha_float()) ASSERT_EQ(v, 0.f) << "all S_i zero -> alpha 0";
  const SkyFrame sky = fx.sky_of(radiance);
  const std::vector<float> unit = rec.run(sky)[0].alpha_float();
  ASSERT_GT(*std::max_element(unit.begin(), unit.end()), 0.5f) << "the fixture's model shadows the plane";
  SkyFrame huge = sky;
  for (auto& s : huge.S_rgb)
    for (auto& v : s) v *= 1e9;
  const std::vector<float> big = rec.run(huge)[0].alpha_float();
  for (std::size_t k = 0; k < unit.size(); ++k) ASSERT_NEAR(big[k], unit[k], 1e-5 + 2 * kUnormStep) << "alpha is scale-free";
  // Night after day: every tile is empty now, and those that held shadow must be cleared (tiles
  // still 0 from before are not rewritten: the skip must not keep yesterday's shadow).
  for (const float v : rec.run(dark)[0].alpha_float()) ASSERT_EQ(v, 0.f) << "night after day -> alpha 0";
  EXPECT_GT(rec.stats().tiles_empty, rec.stats().tiles_empty_kept) << "the shadowed tiles were rewritten";
  // One bright cell among dark ones; a sun parallel to the plane (grazing): no sun term.
  SkyFrame one = dark;
  one.S_rgb[3] = {1e9, 0, 5};
  one.sun_visible = true;
  one.sun_dir_enu = {1, 0, 0};
  one.sun_illuminance_lux = 1e5;
  const PlaneImage& lone = rec.run(one)[0];
  for (int r = 0; r < lone.rows; ++r)
    for (int c = 0; c < lone.columns; ++c) ASSERT_EQ(lone.at(c, r, 1), 0.f) << "no green light: no green shadow";
  EXPECT_EQ(rec.stats().sun_rays, 0u) << "a sun in the plane lights nothing";
  SkyFrame bad = sky;
  bad.S_rgb[0][1] = std::nan("");
  EXPECT_THROW(rec.run(bad), InvalidArgument);
  bad = sky;
  bad.S_rgb[0][1] = -1;
  EXPECT_THROW(rec.run(bad), InvalidArgument);
}

TEST(Recombine, Unorm16OutputRoundsToNearestAndClamps) {
  EXPECT_EQ(to_unorm16(0.f), 0);
  EXPECT_EQ(to_unorm16(1.f), 65535);
  EXPECT_EQ(to_unorm16(0.5f), 32768) << "32767.5 rounds to the even neighbour";
  EXPECT_EQ(to_unorm16(1.5f / 65535.f), 2) << "1.5 steps round to the even neighbour";
  EXPECT_EQ(to_unorm16(-0.25f), 0);
  EXPECT_EQ(to_unorm16(7.f), 65535);
  EXPECT_EQ(to_unorm16(std::numeric_limits<float>::quiet_NaN()), 0);
  EXPECT_EQ(to_unorm16(std::numeric_limits<float>::infinity()), 65535);
  PlaneImage im;
  im.columns = 1, im.rows = 1;
  for (const float a : {0.f, 0.123456f, 0.999f, 1.f}) {
    im.alpha_unorm16 = {to_unorm16(a), 0, 0};
    EXPECT_LE(std::abs(double(im.at(0, 0, 0)) - double(a)), kUnormStep + 1e-9) << a;
  }
}

TEST(Recombine, RefusesAnotherDome) {
  const Fixture& fx = fixture();
  Recombiner rec(fx.store);
  SkyFrame other = test::dark_sky(Dome::geodesic(8));
  try {
    rec.run(other);
    FAIL() << "accepted a sky on geodesic:8 for a geodesic:4 basis";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("geodesic:8"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("geodesic:4"), std::string::npos);
  }
  SkyFrame short_sky = test::dark_sky(fx.dome);
  short_sky.S_rgb.pop_back();
  EXPECT_THROW(rec.run(short_sky), InvalidArgument);
}

TEST(Recombine, SkipsAreCountedAndBounded) {
  const Fixture& fx = fixture();
  RecombineOptions o;
  o.negligible_relative = 1e-3;
  Recombiner rec(fx.store, o);
  SkyFrame sky = fx.sky_of(radiance);
  for (std::size_t i = 0; i < sky.S_rgb.size(); i += 2) sky.S_rgb[i] = {1e-9, 1e-9, 1e-9};
  const std::vector<float> a = rec.run(sky)[0].alpha_float();
  EXPECT_GT(rec.stats().cells_skipped_negligible, fx.dome.size() / 3);
  EXPECT_GT(rec.stats().entries_skipped, 0u);
  EXPECT_LT(rec.stats().skipped_weight_fraction, 1e-3);
  EXPECT_FALSE(rec.stats().reused);
  rec.run(sky);
  EXPECT_TRUE(rec.stats().reused) << "the same sky twice";
  EXPECT_EQ(rec.stats().frames_reused, 1u);
  RecombineOptions exact;
  exact.negligible_relative = 0;
  Recombiner all(fx.store, exact);
  const std::vector<float> b = all.run(sky)[0].alpha_float();
  double worst = 0;
  for (std::size_t k = 0; k < a.size(); ++k) worst = std::max(worst, double(std::abs(a[k] - b[k])));
  EXPECT_LE(worst, 1e-3 * double(fx.dome.size()) / 2 + 1e-5 + 2 * kUnormStep) << "skipped cells change alpha by at most their weight";
  // Planes outside the view are skipped.
  Recombiner hidden(fx.store);
  hidden.set_plane_visible({false});
  hidden.run(sky);
  EXPECT_EQ(hidden.stats().planes_skipped_view, 1u);
  EXPECT_EQ(hidden.stats().bytes_read, 0u);
}

TEST(Recombine, ProxyThatCoversEverythingGivesZero) {
  // A proxy roof over the whole plane: the real surface is already in shadow, so the model
  // removes nothing (and alpha is 0, not NaN).
  const Dome dome = Dome::geodesic(2);
  Scene scene = test::box_scene({-0.5, -0.5, 0}, {0.5, 0.5, 1}, 2, 0.125);
  scene.proxy_enu = box_mesh({-50, -50, -1}, {50, 50, 3});  // the plane lies inside it
  BakeOptions o;
  o.samples_per_cell = 4;
  const BasisStore store = BasisStore::from_bytes(serialise_basis(bake(scene, dome, o), Quantisation::u8));
  Recombiner rec(store);
  SkyFrame sky = test::dark_sky(dome);
  for (auto& s : sky.S_rgb) s = {1, 1, 1};
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(0, 1, 2).normalized();
  sky.sun_illuminance_lux = 1e5;
  for (const std::uint16_t v : rec.run(sky)[0].alpha_unorm16) ASSERT_EQ(v, 0);
}

}  // namespace
}  // namespace skyshade::runtime

namespace skyshade::runtime {
namespace {

TEST(Recombine, SameImagesWhateverTheThreadCount) {
  const Fixture& fx = fixture();
  SkyFrame sky = fx.sky_of(radiance);
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(0.3, -0.4, 0.6).normalized();
  sky.sun_illuminance_lux = 80;
  RecombineOptions o;
  o.threads = 1;
  Recombiner one(fx.store, o);
  o.threads = 4;
  Recombiner four(fx.store, o);
  EXPECT_EQ(one.run(sky)[0].alpha_unorm16, four.run(sky)[0].alpha_unorm16);
  EXPECT_GT(one.stats().sun_rays, 0u);
}

}  // namespace
}  // namespace skyshade::runtime

namespace skyshade::runtime {
namespace {

// alpha straight from the store's decoded values in double precision (no sun, no skips):
// the reference for the strip classification and every kernel.
std::vector<double> direct_alpha(const BasisStore& store, const SkyFrame& sky, std::size_t j) {
  const PlaneView& pv = store.plane(j);
  const int T = store.tile_size(), C = pv.plane.columns(), R = pv.plane.rows();
  std::vector<double> num(static_cast<std::size_t>(C * R) * 3, 0.0), den(3 * static_cast<std::size_t>(C * R), 0.0);
  double den0[3] = {0, 0, 0};
  for (std::size_t i = 0; i < store.cells(); ++i)
    for (int c = 0; c < 3; ++c) den0[c] += sky.S_rgb[i][static_cast<std::size_t>(c)] * pv.cos_weight[i];
  for (std::size_t k = 0; k < den.size(); ++k) den[k] = den0[k % 3];
  for (const TileEntry& e : pv.entries) {
    const int tx = static_cast<int>(e.tile) % pv.tiles_x, ty = static_cast<int>(e.tile) / pv.tiles_x;
    for (int r = 0; r < T && ty * T + r < R; ++r)
      for (int c = 0; c < T && tx * T + c < C; ++c) {
        const double v = double(store.value(pv, e, static_cast<std::size_t>(r * T + c))) * pv.cos_weight[e.cell];
        const std::size_t g = static_cast<std::size_t>((ty * T + r) * C + tx * T + c) * 3;
        for (std::size_t ch = 0; ch < 3; ++ch) (e.layer == 0 ? num : den)[g + ch] += (e.layer == 0 ? 1 : -1) * sky.S_rgb[e.cell][ch] * v;
      }
  }
  for (std::size_t k = 0; k < num.size(); ++k) num[k] = den[k] > 0 ? std::clamp(num[k] / den[k], 0.0, 1.0) : 0.0;
  return num;
}

std::vector<RecombineKernel> kernels_this_cpu_runs() {
  std::vector<RecombineKernel> out;
  for (const RecombineKernel k : {RecombineKernel::scalar, RecombineKernel::avx2, RecombineKernel::avx512})
    if (kernel_supported(k)) out.push_back(k);  // one this CPU lacks: the others still must agree
  return out;
}

// Every kernel this CPU has, on every quantisation, with a proxy layer, on tiles whose strips
// are whole rows (16 x 16) and not (12 x 12: the portable 16-texel strips), equals the direct
// double-precision sum; and the constant and zero strips were taken (not only streamed ones).
TEST(Recombine, EveryKernelEqualsTheDirectSum) {
  const Dome dome = Dome::geodesic(4);
  Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2.5}, 3, 0.125);
  scene.proxy_enu = box_mesh({2.2, -3, 0}, {2.6, 3, 1.5});  // a real wall along one side
  const Fixture& fx = fixture();
  const SkyFrame sky = fx.sky_of(radiance);
  for (const int tile : {16, 12}) {
    BakeOptions bo;
    bo.samples_per_cell = 4;
    bo.tile_size = tile;
    const Basis basis = bake(scene, dome, bo);
    for (const Quantisation q : {Quantisation::u8, Quantisation::u16, Quantisation::fp16, Quantisation::f32}) {
      const BasisStore store = BasisStore::from_bytes(serialise_basis(basis, q));
      const std::vector<double> ref = direct_alpha(store, sky, 0);
      for (const RecombineKernel k : kernels_this_cpu_runs()) {
        RecombineOptions o;
        o.negligible_relative = 0;
        o.sun = false;
        o.kernel = k;
        Recombiner rec(store, o);
        const std::vector<float> a = rec.run(sky)[0].alpha_float();
        ASSERT_EQ(a.size(), ref.size());
        double worst = 0;
        for (std::size_t t = 0; t < a.size(); ++t) worst = std::max(worst, std::abs(double(a[t]) - ref[t]));
        EXPECT_LT(worst, 2e-6 + kUnormStep) << "tile " << tile << " " << to_string(q) << " " << to_string(k);
        EXPECT_GT(rec.stats().strips_constant, 0u);
        EXPECT_GT(rec.stats().strips_zero + rec.stats().strips_constant, 0u);
        EXPECT_GT(rec.stats().strips_streamed, 0u);
        EXPECT_EQ(rec.stats().kernel, tile == 16 ? to_string(k) : std::string("scalar"));
      }
    }
  }
}

TEST(Recombine, KernelNamesParseAndUnknownIsRefused) {
  for (const RecombineKernel k : {RecombineKernel::automatic, RecombineKernel::scalar, RecombineKernel::avx2, RecombineKernel::avx512})
    EXPECT_EQ(parse_recombine_kernel(to_string(k)), k);
  EXPECT_THROW(parse_recombine_kernel("avx9"), InvalidArgument);
  // Asking for a kernel the CPU lacks is refused by validate(); the portable ones always run.
  EXPECT_TRUE(kernel_supported(RecombineKernel::scalar));
  EXPECT_TRUE(kernel_supported(RecombineKernel::automatic));
  for (const RecombineKernel k : {RecombineKernel::avx2, RecombineKernel::avx512}) {
    RecombineOptions o;
    o.kernel = k;
    if (kernel_supported(k))
      EXPECT_NO_THROW(o.validate());
    else
      EXPECT_THROW(o.validate(), InvalidArgument);
  }
}

}  // namespace
}  // namespace skyshade::runtime

namespace skyshade::runtime {
namespace {

// Under the sun alone, alpha is the fraction of the sun that the model hides from the texel.
// Truth: 24 x 24 points over each texel, each toward its own point of the 0.2666-degree disc.
// The recombiner's edge texels (rays over texel and disc) must land well inside one ray per
// texel centre (all or nothing), which misses every partial share on the edge.
TEST(Recombine, SunEdgeTexelsCarryThePenumbra) {
  const Dome dome = Dome::geodesic(2);
  const Scene scene = test::box_scene({-0.6, -0.6, 0}, {0.6, 0.6, 6}, 5, 0.05);  // a 6 m post: a wide penumbra
  BakeOptions bo;
  bo.samples_per_cell = 1;
  const BasisStore store = BasisStore::from_bytes(serialise_basis(bake(scene, dome, bo), Quantisation::u8));
  SkyFrame sky = test::dark_sky(dome);
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(0.55, 0.25, 0.8).normalized();
  sky.sun_illuminance_lux = 1e5;
  const RayCaster rc(scene.model_enu());
  const ShadowPlane& p = scene.planes[0];
  const Eigen::Vector3d e1 = sky.sun_dir_enu.unitOrthogonal(), e2 = sky.sun_dir_enu.cross(e1);
  const double radius = 0.2666 * M_PI / 180;
  double sq[2] = {0, 0};
  int n = 0;
  std::vector<float> soft, hard;
  for (const int samples : {16, 1}) {
    RecombineOptions o;
    o.sun_edge_samples = samples;
    Recombiner rec(store, o);
    (samples == 16 ? soft : hard) = rec.run(sky)[0].alpha_float();
    if (samples == 16) {
      EXPECT_GT(rec.stats().sun_edge_texels, 0u);
    }
  }
  for (int r = 0; r < p.rows(); ++r)
    for (int c = 0; c < p.columns(); ++c) {
      const std::size_t g = 3 * (static_cast<std::size_t>(r) * static_cast<std::size_t>(p.columns()) + static_cast<std::size_t>(c));
      if (hard[g] == soft[g] && (soft[g] == 0.f || soft[g] == 1.f)) continue;  // far from every edge
      constexpr int kSide = 24;
      int blocked = 0;
      for (int a = 0; a < kSide; ++a)
        for (int b = 0; b < kSide; ++b) {
          const Eigen::Vector3d x = p.texel_centre_enu(c, r) + ((a + 0.5) / kSide - 0.5) * p.texel_m * p.u_axis +
                                    ((b + 0.5) / kSide - 0.5) * p.texel_m * p.v_axis;
          const double rho = radius * std::sqrt((b + 0.5) / kSide), phi = 2 * M_PI * std::fmod((a + 0.5) / kSide + 0.37 * b, 1.0);
          const Eigen::Vector3d d = (sky.sun_dir_enu + rho * std::cos(phi) * e1 + rho * std::sin(phi) * e2).normalized();
          if (rc.occluded((x + 1e-4 * p.normal()).cast<float>(), d.cast<float>())) ++blocked;
        }
      const double truth = double(blocked) / (kSide * kSide);
      sq[0] += std::pow(double(soft[g]) - truth, 2);
      sq[1] += std::pow(double(hard[g]) - truth, 2);
      ++n;
    }
  ASSERT_GT(n, 100);
  const double rms_soft = std::sqrt(sq[0] / n), rms_hard = std::sqrt(sq[1] / n);
  // Measured: soft 0.063, hard 0.268 over the edge texels.
  EXPECT_LT(rms_soft, 0.12);
  EXPECT_LT(rms_soft, 0.5 * rms_hard);
  RecordProperty("edge_rms_soft", std::to_string(rms_soft));
  RecordProperty("edge_rms_hard", std::to_string(rms_hard));
}

// The sun's mask is kept while the sun stands still (the sky's cells may change), equals a
// fresh cast, and is cast again once the sun has moved its shadows by more than the threshold.
TEST(Recombine, SunMaskIsKeptWhileTheSunStandsStill) {
  const Fixture& fx = fixture();
  SkyFrame sky = fx.sky_of(radiance);
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(0.3, -0.4, 0.6).normalized();
  sky.sun_illuminance_lux = 80;
  Recombiner rec(fx.store);
  rec.run(sky);
  EXPECT_GT(rec.stats().sun_rays, 0u);
  EXPECT_EQ(rec.stats().sun_masks_reused, 0u);
  SkyFrame cloudier = sky;
  for (auto& s : cloudier.S_rgb) s[0] *= 1.3;  // the cells change, the sun does not
  const auto kept = rec.run(cloudier)[0].alpha_unorm16;
  EXPECT_EQ(rec.stats().sun_rays, 0u);
  EXPECT_EQ(rec.stats().sun_masks_reused, 1u);
  RecombineOptions fresh_options;
  fresh_options.sun_reuse_texels = 0;
  Recombiner fresh(fx.store, fresh_options);
  EXPECT_EQ(kept, fresh.run(cloudier)[0].alpha_unorm16);
  SkyFrame later = cloudier;  // 0.5 degree on: about 2 cm of shadow at 2.5 m, > 0.05 texel
  later.sun_dir_enu = (Eigen::AngleAxisd(0.5 * M_PI / 180, Eigen::Vector3d::UnitZ()) * sky.sun_dir_enu).normalized();
  rec.run(later);
  EXPECT_GT(rec.stats().sun_rays, 0u);
  EXPECT_EQ(rec.stats().sun_masks_reused, 0u);
  RecombineOptions bad;
  bad.sun_edge_samples = 0;
  EXPECT_THROW(bad.validate(), InvalidArgument);
  bad = RecombineOptions{};
  bad.sun_reuse_texels = std::nan("");
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

// Issue 24: while the sun moves by little, only a band around the last mask's edges is recast.
// Along a moving sun (small steps, then steps of a few texels, then a jump that needs the whole
// mask) the band recast gives the same alpha as casting the whole mask every time, with fewer rays.
TEST(Recombine, SunBandRecastEqualsTheFullRecastOnAMovingSun) {
  const Fixture& fx = fixture();
  SkyFrame sky = fx.sky_of(radiance);
  sky.sun_visible = true;
  sky.sun_illuminance_lux = 80;
  const Eigen::Vector3d start = Eigen::Vector3d(0.3, -0.4, 0.6).normalized();
  RecombineOptions full_options;
  full_options.sun_band_max_texels = 0;
  Recombiner band(fx.store), full(fx.store, full_options);
  std::uint64_t band_rays = 0, full_rays = 0, band_frames = 0;
  double angle_deg = 0;
  for (const double step_deg : {0.0, 0.3, 0.3, 0.3, 1.0, 1.0, 2.0, 2.0, 0.5, 25.0, 0.4}) {
    angle_deg += step_deg;
    SCOPED_TRACE("sun turned " + std::to_string(angle_deg) + " deg");
    sky.sun_dir_enu = (Eigen::AngleAxisd(angle_deg * M_PI / 180, Eigen::Vector3d::UnitZ()) * start).normalized();
    const auto a = band.run(sky)[0].alpha_unorm16;
    const auto b = full.run(sky)[0].alpha_unorm16;
    ASSERT_EQ(a.size(), b.size());
    std::size_t differ = 0;
    for (std::size_t k = 0; k < a.size(); ++k) differ += a[k] != b[k];
    EXPECT_EQ(differ, 0u);
    EXPECT_EQ(full.stats().sun_masks_band, 0u);
    if (step_deg == 25.0) {
      EXPECT_EQ(band.stats().sun_masks_band, 0u) << "a jump of 25 deg recasts the whole mask";
    }
    band_frames += band.stats().sun_masks_band;
    band_rays += band.stats().sun_rays;
    full_rays += full.stats().sun_rays;
    if (band.stats().sun_masks_band > 0) {
      EXPECT_GT(band.stats().sun_band_texels, 0u);
    }
  }
  EXPECT_GE(band_frames, 6u);
  EXPECT_LT(band_rays, full_rays);  // here most rays resample the penumbra, which both do; bench_recombine measures a site
  RecordProperty("band_rays", std::to_string(band_rays));
  RecordProperty("full_rays", std::to_string(full_rays));
  RecombineOptions bad;
  bad.sun_band_max_texels = -1;
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

// The plane's border is an edge the mask's codes cannot show: a shadow that enters a plane
// across it, from a caster beyond the plane, must be recast though the plane had no edge before.
TEST(Recombine, SunBandRecastSeesAShadowEnteringAcrossThePlanesBorder) {
  const Dome dome = Dome::geodesic(2);
  Scene scene;
  scene.model = box_mesh({-1, -1, 0}, {1, 1, 3});
  ShadowPlane east;  // starts 2 m east of the box: its shadow reaches it below 56.3 deg
  east.name = "east";
  east.origin_enu = {3, -3, 0};
  east.size_m = {4, 6};
  east.texel_m = 0.1;
  scene.planes.push_back(east);
  BakeOptions bo;
  bo.samples_per_cell = 1;
  bo.tile_size = 16;
  const BasisStore store = BasisStore::from_bytes(serialise_basis(bake(scene, dome, bo), Quantisation::u8));
  SkyFrame sky = test::dark_sky(dome);
  sky.sun_visible = true;
  sky.sun_illuminance_lux = 1e5;
  RecombineOptions full_options;
  full_options.sun_band_max_texels = 0;
  Recombiner band(store), full(store, full_options);
  bool entered = false;
  // The sun in the west going down: the box's shadow grows east and crosses onto the plane.
  for (double el_deg = 66; el_deg >= 50; el_deg -= 0.5) {
    SCOPED_TRACE("sun elevation " + std::to_string(el_deg));
    const double el = el_deg * M_PI / 180;
    sky.sun_dir_enu = Eigen::Vector3d(-std::cos(el), 0, std::sin(el));
    const auto a = band.run(sky)[0].alpha_unorm16;
    const auto b = full.run(sky)[0].alpha_unorm16;
    ASSERT_EQ(a, b);
    entered = entered || std::any_of(b.begin(), b.end(), [](std::uint16_t v) { return v > 0; });
  }
  EXPECT_TRUE(entered) << "the shadow never reached the plane: the test shows nothing";
}

}  // namespace
}  // namespace skyshade::runtime

namespace skyshade::runtime {
namespace {

// The packed layout (the streamed strips copied in the order the SIMD sums read them) gives the
// same floats as the contiguous one, on every SIMD kernel and quantisation, model and proxy.
TEST(Recombine, PackedLayoutIsBitIdenticalToContiguous) {
  const Dome dome = Dome::geodesic(4);
  Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2.5}, 3, 0.125);
  scene.proxy_enu = box_mesh({2.2, -3, 0}, {2.6, 3, 1.5});
  const SkyFrame sky = fixture().sky_of(radiance);
  BakeOptions bo;
  bo.samples_per_cell = 4;
  bo.tile_size = 16;
  const Basis basis = bake(scene, dome, bo);
  // A sky whose western half is negligible: tiles with skipped cells take the per-strip
  // classification, the others their plan; with every cell used, all take the plan.
  SkyFrame half = sky;  // (sky is const)
  for (std::size_t i = 0; i < half.S_rgb.size(); ++i)
    if (dome.cell(i).dir_enu.x() < -0.2)
      for (auto& v : half.S_rgb[i]) v *= 1e-9;
  for (const Quantisation q : {Quantisation::u8, Quantisation::u16, Quantisation::fp16, Quantisation::f32})
    for (const SkyFrame* s : {&sky, static_cast<const SkyFrame*>(&half)}) {
      const BasisStore store = BasisStore::from_bytes(serialise_basis(basis, q));
      for (const RecombineKernel k : {RecombineKernel::avx2, RecombineKernel::avx512}) {
        if (!kernel_supported(k)) continue;
        RecombineOptions o;
        o.sun = false;
        o.kernel = k;
        o.negligible_relative = s == &sky ? 0 : 1e-4;
        o.packed_layout = false;
        Recombiner contiguous(store, o);
        o.packed_layout = true;
        Recombiner packed(store, o);
        const std::vector<PlaneImage> a = contiguous.run(*s);
        const std::vector<PlaneImage>& b = packed.run(*s);
        const RecombineStats& st = packed.stats();
        EXPECT_FALSE(contiguous.stats().packed_layout);
        EXPECT_TRUE(st.packed_layout);
        EXPECT_GT(st.strips_streamed, 0u);
        EXPECT_GT(st.tiles_planned, 0u);
        if (s == &half) {
          EXPECT_GT(st.cells_skipped_negligible, 0u);
          EXPECT_LT(st.tiles_planned + st.tiles_empty, std::uint64_t(basis.planes[0].tiles_x * basis.planes[0].tiles_y));
        }
        // the same work counted either way
        EXPECT_EQ(st.strips_streamed, contiguous.stats().strips_streamed);
        EXPECT_EQ(st.strips_constant, contiguous.stats().strips_constant);
        EXPECT_EQ(st.strips_zero, contiguous.stats().strips_zero);
        EXPECT_EQ(st.bytes_read, contiguous.stats().bytes_read);
        ASSERT_EQ(a.size(), b.size());
        for (std::size_t j = 0; j < a.size(); ++j)
          EXPECT_EQ(a[j].alpha_unorm16, b[j].alpha_unorm16) << to_string(q) << " " << to_string(k) << " plane " << j;
      }
    }
}

// The AVX-512 path (weights through the plan's member list, alpha fused with the interleave,
// non-temporal image writes) gives the floats the AVX2 path does, on tiles that overhang the
// plane (46 texels: 16 + 16 + 14, and one 64-tile 46 wide) and on rows of whole cache lines,
// which it writes from the registers (96 texels: 64-tiles 64 and 32 wide), with a proxy, with
// the sun and without (the sun-masked tiles take the unfused path), on every quantisation.
TEST(Recombine, Avx512PathIsBitIdenticalToAvx2OnOverhangingTiles) {
  if (!kernel_supported(RecombineKernel::avx512)) GTEST_SKIP() << "this CPU has no AVX-512";
  const Dome dome = Dome::geodesic(4);
  SkyFrame sky = fixture().sky_of(radiance);
  SkyFrame sunny = sky;
  sunny.sun_visible = true;
  sunny.sun_dir_enu = Eigen::Vector3d(-0.5, 0.3, 0.8).normalized();
  sunny.sun_illuminance_lux = 50;
  for (const bool proxy : {false, true})
  for (const auto& [tile, columns] : {std::pair{16, 46}, std::pair{64, 46}, std::pair{64, 96}}) {
    Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2.5}, 3, 6.0 / columns);
    if (proxy) scene.proxy_enu = box_mesh({2.2, -3, 0}, {2.6, 3, 1.5});  // streamed denominators
    BakeOptions bo;
    bo.samples_per_cell = 2;
    bo.tile_size = tile;
    const Basis basis = bake(scene, dome, bo);
    ASSERT_EQ(basis.planes[0].plane.columns(), columns);
    for (const Quantisation q : {Quantisation::u8, Quantisation::u16, Quantisation::fp16, Quantisation::f32})
      for (const SkyFrame* s : {static_cast<const SkyFrame*>(&sky), static_cast<const SkyFrame*>(&sunny)})
        for (const bool packed : {true, false}) {
          const BasisStore store = BasisStore::from_bytes(serialise_basis(basis, q));
          RecombineOptions o;
          o.sun = s == &sunny;
          o.packed_layout = packed;
          o.kernel = RecombineKernel::avx2;
          Recombiner narrow(store, o);
          o.kernel = RecombineKernel::avx512;
          Recombiner wide(store, o);
          const std::vector<PlaneImage> a = narrow.run(*s);
          const std::vector<PlaneImage>& b = wide.run(*s);
          EXPECT_EQ(wide.stats().kernel, "avx512");
          EXPECT_GT(wide.stats().strips_streamed, 0u);
          EXPECT_EQ(a[0].alpha_unorm16, b[0].alpha_unorm16) << "tile " << tile << ", " << columns << " columns " << to_string(q) << (o.sun ? " sun" : "")
                                                    << (packed ? " packed" : " contiguous") << (proxy ? " proxy" : "");
        }
  }
}

// The benchmark's probes (RecombineProbe, bench_recombine --decompose) leave out what they name
// and nothing else: they visit the same plans (the same strips counted); without alpha the
// images stay as they were built (0); with the streamed sums taken as 0, alpha is what the
// constant strips alone give, never more than the full frame's. They need the packed layout.
// Skipped without AVX2: there no SIMD kernel, hence no packed layout, exists for them to act on
// (the Recombiner refuses them, as the end of this test checks where it can).
TEST(Recombine, ProbesLeaveOutWhatTheyNameOnly) {
  if (!kernel_supported(RecombineKernel::avx2)) GTEST_SKIP() << "the probes act on the SIMD kernels' packed layout";
  const Dome dome = Dome::geodesic(4);
  const Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2.5}, 3, 0.125);
  BakeOptions bo;
  bo.samples_per_cell = 4;
  bo.tile_size = 16;
  const Basis basis = bake(scene, dome, bo);
  const BasisStore store = BasisStore::from_bytes(serialise_basis(basis, Quantisation::u8));
  const SkyFrame sky = fixture().sky_of(radiance);
  std::uint64_t tiles = 0;
  for (const BakedPlane& p : basis.planes) tiles += std::uint64_t(p.tiles_x) * std::uint64_t(p.tiles_y);
  RecombineOptions o;
  o.sun = false;
  o.negligible_relative = 0;  // every cell used: every stored tile takes its plan
  Recombiner full(store, o);
  const std::vector<PlaneImage> want = full.run(sky);
  const RecombineStats fs = full.stats();
  ASSERT_GT(fs.tiles_planned, 0u);
  ASSERT_EQ(fs.tiles_planned + fs.tiles_empty, tiles);
  for (const RecombineProbe p : {RecombineProbe::loads_only_sums, RecombineProbe::no_loads, RecombineProbe::loads_only,
                                 RecombineProbe::bookkeeping_only}) {
    Recombiner rec(store, o);
    set_recombine_probe(rec, p);
    const std::vector<PlaneImage>& got = rec.run(sky);
    const RecombineStats& st = rec.stats();
    EXPECT_EQ(st.tiles_planned, fs.tiles_planned) << to_string(p);
    EXPECT_EQ(st.strips_streamed, fs.strips_streamed) << to_string(p);
    EXPECT_EQ(st.strips_constant, fs.strips_constant) << to_string(p);
    EXPECT_EQ(st.strips_zero, fs.strips_zero) << to_string(p);
    EXPECT_EQ(st.bytes_read, fs.bytes_read) << to_string(p);
    ASSERT_EQ(got.size(), want.size());
    const bool alpha = p == RecombineProbe::loads_only_sums || p == RecombineProbe::no_loads;
    std::uint64_t less = 0;
    for (std::size_t j = 0; j < got.size(); ++j)
      for (std::size_t k = 0; k < got[j].alpha_unorm16.size(); ++k) {
        if (!alpha) {
          ASSERT_EQ(got[j].alpha_unorm16[k], 0u) << to_string(p) << " plane " << j << " value " << k;
          continue;
        }
        ASSERT_LE(got[j].alpha_unorm16[k], want[j].alpha_unorm16[k]) << to_string(p) << " plane " << j << " value " << k;
        less += got[j].alpha_unorm16[k] < want[j].alpha_unorm16[k];
      }
    if (alpha) {
      EXPECT_GT(less, 0u) << to_string(p) << ": the streamed strips' share is missing somewhere";
    }
  }
  // Where the packed layout is not used, a probe would act on nothing: refused, with the packed
  // layout off, with the scalar kernel, and for tiles that take the portable strips (12 x 12).
  o.packed_layout = false;
  Recombiner unpacked(store, o);
  EXPECT_THROW(set_recombine_probe(unpacked, RecombineProbe::no_loads), InvalidArgument);
  o.packed_layout = true;
  o.kernel = RecombineKernel::scalar;
  Recombiner scalar(store, o);
  EXPECT_THROW(set_recombine_probe(scalar, RecombineProbe::no_loads), InvalidArgument);
  o.kernel = RecombineKernel::automatic;
  bo.tile_size = 12;
  const BasisStore portable = BasisStore::from_bytes(serialise_basis(bake(scene, dome, bo), Quantisation::u8));
  Recombiner small_tiles(portable, o);
  EXPECT_THROW(set_recombine_probe(small_tiles, RecombineProbe::no_loads), InvalidArgument);
  EXPECT_NO_THROW(set_recombine_probe(small_tiles, RecombineProbe::full));
}

}  // namespace
}  // namespace skyshade::runtime


namespace skyshade::runtime {
namespace {

// The Recombiner's pool: every item exactly once per run, run after run on the same threads;
// the first exception reaches the caller and the pool still works after it.
TEST(WorkerPool, EveryItemOnceRunAfterRunAndExceptionsReachTheCaller) {
  for (const int threads : {1, 2, 3}) {
    WorkerPool pool(threads);
    EXPECT_EQ(pool.threads(), threads);
    for (int run = 0; run < 50; ++run) {
      const std::size_t n = static_cast<std::size_t>(run % 7);  // 0 and 1 items too
      std::vector<std::atomic<int>> hits(n);
      pool.run(n, [&](std::size_t k) { hits[k].fetch_add(1); });
      for (std::size_t k = 0; k < n; ++k) EXPECT_EQ(hits[k].load(), 1) << threads << " threads, run " << run;
    }
    EXPECT_THROW(pool.run(100, [](std::size_t k) {
      if (k == 37) throw InvalidArgument("item 37");
    }), InvalidArgument);
    std::atomic<std::size_t> sum{0};
    pool.run(100, [&](std::size_t k) { sum.fetch_add(k); });
    EXPECT_EQ(sum.load(), 4950u);
  }
}

// The items are split into contiguous blocks, and a thread takes any block's items in ascending
// order, its own and those it helps with (which thread ends up with which is timing); every item
// once, for more threads than items too; an exception in a helper's block reaches the caller.
TEST(WorkerPool, ContiguousBlocksPerThreadInOrder) {
  for (const int threads : {2, 3, 5}) {
    WorkerPool pool(threads);
    for (const std::size_t n : {std::size_t{2}, std::size_t{3}, std::size_t{4}, std::size_t{1000}}) {
      const std::size_t parts = std::min<std::size_t>(static_cast<std::size_t>(threads), n);
      std::vector<std::atomic<int>> hits(n);
      std::mutex m;
      std::map<std::thread::id, std::vector<std::size_t>> taken;
      pool.run(n, [&](std::size_t k) {
        hits[k].fetch_add(1);
        const std::lock_guard lock(m);
        taken[std::this_thread::get_id()].push_back(k);
      });
      for (std::size_t k = 0; k < n; ++k) ASSERT_EQ(hits[k].load(), 1) << threads << " threads, n " << n;
      for (const auto& [id, ks] : taken) {
        std::vector<std::size_t> last(parts, 0);
        std::vector<bool> seen(parts, false);
        for (const std::size_t k : ks) {
          std::size_t block = 0;  // the block holding k: [b n / parts, (b + 1) n / parts)
          while ((block + 1) * n / parts <= k) ++block;
          if (seen[block]) {
            EXPECT_GT(k, last[block]) << threads << " threads, n " << n;
          }
          seen[block] = true;
          last[block] = k;
        }
      }
    }
    EXPECT_THROW(pool.run(100, [](std::size_t k) {
      if (k == 99) throw InvalidArgument("item 99");
    }), InvalidArgument);
  }
}

// prewake() in every position: before a run, twice, with no run after it (the workers' spin
// times out and they sleep again), and right before the pool is destroyed (no hang).
TEST(WorkerPool, PrewakeBeforeRunsWithoutRunsAndBeforeDestruction) {
  for (const int threads : {1, 2, 4}) {
    {
      WorkerPool pool(threads);
      for (int run = 0; run < 40; ++run) {
        if (run % 3 != 2) pool.prewake();
        if (run % 5 == 0) pool.prewake();
        if (run % 7 == 3) std::this_thread::sleep_for(WorkerPool::kPrewake + std::chrono::milliseconds(1));
        const std::size_t n = static_cast<std::size_t>(1 + run % 9);
        std::vector<std::atomic<int>> hits(n);
        pool.run(n, [&](std::size_t k) { hits[k].fetch_add(1); });
        for (std::size_t k = 0; k < n; ++k) EXPECT_EQ(hits[k].load(), 1) << threads << " threads, run " << run;
      }
      pool.prewake();  // left spinning when the pool goes
    }
    WorkerPool idle(threads);
    idle.prewake();
    std::this_thread::sleep_for(WorkerPool::kPrewake + std::chrono::milliseconds(2));  // asleep again
    std::atomic<std::size_t> sum{0};
    idle.run(10, [&](std::size_t k) { sum.fetch_add(k); });
    EXPECT_EQ(sum.load(), 45u);
  }
}

}  // namespace
}  // namespace skyshade::runtime
