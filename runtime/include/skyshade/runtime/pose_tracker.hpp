#pragma once
// The HMD's pose from frame to frame by tracking the surveyed tags (docs/SESSION.md "Pose
// tracking"): each surveyed tag's corners are predicted from the last poses (constant velocity)
// through the HMD's mrcal model, AprilTag runs only in windows around them, and the same pose
// solve follows, seeded with the prediction. A full-frame detection (what HmdView::locate does)
// is taken instead on the first frame, after a lost frame, every full_frame_every frames, and
// whenever the windows or the solve look wrong (a tag lost, too few tags or corners, a high RMS,
// a failed or poorly constrained solve). Never throws for what a frame shows or for a frame of
// the wrong size: the pose's status and `source` say what happened.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/runtime/compositor.hpp"

namespace skyshade::runtime {

// How the tracker decides between windows and the full frame (validated in validate()).
struct TrackingOptions {
  bool enabled = true;           // false: every frame full-frame (today's HmdView::locate)
  int full_frame_every = 30;     // a full-frame detection at least every this many frames (1 s at 30 fps)
  bool constant_velocity = true; // predict from the last two poses; false: the last pose alone
  // A window is the predicted tag's bounding box grown by margin_px + margin_fraction x its
  // larger side: the prediction's error grows with the tag's size on the image (nearer tags move
  // more pixels for the same head motion).
  double margin_px = 12;
  double margin_fraction = 0.2;
  double min_tag_side_px = 10;   // predicted smaller: no window (AprilTag needs ~10 px to decode)
  int min_tags = 2;              // fewer surveyed tags found in the windows: full frame
  int min_corners = 8;           // fewer corners used by the tracked solve: full frame
  double max_rms_px = 1.5;       // a tracked solve above this: full frame
  // A tag the previous frame used, predicted wholly inside the image (this far from its edges),
  // but not found in its window is "lost": full frame (an occluder, a prediction gone wrong).
  double lost_edge_px = 8;
  // The tracker's full frames (not locate()'s) are coarse to fine: AprilTag on the whole frame
  // decimated by this (1.5: 44 % of the pixels), then at full resolution in windows around what
  // it found and around the tags the prediction (when there is one) puts in view, so the corners
  // are the tracked path's. 1: AprilTag at full resolution. Measured on the demo session: at 2
  // the coarse pass misses tags under ~50 px across (3 of 6 on its turn east, 26 mm of error);
  // at 1.5, those under ~30 px, whose windows come back once the pose is tracked again.
  double full_frame_decimate = 1.5;
  // The periodic search (full_frame_every) for tags the prediction does not place, spread over
  // this many consecutive frames: each tracks as usual and also runs the coarse pass on one
  // horizontal band of the frame (its 1/periodic_bands of the rows, grown by band_overlap_px
  // above and below, so a tag up to that tall on a band's border is whole in one of them), so no
  // frame pays a whole-frame search. 1: a full frame every full_frame_every frames (before).
  int periodic_bands = 3;
  double band_overlap_px = 64;
  // While the pose is lost (a full-frame search found none), search the full frame only every
  // this many frames; the frames between are lost without a search (PoseTrackerStats::
  // lost_unsearched): a lost frame costs the whole-frame search, and a wearer turned away from
  // every tag keeps turning for a while. The cost: up to lost_search_every - 1 frames (67 ms at
  // 30 fps with 3) more before the pose is found again. 1: every lost frame searched (before).
  int lost_search_every = 3;
  // The velocity prediction scales the last step by the frames' time stamps (a dropped frame:
  // two steps), at most this many steps ahead; further, the last pose alone.
  double max_predict_steps = 4;
  void validate() const;  // InvalidArgument naming the value
};

// Constant velocity from two poses at t_a_ns < t_b_ns, to t_ns: the step a -> b (in the
// camera's own frame) scaled by (t - t_b) / (t_b - t_a), on the rotation's angle and the
// translation (b * (a^-1 b) when the step is one frame; b itself at t_b).
Eigen::Isometry3d extrapolate_pose(const Eigen::Isometry3d& a, std::int64_t t_a_ns, const Eigen::Isometry3d& b,
                                   std::int64_t t_b_ns, std::int64_t t_ns);

struct PoseTrackerOptions {
  std::string family = "tag36h11";
  calib::DetectOptions detect;   // threads ignored: one frame at a time
  calib::HmdPoseOptions pose;
  TrackingOptions tracking;
  void validate() const;  // InvalidArgument
};

// Where a pose came from.
enum class PoseSource : std::uint8_t {
  kTracked = 0,    // windows around the predicted tags
  kFullFrame = 1,  // a full-frame detection (the tracker's fallback, or tracking disabled)
  kLost = 2,       // no pose: the status says why
};
const char* to_string(PoseSource source);

// RGB (8-bit) -> grey by Rec. 601 luma, for the detector. InvalidArgument for a size mismatch.
calib::GrayImage to_gray(const RgbImage& rgb);

struct HmdPose {
  calib::HmdPoseResult result;
  int tags_detected = 0;               // of the family, surveyed or not
  int tags_surveyed = 0;               // of those, with surveyed corners
  double ms_detect = 0, ms_pose = 0;   // the last attempt's (a fallback's, when one was taken)
  double ms_total = 0;                 // the whole call: grey conversion, windows, fallbacks included
  PoseSource source = PoseSource::kLost;
  int windows = 0;                     // detection windows of the tracked attempt (after merging)
  std::string fallback;                // why a full frame was taken ("" when tracked, or none tried)
  int band = -1;                       // the periodic sweep's band also searched (-1: none)
  bool ok() const { return result.ok(); }
};

struct PoseTrackerStats {
  std::uint64_t frames = 0, tracked = 0, full_frame = 0, lost = 0;
  // Full frames by reason.
  std::uint64_t no_history = 0, periodic = 0, tag_lost = 0, too_few_tags = 0, poor_solve = 0;
  std::uint64_t band_searches = 0;    // tracked frames that also searched a band (periodic_bands > 1)
  std::uint64_t lost_unsearched = 0;  // lost frames not searched (lost_search_every), in `lost` too
};

class PoseTracker {
 public:
  // InvalidArgument: options, an empty survey.
  PoseTracker(const calib::CameraModel& hmd, std::vector<calib::SurveyedCorner> survey,
              const PoseTrackerOptions& options = {});
  ~PoseTracker();
  PoseTracker(PoseTracker&&) noexcept;
  PoseTracker& operator=(PoseTracker&&) noexcept;

