#pragma once
// Site registration (docs/REGISTRATION.md), solved with Ceres with robust losses and
// covariances from ceres::Covariance:
//  - the virtual model's placement T_enu_model from surveyed control points;
//  - the sky camera's orientation R_enu_skycam from the sun's track (SPA directions against
//    measured sun directions in the camera frame), with an optional gravity prior;
//  - the HMD camera's pose T_enu_hmd per frame from surveyed AprilTag corners (PnP on unit
//    vectors unprojected through its mrcal model, then refined on pixel error through it).
//
// Data problems (too few points, collinear points, a sun track too short, a pose the
// covariance says is not fixed) do not throw: each result carries a status, a message and a
// status per input item. Options are validated (InvalidArgument). Rotation uncertainties are
// of a small rotation w applied on the left in ENU: R = Exp(w) * R_estimate, so w's components
// are rotations about E, N and U (U = heading).
#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/calib/sun.hpp"

namespace skyshade::calib {

enum class RobustLoss : std::uint8_t { kNone, kHuber, kCauchy };

struct RobustLossOptions {
  RobustLoss kind = RobustLoss::kHuber;
  double scale_sigma = 2;  // where the loss leaves the quadratic, in sigmas of the residual
  void validate() const;   // throws InvalidArgument
};

// The outcome of a solve. Values are stable (written to files).
enum class RegistrationStatus : std::uint8_t {
  kOk = 0,
  kTooFewInputs = 1,       // fewer usable items than the problem needs
  kDegenerate = 2,         // geometry that cannot fix the unknowns (collinear, track too short)
  kPoorlyConstrained = 3,  // solved, but the covariance is above the options' limits
  kSolverFailed = 4,
};
std::string_view to_string(RegistrationStatus status);

// Why an input item was or was not used. Values are stable (written to files).
enum class ItemStatus : std::uint8_t {
  kUsed = 0,
  kNotFinite = 1,
  kOutlier = 2,          // residual above outlier_threshold_sigma after the robust solve
  kSunBelowHorizon = 3,  // SPA puts the sun below min_sun_elevation_deg (a night frame)
  kUnprojectFailed = 4,  // the pixel does not unproject through the camera model
  kNotSurveyed = 5,      // a tag corner the site file does not survey
  kDuplicate = 6,        // the same tag seen twice in one frame: ambiguous, both dropped
  kInvalid = 7,          // e.g. a sigma <= 0, a zero direction
};
std::string_view to_string(ItemStatus status);

// ---------------------------------------------------------------------------------------------
// Model placement: p_enu = s * R_enu_model * p_model + t_enu_model.

struct PlacementCorrespondence {
  std::string name;
  Eigen::Vector3d p_model_m = Eigen::Vector3d::Zero();  // exact (the model's own coordinates)
  Eigen::Vector3d p_enu_m = Eigen::Vector3d::Zero();    // surveyed
  Eigen::Vector3d sigma_enu_m = Eigen::Vector3d::Constant(0.01);  // 1-sigma along E, N, U
};

struct PlacementOptions {
  bool estimate_scale = false;
  RobustLossOptions loss;
  double outlier_threshold_sigma = 5;  // on the whitened 3-D residual's norm
  double min_spread_m = 0.05;          // RMS distance of the points from their best-fit line
  int max_iterations = 100;
  void validate() const;  // throws InvalidArgument
};

struct PlacementPointResult {
  std::string name;
  ItemStatus status = ItemStatus::kUsed;
  Eigen::Vector3d residual_enu_m = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double residual_sigma = std::numeric_limits<double>::quiet_NaN();  // whitened norm
};

struct PlacementResult {
  RegistrationStatus status = RegistrationStatus::kTooFewInputs;
  std::string message;
  Eigen::Isometry3d T_enu_model = Eigen::Isometry3d::Identity();  // rotation and translation
  double scale = 1;                                                // 1 unless estimate_scale
  // Covariance of [w (rad, about E N U), t_enu_model (m)]; R = Exp(w) R_estimate.
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Constant(std::numeric_limits<double>::quiet_NaN());
  double scale_sigma = 0;
  Eigen::Vector3d rotation_sigma_deg = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d translation_sigma_m = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  std::vector<PlacementPointResult> points;  // one per input, in order
  int used = 0;
  double rms_m = std::numeric_limits<double>::quiet_NaN();  // over used points
  double chi2_per_dof = std::numeric_limits<double>::quiet_NaN();
  bool ok() const { return status == RegistrationStatus::kOk; }
};

PlacementResult estimate_model_placement(const std::vector<PlacementCorrespondence>& points,
                                         const PlacementOptions& options = {});
// The site file's model anchors as correspondences.
std::vector<PlacementCorrespondence> placement_correspondences(const SiteFile& site);

// ---------------------------------------------------------------------------------------------
// Sky camera orientation from the sun's track.

struct SunSighting {
  std::int64_t wall_ns = 0;  // CLOCK_REALTIME of the frame, UTC
  Eigen::Vector3d dir_cam{0, 0, 1};  // towards the sun centroid, camera frame (normalised here)
  double sigma_deg = 0.02;           // 1-sigma angle of dir_cam
};

struct SkyOrientationOptions {
  SunOptions sun;  // the site's latitude, longitude, height (+ pressure, temperature, Delta-T)
  std::optional<GravityPrior> gravity_prior;
  bool heading_only = false;  // needs gravity_prior: the tilt is taken from it, not solved
  std::optional<double> heading_guess_deg;  // seeds heading_only; otherwise only reported
  // The camera axis whose horizontal azimuth is "the heading": default -y, the top edge of the
  // image of a camera looking up.
  Eigen::Vector3d heading_axis_cam{0, -1, 0};
  double min_sun_elevation_deg = 1;  // sightings with a lower SPA sun are refused (night)
  RobustLossOptions loss;
  double outlier_threshold_sigma = 5;  // on the whitened residual's norm (2-D: P = 3.7e-6 per good item)
  // Refusal criteria (docs/REGISTRATION.md): without a gravity prior the sun must move at
  // least this much (the rotation about a single sun direction is unobservable) ...
  double min_track_span_deg = 2;
  // ... and, always, the covariance's heading sigma must be at most this.
  double max_heading_sigma_deg = 0.1;
  int max_iterations = 100;
  void validate() const;  // throws InvalidArgument
};

struct SunSightingResult {
  ItemStatus status = ItemStatus::kUsed;
  Eigen::Vector3d sun_enu = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());  // SPA
  double azimuth_deg = std::numeric_limits<double>::quiet_NaN();
  double elevation_deg = std::numeric_limits<double>::quiet_NaN();
  double residual_deg = std::numeric_limits<double>::quiet_NaN();  // angle(R dir_cam, sun_enu)
};

