#pragma once
// The sun's track from a recording's sky brackets (for `skyshade register`'s sky camera
// heading): each complete bracket measured with the camera frame standing in for ENU
// (R = identity), so that the sun's measured direction is its direction in the camera frame.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun_track.hpp"

namespace skyshade::session {

// What one bracket gave (for the registration's report).
struct SunTrackBracket {
  std::uint64_t bracket_id = 0;
  std::int64_t wall_ns = 0;
  bool sun = false;
  std::optional<Eigen::Vector2d> centroid_px;  // with the sun
  std::optional<Eigen::Vector3d> dir_cam;      // with the sun
  std::string note;                            // why the bracket could not be measured
};

struct SunTrack {
  std::vector<calib::SunSighting> sightings;  // one per bracket; NaN dir_cam where no disc showed
  std::vector<SunTrackBracket> brackets;
};

// The recording's role=sky camera (else cam0); its wall time per bracket is its first frame's.
// InvalidArgument when the recording holds no sky brackets; IoError / ParseError for the files.
SunTrack sun_track_from_recording(const std::string& dir, const calib::CameraModel& sky_model,
                                  const std::string& radiometry_path, double sigma_deg);

}  // namespace skyshade::session
