#include "skyshade/session/dome_plot.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include "skyshade/error.hpp"
#include "skyshade/session/svg.hpp"

namespace skyshade::session {
namespace {

constexpr double kDeg = 180.0 / std::numbers::pi;

// Points along the great-circle arc a -> b.
std::vector<Eigen::Vector3d> arc(const Eigen::Vector3d& a, const Eigen::Vector3d& b, int steps) {
  std::vector<Eigen::Vector3d> out;
  for (int s = 0; s < steps; ++s) out.push_back((a + (b - a) * (double(s) / steps)).normalized());
  return out;
}

// The outline to draw: a Radiance patch's parallels every <= 1 deg of azimuth (its polygon
// cuts them much finer, for exactness, not for the eye); a geodesic cell's great-circle arcs.
std::vector<Eigen::Vector3d> outline(const luminance::DomeCell& c) {
  std::vector<Eigen::Vector3d> out;
  if (c.band) {
    const luminance::DomeBand& b = *c.band;
    const int m = std::max(1, static_cast<int>(std::ceil((b.azimuth_hi_rad - b.azimuth_lo_rad) * kDeg)));
    auto at = [](double a, double e) { return Eigen::Vector3d(std::sin(a) * std::cos(e), std::cos(a) * std::cos(e), std::sin(e)); };
    for (int k = 0; k <= m; ++k) out.push_back(at(b.azimuth_lo_rad + (b.azimuth_hi_rad - b.azimuth_lo_rad) * k / m, b.elevation_lo_rad));
    if (b.elevation_hi_rad < std::numbers::pi / 2)
      for (int k = 0; k <= m; ++k) out.push_back(at(b.azimuth_hi_rad - (b.azimuth_hi_rad - b.azimuth_lo_rad) * k / m, b.elevation_hi_rad));
    return out;
  }
  for (std::size_t k = 0; k < c.polygon.size(); ++k)
    for (const auto& p : arc(c.polygon[k], c.polygon[(k + 1) % c.polygon.size()], 8)) out.push_back(p);
  return out;
}

}  // namespace

double azimuth_deg(const Eigen::Vector3d& d) {
  if (std::hypot(d.x(), d.y()) < 1e-12) return 0;
  const double a = std::atan2(d.x(), d.y()) * kDeg;
  return a < 0 ? a + 360 : a;
}
double elevation_deg(const Eigen::Vector3d& d) { return std::asin(std::clamp(d.z(), -1.0, 1.0)) * kDeg; }

void write_dome_svg(const luminance::Dome& dome, const std::string& path, const DomePlot& plot) {
  const double size = 640, centre = size / 2, radius = size / 2 - 30;
  Svg svg(size, size + 24);
  auto map = [&](const Eigen::Vector3d& d) {
    const double r = (90 - elevation_deg(d)) / 90 * radius, a = azimuth_deg(d) / kDeg;
    return std::make_pair(centre + r * std::sin(a), centre - r * std::cos(a));
  };
  if (plot.values && plot.values->size() != dome.size())
    throw InvalidArgument("dome plot '" + path + "': " + std::to_string(plot.values->size()) + " values for the " +
                          std::to_string(dome.size()) + " cells of " + dome.spec());
  std::vector<double> v(dome.size());
  for (std::size_t i = 0; i < dome.size(); ++i)
    v[i] = plot.values ? (*plot.values)[i] : dome.cell(i).solid_angle_sr;
  double lo = 1e300, hi = -1e300;
  for (double x : v)
    if (x > 0) lo = std::min(lo, x), hi = std::max(hi, x);
  const bool log_scale = plot.values && lo < hi && hi / lo > 10;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const auto& c = dome.cell(i);
    std::vector<std::pair<double, double>> pts;
    for (const auto& p : outline(c)) pts.push_back(map(p));
    double t = 0.5;
    if (v[i] > 0 && hi > lo) t = log_scale ? std::log(v[i] / lo) / std::log(hi / lo) : (v[i] - lo) / (hi - lo);
    char style[128];
    if (plot.values) {  // dark blue -> white (brighter = more light)
      std::snprintf(style, sizeof style, "fill:rgb(%d,%d,%d);stroke:#555;stroke-width:0.4",
                    static_cast<int>(20 + 235 * t), static_cast<int>(30 + 225 * t), static_cast<int>(90 + 165 * t));
    } else {
      std::snprintf(style, sizeof style, "fill:rgb(%d,%d,255);stroke:#333;stroke-width:0.5",
                    static_cast<int>(230 - 120 * t), static_cast<int>(240 - 100 * t));
    }
    svg.polygon(pts, style);
    const auto [x, y] = map(c.dir_enu);
    svg.circle(x, y, 1.2, plot.values ? "fill:#999" : "fill:black");
  }
  if (!plot.track_enu.empty()) {
    std::vector<std::pair<double, double>> line;
    for (const Eigen::Vector3d& d : plot.track_enu)
      if (d.z() >= 0) line.push_back(map(d));
    svg.polyline(line, "fill:none;stroke:#c06000;stroke-width:1.5");
    for (const auto& [x, y] : line) svg.circle(x, y, 2.2, "fill:#c06000");
  }
  if (plot.marker_enu && plot.marker_enu->z() >= 0) {
    const auto [x, y] = map(*plot.marker_enu);
    svg.circle(x, y, 7, "fill:#ffcc00;stroke:#c06000;stroke-width:2");
  }
  svg.text(centre - 5, 20, "N");
  svg.text(size - 22, centre + 4, "E");
  char caption[256];
  if (plot.values) {
    std::snprintf(caption, sizeof caption, "%s  (%s %.3g..%.3g %s)", plot.title.c_str(), log_scale ? "log" : "linear",
                  lo, hi, plot.value_unit.c_str());
  } else {
    std::snprintf(caption, sizeof caption, "%s: %zu cells, solid angle %.2e..%.2e sr (darker = larger)",
                  dome.spec().c_str(), dome.size(), lo, hi);
  }
  svg.text(10, size + 14, caption, "font-size:12px");
  svg.save(path);
}

}  // namespace skyshade::session
