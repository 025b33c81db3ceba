#pragma once
// The site file (JSON, docs/REGISTRATION.md): the WGS84 origin of the site's ENU frame, the
// surveyed control points and what they mark (an AprilTag corner or a point of the virtual
// model), the camera model files, the sky camera's mounting and the virtual model's placement.
//
// Heights are ellipsoidal (WGS84). "height_datum": "orthometric" is accepted only where a
// GeographicLib geoid dataset is installed (Debian ships none: IoError saying so).
#include <array>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "skyshade/calib/site_frame.hpp"

namespace skyshade::calib {

// What a surveyed control point marks.
enum class ControlMark {
  kTagCorner,    // corner `corner` (0..3, in the order detect_tags reports) of AprilTag `tag_id`
  kModelAnchor,  // the point `p_model_m` of the virtual model (model coordinates, metres)
};

struct ControlPoint {
  std::string name;  // unique within the file
  ControlMark mark = ControlMark::kModelAnchor;
  int tag_id = -1;   // kTagCorner
  int corner = -1;   // kTagCorner: 0..3
  Eigen::Vector3d p_model_m = Eigen::Vector3d::Zero();  // kModelAnchor
  // The surveyed position in the site's ENU frame (GNSS points converted through SiteFrame).
  Eigen::Vector3d p_enu_m = Eigen::Vector3d::Zero();
  // 1-sigma uncertainty of p_enu_m along E, N, U (GNSS: horizontal, horizontal, vertical).
  Eigen::Vector3d sigma_enu_m = Eigen::Vector3d::Constant(0.01);
  bool from_gnss = false;                 // surveyed as WGS84 (else total-station ENU)
  Geodetic geodetic;                      // as given, where from_gnss
};

// An optional level / IMU gravity prior for the sky camera.
struct GravityPrior {
  Eigen::Vector3d up_cam{0, 0, 1};  // ENU up (opposite gravity) in the camera frame, unit
  double sigma_deg = 0.1;           // 1-sigma angle of up_cam
};

struct SkyCameraMounting {
  std::optional<GravityPrior> gravity_prior;
  // Solve only the rotation about ENU up (tilt from the prior). Needs gravity_prior.
  bool heading_only = false;
  // Initial heading guess (registration.hpp: azimuth of the camera's heading axis), degrees.
  std::optional<double> heading_guess_deg;
};

struct ModelPlacement {
  bool from_control_points = true;   // else T_enu_model as given
  bool estimate_scale = false;       // with from_control_points
  Eigen::Isometry3d T_enu_model = Eigen::Isometry3d::Identity();
};

struct SiteFile {
  std::string source_path;  // the file it was read from ("" when parsed from a string)
  std::string name;
  Geodetic origin;
  HeightDatum datum = HeightDatum::kEllipsoidal;
  std::vector<ControlPoint> control_points;
  // Camera model paths, resolved against the site file's folder ("" where not given).
  std::string sky_camera_model;
  std::string hmd_camera_model;
  SkyCameraMounting sky_camera;
  ModelPlacement model_placement;

  // Control points of one kind.
  std::vector<const ControlPoint*> points(ControlMark mark) const;
  // The surveyed corner (tag_id, corner), or nullptr.
  const ControlPoint* tag_corner(int tag_id, int corner) const;
};

// Reads and validates a site file. Throws IoError (cannot read, or orthometric heights without
// a geoid), ParseError (not JSON, wrong types, unknown keys) or InvalidArgument (values out of
// range, duplicate names or tag corners); each message names the file and the field, e.g.
// "site.json: control_points[2].enu_m: expected 3 numbers".
SiteFile load_site_file(const std::string& path);
// The same from text; base_dir resolves relative camera model paths ("" = as given).
SiteFile parse_site_file(std::string_view json_text, const std::string& source_name = "<string>",
                         const std::string& base_dir = "");

}  // namespace skyshade::calib
