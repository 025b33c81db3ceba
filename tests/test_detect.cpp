// Tag and board detection against known truth: AprilTag's own reference images and synthetic
// boards rendered through a 200-degree fisheye; stress cases.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "detect_views.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/board_render.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
namespace {

[[maybe_unused]] std::string tmp_dir() {
  const auto d = std::filesystem::temp_directory_path() / ("skyshade_test_detect_" + std::to_string(::getpid()));
  std::filesystem::create_directories(d);
  return d.string();
}

// ---- AprilTag's own test images (references at decimate 1, refine_edges 0, its convention) ----
struct RefTag {
  int id;
  std::array<Eigen::Vector2d, 4> c;
};
std::vector<RefTag> read_reference(const std::string& path) {
  std::ifstream f(path);
  std::vector<RefTag> out;
  std::string line;
  while (std::getline(f, line)) {
    for (char& ch : line)
      if (ch == ',' || ch == '(' || ch == ')') ch = ' ';
    std::istringstream s(line);
    RefTag t{};
    if (!(s >> t.id)) continue;
    for (auto& c : t.c) s >> c.x() >> c.y();
    out.push_back(t);
  }
  return out;
}

TEST(Detect, AprilTagReferenceImages) {
  const std::string dir = test::external_dir() + "/apriltag-test-images";
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << dir << " missing";
  int images = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    if (e.path().extension() != ".jpg") continue;
    ++images;
    const GrayImage im = load_gray_image(e.path().string());
    DetectOptions o;
    o.refine = CornerRefine::kNone;
    o.min_decision_margin = 0;
    o.max_hamming = 2;
    const auto tags = detect_tags(im, "tag36h11", o);
    auto ref = read_reference(e.path().parent_path().string() + "/" + e.path().stem().string() + ".txt");
    ASSERT_FALSE(ref.empty());
    EXPECT_EQ(tags.size(), ref.size()) << e.path();
    // Match each reference tag (ids repeat) to the detection nearest in corners.
    double worst = 0;
    for (const auto& r : ref) {
      double best = 1e30;
      for (const auto& t : tags) {
        if (t.id != r.id) continue;
        double m = 0;
        for (int k = 0; k < 4; ++k)  // reference is in AprilTag's convention: +0.5 px
          m = std::max(m, (t.corners_px[k] + Eigen::Vector2d(0.5, 0.5) - r.c[k]).norm());
        best = std::min(best, m);
      }
      worst = std::max(worst, best);
      EXPECT_LT(best, 0.15) << e.path() << " tag " << r.id;
    }
    std::printf("%s: %zu tags, worst corner %.4f px from the reference\n", e.path().filename().c_str(),
                tags.size(), worst);
  }
  EXPECT_EQ(images, 3);
}

// ---- Synthetic aprilgrid through the 200-degree fisheye ----
struct Errors {
  std::vector<double> e;
  int missing = 0, truth = 0;
  double quantile(double q) const {
    std::vector<double> s = e;
    std::sort(s.begin(), s.end());
    if (s.empty()) return std::nan("");
    return s[std::min(s.size() - 1, static_cast<std::size_t>(q * static_cast<double>(s.size() - 1) + 0.5))];
  }
};

void accumulate(const GridObservation& g, const RenderedView& v, Errors& err) {
  ASSERT_EQ(g.points.size(), v.truth_px.size());
  for (std::size_t i = 0; i < g.points.size(); ++i) {
    if (v.truth_px[i].z() < 0) {
      EXPECT_LT(g.points[i].z(), 0) << "a point outside the view was reported";
      continue;
    }
    ++err.truth;
    if (g.points[i].z() < 0) {
      ++err.missing;
      continue;
    }
    err.e.push_back((g.points[i].head<2>() - v.truth_px[i].head<2>()).norm());
  }
}

BoardDefinition small_grid() {
  BoardDefinition b;
  b.cols = 5;
  b.rows = 4;
  b.tag_size_m = 0.04;
  b.gap_m = 0.04;
  b.margin_m = 0.02;
  return finalize_board(b);
}

TEST(Detect, FisheyeAprilGridEdgeFitReachesTheGoal) {
  const CameraModel model = CameraModel::load(test::fixtures_dir() + "/camera-models/fisheye200-splined.cameramodel");
  const BoardDefinition b = small_grid();
  Errors raw, fit;
  int view = 0;
  // Out to 90 deg off the axis (the 200-degree lens's edge is at 100 deg).
  const std::vector<std::pair<double, double>> where = {{0, 20}, {40, 200}, {65, 20}, {80, 200}, {90, 110}};
  for (const auto& [off, az] : where) {
    {
      const auto rt = test::board_pose(b, off, az, 0.55, 25, 10 + az / 10);
      RenderOptions ro;
      ro.seed = static_cast<unsigned>(++view);
      const RenderedView v = render_board_view(b, model, rt, ro);
      DetectOptions o;
      o.refine = CornerRefine::kNone;
      accumulate(detect_board(v.image, b, o), v, raw);
      o.refine = CornerRefine::kEdgeFit;
      accumulate(detect_board(v.image, b, o), v, fit);
    }
  }
  std::printf("raw: %zu pts median %.4f p99 %.4f | edgefit: %zu pts (missing %d of %d) median %.4f p99 %.4f\n",
              raw.e.size(), raw.quantile(0.5), raw.quantile(0.99), fit.e.size(), fit.missing, fit.truth,
              fit.quantile(0.5), fit.quantile(0.99));
  EXPECT_GT(fit.e.size(), 0.8 * fit.truth);
  EXPECT_LE(fit.quantile(0.5), 0.05);
  EXPECT_LE(fit.quantile(0.99), 0.25);
  EXPECT_LT(fit.quantile(0.5), raw.quantile(0.5));
}

}  // namespace
}  // namespace skyshade::calib
