#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numbers>

#include "args.hpp"
#include "commands.hpp"
#include "skyshade/luminance/dome.hpp"
#include "svg.hpp"

namespace skyshade::cli {
namespace {

constexpr double kDeg = 180.0 / std::numbers::pi;

double azimuth_deg(const Eigen::Vector3d& d) {
  if (std::hypot(d.x(), d.y()) < 1e-12) return 0;
  const double a = std::atan2(d.x(), d.y()) * kDeg;
  return a < 0 ? a + 360 : a;
}
double elevation_deg(const Eigen::Vector3d& d) { return std::asin(std::clamp(d.z(), -1.0, 1.0)) * kDeg; }

// Points along the great-circle arc a -> b, for drawing cell edges.
std::vector<Eigen::Vector3d> arc(const Eigen::Vector3d& a, const Eigen::Vector3d& b, int steps) {
  std::vector<Eigen::Vector3d> out;
  for (int s = 0; s < steps; ++s) out.push_back((a + (b - a) * (double(s) / steps)).normalized());
  return out;
}

void write_dome_svg(const luminance::Dome& dome, const std::string& path) {
  const double size = 640, centre = size / 2, radius = size / 2 - 30;
  Svg svg(size, size);
  auto map = [&](const Eigen::Vector3d& d) {
    // Azimuthal equidistant, seen from above: north up, east right.
    const double r = (90 - elevation_deg(d)) / 90 * radius, a = azimuth_deg(d) / kDeg;
    return std::make_pair(centre + r * std::sin(a), centre - r * std::cos(a));
  };
  double max_sr = 0, min_sr = 1e9;
  for (const auto& c : dome.cells()) max_sr = std::max(max_sr, c.solid_angle_sr), min_sr = std::min(min_sr, c.solid_angle_sr);
  for (const auto& c : dome.cells()) {
    std::vector<std::pair<double, double>> pts;
    for (std::size_t k = 0; k < c.polygon.size(); ++k)
      for (const auto& p : arc(c.polygon[k], c.polygon[(k + 1) % c.polygon.size()], 8)) pts.push_back(map(p));
    const double t = max_sr > min_sr ? (c.solid_angle_sr - min_sr) / (max_sr - min_sr) : 0.5;
    char style[128];
    std::snprintf(style, sizeof style, "fill:rgb(%d,%d,255);stroke:#333;stroke-width:0.5",
                  static_cast<int>(230 - 120 * t), static_cast<int>(240 - 100 * t));
    svg.polygon(pts, style);
    const auto [x, y] = map(c.dir_enu);
    svg.circle(x, y, 1.5, "fill:black");
  }
  svg.text(centre - 5, 20, "N");
  svg.text(size - 22, centre + 4, "E");
  char title[160];
  std::snprintf(title, sizeof title, "%s: %zu cells, solid angle %.2e..%.2e sr (darker = larger)",
                dome.spec().c_str(), dome.size(), min_sr, max_sr);
  svg.text(10, size - 10, title, "font-size:12px");
  svg.save(path);
}

}  // namespace

int run_dome(const Argv& argv) {
  const Args args(argv, {"svg"}, {"json", "polygons"});
  const luminance::Dome dome = luminance::Dome::from_spec(args.positional(0, "dome spec geodesic:F"));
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
    j["frequency"] = dome.frequency();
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
      if (args.flag("polygons")) {
        nlohmann::ordered_json poly = nlohmann::ordered_json::array();
        for (const auto& v : c.polygon) poly.push_back({v.x(), v.y(), v.z()});
        cj["polygon_enu"] = poly;
      }
      cells.push_back(cj);
    }
    j["cells"] = cells;
    std::cout << j.dump() << "\n";
    return 0;
  }
  std::printf("dome              %s\ncells             %zu\n", dome.spec().c_str(), dome.size());
  std::printf("solid angle       total %.15f sr (2 pi = %.15f)\n", total, 2 * std::numbers::pi);
  std::printf("per cell          min %.6e  max %.6e  ratio %.3f sr\n", min_sr, max_sr, max_sr / min_sr);
  std::printf("cell radius       max %.3f deg\n", max_radius * kDeg);
  return 0;
}

}  // namespace skyshade::cli
