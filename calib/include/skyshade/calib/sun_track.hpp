#pragma once
// The sun track file: the sky camera's sightings of the sun, input to the heading from the
// sun's track (registration.hpp, estimate_sky_orientation). A header, then one row per sky frame:
//   wall_time_iso8601,x_cam,y_cam,z_cam,sigma_deg   (unit vectors towards the sun centroid), or
//   wall_time_iso8601,u_px,v_px,sigma_px            (sun centroids, unprojected through the sky
//                                                    camera's model; sigma_px -> angle locally)
// '#' starts a comment line. "nan" marks a frame without a sun (kept, flagged not_finite by the
// fit); a zero direction, a sigma <= 0 or any malformed number is refused with its line.
#include <string>
#include <string_view>
#include <vector>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/registration.hpp"

namespace skyshade::calib {

// `sky_model` is needed for pixel rows (else InvalidArgument). ParseError names source:line.
std::vector<SunSighting> parse_sun_track(std::string_view text, const std::string& source,
                                         const CameraModel* sky_model = nullptr);
// The file at `path` (a regular file of at most 256 MB) through parse_sun_track.
std::vector<SunSighting> read_sun_track(const std::string& path, const CameraModel* sky_model = nullptr);

}  // namespace skyshade::calib