struct SkyOrientationResult {
  RegistrationStatus status = RegistrationStatus::kTooFewInputs;
  std::string message;
  Eigen::Matrix3d R_enu_skycam = Eigen::Matrix3d::Identity();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Constant(std::numeric_limits<double>::quiet_NaN());  // of w, rad^2
  Eigen::Vector3d rotation_sigma_deg = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());  // about E, N, U
  double heading_deg = std::numeric_limits<double>::quiet_NaN();  // azimuth of R * heading_axis_cam
  double heading_sigma_deg = std::numeric_limits<double>::quiet_NaN();
  double tilt_deg = std::numeric_limits<double>::quiet_NaN();     // angle of the optical axis from up
  double tilt_sigma_deg = std::numeric_limits<double>::quiet_NaN();
  double track_span_deg = 0;  // the largest angle between two used SPA directions
  double duration_s = 0;      // first to last used sighting
  std::vector<SunSightingResult> sightings;  // one per input, in order
  int used = 0;
  double rms_deg = std::numeric_limits<double>::quiet_NaN();
  double chi2_per_dof = std::numeric_limits<double>::quiet_NaN();
  bool ok() const { return status == RegistrationStatus::kOk; }
};

SkyOrientationResult estimate_sky_orientation(const std::vector<SunSighting>& sightings,
                                              const SkyOrientationOptions& options);
