#include <gtest/gtest.h>

#include <cmath>

#include "skyshade/error.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "test_runtime_common.hpp"

namespace skyshade::runtime {
namespace {

using luminance::Dome;

TEST(CellSampler, SamplesStayInTheirCellAndCoverItUniformly) {
  const Dome dome = Dome::geodesic(4);
  for (std::size_t i : {std::size_t{0}, std::size_t{7}, dome.size() - 1}) {
    const CellSampler s(dome.cell(i));
    // A fine grid: every sample in cell i; the mean of d.z equals the area integral of z over
    // the cell / solid angle (checked against the same sampler on a finer grid).
    int outside = 0;
    for (int a = 0; a < 40; ++a)
      for (int b = 0; b < 40; ++b) {
        const Eigen::Vector3d d = s.sample((a + 0.5) / 40, (b + 0.5) / 40);
        EXPECT_NEAR(d.norm(), 1, 1e-12);
        if (dome.cell_of(d) != static_cast<int>(i)) {
          ++outside;
          ADD_FAILURE() << i << " " << a << " " << b << " " << d.transpose() << " in " << dome.cell_of(d);
        }
      }
    EXPECT_EQ(outside, 0) << "cell " << i;
    for (const Eigen::Vector3d& n : {Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(0, -1, 0),
                                     Eigen::Vector3d(1, 2, 0.3).normalized(), Eigen::Vector3d(0.2, 0, -1).normalized()})
      EXPECT_NEAR(CellSampler::exact_mean_cosine(dome.cell(i), n), s.mean_cosine(n, 256), 3e-4) << i;  // the kink at the horizon slows the midpoint rule
  }
  // A cell wholly below a plane's horizon has no weight; the zenith cell seen from above is
  // almost 1.
  EXPECT_EQ(CellSampler::exact_mean_cosine(dome.cell(0), {0, 0, -1}), 0);
  EXPECT_GT(CellSampler::exact_mean_cosine(dome.cell(0), {0, 0, 1}), 0.95);
}

TEST(RayCaster, EmptyAndDegenerateGeometryNeverCrash) {
  const RayCaster empty{Mesh{}};
  EXPECT_TRUE(empty.empty());
  EXPECT_FALSE(empty.occluded({0, 0, 0}, {0, 0, 1}));
  Mesh flat;
  flat.vertices = {{0, 0, 1}, {1, 0, 1}, {2, 0, 1}};
  flat.triangles = {{0, 1, 2}};  // zero area, handed straight to Embree
  const RayCaster degenerate(flat);
  EXPECT_FALSE(degenerate.occluded({0.5f, 0, 0}, {0, 0, 1}));
  const RayCaster box(box_mesh({-1, -1, 1}, {1, 1, 2}));
  EXPECT_TRUE(box.occluded({0, 0, 0}, {0, 0, 1}));
  EXPECT_FALSE(box.occluded({3, 0, 0}, {0, 0, 1}));
  float ox[20], oy[20], oz[20], dx[20], dy[20], dz[20];
  std::uint8_t hit[20];
  for (int k = 0; k < 20; ++k) ox[k] = static_cast<float>(k) * 0.2f - 1.9f, oy[k] = 0, oz[k] = 0, dx[k] = 0, dy[k] = 0, dz[k] = 1;
  box.occluded_batch(20, ox, oy, oz, dx, dy, dz, 0, hit);
  for (int k = 0; k < 20; ++k) EXPECT_EQ(hit[k] != 0, std::abs(ox[k]) < 1) << k;
}

// A box over a ground plane under a single-cell sky: where the cell's whole cone of directions
// hits the box, alpha = 1; where none does, 0; and the integral of alpha over the plane equals
// the analytic cosine-weighted mean of the box's shadow area over the cell's directions.
TEST(Bake, BoxUnderOneCellGivesTheAnalyticFootprint) {
  const Dome dome = Dome::geodesic(2);
  const double a = 1.0, z0 = 1.0, z1 = 1.5;  // box [-a, a]^2 x [z0, z1], floating
  const Scene scene = test::box_scene({-a, -a, z0}, {a, a, z1}, 4, 0.0625);
  BakeOptions o;
  o.samples_per_cell = 32;
  o.threads = 2;
  const Basis basis = bake(scene, dome, o);
  const BasisStore store = BasisStore::from_bytes(serialise_basis(basis, Quantisation::f32));
  Recombiner rec(store);
  const std::size_t cell = 0;  // the zenith
  ASSERT_NEAR(dome.cell(cell).dir_enu.z(), 1, 1e-12);
  SkyFrame sky = test::dark_sky(dome);
  sky.S_rgb[cell] = {1, 1, 1};
  const PlaneImage& im = rec.run(sky)[0];
  const CellSampler sampler(dome.cell(cell));
  const double spread = z1 * std::tan(dome.cell(cell).radius_rad);  // shadow edge blur half-width
  double integral = 0;
  const ShadowPlane& p = scene.planes[0];
  for (int r = 0; r < im.rows; ++r)
    for (int c = 0; c < im.columns; ++c) {
      const Eigen::Vector3d x = p.texel_centre_enu(c, r);
      const double alpha = im.at(c, r, 1);
      integral += alpha * p.texel_m * p.texel_m;
      const double m = std::max(std::abs(x.x()), std::abs(x.y()));
      if (m < a - spread - p.texel_m) {
        EXPECT_NEAR(alpha, 1, 1e-6) << c << "," << r;
      }
      if (m > a + spread + p.texel_m) {
        EXPECT_EQ(alpha, 0) << c << "," << r;
      }
    }
  // Shadow of a box of w x l (top at z1) cast from a ray leaving the ground at direction d:
  // the union over heights z in [z0, z1] of the square shifted by z d_xy / d_z: area
  // w l + (z1 - z0) (w |dx| + l |dy|) / dz. Cosine-weighted mean over the cell.
  double num = 0, den = 0;
  for (int i = 0; i < 200; ++i)
    for (int j = 0; j < 200; ++j) {
      const Eigen::Vector3d d = sampler.sample((i + 0.5) / 200, (j + 0.5) / 200);
      const double area = 4 * a * a + (z1 - z0) * 2 * a * (std::abs(d.x()) + std::abs(d.y())) / d.z();
      num += d.z() * area;
      den += d.z();
    }
  EXPECT_NEAR(integral, num / den, 0.01 * num / den);
}

TEST(Bake, DeterministicWhateverTheThreadCount) {
  const Dome dome = Dome::geodesic(2);
  const Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2}, 4, 0.125);
  BakeOptions o;
  o.samples_per_cell = 8;
  o.tile_size = 16;
  o.threads = 1;
  Basis b1 = bake(scene, dome, o);
  o.threads = 3;
  Basis b3 = bake(scene, dome, o);
  EXPECT_EQ(b1.stats.rays, b3.stats.rays);
  b1.stats = b3.stats = BakeStats{};  // timings and thread counts differ, nothing else may
  EXPECT_EQ(serialise_basis(b1, Quantisation::u8), serialise_basis(b3, Quantisation::u8));
}

