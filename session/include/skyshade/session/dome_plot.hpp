#pragma once
// Polar plots of the dome (azimuthal equidistant, seen from above: north up, east right),
// optionally coloured by a value per cell (log scale) and with a marked direction (the sun).
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/dome.hpp"

namespace skyshade::session {

struct DomePlot {
  std::string title;
  const std::vector<double>* values = nullptr;  // per cell; null = shade by solid angle
  std::string value_unit;
  std::optional<Eigen::Vector3d> marker_enu;    // drawn as a sun symbol
  std::vector<Eigen::Vector3d> track_enu;       // drawn as a line with dots (the sun's track)
};

// Azimuth (deg from north, clockwise, [0, 360)) and elevation (deg) of an ENU direction.
double azimuth_deg(const Eigen::Vector3d& dir_enu);
double elevation_deg(const Eigen::Vector3d& dir_enu);

// Throws IoError.
void write_dome_svg(const luminance::Dome& dome, const std::string& path, const DomePlot& plot = {});

}  // namespace skyshade::session