// Options from the site file (origin, gravity prior, heading_only, heading guess).
SkyOrientationOptions sky_orientation_options(const SiteFile& site);

// Azimuth (deg, [0, 360), from north clockwise) of R_enu_cam * axis_cam projected on the
// horizontal plane; NaN where that axis is vertical.
double heading_of(const Eigen::Matrix3d& R_enu_cam, const Eigen::Vector3d& axis_cam = {0, -1, 0});

// ---------------------------------------------------------------------------------------------
// HMD camera pose from surveyed AprilTag corners.

struct TagObservation {
  int tag_id = -1;
  std::array<Eigen::Vector2d, 4> corners_px;  // project convention: (0,0) = centre of pixel 0
};

struct SurveyedCorner {
  int tag_id = -1;
  int corner = -1;  // 0..3
  Eigen::Vector3d p_enu_m = Eigen::Vector3d::Zero();
};

struct HmdPoseOptions {
  double corner_sigma_px = 0.3;  // 1-sigma of a detected corner
  RobustLossOptions loss;
  double outlier_threshold_sigma = 5;  // on the whitened residual's norm (2-D: P = 3.7e-6 per good item)
  int min_points = 4;
  double min_spread_m = 0.01;           // RMS distance of the corners from their best-fit line
  double max_position_sigma_m = 0.05;   // above: kPoorlyConstrained (e.g. one tag far away)
  double max_rotation_sigma_deg = 0.5;
  int max_iterations = 50;
  void validate() const;  // throws InvalidArgument
};

struct CornerResult {
  int tag_id = -1;
  int corner = -1;
  ItemStatus status = ItemStatus::kUsed;
  Eigen::Vector2d observed_px = Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector2d residual_px = Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());  // predicted - observed
};

struct HmdPoseResult {
  RegistrationStatus status = RegistrationStatus::kTooFewInputs;
  std::string message;
  Eigen::Isometry3d T_enu_hmd = Eigen::Isometry3d::Identity();  // camera frame -> ENU
  Eigen::Isometry3d T_enu_hmd_seed = Eigen::Isometry3d::Identity();  // the closed-form seed
  // Covariance of [w (rad, about E N U), camera centre in ENU (m)]; R_enu_hmd = Exp(w) R_estimate.
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d rotation_sigma_deg = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d position_sigma_m = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  std::vector<CornerResult> corners;  // 4 per observation, in order
  int used = 0;
  double rms_px = std::numeric_limits<double>::quiet_NaN();
  bool ok() const { return status == RegistrationStatus::kOk; }
};

// seed: a pose to start from (e.g. the previous frame's); without it, a closed-form seed from
// the unit vectors (homography DLT for coplanar corners, 3x4 DLT otherwise, then orthogonal
// iteration) is used.
HmdPoseResult estimate_hmd_pose(const CameraModel& model, const std::vector<TagObservation>& tags,
                                const std::vector<SurveyedCorner>& survey, const HmdPoseOptions& options = {},
                                const std::optional<Eigen::Isometry3d>& seed = std::nullopt);
// The site file's tag corners.
std::vector<SurveyedCorner> surveyed_corners(const SiteFile& site);

// The closed-form PnP on unit vectors alone (no pixels): T_cam_world from bearings_cam[i]
// towards points_world[i]. Needs >= 4 points not all on a line; any field of view (bearings
// may point behind the image plane). Throws InvalidArgument for sizes or degenerate input.
Eigen::Isometry3d pnp_from_bearings(const std::vector<Eigen::Vector3d>& bearings_cam,
                                    const std::vector<Eigen::Vector3d>& points_world);

}  // namespace skyshade::calib
