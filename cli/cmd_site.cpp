#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/site_frame.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {

int run_site(const Argv& argv) {
  const Args args(argv, {"origin"}, {"json", "orthometric"});
  args.allow_positionals(1);
  const std::string action = args.positional(0, "action (to-enu, to-geodetic)");
  if (action != "to-enu" && action != "to-geodetic")
    throw UsageError("unknown site action '" + action + "' (to-enu, to-geodetic)");
  const std::vector<double> o = parse_number_list(args.required("origin"), "--origin");
  if (o.size() != 3) throw UsageError("--origin needs LAT,LON,H (3 numbers), got " + std::to_string(o.size()));
  calib::SiteFrameOptions options;
  if (args.flag("orthometric")) options.datum = calib::HeightDatum::kOrthometric;
  const calib::SiteFrame frame({o[0], o[1], o[2]}, options);

  nlohmann::ordered_json points = nlohmann::ordered_json::array();
  std::string line;
  long line_number = 0;
  while (std::getline(std::cin, line)) {
    ++line_number;
    const auto first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream in(line);
    double a, b, c;
    std::string extra;
    if (!(in >> a >> b >> c) || (in >> extra))
      throw InvalidArgument("stdin line " + std::to_string(line_number) + ": expected 3 numbers: '" + line + "'");
    if (action == "to-enu") {
      const Eigen::Vector3d e = frame.enu_from_geodetic({a, b, c});
      if (args.flag("json")) points.push_back({e.x(), e.y(), e.z()});
      else std::printf("%.6f %.6f %.6f\n", e.x(), e.y(), e.z());
    } else {
      const calib::Geodetic g = frame.geodetic_from_enu({a, b, c});
      if (args.flag("json")) points.push_back({g.latitude_deg, g.longitude_deg, g.height_m});
      else std::printf("%.10f %.10f %.6f\n", g.latitude_deg, g.longitude_deg, g.height_m);
    }
  }
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["origin"] = o;
    j["height_datum"] = args.flag("orthometric") ? "orthometric" : "ellipsoidal";
    j[action == "to-enu" ? "enu_m" : "geodetic"] = points;
    std::cout << json_text(j) << "\n";
  }
  return 0;
}

}  // namespace skyshade::cli