TEST(Bake, VerticalPlaneSeesHalfTheSky) {
  const Dome dome = Dome::geodesic(4);
  Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 2}, 4, 0.25);
  ShadowPlane wall;
  wall.name = "wall";
  wall.origin_enu = {-4, 3, 0};
  wall.u_axis = {1, 0, 0};
  wall.v_axis = {0, 0, 1};  // normal (0, -1, 0): faces south, toward the box
  wall.size_m = {8, 4};
  wall.texel_m = 0.25;
  scene.planes = {wall};
  BakeOptions o;
  o.samples_per_cell = 4;
  const Basis b = bake(scene, dome, o);
  std::size_t below = 0;
  for (const double c : b.planes[0].cos_weight) below += c == 0;
  // Cells wholly north of the wall's plane; those straddling it keep a weight.
  EXPECT_GT(below, dome.size() / 3);
  EXPECT_LT(below, dome.size() / 2 + 1);
  EXPECT_FALSE(b.planes[0].tiles.empty()) << "the box shades the wall from the south sky";
}

TEST(Bake, EmptyModelGivesNoTilesAndZeroAlpha) {
  const Dome dome = Dome::geodesic(2);
  Scene scene = test::box_scene({0, 0, 0}, {1, 1, 1}, 2, 0.25);
  scene.model = Mesh{};
  const Basis b = bake(scene, dome);
  EXPECT_EQ(b.stats.tiles_stored, 0u);
  EXPECT_EQ(b.stats.rays, 0u);
  const BasisStore store = BasisStore::from_bytes(serialise_basis(b, Quantisation::u8));
  Recombiner rec(store);
  SkyFrame sky = test::dark_sky(dome);
  for (auto& s : sky.S_rgb) s = {100, 100, 100};
  sky.sun_visible = true;
  sky.sun_dir_enu = Eigen::Vector3d(1, 0, 1).normalized();
  sky.sun_illuminance_lux = 1e5;
  for (const std::uint16_t v : rec.run(sky)[0].alpha_unorm16) ASSERT_EQ(v, 0);
}

TEST(Bake, RefusesBadOptions) {
  BakeOptions o;
  o.samples_per_cell = 0;
  EXPECT_THROW(o.validate(), InvalidArgument);
  o = BakeOptions{};
  o.tile_size = 6;
  EXPECT_THROW(o.validate(), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::runtime
