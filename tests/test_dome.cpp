#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"

namespace skyshade::luminance {
namespace {

constexpr double kPartitionTolerance_sr = 1e-12;

Eigen::Vector3d random_upper(std::mt19937_64& rng) {
  // Uniform on the upper hemisphere: z uniform in [0, 1], azimuth uniform.
  std::uniform_real_distribution<double> u(0, 1);
  const double z = u(rng), a = 2 * M_PI * u(rng), r = std::sqrt(std::max(0.0, 1 - z * z));
  return {r * std::cos(a), r * std::sin(a), z};
}

class DomeAtFrequency : public testing::TestWithParam<int> {};

TEST_P(DomeAtFrequency, CountMatchesTheGeodesicGrid) {
  const int F = GetParam();
  const Dome dome = Dome::geodesic(F);
  // 10 F^2 + 2 vertices on the sphere, symmetric about the horizon, 5 F on it when F is even.
  const std::size_t expected = (10 * F * F + 2 + (F % 2 == 0 ? 5 * F : 0)) / 2;
  EXPECT_EQ(dome.size(), expected);
}

TEST_P(DomeAtFrequency, CellsPartitionTheHemisphere) {
  const Dome dome = Dome::geodesic(GetParam());
  double total = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const DomeCell& c = dome.cell(i);
    EXPECT_GT(c.solid_angle_sr, 0);
    EXPECT_NEAR(c.dir_enu.norm(), 1, 1e-15);
    EXPECT_GE(c.dir_enu.z(), 0);
    ASSERT_GE(c.polygon.size(), 3u);
    // Lights on the horizon lie on their cell's horizon edge; test convexity about the centroid.
    Eigen::Vector3d inside = Eigen::Vector3d::Zero();
    for (const auto& v : c.polygon) inside += v;
    inside.normalize();
    for (std::size_t k = 0; k < c.polygon.size(); ++k) {
      const Eigen::Vector3d& a = c.polygon[k];
      const Eigen::Vector3d& b = c.polygon[(k + 1) % c.polygon.size()];
      EXPECT_GE(a.z(), 0) << "cells are clipped at the horizon";
      EXPECT_GT(a.cross(b).dot(inside), 0) << "counter-clockwise seen from above, convex";
    }
    EXPECT_EQ(dome.cell_of(c.dir_enu), static_cast<int>(i)) << "a light lies in its own cell";
    total += c.solid_angle_sr;
  }
  EXPECT_NEAR(total, 2 * M_PI, kPartitionTolerance_sr);
}

TEST_P(DomeAtFrequency, LookupAgreesWithBruteForce) {
  const Dome dome = Dome::geodesic(GetParam());
  std::mt19937_64 rng(GetParam());
  for (int i = 0; i < 50000; ++i) {
    Eigen::Vector3d d = random_upper(rng);
    if (i % 10 == 0) d.z() = 0;                        // on the horizon
    if (i % 10 == 1) d = Eigen::Vector3d(d.x() * 1e-7, d.y() * 1e-7, 1);  // near the zenith
    if (i % 10 == 2) d *= 1e3;                         // not unit length
    ASSERT_EQ(dome.cell_of(d), dome.cell_of_brute_force(d)) << d.transpose();
  }
}

INSTANTIATE_TEST_SUITE_P(Frequencies, DomeAtFrequency, testing::Values(1, 2, 3, 4, 5, 6, 8, 12, 16));

TEST(Dome, SolidAnglesMatchMonteCarlo) {
  for (int F : {2, 4, 8}) {
    SCOPED_TRACE(F);
    const Dome dome = Dome::geodesic(F);
    std::mt19937_64 rng(99 + F);
    const int n = 400000;
    std::vector<int> hits(dome.size(), 0);
    for (int i = 0; i < n; ++i) ++hits[dome.cell_of(random_upper(rng))];
    for (std::size_t i = 0; i < dome.size(); ++i) {
      const double p = dome.cell(i).solid_angle_sr / (2 * M_PI);
      const double sigma = std::sqrt(n * p * (1 - p));
      EXPECT_NEAR(hits[i], n * p, 5 * sigma + 1) << "cell " << i;
    }
  }
}

TEST(Dome, FactsCounts) {
  // ../shared/FACTS.md: geodesic f=6 has 196 lights, f=12 has 751.
  EXPECT_EQ(Dome::from_spec("geodesic:6").size(), 196u);
  EXPECT_EQ(Dome::from_spec("geodesic:12").size(), 751u);
  EXPECT_EQ(Dome::from_spec("geodesic:8").spec(), "geodesic:8");
}

TEST(Dome, ZenithAndNorthLights) {
  const Dome dome = Dome::geodesic(4);
  EXPECT_EQ(dome.cell(0).dir_enu, Eigen::Vector3d(0, 0, 1)) << "light 0 is the zenith";
  EXPECT_EQ(dome.cell_of({0, 0, 1}), 0);
}

TEST(Dome, DeterministicOrder) {
  const Dome a = Dome::geodesic(8), b = Dome::geodesic(8);
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a.cell(i).dir_enu, b.cell(i).dir_enu);
    EXPECT_EQ(a.cell(i).solid_angle_sr, b.cell(i).solid_angle_sr);
  }
}

TEST(Dome, InvalidDirectionsHaveNoCell) {
  const Dome dome = Dome::geodesic(4);
  EXPECT_EQ(dome.cell_of({0, 0, -1}), -1);
  EXPECT_EQ(dome.cell_of({1, 0, -1e-12}), -1);
  EXPECT_EQ(dome.cell_of({0, 0, 0}), -1);
  EXPECT_EQ(dome.cell_of({NAN, 0, 1}), -1);
  EXPECT_EQ(dome.cell_of({INFINITY, 0, 1}), -1);
  EXPECT_GE(dome.cell_of({1, 0, 0}), 0) << "the horizon belongs to the dome";
}

// (tregenza and reinhart:MF are domes since issue 27: tests/test_radiance_sky.cpp.)
TEST(Dome, RefusesBadSpecs) {
  for (const char* bad : {"geodesic:0", "geodesic:33", "geodesic:x", "geodesic:", "geodesic:8x", "tregenza:1", "reinhart:0",
                          "", "geodesic:-4", "Geodesic:4"}) {
    SCOPED_TRACE(bad);
    EXPECT_THROW(Dome::from_spec(bad), InvalidArgument);
  }
}

}  // namespace
}  // namespace skyshade::luminance
