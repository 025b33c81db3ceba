// Chessboards symmetric under a half turn (odd x odd, even x even squares): each view's lattice
// order follows the documented rule (docs/DETECTION.md "Symmetric chessboards"), consistently
// under a half-turned image, calibrates to the truth; mirrored views; the real BoofCV fisheye set.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "detect_views.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/calibrate.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "skyshade/sim/board_render.hpp"
#include "test_calibrate_synthetic.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
namespace {

BoardDefinition chessboard(int cols, int rows) {
  BoardDefinition b;
  b.layout = BoardLayout::kChessboard;
  b.cols = cols;
  b.rows = rows;
  b.square_size_m = 0.04;
  return finalize_board(b);
}

// A 200 deg stereographic lens: f = W / (4 tan(200 deg / 4)).
CameraModel stereographic200() {
  const double f = 800 / (4 * std::tan(50 * M_PI / 180));
  return CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, 399.5, 399.5}, 800, 800);
}

// Image angle of the lattice +x axis (sum over rows of last - first point), as the rule takes it.
double x_angle(const std::vector<Eigen::Vector3d>& p, int w, int h) {
  Eigen::Vector2d d(0, 0);
  for (int r = 0; r < h; ++r)
    d += p[static_cast<std::size_t>(r * w + w - 1)].head<2>() - p[static_cast<std::size_t>(r * w)].head<2>();
  return std::atan2(d.y(), d.x());
}

// The order the rule gives: the truth's lattice order or its half turn, whichever has its +x
// nearer the image's +x.
std::vector<Eigen::Vector3d> rule_order(const std::vector<Eigen::Vector3d>& truth, int w, int h) {
  std::vector<Eigen::Vector3d> turned(truth.rbegin(), truth.rend());
  return std::abs(x_angle(truth, w, h)) <= std::abs(x_angle(turned, w, h)) ? truth : turned;
}

double max_distance(const std::vector<Eigen::Vector3d>& a, const std::vector<Eigen::Vector3d>& b) {
  double m = 0;
  for (std::size_t i = 0; i < a.size(); ++i) m = std::max(m, (a[i].head<2>() - b[i].head<2>()).norm());
  return m;
}

GrayImage half_turned(const GrayImage& im) {
  GrayImage r = im;
  std::reverse(r.pixels.begin(), r.pixels.end());  // (x, y) -> (W-1-x, H-1-y)
  return r;
}

GrayImage mirrored(const GrayImage& im) {
  GrayImage m = im;
  for (int y = 0; y < m.height; ++y)
    std::reverse(m.pixels.begin() + static_cast<long>(y) * m.width, m.pixels.begin() + static_cast<long>(y + 1) * m.width);
  return m;
}

bool right_handed(const std::vector<Eigen::Vector3d>& p, int w) {
  const Eigen::Vector2d ux = p[1].head<2>() - p[0].head<2>(), uy = p[static_cast<std::size_t>(w)].head<2>() - p[0].head<2>();
  return ux.x() * uy.y() - ux.y() * uy.x() > 0;
}

struct Pose {
  double off_axis_deg, azimuth_deg, distance_m, tilt_deg, roll_deg;
};
// Around the field, the board turned every way (rolls near +-90 deg put the two orders' +x axes
// nearly equally far from the image's: the rule still decides, the test checks it does as said).
const std::vector<Pose> kPoses = {
    {0, 0, 0.35, 0, 0},      {0, 0, 0.35, 25, 180},  {25, 0, 0.3, 30, 20},   {25, 90, 0.3, 30, 200},
    {25, 180, 0.3, 20, 150}, {25, 270, 0.3, 35, -30}, {50, 45, 0.3, 30, 100}, {50, 135, 0.3, 25, 260},
    {50, 225, 0.3, 30, 10},  {50, 315, 0.3, 35, 190}, {75, 0, 0.3, 20, 60},   {75, 120, 0.3, 25, 240},
    {75, 240, 0.3, 20, 300}, {40, 200, 0.45, 45, 135}, {15, 300, 0.25, 40, 315}, {60, 20, 0.4, 30, 170},
};

