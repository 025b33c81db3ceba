// The pose tracker (runtime/pose_tracker.hpp, docs/SESSION.md "Pose tracking") and the windowed
// tag detection under it (calib::TagDetector::detect_in), on the demo site seen by its HMD
// camera walking at 30 fps with noise and JPEG (tests/pose_track_walk.hpp), exact truth per frame.
#include <gtest/gtest.h>

#include <algorithm>
#include <climits>
#include <cmath>
#include <limits>
#include <map>

#include "pose_track_walk.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/pose_tracker.hpp"
#include "sanitizer_budget.hpp"
#include "test_paths.hpp"

namespace skyshade {
namespace {

using runtime::HmdPose;
using runtime::PoseSource;
using runtime::PoseTracker;

const calib::CameraModel& hmd() {
  static const calib::CameraModel m = calib::CameraModel::load(test::fixtures_dir() + "/demo-session/hmd.cameramodel");
  return m;
}

const std::vector<calib::SurveyedCorner>& survey() {
  static const std::vector<calib::SurveyedCorner> s = test::survey_of(sim::demo_site().look);
  return s;
}

double position_error_m(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) { return (a.translation() - b.translation()).norm(); }
double rotation_error_deg(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return Eigen::AngleAxisd(a.rotation().transpose() * b.rotation()).angle() * 180 / M_PI;
}

std::vector<int> used_tags(const HmdPose& p) {
  std::vector<int> ids;
  for (const calib::CornerResult& c : p.result.corners)
    if (c.status == calib::ItemStatus::kUsed && std::find(ids.begin(), ids.end(), c.tag_id) == ids.end()) ids.push_back(c.tag_id);
  std::sort(ids.begin(), ids.end());
  return ids;
}

// Walking with the head scanning, the first `frames` frames (each test is its own process under
// CTest: each renders what it needs).
std::vector<test::WalkFrame> plain_walk(int frames) {
  test::WalkOptions o;
  o.frames = frames;
  return test::render_walk(hmd(), o);
}

TEST(TagDetectorWindows, CropsGiveTheWholeFramesCornersInItsPixels) {
  const runtime::RgbImage rgb = test::decode_rgb(plain_walk(4)[3]);
  const calib::GrayImage g = runtime::to_gray(rgb);
  calib::TagDetector det("tag36h11");
  const std::vector<calib::TagDetection> whole = det.detect(g);
  ASSERT_GE(whole.size(), 4u);
  // One window per tag, each a tight box grown by 20 px: the same tags, corners within a small
  // fraction of a pixel (AprilTag's thresholding tiles start at the crop's corner; the edge fit
  // on the whole image takes the corners to the same place).
  std::vector<calib::PixelRect> windows;
  for (const calib::TagDetection& d : whole) {
    Eigen::Vector2d lo = d.corners_px[0], hi = d.corners_px[0];
    for (const auto& c : d.corners_px) lo = lo.cwiseMin(c), hi = hi.cwiseMax(c);
    windows.push_back({static_cast<int>(lo.x()) - 20, static_cast<int>(lo.y()) - 20, static_cast<int>(hi.x() - lo.x()) + 41,
                       static_cast<int>(hi.y() - lo.y()) + 41});
  }
  const std::vector<calib::TagDetection> in = det.detect_in(g, windows);
  ASSERT_EQ(in.size(), whole.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    EXPECT_EQ(in[i].id, whole[i].id);
    for (std::size_t k = 0; k < 4; ++k) EXPECT_LT((in[i].corners_px[k] - whole[i].corners_px[k]).norm(), 0.05) << "tag " << in[i].id;
  }
  // The whole image as one window is the whole-frame detection.
  const std::vector<calib::TagDetection> all = det.detect_in(g, {{0, 0, g.width, g.height}});
  ASSERT_EQ(all.size(), whole.size());
  for (std::size_t i = 0; i < all.size(); ++i)
    for (std::size_t k = 0; k < 4; ++k) EXPECT_EQ(all[i].corners_px[k], whole[i].corners_px[k]);
}

TEST(TagDetectorWindows, MergeClipsAndJoinsOverlappingWindows) {
  const auto m = calib::merge_windows({{-10, -10, 30, 30}, {15, 15, 10, 10}, {100, 100, 5, 5}, {200, 0, 0, 10}, {-50, -50, 10, 10}}, 120, 110);
  ASSERT_EQ(m.size(), 2u);
  EXPECT_EQ(m[0].x0, 0);
  EXPECT_EQ(m[0].y0, 0);
  EXPECT_EQ(m[0].width, 25);
  EXPECT_EQ(m[0].height, 25);
  EXPECT_EQ(m[1].x0, 100);
  EXPECT_EQ(m[1].width, 5);
  // Wild rectangles (a prediction gone far): clipped without overflow, or dropped.
  const auto w = calib::merge_windows({{INT_MAX - 5, INT_MAX - 5, INT_MAX, INT_MAX}, {INT_MIN, INT_MIN, INT_MAX, INT_MAX}, {-5, -5, INT_MAX, 20}}, 64, 48);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_EQ(w[0].x0, 0);
  EXPECT_EQ(w[0].width, 64);
  EXPECT_EQ(w[0].height, 15);
  calib::TagDetector det("tag36h11");
  calib::GrayImage g{64, 48, std::vector<std::uint8_t>(64 * 48, 128)};
  EXPECT_TRUE(det.detect_in(g, {{60, 40, 100, 100}, {-3, -3, 5, 5}, {0, 0, 64, 48}}).empty());  // tiny and whole: nothing, no crash
  EXPECT_THROW(det.detect_in(calib::GrayImage{64, 48, {}}, {{0, 0, 8, 8}}), InvalidArgument);
}

TEST(PoseTracker, TrackedPosesEqualFullFramePosesOnANoisyWalk) {
  // 1.5 s; under the sanitizers 31 frames, still through frame 30 (the periodic search, and tag 1
  // at the left edge, below).
  const std::vector<test::WalkFrame> walk = plain_walk(test::kUnderSanitizer ? 31 : 45);
  PoseTracker tracker(hmd(), survey());
  PoseTracker full(hmd(), survey());
  std::optional<Eigen::Isometry3d> last;
  int tracked = 0;
  double worst_dp = 0, worst_dr = 0, worst_truth_m = 0, worst_truth_full_m = 0;
  for (std::size_t i = 0; i < walk.size(); ++i) {
    const runtime::RgbImage rgb = test::decode_rgb(walk[i]);
    const HmdPose t = tracker.track(rgb);
    const HmdPose f = full.locate(rgb, last);
    ASSERT_TRUE(t.ok()) << "frame " << i << ": " << t.result.message << " " << t.fallback;
    ASSERT_TRUE(f.ok()) << "frame " << i << ": " << f.result.message;
    last = f.result.T_enu_hmd;
    tracked += t.source == PoseSource::kTracked;
    if (i == 0) {
      EXPECT_EQ(t.source, PoseSource::kFullFrame);
      EXPECT_EQ(t.fallback, "no previous pose");
    }
    worst_dp = std::max(worst_dp, position_error_m(t.result.T_enu_hmd, f.result.T_enu_hmd));
    worst_dr = std::max(worst_dr, rotation_error_deg(t.result.T_enu_hmd, f.result.T_enu_hmd));
    worst_truth_m = std::max(worst_truth_m, position_error_m(t.result.T_enu_hmd, walk[i].T_enu_hmd));
    worst_truth_full_m = std::max(worst_truth_full_m, position_error_m(f.result.T_enu_hmd, walk[i].T_enu_hmd));
  }
  // Nearly every frame tracked: the first is a full frame, and frame 30 (tag 1, at the image's
  // left edge, missed in its clipped window: a full frame); no whole-frame periodic search (it is
  // spread over bands: the next test).
  EXPECT_GE(tracked, static_cast<int>(walk.size()) - 4);
  EXPECT_EQ(tracker.stats().periodic, 0u);
  // The same corners to a small fraction of a pixel, so the same pose to a millimetre or two.
  EXPECT_LT(worst_dp, 0.003);
  EXPECT_LT(worst_dr, 0.01);
  EXPECT_LT(worst_truth_m, worst_truth_full_m + 0.002);
  EXPECT_LT(worst_truth_m, 0.03);
}

TEST(PoseTracker, AnOccludedTagFallsBackOnceAndIsTrackedAgainWhenItReturns) {
  // Which tags frame 9 of the walk uses: hide one of them over frames 10..19. The tracker
  // starts at frame `lead` (a full frame, then tracked); under the sanitizers with a shorter
  // lead-in and tail (the same events, fewer frames around them).
  test::WalkOptions lead_in;
  lead_in.first = test::kUnderSanitizer ? 6 : 0, lead_in.frames = 10;
  std::vector<test::WalkFrame> walk = test::render_walk(hmd(), lead_in);
  const int lead = lead_in.first;
  auto frame = [&](int i) -> const test::WalkFrame& { return walk[static_cast<std::size_t>(i - lead)]; };
  PoseTracker tracker(hmd(), survey());
  std::vector<int> used;
  for (int i = lead; i < 10; ++i) used = used_tags(tracker.track(test::decode_rgb(frame(i))));
  ASSERT_GE(used.size(), 4u);
  test::WalkOptions o;
  o.first = 10, o.frames = test::kUnderSanitizer ? 22 : 28;
  o.hide_tag = used[used.size() / 2];
  o.hide_from = 10, o.hide_frames = 10;
  for (test::WalkFrame& f : test::render_walk(hmd(), o)) walk.push_back(std::move(f));
  int back_at = -1;
  for (int i = 10; i < o.frames; ++i) {
    const HmdPose p = tracker.track(test::decode_rgb(frame(i)));
    ASSERT_TRUE(p.ok()) << "frame " << i << ": " << p.result.message;
    EXPECT_LT(position_error_m(p.result.T_enu_hmd, frame(i).T_enu_hmd), 0.03) << "frame " << i;
    const std::vector<int> u = used_tags(p);
    const bool uses = std::find(u.begin(), u.end(), o.hide_tag) != u.end();
    if (i == 10) {
      EXPECT_EQ(p.source, PoseSource::kFullFrame);
      EXPECT_EQ(p.fallback, "tag " + std::to_string(o.hide_tag) + " lost");
    }
    if (i > 10 && i < 20) {
      EXPECT_EQ(p.source, PoseSource::kTracked) << "frame " << i << ": no fallback per frame while it stays hidden: " << p.fallback;
      EXPECT_FALSE(uses);
    }
    if (i >= 20 && uses && back_at < 0) back_at = i;
  }
  EXPECT_EQ(back_at, 20) << "the tag's window finds it in the first frame it shows again";
  EXPECT_EQ(tracker.stats().tag_lost, 1u);
}

TEST(PoseTracker, TurningAwayFromEveryTagLosesThePoseAndFindsItAgain) {
  test::WalkOptions o;
  // Under the sanitizers from frame 8 (the turn starts at 12) to 60 (tracked again by ~44).
  o.first = test::kUnderSanitizer ? 8 : 0;
  o.frames = test::kUnderSanitizer ? 60 : 70;
  o.turn_s = 0.4;
  o.look_away_from = 24, o.look_away_frames = 16;  // turned away from every tag for 16 frames
  const std::vector<test::WalkFrame> walk = test::render_walk(hmd(), o);
  PoseTracker tracker(hmd(), survey());
  int lost = 0, first_lost = -1, found_again = -1, tracked_after = 0;
  for (int i = o.first; i < o.frames; ++i) {
    const test::WalkFrame& f = walk[static_cast<std::size_t>(i - o.first)];
    const HmdPose p = tracker.track(test::decode_rgb(f));
    if (!p.ok()) {
      EXPECT_EQ(p.source, PoseSource::kLost);
      EXPECT_FALSE(p.result.message.empty());
      ++lost;
      if (first_lost < 0) first_lost = i;
      continue;
    }
    EXPECT_NE(p.source, PoseSource::kLost);
    EXPECT_LT(position_error_m(p.result.T_enu_hmd, f.T_enu_hmd), 0.15) << "frame " << i;
    if (found_again >= 0) tracked_after += p.source == PoseSource::kTracked;
    if (first_lost >= 0 && found_again < 0) {
      found_again = i;
      EXPECT_EQ(p.source, PoseSource::kFullFrame) << "the first pose after a lost frame is a full frame's";
      EXPECT_EQ(p.fallback, "no previous pose");
    }
  }
  EXPECT_GE(lost, 16);
  EXPECT_LE(first_lost, 24);
  ASSERT_GE(found_again, 40);
  EXPECT_LT(found_again, 56);
  // Tracked again after the recovery: the head still turning back costs a few full frames.
  EXPECT_GE(tracked_after, o.frames - found_again - 8) << "found again at " << found_again;
}

TEST(PoseTracker, FramesWithNoTagsOrTheWrongSizeAreLostNeverAThrow) {
  const std::vector<test::WalkFrame> walk = plain_walk(3);
  PoseTracker tracker(hmd(), survey());
  ASSERT_TRUE(tracker.track(test::decode_rgb(walk[0])).ok());
  ASSERT_TRUE(tracker.track(test::decode_rgb(walk[1])).ok());
  runtime::RgbImage black;
  black.width = hmd().width_px(), black.height = hmd().height_px();
  black.rgb.assign(static_cast<std::size_t>(black.width) * black.height * 3, 0);
  const HmdPose b = tracker.track(black);
  EXPECT_FALSE(b.ok());
  EXPECT_EQ(b.source, PoseSource::kLost);
  EXPECT_NE(b.fallback, "");  // the windows found nothing: a full frame was tried
  for (const runtime::RgbImage& bad : {runtime::RgbImage{}, runtime::RgbImage{640, 360, std::vector<std::uint8_t>(640 * 360 * 3)},
                                        runtime::RgbImage{1280, 720, std::vector<std::uint8_t>(100)}}) {
    const HmdPose p = tracker.track(bad);
    EXPECT_FALSE(p.ok());
    EXPECT_EQ(p.source, PoseSource::kLost);
    EXPECT_NE(p.result.message.find("does not match the HMD camera's 1280 x 720"), std::string::npos) << p.result.message;
    const HmdPose q = tracker.locate(bad);
    EXPECT_FALSE(q.ok());
  }
  // Found again from a clean frame: no history left, a full frame.
  const HmdPose again = tracker.track(test::decode_rgb(walk[2]));
  EXPECT_TRUE(again.ok());
  EXPECT_EQ(again.fallback, "no previous pose");
  EXPECT_EQ(tracker.stats().frames, 7u);
  EXPECT_EQ(tracker.stats().lost, 4u);
}

// The periodic search spread over bands: with full_frame_every 3 and 3 bands, frames 3, 4, 5
// are tracked, each also searching one band of the frame; the poses are the full frame's.
TEST(PoseTracker, ThePeriodicSearchIsSpreadOverBandsOfTrackedFrames) {
  const std::vector<test::WalkFrame> walk = plain_walk(8);
  runtime::PoseTrackerOptions o;
  o.tracking.full_frame_every = 3;
  PoseTracker tracker(hmd(), survey(), o);
  PoseTracker full(hmd(), survey());
  std::vector<int> bands;
  for (std::size_t i = 0; i < walk.size(); ++i) {
    const runtime::RgbImage rgb = test::decode_rgb(walk[i]);
    const HmdPose t = tracker.track(rgb, static_cast<std::int64_t>(i) * 33'333'333);
    const HmdPose f = full.locate(rgb);
    ASSERT_TRUE(t.ok() && f.ok()) << "frame " << i << ": " << t.result.message << " " << t.fallback;
    if (i > 0) {
      EXPECT_EQ(t.source, PoseSource::kTracked) << "frame " << i << ": " << t.fallback;
    }
    bands.push_back(t.band);
    EXPECT_LT(position_error_m(t.result.T_enu_hmd, f.result.T_enu_hmd), 0.003) << "frame " << i;
    EXPECT_LT(rotation_error_deg(t.result.T_enu_hmd, f.result.T_enu_hmd), 0.01) << "frame " << i;
  }
  EXPECT_EQ(bands, (std::vector<int>{-1, -1, -1, 0, 1, 2, -1, -1}));
  EXPECT_EQ(tracker.stats().band_searches, 3u);
  EXPECT_EQ(tracker.stats().periodic, 0u);
  EXPECT_EQ(tracker.stats().full_frame, 1u);
}

// While lost, the full frame is searched once every lost_search_every (3) frames; those between
// are lost unsearched and counted, and a frame that shows the tags again in that gap waits for the
// next search (the throttle's cost, said in the message).
TEST(PoseTracker, WhileLostTheFullFrameIsSearchedOnlyEveryFewFrames) {
  const std::vector<test::WalkFrame> walk = plain_walk(4);
  PoseTracker tracker(hmd(), survey());
  ASSERT_TRUE(tracker.track(test::decode_rgb(walk[0])).ok());
  runtime::RgbImage black;
  black.width = hmd().width_px(), black.height = hmd().height_px();
  black.rgb.assign(static_cast<std::size_t>(black.width) * black.height * 3, 0);
  std::vector<HmdPose> p;
  for (int i = 0; i < 4; ++i) p.push_back(tracker.track(black));
  for (int i = 1; i <= 3; ++i) p.push_back(tracker.track(test::decode_rgb(walk[static_cast<std::size_t>(i)])));
  for (int i = 0; i < 6; ++i) {
    EXPECT_FALSE(p[static_cast<std::size_t>(i)].ok()) << i;
    EXPECT_EQ(p[static_cast<std::size_t>(i)].source, PoseSource::kLost) << i;
  }
  EXPECT_NE(p[0].fallback, "");  // searched (the windows found nothing, then the full frame)
  EXPECT_EQ(p[1].fallback, "");   // not searched
  EXPECT_NE(p[1].result.message.find("every 3 frames while lost"), std::string::npos) << p[1].result.message;
  EXPECT_EQ(p[3].fallback, "no previous pose");  // searched: black still
  EXPECT_EQ(p[4].fallback, "");                  // walk[1]: tags in view, not searched
  ASSERT_TRUE(p[6].ok()) << p[6].result.message;
  EXPECT_EQ(p[6].fallback, "no previous pose");
  EXPECT_LT(position_error_m(p[6].result.T_enu_hmd, walk[3].T_enu_hmd), 0.03);
  EXPECT_EQ(tracker.stats().lost, 6u);
  EXPECT_EQ(tracker.stats().lost_unsearched, 4u);
}

// The velocity prediction from two poses and their times: one step when the next frame is one
// interval later (or the times are unknown), two after a dropped frame, none at the last pose's time.
TEST(PoseTracker, ThePredictionScalesTheLastStepByTheFramesTimes) {
  // A screw along z (turning about z while moving along it): its steps compose exactly.
  Eigen::Isometry3d step = Eigen::Isometry3d::Identity();
  step.linear() = Eigen::AngleAxisd(0.05, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  step.translation() = Eigen::Vector3d(0, 0, 0.04);
  Eigen::Isometry3d a = Eigen::Isometry3d::Identity();
  a.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  a.translation() = Eigen::Vector3d(1, -2, 1.6);
  const Eigen::Isometry3d b = a * step;
  const std::int64_t dt = 33'333'333, ta = 1'000'000'000, tb = ta + dt;
  const auto near = [](const Eigen::Isometry3d& x, const Eigen::Isometry3d& y) {
    return position_error_m(x, y) < 1e-12 && rotation_error_deg(x, y) < 1e-9;
  };
  EXPECT_TRUE(near(runtime::extrapolate_pose(a, ta, b, tb, tb + dt), b * step));
  EXPECT_TRUE(near(runtime::extrapolate_pose(a, -1, b, -1, -1), b * step));  // unknown: one step
  EXPECT_TRUE(near(runtime::extrapolate_pose(a, ta, b, tb, tb + 2 * dt), b * step * step));
  EXPECT_TRUE(near(runtime::extrapolate_pose(a, ta, b, tb, tb), b));
  const Eigen::Isometry3d half = runtime::extrapolate_pose(a, ta, b, tb, tb + dt / 2);
  EXPECT_TRUE(near(runtime::extrapolate_pose(b, tb, half, tb + dt / 2, tb + dt), b * step));
}

TEST(PoseTracker, ANonFiniteSeedIsIgnored) {
  PoseTracker tracker(hmd(), survey());
  Eigen::Isometry3d nan = Eigen::Isometry3d::Identity();
  nan.translation().x() = std::numeric_limits<double>::quiet_NaN();
  const std::vector<test::WalkFrame> walk = plain_walk(1);
  const HmdPose p = tracker.locate(test::decode_rgb(walk[0]), nan);
  ASSERT_TRUE(p.ok()) << p.result.message;
  EXPECT_LT(position_error_m(p.result.T_enu_hmd, walk[0].T_enu_hmd), 0.03);
  EXPECT_TRUE(p.result.T_enu_hmd.matrix().allFinite());
}

TEST(PoseTracker, OptionsAreValidatedInOnePlace) {
  const auto refuses = [](auto change, const std::string& word) {
    runtime::PoseTrackerOptions o;
    change(o);
    try {
      PoseTracker t(hmd(), survey(), o);
      ADD_FAILURE() << word << " accepted";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  };
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.full_frame_every = 0; }, "full_frame_every");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.margin_px = std::nan(""); }, "margin_px");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.margin_fraction = -1; }, "margin_fraction");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.min_corners = 3; }, "min_corners");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.max_rms_px = 0; }, "max_rms_px");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.full_frame_decimate = 0.5; }, "full_frame_decimate");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.lost_search_every = 0; }, "lost_search_every");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.periodic_bands = 0; }, "periodic_bands");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.band_overlap_px = std::nan(""); }, "band_overlap_px");
  refuses([](runtime::PoseTrackerOptions& o) { o.tracking.max_predict_steps = 0.5; }, "max_predict_steps");
  refuses([](runtime::PoseTrackerOptions& o) { o.family = "tag99"; }, "tag99");
  refuses([](runtime::PoseTrackerOptions& o) { o.pose.min_points = 2; }, "min_points");
  EXPECT_THROW(PoseTracker(hmd(), {}), InvalidArgument);
}

TEST(PoseTracker, DisabledTrackingIsTheFullFramePathEveryFrame) {
  runtime::PoseTrackerOptions o;
  o.tracking.enabled = false;
  PoseTracker tracker(hmd(), survey(), o);
  const std::vector<test::WalkFrame> walk = plain_walk(3);
  for (int i = 0; i < 3; ++i) {
    const HmdPose p = tracker.track(test::decode_rgb(walk[static_cast<std::size_t>(i)]));
    ASSERT_TRUE(p.ok());
    EXPECT_EQ(p.source, PoseSource::kFullFrame);
    EXPECT_EQ(p.fallback, "tracking disabled");
  }
  EXPECT_EQ(tracker.stats().tracked, 0u);
}

}  // namespace
}  // namespace skyshade
