#pragma once
// Argument parsing and output writing more than one subcommand needs.
#include <filesystem>
#include <string>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "skyshade/runtime/recombine.hpp"
#include "skyshade/session/recorded_frames.hpp"

namespace skyshade::cli {

// A rotation given as 9 numbers, row-major (e.g. --R-enu-cam). Throws UsageError naming option.
Eigen::Matrix3d parse_rotation(const std::string& text, const std::string& option = "--R-enu-cam");

// JSON text for output. File names are bytes, not necessarily UTF-8: invalid sequences become
// U+FFFD instead of nlohmann's type_error 316 (an uncaught exception, exit 70).
template <typename Json>
std::string json_text(const Json& j, int indent = -1) {
  return j.dump(indent, ' ', false, nlohmann::json::error_handler_t::replace);
}

// Throws UsageError when `out` (the value of `option`) is the input directory `input` or lies
// inside it (after resolving symlinks and '..'): outputs must never land in an input.
void refuse_out_inside_input(const std::filesystem::path& out, const std::filesystem::path& input,
                             const std::string& option = "--out");

// A plane's alpha as a float RGB EXR (the session library's writer).
using session::write_alpha_exr;

}  // namespace skyshade::cli