TEST(SymmetricChessboard, BoardIsAcceptedAndSaidSymmetric) {
  EXPECT_TRUE(board_half_turn_symmetric(chessboard(7, 5)));
  EXPECT_TRUE(board_half_turn_symmetric(chessboard(8, 6)));
  EXPECT_FALSE(board_half_turn_symmetric(chessboard(8, 5)));
  const BoardDefinition b = chessboard(7, 5);
  EXPECT_EQ(b.width_n, 6);
  EXPECT_EQ(b.height_n, 4);
}

// Every view in the order the rule says; the same board in a half-turned image gives the
// half-turned order of the same corners (so the rule, not OpenCV's order, decides).
TEST(SymmetricChessboard, EveryViewInTheRulesOrderAlsoHalfTurned) {
  const BoardDefinition b = chessboard(7, 5);
  const CameraModel lens = stereographic200();
  const int w = b.width_n, h = b.height_n;
  const std::size_t n = static_cast<std::size_t>(w) * h;
  int checked_turned = 0;
  unsigned seed = 0;
  for (const Pose& p : kPoses) {
    sim::RenderOptions ro;
    ro.seed = ++seed;
    ro.supersample = 2;
    const auto v = sim::render_board_view(b, lens, test::board_pose(b, p.off_axis_deg, p.azimuth_deg, p.distance_m, p.tilt_deg, p.roll_deg), ro);
    const GridObservation g = detect_board(v.image, b);
    ASSERT_EQ(g.npoints(), static_cast<int>(n)) << "pose " << seed;
    EXPECT_EQ(g.order, "image-x");
    EXPECT_TRUE(right_handed(g.points, w));
    EXPECT_LT(max_distance(g.points, rule_order(v.truth_px, w, h)), 0.5) << "pose " << seed;
    // Within 5 deg of the tie the two orders are too close to call from rendered corners.
    if (std::abs(std::abs(x_angle(g.points, w, h)) - M_PI / 2) < 5 * M_PI / 180) continue;
    const GridObservation t = detect_board(half_turned(v.image), b);
    ASSERT_EQ(t.npoints(), static_cast<int>(n)) << "pose " << seed;
    std::vector<Eigen::Vector3d> expect(n);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d& q = g.points[n - 1 - i];
      expect[i] = {lens.width_px() - 1 - q.x(), lens.height_px() - 1 - q.y(), 1};
    }
    EXPECT_LT(max_distance(t.points, expect), 0.05) << "pose " << seed;
    ++checked_turned;
  }
  EXPECT_GE(checked_turned, 12);
}

// The views calibrate to the truth, and every solved board pose is the true one or the true one
// turned half round about the board's centre, as that view's order says.
TEST(SymmetricChessboard, CalibratesToTheTruth) {
  const BoardDefinition b = chessboard(7, 5);
  const CameraModel lens = stereographic200();
  std::vector<ViewCorners> views;
  std::vector<std::vector<Eigen::Vector3d>> truths;
  unsigned seed = 100;
  for (const Pose& p : kPoses) {
    sim::RenderOptions ro;
    ro.seed = ++seed;
    ro.supersample = 2;
    const auto v = sim::render_board_view(b, lens, test::board_pose(b, p.off_axis_deg, p.azimuth_deg, p.distance_m, p.tilt_deg, p.roll_deg), ro);
    const GridObservation g = detect_board(v.image, b);
    if (g.npoints() == 0) continue;
    views.push_back({"view" + std::to_string(seed), g.points});
    truths.push_back(v.truth_px);
  }
  ASSERT_GE(views.size(), 14u);
  CalibrateOptions o;
  o.lensmodel = "LENSMODEL_STEREOGRAPHIC";
  o.imager_width_px = lens.width_px();
  o.imager_height_px = lens.height_px();
  o.object_width_n = b.width_n;
  o.object_height_n = b.height_n;
  o.object_spacing_m = b.spacing_m;
  o.compute_uncertainty = false;
  const auto r = calibrate(views, o);
  ASSERT_TRUE(r.ok) << (r.problems.empty() ? "" : r.problems[0]);
  EXPECT_LT(r.rms_px, 0.2);
  // Measured 0.22 px (16 views of 24 corners, noise sigma 2, blur 0.7): the principal point is
  // what these few views pin least.
  const auto d = synthetic::model_difference(lens, *r.model, views, 30, false);
  EXPECT_LT(d.median_px, 0.35) << "p95 " << d.p95_px;
  const auto& in = r.model->intrinsics();
  const auto& tr = lens.intrinsics();
  for (int k = 0; k < 4; ++k) EXPECT_NEAR(in[static_cast<std::size_t>(k)], tr[static_cast<std::size_t>(k)], 0.5) << k;
  // The order of each view is the truth's or its half turn: so is the solved pose.
  ASSERT_EQ(r.views.size(), views.size());
  for (std::size_t i = 0; i < views.size(); ++i) {
    const bool turned = max_distance(views[i].points, truths[i]) > 1;
    std::vector<Eigen::Vector3d> rev(truths[i].rbegin(), truths[i].rend());
    EXPECT_LT(max_distance(views[i].points, turned ? rev : truths[i]), 0.5) << views[i].image;
  }
}

