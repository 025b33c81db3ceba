// Tag corner refinement (CornerRefine::kEdgeFit) against raw AprilTag 3.3 on renders with what
// real frames add (tests/detect_imperfect.hpp: 200-degree stereographic and strong OPENCV8
// lenses, blur, photon and read noise, JPEG, vignetting, grazing views of 70-80 deg): its tail
// stays within raw's and no tag raw AprilTag finds is lost. And on AprilTag's real test images:
// no tag lost, every refined corner within the move cap of AprilTag's reference.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "apriltag_reference.hpp"
#include "detect_imperfect.hpp"
#include "skyshade/calib/detect.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
namespace {

struct Tally {
  std::vector<double> err;
  int corners = 0, found = 0, tags_complete = 0;
  double quantile(double q) const {
    std::vector<double> s = err;
    std::sort(s.begin(), s.end());
    if (s.empty()) return std::nan("");
    return s[std::min(s.size() - 1, static_cast<std::size_t>(q * static_cast<double>(s.size() - 1) + 0.5))];
  }
};

void tally(const GridObservation& g, const sim::RenderedView& v, const BoardDefinition& b, Tally& t) {
  ASSERT_EQ(g.points.size(), v.truth_px.size());
  std::map<int, int> per_tag;
  for (int id = b.first_id; id < b.first_id + board_tag_count(b); ++id) {
    int n = 0;
    for (int k : aprilgrid_corner_indices(b, id)) n += g.points[static_cast<std::size_t>(k)].z() >= 0;
    t.tags_complete += n == 4;
  }
  for (std::size_t i = 0; i < g.points.size(); ++i) {
    if (v.truth_px[i].z() < 0) {
      EXPECT_LT(g.points[i].z(), 0) << "a point outside the view was reported";
      continue;
    }
    ++t.corners;
    if (g.points[i].z() < 0) continue;
    ++t.found;
    t.err.push_back((g.points[i].head<2>() - v.truth_px[i].head<2>()).norm());
  }
}

// Views chosen to hold the tail: far off the axis, and grazing (tilt 70-80 deg) where the
// border across some edges is 1-3 px.
TEST(DetectRefine, TailWithinRawAprilTagOnImperfectRenders) {
  const BoardDefinition b = test::lattice_board();
  const CameraModel fish = test::stereographic200(), cv8 = test::opencv8_strong();
  const auto fp = test::fisheye_poses(), cp = test::opencv8_poses();
  std::vector<test::Scene> scenes;
  for (int i : {0, 3, 4, 5, 6, 7}) scenes.push_back(test::make_scene(b, fish, "stereo200", i, fp[static_cast<std::size_t>(i)], 3));
  for (int i : {0, 2, 3, 5, 6, 7}) scenes.push_back(test::make_scene(b, cv8, "opencv8", i, cp[static_cast<std::size_t>(i)], 3));
  Tally raw, fit;
  for (const auto& s : scenes) {
    DetectOptions o;
    o.refine = CornerRefine::kNone;
    const GridObservation gr = detect_board(s.view.image, b, o);
    tally(gr, s.view, b, raw);
    o.refine = CornerRefine::kEdgeFit;
    const GridObservation gf = detect_board(s.view.image, b, o);
    tally(gf, s.view, b, fit);
    // Never a tag lost: every point raw AprilTag gives is given.
    for (std::size_t i = 0; i < gr.points.size(); ++i) {
      if (gr.points[i].z() >= 0) {
        EXPECT_GE(gf.points[i].z(), 0) << s.lens << " view " << s.pose << " point " << i;
      }
    }
  }
  std::printf("raw: median %.3f p99 %.3f max %.3f corners %d/%d tags %d | edge fit: median %.3f p99 %.3f max %.3f "
              "corners %d tags %d\n", raw.quantile(0.5), raw.quantile(0.99), raw.quantile(1.0), raw.found, raw.corners,
              raw.tags_complete, fit.quantile(0.5), fit.quantile(0.99), fit.quantile(1.0), fit.found, fit.tags_complete);
  ASSERT_GT(raw.found, 600);  // the views hold a tail worth testing
  EXPECT_GE(fit.found, raw.found);
  EXPECT_GE(fit.tags_complete, raw.tags_complete);
  EXPECT_LE(fit.quantile(0.99), raw.quantile(0.99));
  EXPECT_LE(fit.quantile(1.0), raw.quantile(1.0));
  EXPECT_LE(fit.quantile(0.5), 0.6 * raw.quantile(0.5));  // the gain is kept
}

// A border too thin across (grazing view) is not refined: the corner is AprilTag's, not lost.
TEST(DetectRefine, ThinBordersKeepAprilTagsCorners) {
  const BoardDefinition b = test::lattice_board();
  const test::Scene s = test::make_scene(b, test::stereographic200(), "stereo200", 5, test::fisheye_poses()[5], 2);
  DetectOptions o;
  o.refine = CornerRefine::kNone;
  const GridObservation gr = detect_board(s.view.image, b, o);
  o.refine = CornerRefine::kEdgeFit;
  const GridObservation gf = detect_board(s.view.image, b, o);
  int kept = 0, moved = 0;
  for (std::size_t i = 0; i < gr.points.size(); ++i) {
    if (gr.points[i].z() < 0) continue;
    ASSERT_GE(gf.points[i].z(), 0) << "point " << i << " lost";
    if (gf.points[i] == gr.points[i]) {
      ++kept;
    } else {
      ++moved;
    }
  }
  std::printf("grazing view: %d corners kept as AprilTag's, %d refined\n", kept, moved);
  EXPECT_GT(kept, 0);
  EXPECT_GT(moved, 0);
}


// Real photographs: every reference tag found with the refinement on; a refined corner moves
// at most the cap (max(1 px, 0.6 bit)) from AprilTag's reference corner, plus its 0.14 px.
TEST(DetectRefine, AprilTagRealImagesNoTagLostMovesBounded) {
  const std::string dir = test::external_dir() + "/apriltag-test-images";
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << dir << " missing";
  int images = 0, tags = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    if (e.path().extension() != ".jpg") continue;
    ++images;
    const GrayImage im = load_gray_image(e.path().string());
    DetectOptions o;
    o.refine = CornerRefine::kEdgeFit;
    o.min_decision_margin = 0;
    o.max_hamming = 2;
    const auto found = detect_tags(im, "tag36h11", o);
    for (const auto& [id, c] : test::read_apriltag_reference(e.path().parent_path().string() + "/" + e.path().stem().string() + ".txt")) {
      ++tags;
      const double bit = (c[0] - c[1]).norm() / 8;
      double best = 1e30;
      for (const auto& t : found) {
        if (t.id != id) continue;
        double m = 0;
        for (std::size_t k = 0; k < 4; ++k) m = std::max(m, (t.corners_px[k] - c[k]).norm());
        best = std::min(best, m);
      }
      EXPECT_LE(best, std::max(1.0, 0.6 * bit) + 0.15) << e.path() << " tag " << id;
    }
  }
  EXPECT_EQ(images, 3);
  EXPECT_EQ(tags, 47);
}

}  // namespace
}  // namespace skyshade::calib
