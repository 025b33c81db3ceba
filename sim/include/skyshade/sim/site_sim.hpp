#pragma once
// A simulated site seen by the HMD camera, with exact truth, for the demo session and the
// end-to-end benchmark (docs/SESSION.md "The demo session"):
//   - render_site_view: the *real* scene without the virtual model, as the HMD camera would
//     record it (ground with paving joints and AprilTags lying flat at surveyed positions, real
//     walls, the sky above the horizon), through its mrcal lens, supersampled;
//   - true_attenuation: the fraction of a real surface point's irradiance that the virtual
//     model would remove, integrated over the true sky (not a dome) and the sun's disc by ray
//     casting: the number the composited frame's shadow must reproduce.
// The display values follow an auto-exposed camera: a surface of albedo rho under irradiance E
// shows rho * E / white_lux (linear), sRGB-encoded to 8 bits.
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::sim {

// A printed AprilTag at a surveyed place. Flat: lying on the ground (facing up), read upright by
// someone standing south of it looking north when yaw_deg = 0; yaw turns its top edge clockwise
// from north. Upright: on a stand, its face vertical, facing south when yaw_deg = 0 (yaw turns
// the direction it faces clockwise); a card that hides what is behind it.
struct GroundTag {
  int id = 0;
  Eigen::Vector3d centre_enu = Eigen::Vector3d::Zero();
  double size_m = 1.0;  // edge of the black border (what detect_tags' corners span)
  double yaw_deg = 0;
  bool upright = false;
};
// The tag's 4 corners in ENU in the order detect_tags reports them (AprilTag's).
std::array<Eigen::Vector3d, 4> ground_tag_corners_enu(const GroundTag& tag);

struct SiteWall {
  runtime::ShadowPlane rect;  // the wall's face; its normal (u x v) points to the side that is seen
  Eigen::Vector3d albedo{0.55, 0.52, 0.48};
};

struct SiteLook {
  std::string family = "tag36h11";
  std::vector<GroundTag> tags;
  std::vector<SiteWall> walls;
  Eigen::Vector3d ground_albedo{0.30, 0.29, 0.27};
  double paving_m = 1.5;        // joints between paving slabs every this many metres (0: none)
  double joint_m = 0.03;        // a joint's width, albedo x 0.6
  void validate() const;        // InvalidArgument
};

// Renders the real scene through one HMD lens. The supersampled rays are unprojected once here
// (mrcal's iterative unprojection is the slow part), so many views cost only the tracing.
class SiteRenderer {
 public:
  SiteRenderer(const calib::CameraModel& hmd, int supersample = 3);  // InvalidArgument
  int width() const { return width_; }
  int height() const { return height_; }
  // The view from T_enu_hmd (camera -> ENU). white_lux: the irradiance that shows as display 1
  // (an auto-exposed camera: the horizontal illuminance).
  runtime::RgbImage render(const Eigen::Isometry3d& T_enu_hmd, const SiteLook& look, const SkyEvaluator& sky,
                  double white_lux) const;

 private:
  int width_ = 0, height_ = 0, supersample_ = 1;
  std::vector<Eigen::Vector3f> rays_cam_;  // per sample, unit; NaN where the lens has no ray
};

// Unshadowed irradiance (lux per channel) on a surface of unit normal n under the sky and sun
// (the sky integrated over `directions` stratified cosine-weighted directions; below the
// horizon black, as the dome).
Eigen::Vector3d sky_irradiance(const SkyEvaluator& sky, const Eigen::Vector3d& n, int directions = 4096);

struct AttenuationTruthOptions {
  int directions = 4096;  // stratified cosine-weighted sky directions (a square number)
  int sun_rays = 64;      // stratified points on the sun's disc
  void validate() const;  // InvalidArgument
};

// alpha = 1 - E(model and proxy blocking) / E(proxy blocking), per channel, at point p (ENU) of
// a surface with unit normal n; 0 where the point receives nothing even without the model.
// `seed` decorrelates the strata's jitter between points.
Eigen::Vector3d true_attenuation(const Eigen::Vector3d& p, const Eigen::Vector3d& n, const runtime::RayCaster& model,
                                 const runtime::RayCaster& proxy, const SkyEvaluator& sky,
                                 const AttenuationTruthOptions& options, std::uint64_t seed);

// A camera at `eye` looking at `target` with the image's up towards +U (camera x right,
// y down, z forward). InvalidArgument when target is straight above or below the eye.
Eigen::Isometry3d look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target);

// sRGB encode / decode of a linear value in [0, 1] (clamped).
double srgb_encode(double linear);
double srgb_decode(double encoded);

}  // namespace skyshade::sim
