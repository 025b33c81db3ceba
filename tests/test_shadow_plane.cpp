#include <gtest/gtest.h>

#include "skyshade/error.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::runtime {
namespace {

ShadowPlane ground() {
  ShadowPlane p;
  p.name = "ground";
  p.origin_enu = {-30, -30, 0};
  p.size_m = {60, 40};
  p.texel_m = 0.125;
  return p;
}

TEST(ShadowPlane, TexelGrid) {
  const ShadowPlane p = ground();
  ASSERT_NO_THROW(p.validate());
  EXPECT_EQ(p.columns(), 480);
  EXPECT_EQ(p.rows(), 320);
  EXPECT_EQ(p.normal(), Eigen::Vector3d(0, 0, 1));
  EXPECT_TRUE(p.texel_centre_enu(0, 0).isApprox(Eigen::Vector3d(-30 + 0.0625, -30 + 0.0625, 0)));
  const Eigen::Vector2d t = p.texel_coordinates(p.texel_centre_enu(17, 5));
  EXPECT_NEAR(t.x(), 17.5, 1e-12);
  EXPECT_NEAR(t.y(), 5.5, 1e-12);
}

TEST(ShadowPlane, RefusesDegenerateGeometry) {
  ShadowPlane p = ground();
  p.size_m = {0, 40};
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.u_axis = {1, 0.1, 0};
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.v_axis = {1, 0, 0};
  EXPECT_THROW(p.validate(), InvalidArgument) << "parallel axes span no plane";
  p = ground();
  p.texel_m = 1e-4;
  EXPECT_THROW(p.validate(), InvalidArgument) << "600000 texels a side";
  p = ground();
  p.origin_enu.x() = NAN;
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.texel_m = NAN;
  EXPECT_THROW(p.validate(), InvalidArgument);
}

TEST(ShadowPlane, RefusesGeometryOutsideSaneBounds) {
  ShadowPlane p = ground();
  p.origin_enu.x() = 1e20;  // Embree aborted on rays from here (issue 28)
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.texel_m = 1e308;  // no texels at all: OpenCV asserted on the empty image
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.texel_m = 2e3;  // past kMaxTexel_m
  EXPECT_THROW(p.validate(), InvalidArgument);
  p = ground();
  p.size_m = {1000, 1000};
  p.texel_m = 0.1;  // 10000 x 10000 texels
  EXPECT_THROW(p.validate(), InvalidArgument);
}

TEST(ShadowPlane, NamesMustBeUsableAsFileNames) {
  EXPECT_NO_THROW(validate_plane_name("ground"));
  EXPECT_NO_THROW(validate_plane_name("façade-east"));
  for (const std::string& bad : std::vector<std::string>{"", ".", "..", "../x", "/abs", "a\\b", std::string("nul\0x", 5), std::string("\xc3("),
                                std::string(200, 'a'), std::string("tab\tname")})
    EXPECT_THROW(validate_plane_name(bad), InvalidArgument) << bad;
}

TEST(ShadowPlane, PlanesAreUniqueAndNearTheModel) {
  const Eigen::AlignedBox3d model(Eigen::Vector3d(-1, -1, 0), Eigen::Vector3d(1, 1, 2));
  EXPECT_NO_THROW(validate_planes({ground()}, model));
  EXPECT_THROW(validate_planes({ground(), ground()}, model), InvalidArgument);
  ShadowPlane far = ground();
  far.origin_enu.x() = 5e4;
  EXPECT_THROW(validate_planes({far}, model), InvalidArgument);
  EXPECT_NO_THROW(validate_planes({far}, Eigen::AlignedBox3d()));  // no model: no distance check
}

}  // namespace
}  // namespace skyshade::runtime
