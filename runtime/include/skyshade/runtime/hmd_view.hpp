#pragma once
// The HMD half of the session loop (docs/SESSION.md): per HMD frame, the camera's pose from the
// surveyed AprilTags in view (calib::detect_tags + calib::estimate_hmd_pose through its mrcal
// model), which shadowing planes the view shows (the others need no recombination), the model
// shaded under the current sky (re-shaded only when the sky changed), and the composite over
// the frame (runtime::Compositor).
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/pose_tracker.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/runtime/shading.hpp"

namespace skyshade::runtime {

struct HmdViewOptions {
  // Pinhole at the lens's own resolution: half the draw time of 1.5x for a composite within
  // 1 grey level of it (docs/BENCHMARKS.md "Session").
  CompositorOptions compositor = [] {
    CompositorOptions o;
    o.supersample = 1.0;
    return o;
  }();
  ShadingOptions shading;
  double albedo = 0.6;                 // grey albedo of triangles without their own (Mesh::albedo_rgb)
  std::string family = "tag36h11";
  calib::DetectOptions detect;         // threads ignored: one frame at a time
  calib::HmdPoseOptions pose;
  TrackingOptions tracking;            // track(): windows around the predicted tags (pose_tracker.hpp)
  int plane_view_samples = 17;         // per side of a plane: its grid projected to find if in view
  void validate() const;               // InvalidArgument
};

class HmdView {
 public:
  // `planes` are the basis's (their alpha comes per frame). InvalidArgument (options, a
  // survey without tag corners), IoError when EGL/GL is unavailable.
  HmdView(const calib::CameraModel& hmd, const Scene& scene, const std::vector<ShadowPlane>& planes,
          std::vector<calib::SurveyedCorner> survey, const HmdViewOptions& options = {});
  ~HmdView();
  HmdView(HmdView&&) noexcept;

  const calib::CameraModel& camera() const { return hmd_; }
  // Tags in the frame -> T_enu_hmd. Never throws for what the frame shows (no tags, a failed
  // solve): the result's status says it. `seed`: the previous frame's pose, if any.
  // A seed that is not finite is ignored.
  HmdPose locate(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed = std::nullopt) const;
  // The next frame of the sequence through the tag tracker (docs/SESSION.md "Pose tracking"):
  // windows around the tags predicted from the last poses, a full frame when they fall short.
  // Keeps its own history (no seed); never throws for what the frame shows.
  HmdPose track(const RgbImage& frame, std::int64_t t_ns = -1) { return tracker_.track(frame, t_ns); }
  PoseTracker& tracker() { return tracker_; }
  // Planes the view from T_enu_hmd shows: seen from their front, some of their area inside the
  // image (a grid of plane_view_samples^2 points, and the image centre's ray).
  std::vector<bool> planes_in_view(const Eigen::Isometry3d& T_enu_hmd) const;

  // A new sky: shades the model (sun with ray-cast self-shadowing + SH9). white_lux shows as
  // display 1 (the horizontal illuminance: an auto-exposed camera). Returns ms.
  double set_light(const SkyLighting& light, double white_lux);
  bool has_light() const { return has_light_; }
  void set_plane_alpha(std::size_t plane, const PlaneImage& alpha);
  // The composite: the frame's pixels x (1 - alpha) on the planes, the shaded model on top.
  RgbImage render(const RgbImage& frame, const Eigen::Isometry3d& T_enu_hmd, CompositorTimings* timings = nullptr);
  const ShadingStats& shading_stats() const { return shading_stats_; }
  std::string gl_renderer() const { return compositor_.gl_renderer(); }

 private:
  calib::CameraModel hmd_;
  HmdViewOptions options_;
  std::vector<ShadowPlane> planes_;
  std::vector<calib::SurveyedCorner> survey_;
  PoseTracker tracker_;
  Mesh model_enu_;
  RayCaster caster_;
  Compositor compositor_;
  bool has_light_ = false;
  ShadingStats shading_stats_;
};

}  // namespace skyshade::runtime