// An even x even board is symmetric under a half turn but not its own mirror image: a mirrored
// view has no right-handed order starting at a black corner and is refused. An odd x odd board
// is its own mirror image too: its mirrored view is a view a real board gives (right-handed).
TEST(SymmetricChessboard, MirroredViews) {
  const CameraModel lens = stereographic200();
  const BoardDefinition even = chessboard(8, 6);
  const auto v = sim::render_board_view(even, lens, test::board_pose(even, 20, 30, 0.4, 20, 15), {});
  const GridObservation g = detect_board(v.image, even);
  ASSERT_EQ(g.npoints(), even.width_n * even.height_n);
  EXPECT_LT(max_distance(g.points, rule_order(v.truth_px, even.width_n, even.height_n)), 0.5);
  const GridObservation m = detect_board(mirrored(v.image), even);
  EXPECT_EQ(m.npoints(), 0);
  EXPECT_TRUE(m.mirrored);
  ASSERT_FALSE(m.notes.empty());
  EXPECT_NE(m.notes.back().find("mirrored"), std::string::npos) << m.notes.back();

  const BoardDefinition odd = chessboard(7, 5);
  const auto o = sim::render_board_view(odd, lens, test::board_pose(odd, 20, 30, 0.4, 20, 15), {});
  const GridObservation om = detect_board(mirrored(o.image), odd);
  ASSERT_EQ(om.npoints(), odd.width_n * odd.height_n);
  EXPECT_TRUE(right_handed(om.points, odd.width_n));
  EXPECT_EQ(om.order, "image-x");
}

// The real set (docs/DETECTION.md "Symmetric chessboards / real fisheye set"): 26 frames of a
// 7 x 5 chessboard through a > 180 deg fisheye; the goal is >= 24 found.
TEST(SymmetricChessboard, RealBoofcvFisheyeSet) {
  const std::string dir = test::external_dir() + "/fisheye-chessboard-boofcv";
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << dir << " missing";
  BoardDefinition b = chessboard(7, 5);
  b.square_size_m = 0.030;
  b = finalize_board(b);
  std::vector<std::string> paths;
  for (int i = 1; i <= 26; ++i) paths.push_back(dir + "/" + std::to_string(i) + ".jpg");
  DetectOptions o;
  o.threads = 2;
  const auto obs = detect_board_images(paths, b, o);
  int found = 0;
  for (const auto& g : obs) {
    if (g.npoints() == 0) continue;
    ++found;
    EXPECT_EQ(g.npoints(), b.width_n * b.height_n) << g.image;
    EXPECT_EQ(g.order, "image-x") << g.image;
    EXPECT_TRUE(right_handed(g.points, b.width_n)) << g.image;
    EXPECT_LT(std::abs(x_angle(g.points, b.width_n, b.height_n)), M_PI / 2 + 1e-9) << g.image;
  }
  EXPECT_GE(found, 24);
}

}  // namespace
}  // namespace skyshade::calib