  // The next frame of the sequence (same camera, in time order), taken at t_ns (any clock, the
  // same for every frame; < 0: unknown, the frames taken as evenly spaced).
  HmdPose track(const RgbImage& frame, std::int64_t t_ns = -1);
  // Today's path: a full-frame detection and the solve, seeded with `seed` (ignored when not
  // finite). Leaves the tracker's history alone.
  HmdPose locate(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed = std::nullopt);
  // Forget the history (a seek, a new recording): the next frame is full-frame.
  void reset();
  const PoseTrackerStats& stats() const { return stats_; }
  const PoseTrackerOptions& options() const { return options_; }

 private:
  struct Tag {
    int id = -1;
    std::array<Eigen::Vector3d, 4> corners_enu{Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(),
                                               Eigen::Vector3d::Zero()};  // meaningful where `have` says
    int have = 0;  // bit k: corner k surveyed
  };
  struct Prediction {
    int tag = -1;  // index into tags_
    calib::PixelRect window;
    bool expected = false;  // used last frame and wholly inside: missing it means lost
  };
  std::optional<Eigen::Isometry3d> predicted_pose(std::int64_t t_ns) const;
  // The periodic sweep's band `band` of the frame: the coarse pass there, windows around what it found.
  std::vector<calib::PixelRect> band_windows(const RgbImage& frame, int band);
  HmdPose lost_unsearched();
  std::vector<Prediction> predict(const Eigen::Isometry3d& T_enu_hmd) const;
  bool frame_ok(const RgbImage& frame, HmdPose& out) const;
  HmdPose solve(const std::vector<calib::TagDetection>& found, const std::optional<Eigen::Isometry3d>& seed) const;
  // coarse: the coarse pass's tags, and those `prediction` puts in view, are detected at full
  // resolution in windows around them; otherwise AprilTag on the whole frame at full resolution.
  HmdPose full_frame(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed, bool coarse,
                     const std::optional<Eigen::Isometry3d>& prediction = std::nullopt);
  // The tracked attempt; why == kNone: accepted.
  // Why the tracked attempt was not taken (PoseTrackerStats counts them).
  enum class Fallback { kNone, kDisabled, kNoHistory, kPeriodic, kTagLost, kTooFewTags, kPoorSolve };
  HmdPose tracked(const RgbImage& frame, const Eigen::Isometry3d& prediction, std::vector<calib::PixelRect> extra,
                  std::string& reason, Fallback& why);
  void remember(const HmdPose& pose, std::int64_t t_ns);

  calib::CameraModel hmd_;
  PoseTrackerOptions options_;
  std::vector<calib::SurveyedCorner> survey_;
  std::vector<Tag> tags_;
  calib::TagDetector detector_;
  calib::TagDetector coarse_;           // decimated, unrefined: where the tags are
  calib::GrayImage gray_;               // reused: a tracked frame converts only its windows
  std::vector<Eigen::Isometry3d> history_;  // the last two good poses, newest last
  std::vector<std::int64_t> history_t_ns_;  // their frames' times (-1: unknown)
  int band_next_ = 0;                   // the periodic sweep's next band
  int lost_skip_ = 0;                   // lost frames still to pass without a search
  std::vector<int> used_last_;          // tag ids the last good pose used
  int since_full_ = 0;                  // frames since the last full-frame detection
  PoseTrackerStats stats_;
};

}  // namespace skyshade::runtime
