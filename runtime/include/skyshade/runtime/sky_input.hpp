#pragma once
// The whole sky JSON (docs/LUMINANCE.md "Output") as the renderer needs it: what recombination
// reads (SkyFrame, parsed by runtime::parse_sky) plus the cell directions and SH9 that shading
// needs. One parser for relight and render.
#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/runtime/recombine.hpp"

namespace skyshade::runtime {

struct SkyInput {
  SkyFrame frame;                               // dome, S_rgb, sun (recombination's view)
  std::vector<Eigen::Vector3d> cell_dir_enu;    // per cell, unit; from "cells" or the dome spec
  std::vector<double> cell_solid_angle_sr;
  // Real SH (l <= 2, luminance's order and constants) of the sky radiance without the sun, RGB.
  // From "sh9" when present; otherwise projected from the cells as point lights (sh9_from_json
  // false says so).
  std::array<Eigen::Vector3d, 9> sh9 = [] {
    std::array<Eigen::Vector3d, 9> a;
    for (auto& v : a) v.setZero();
    return a;
  }();
  bool sh9_from_json = false;
  bool sun_clipped = false;                     // informational ("sun.clipped")
};

// ParseError (bad JSON, wrong shapes, "cells" and "S_rgb" of different lengths, sh9 not 9 x 3),
// InvalidArgument (what SkyFrame::validate refuses, non-finite sh9, non-unit cell directions).
SkyInput parse_sky_input(const std::string& json_text, const std::string& name);
SkyInput read_sky_input(const std::string& path);  // + IoError

}  // namespace skyshade::runtime
