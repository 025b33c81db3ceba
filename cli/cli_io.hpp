#pragma once
// Argument parsing and output writing more than one subcommand needs.
#include <string>

#include <Eigen/Core>

#include "skyshade/runtime/recombine.hpp"

namespace skyshade::cli {

// A rotation given as 9 numbers, row-major (e.g. --R-enu-cam). Throws UsageError naming option.
Eigen::Matrix3d parse_rotation(const std::string& text, const std::string& option = "--R-enu-cam");

// A plane's alpha as a float RGB EXR (rows along v). Throws IoError naming the path.
void write_alpha_exr(const std::string& path, const runtime::PlaneImage& image);

}  // namespace skyshade::cli
