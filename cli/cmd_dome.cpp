#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numbers>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/luminance/dome.hpp"
#include "dome_plot.hpp"

namespace skyshade::cli {
namespace {

constexpr double kDeg = 180.0 / std::numbers::pi;

}  // namespace

int run_dome(const Argv& argv) {
  const Args args(argv, {"svg"}, {"json", "polygons"});
  args.allow_positionals(1);
  const luminance::Dome dome = luminance::Dome::from_spec(args.positional(0, "dome spec (geodesic:F, tregenza, reinhart:MF)"));
  if (auto svg = args.value("svg")) write_dome_svg(dome, *svg);
  double total = 0, min_sr = 1e9, max_sr = 0, max_radius = 0;
  for (const auto& c : dome.cells()) {
    total += c.solid_angle_sr;
    min_sr = std::min(min_sr, c.solid_angle_sr);
    max_sr = std::max(max_sr, c.solid_angle_sr);
    max_radius = std::max(max_radius, c.radius_rad);
  }
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["spec"] = dome.spec();
    if (dome.kind() == luminance::DomeKind::kGeodesic) {
      j["frequency"] = dome.frequency();
    } else {
      j["reinhart_mf"] = dome.frequency();
      j["radiance_rows"] = dome.size() + 1;  // with Radiance's ground patch (row 0)
    }
    j["n_cells"] = dome.size();
    j["solid_angle_total_sr"] = total;
    j["max_cell_radius_deg"] = max_radius * kDeg;
    nlohmann::ordered_json cells = nlohmann::ordered_json::array();
    for (std::size_t i = 0; i < dome.size(); ++i) {
      const auto& c = dome.cell(i);
      nlohmann::ordered_json cj;
      cj["index"] = i;
      cj["dir_enu"] = {c.dir_enu.x(), c.dir_enu.y(), c.dir_enu.z()};
      cj["solid_angle_sr"] = c.solid_angle_sr;
      cj["azimuth_deg"] = azimuth_deg(c.dir_enu);
      cj["elevation_deg"] = elevation_deg(c.dir_enu);
      if (c.band) {  // Radiance's bin i + 1 (bin 0 is its ground)
        cj["radiance_bin"] = i + 1;
        cj["elevation_range_deg"] = {c.band->elevation_lo_rad * kDeg, c.band->elevation_hi_rad * kDeg};
        cj["azimuth_range_deg"] = {c.band->azimuth_lo_rad * kDeg, c.band->azimuth_hi_rad * kDeg};
      }
      if (args.flag("polygons")) {
        nlohmann::ordered_json poly = nlohmann::ordered_json::array();
        for (const auto& v : c.polygon) poly.push_back({v.x(), v.y(), v.z()});
        cj["polygon_enu"] = poly;
      }
      cells.push_back(cj);
    }
    j["cells"] = cells;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("dome              %s\ncells             %zu\n", dome.spec().c_str(), dome.size());
  std::printf("solid angle       total %.15f sr (2 pi = %.15f)\n", total, 2 * std::numbers::pi);
  std::printf("per cell          min %.6e  max %.6e  ratio %.3f sr\n", min_sr, max_sr, max_sr / min_sr);
  std::printf("cell radius       max %.3f deg\n", max_radius * kDeg);
  return 0;
}

}  // namespace skyshade::cli
