#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

using calib::CameraModel;
using calib::PointStatus;

// Reads lines of `width` numbers from stdin; blank and '#' lines are skipped.
std::vector<double> read_rows(std::istream& in, int width) {
  std::vector<double> values;
  std::string line;
  long line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    const auto first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream fields(line);
    std::string token;
    int count = 0;
    while (fields >> token) {
      if (count == width) {
        throw InvalidArgument("stdin line " + std::to_string(line_number) + ": more than " +
                              std::to_string(width) + " numbers: '" + line + "'");
      }
      char* end = nullptr;
      const double v = std::strtod(token.c_str(), &end);
      if (end != token.c_str() + token.size())
        throw InvalidArgument("stdin line " + std::to_string(line_number) + ": not a number: '" +
                              token + "'");
      values.push_back(v);  // NaN/inf allowed: they come back flagged not_finite
      ++count;
    }
    if (count != width) {
      throw InvalidArgument("stdin line " + std::to_string(line_number) + ": expected " +
                            std::to_string(width) + " numbers, got " + std::to_string(count) +
                            ": '" + line + "'");
    }
  }
  return values;
}

void print_rows(const std::vector<double>& values, int width, const std::vector<PointStatus>& status,
                bool with_status) {
  std::string out;
  char buffer[64];
  for (std::size_t i = 0; i < status.size(); ++i) {
    for (int k = 0; k < width; ++k) {
      std::snprintf(buffer, sizeof buffer, k ? " %.17g" : "%.17g", values[width * i + k]);
      out += buffer;
    }
    if (with_status) out += " ", out += calib::to_string(status[i]);
    out += '\n';
    if (out.size() > (1 << 16)) std::fputs(out.c_str(), stdout), out.clear();
  }
  std::fputs(out.c_str(), stdout);
}

}  // namespace

int run_model(const Argv& argv) {
  const Args args(argv, {}, {"json", "status"});
  const std::string action = args.positional(0, "action (info, project, unproject, copy)");
  const std::string path = args.positional(1, "camera model FILE");
  // project and unproject read their points from stdin: points given as arguments would be ignored.
  const std::size_t positionals = action == "copy" ? 3 : 2;
  if (args.positionals().size() > positionals)
    throw UsageError("model " + action + ": unexpected argument '" + args.positionals()[positionals] + "'" +
                     (action == "project" || action == "unproject" ? " (the points come on stdin, one per line)" : ""));
  const CameraModel model = CameraModel::load(path);
  if (action == "info") {
    nlohmann::ordered_json j;
    j["file"] = path;
    j["lensmodel"] = model.lensmodel_name();
    j["imagersize"] = {model.width_px(), model.height_px()};
    j["intrinsics_count"] = model.intrinsics().size();
    std::vector<double> core(model.intrinsics().begin(),
                             model.intrinsics().begin() + std::min<std::size_t>(4, model.intrinsics().size()));
    j["fxycxy"] = core;
    j["rt_cam_ref"] = model.rt_cam_ref();
    j["rays_behind_camera"] = model.supports_rays_behind();
    if (args.flag("json")) {
      std::cout << json_text(j) << "\n";
    } else {
      std::printf("file              %s\nlens model        %s\nimager size       %d x %d px\n"
                  "intrinsics        %zu\nfx fy cx cy       %.6f %.6f %.6f %.6f\n"
                  "rays behind       %s\n",
                  path.c_str(), model.lensmodel_name().c_str(), model.width_px(), model.height_px(),
                  model.intrinsics().size(), core[0], core[1], core[2], core[3],
                  model.supports_rays_behind() ? "yes (stereographic family)" : "no (z must be > 0)");
    }
    return 0;
  }
  if (action == "project" || action == "unproject") {
    const bool forward = action == "project";
    const int in_width = forward ? 3 : 2, out_width = forward ? 2 : 3;
    const std::vector<double> in = read_rows(std::cin, in_width);
    const std::size_t n = in.size() / in_width;
    std::vector<double> out(n * out_width);
    std::vector<PointStatus> status(n);
    if (forward) model.project(in.data(), n, out.data(), status.data());
    else model.unproject(in.data(), n, out.data(), status.data());
    print_rows(out, out_width, status, args.flag("status"));
    return 0;
  }
  if (action == "copy") {
    // Rewrites a model at full precision; drops optimization_inputs (huge, Python-only).
    model.save(args.positional(2, "output FILE"));
    return 0;
  }
  throw UsageError("unknown model action '" + action + "' (info, project, unproject, copy)");
}

}  // namespace skyshade::cli
