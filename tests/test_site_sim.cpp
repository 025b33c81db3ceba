// The site simulator (runtime/site_sim) and the HMD half of the session (runtime/hmd_view):
// rendered tags are where their surveyed corners project, the pose comes back from them, the
// truth's attenuation is 0 in the open and 1 inside a closed box, a frame without tags is said,
// planes out of view are found, and a composite with nothing to draw is the frame itself.
#include <gtest/gtest.h>

#include <algorithm>

#include <cmath>
#include <optional>

#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/hmd_view.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/sim/site_sim.hpp"

#include "gl_test_support.hpp"

namespace skyshade::runtime {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

calib::CameraModel hmd() {
  return calib::CameraModel::from_parameters("LENSMODEL_OPENCV8",
                                             {500, 500, 319.5, 239.5, -0.08, 0.012, 0.0002, -0.0001, 0, 0, 0, 0}, 640, 480);
}

SiteLook look() {
  SiteLook l;
  l.tags = {{0, {-1.5, 5, 0.6}, 0.5, 0, true}, {1, {1.5, 5.5, 0.8}, 0.5, 15, true}, {2, {0, 3, 0}, 0.6, 0, false},
            {3, {3.8, 9, 1.3}, 0.6, -10, true}};
  return l;
}

sim::SkyScene clear_sky() {
  sim::SkyScene s;
  s.cie_type = 12;
  s.sun_dir_enu = Eigen::Vector3d(0.5, -0.3, 0.8).normalized();
  return s;
}

std::vector<calib::SurveyedCorner> survey(const SiteLook& l) {
  std::vector<calib::SurveyedCorner> out;
  for (const GroundTag& t : l.tags) {
    const auto c = ground_tag_corners_enu(t);
    for (int k = 0; k < 4; ++k) out.push_back({t.id, k, c[static_cast<std::size_t>(k)]});
  }
  return out;
}

const Eigen::Isometry3d kTruePose = look_at({0.3, -1.0, 1.6}, {0.5, 6, 0.5});

TEST(SiteSim, RenderedTagsAreWhereTheirSurveyedCornersProject) {
  const SiteLook l = look();
  const SiteRenderer renderer(hmd(), 3);
  const sim::SkyEvaluator sky(clear_sky());
  const RgbImage view = renderer.render(kTruePose, l, sky, sky_irradiance(sky, Eigen::Vector3d::UnitZ()).mean());
  const auto found = calib::detect_tags(to_gray(view), "tag36h11");
  ASSERT_EQ(found.size(), l.tags.size());
  const Eigen::Isometry3d T_cam_enu = kTruePose.inverse();
  double worst = 0;
  std::vector<double> errors;
  for (const calib::TagDetection& d : found) {
    ASSERT_GE(d.id, 0);
    ASSERT_LT(d.id, 4);
    const auto c = ground_tag_corners_enu(l.tags[static_cast<std::size_t>(d.id)]);
    for (std::size_t k = 0; k < 4; ++k) {
      const Eigen::Vector2d q = hmd().project(std::vector<Eigen::Vector3d>{T_cam_enu * c[k]})[0];
      errors.push_back((q - d.corners_px[k]).norm());
      worst = std::max(worst, errors.back());
      if (errors.back() > 1.0) ADD_FAILURE() << "tag " << d.id << " corner " << k << " off by " << (q - d.corners_px[k]).transpose();
    }
  }
  // AprilTag's corner order and the project's pixel convention both match the survey's: a
  // convention slip of 0.5 px would move the median (refined corners, ~0.2 px) past 0.3. The
  // worst is a corner the edge fit declined at this grazing view and left at AprilTag's (0.79 px;
  // issue 26: a declined corner keeps AprilTag's position rather than losing its tag).
  std::sort(errors.begin(), errors.end());
  EXPECT_LT(errors[errors.size() / 2], 0.3);
  EXPECT_LT(worst, 1.0);
}

TEST(SiteSim, TheHmdPoseComesBackFromTheTagsAndNoTagsIsSaid) {
  const IgnoreLlvmpipeLeaks ignore;
  const SiteLook l = look();
  Scene scene;
  scene.model = box_mesh({-1, 12, 0}, {1, 14, 3});
  ShadowPlane g;
  g.name = "ground";
  g.origin_enu = {-10, 0, 0};
  g.size_m = {20, 20};
  g.texel_m = 0.5;
  scene.planes = {g};
  std::optional<HmdView> v;
  try {
    v.emplace(hmd(), scene, scene.planes, survey(l));
  } catch (const IoError& e) {
    GTEST_SKIP() << "EGL/OpenGL unavailable: " << e.what();
  }
  const sim::SkyEvaluator sky(clear_sky());
  const SiteRenderer renderer(hmd(), 3);
  const RgbImage view = renderer.render(kTruePose, l, sky, sky_irradiance(sky, Eigen::Vector3d::UnitZ()).mean());
  const HmdPose p = v->locate(view);
  ASSERT_TRUE(p.ok()) << p.result.message;
  EXPECT_EQ(p.tags_surveyed, 4);
  EXPECT_LT((p.result.T_enu_hmd.translation() - kTruePose.translation()).norm(), 0.01);
  EXPECT_LT(Eigen::AngleAxisd(p.result.T_enu_hmd.rotation().transpose() * kTruePose.rotation()).angle() * 180 / M_PI, 0.1);

  // No tags: said, not thrown.
  RgbImage blank = view;
  std::fill(blank.rgb.begin(), blank.rgb.end(), 128);
  const HmdPose none = v->locate(blank);
  EXPECT_FALSE(none.ok());
  EXPECT_EQ(none.tags_detected, 0);
  EXPECT_NE(none.result.message.find("no tag"), std::string::npos) << none.result.message;

  // Planes: the ground ahead is in view; from below the ground (behind its face), it is not.
  EXPECT_EQ(v->planes_in_view(kTruePose), std::vector<bool>{true});
  Eigen::Isometry3d under = kTruePose;
  under.translation().z() = -1.0;
  EXPECT_EQ(v->planes_in_view(under), std::vector<bool>{false});
  Eigen::Isometry3d away = look_at({0, -1, 1.6}, {0, -10, 1.6});  // looking south, the plane behind
  EXPECT_EQ(v->planes_in_view(away), std::vector<bool>{false});

  // Nothing to draw (alpha 0, the model out of view): the composite is the frame, byte for byte.
  PlaneImage zero;
  zero.columns = g.columns(), zero.rows = g.rows();
  zero.alpha_unorm16.assign(static_cast<std::size_t>(zero.columns * zero.rows * 3), 0);
  v->set_plane_alpha(0, zero);
  SkyLighting light;
  EXPECT_FALSE(v->has_light());
  v->set_light(light, 1000);
  EXPECT_TRUE(v->has_light());
  const RgbImage out = v->render(view, away);
  EXPECT_EQ(out.rgb, view.rgb);
}

TEST(SiteSim, TrueAttenuationIsZeroInTheOpenAndOneInsideABox) {
  const sim::SkyEvaluator sky(clear_sky());
  const RayCaster model(box_mesh({-1, -1, -1}, {1, 1, 3})), none(Mesh{});
  AttenuationTruthOptions o;
  o.directions = 256;
  // Far from the box: nothing blocked.
  const Eigen::Vector3d open = true_attenuation({50, 50, 0}, Eigen::Vector3d::UnitZ(), model, none, sky, o, 1);
  EXPECT_LT(open.maxCoeff(), 1e-12);
  // Inside it: everything.
  const Eigen::Vector3d inside = true_attenuation({0, 0, 0}, Eigen::Vector3d::UnitZ(), model, none, sky, o, 2);
  EXPECT_NEAR(inside.minCoeff(), 1.0, 1e-12);
  // Inside the proxy too: nothing reaches the point either way; 0, never NaN.
  const Eigen::Vector3d both = true_attenuation({0, 0, 0}, Eigen::Vector3d::UnitZ(), model, model, sky, o, 3);
  EXPECT_TRUE(both.allFinite());
  EXPECT_EQ(both.maxCoeff(), 0.0);
  EXPECT_THROW(true_attenuation({0, 0, 0}, Eigen::Vector3d::UnitZ(), model, none, sky, AttenuationTruthOptions{15, 1}, 4),
               InvalidArgument);
}

TEST(SiteSim, BadInputsAreRefused) {
  EXPECT_THROW(SiteRenderer(hmd(), 0), InvalidArgument);
  SiteLook l = look();
  l.tags[0].size_m = -1;
  const SiteRenderer r(hmd(), 1);
  const sim::SkyEvaluator sky(clear_sky());
  EXPECT_THROW(r.render(kTruePose, l, sky, 1000), InvalidArgument);
  EXPECT_THROW(r.render(kTruePose, look(), sky, std::nan("")), InvalidArgument);
  EXPECT_THROW(look_at({0, 0, 0}, {0, 0, 5}), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::runtime
