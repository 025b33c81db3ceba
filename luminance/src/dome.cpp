#include "skyshade/luminance/dome.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <map>
#include <numbers>
#include <tuple>

#include "skyshade/error.hpp"

namespace skyshade::luminance {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

constexpr double kPi = std::numbers::pi;
constexpr double kCandidateMargin_rad = 1.0 * kPi / 180;

std::vector<Vector3d> icosahedron_vertices(std::vector<std::array<int, 3>>* faces) {
  std::vector<Vector3d> v;
  const double z = 1.0 / std::sqrt(5.0), r = 2.0 / std::sqrt(5.0);
  v.emplace_back(0, 0, 1);  // 0: zenith
  for (int k = 0; k < 5; ++k) {  // 1..5: upper ring, azimuths 0, 72, ... from north (+y)
    const double a = 2 * kPi * k / 5;
    v.emplace_back(r * std::sin(a), r * std::cos(a), z);
  }
  for (int k = 0; k < 5; ++k) {  // 6..10: lower ring, azimuths 36, 108, ...
    const double a = 2 * kPi * (k + 0.5) / 5;
    v.emplace_back(r * std::sin(a), r * std::cos(a), -z);
  }
  v.emplace_back(0, 0, -1);  // 11: nadir
  for (int k = 0; k < 5; ++k) {
    const int u0 = 1 + k, u1 = 1 + (k + 1) % 5, l0 = 6 + k, l1 = 6 + (k + 1) % 5;
    faces->push_back({0, u0, u1});
    faces->push_back({u0, l0, u1});
    faces->push_back({u1, l0, l1});
    faces->push_back({11, l1, l0});
  }
  return v;
}

// All vertices of the frequency-F subdivision, deduplicated, normalised.
std::vector<Vector3d> geodesic_vertices(int frequency) {
  std::vector<std::array<int, 3>> faces;
  const std::vector<Vector3d> base = icosahedron_vertices(&faces);
  std::map<std::tuple<long long, long long, long long>, Vector3d> unique;
  for (const auto& f : faces) {
    for (int i = 0; i <= frequency; ++i) {
      for (int j = 0; j <= frequency - i; ++j) {
        const int k = frequency - i - j;
        const Vector3d p = ((i * base[f[0]] + j * base[f[1]] + k * base[f[2]]) / frequency).normalized();
        const auto key = std::make_tuple(std::llround(p.x() * 1e9), std::llround(p.y() * 1e9),
                                         std::llround(p.z() * 1e9));
        unique.emplace(key, p);
      }
    }
  }
  std::vector<Vector3d> out;
  out.reserve(unique.size());
  for (const auto& [key, p] : unique) out.push_back(p);
  return out;
}

double azimuth_rad(const Vector3d& d) {
  if (std::hypot(d.x(), d.y()) < 1e-12) return 0;
  double a = std::atan2(d.x(), d.y());
  return a < 0 ? a + 2 * kPi : a;
}

// Keeps the part of a convex polygon where n . x + c >= 0 (Sutherland-Hodgman).
std::vector<Vector2d> clip(const std::vector<Vector2d>& poly, const Vector2d& n, double c) {
  std::vector<Vector2d> out;
  out.reserve(poly.size() + 1);
  for (std::size_t i = 0; i < poly.size(); ++i) {
    const Vector2d& a = poly[i];
    const Vector2d& b = poly[(i + 1) % poly.size()];
    const double da = n.dot(a) + c, db = n.dot(b) + c;
    if (da >= 0) out.push_back(a);
    if ((da >= 0) != (db >= 0)) out.push_back(a + (b - a) * (da / (da - db)));
  }
  // Drop near-duplicates that clipping through an existing vertex leaves behind.
  std::vector<Vector2d> cleaned;
  for (const auto& p : out)
    if (cleaned.empty() || (p - cleaned.back()).norm() > 1e-13) cleaned.push_back(p);
  while (cleaned.size() > 1 && (cleaned.front() - cleaned.back()).norm() <= 1e-13) cleaned.pop_back();
  return cleaned;
}

// Solid angle of a convex spherical polygon (unit vertices) as a fan from an interior point.
double solid_angle(const Vector3d& centre, const std::vector<Vector3d>& polygon) {
  double sum = 0;
  for (std::size_t i = 0; i < polygon.size(); ++i) {
    const Vector3d& a = polygon[i];
    const Vector3d& b = polygon[(i + 1) % polygon.size()];
    // Van Oosterom & Strackee (1983).
    const double numerator = centre.dot(a.cross(b));
    const double denominator = 1 + centre.dot(a) + a.dot(b) + b.dot(centre);
    sum += 2 * std::atan2(numerator, denominator);
  }
  return sum;
}

// The Voronoi cell of lights[i] among lights, clipped at z >= 0, in the gnomonic chart at the
// light. Neighbours are tried nearest first and only while they can still cut the cell.
DomeCell voronoi_cell(const std::vector<Vector3d>& lights, std::size_t i) {
  const Vector3d& p = lights[i];
  // Tangent basis with e1 x e2 = p, so counter-clockwise in the chart is counter-clockwise seen
  // from outside the sphere.
  Vector3d e1 = (std::abs(p.z()) < 0.9 ? Vector3d::UnitZ() : Vector3d::UnitX()).cross(p).normalized();
  Vector3d e2 = p.cross(e1);
  auto lift = [&](const Vector2d& t) { return (p + t.x() * e1 + t.y() * e2).normalized(); };

  std::vector<std::pair<double, std::size_t>> by_distance;
  by_distance.reserve(lights.size());
  for (std::size_t j = 0; j < lights.size(); ++j)
    if (j != i) by_distance.emplace_back(-p.dot(lights[j]), j);

  const double big = 1e3;  // 89.94 deg: every cell lies well inside its light's hemisphere
  auto radius_of = [&](const std::vector<Vector2d>& pg) {
    double r = 0;
    for (const auto& t : pg) r = std::max(r, std::atan(t.norm()));
    return r;
  };
  // Clip by the nearest k lights (selected, not sorted: O(n)); that suffices once the (k+1)-th
  // nearest is further than twice the cell's radius (triangle inequality). Else double k.
  std::vector<Vector2d> poly;
  for (std::size_t k = std::min<std::size_t>(24, by_distance.size());; k = std::min(2 * k, by_distance.size())) {
    std::nth_element(by_distance.begin(), by_distance.begin() + (k - 1), by_distance.end());
    std::sort(by_distance.begin(), by_distance.begin() + k);
    poly = {{-big, -big}, {big, -big}, {big, big}, {-big, big}};
    poly = clip(poly, Vector2d(e1.z(), e2.z()), p.z());  // horizon: z(p + t) >= 0
    for (std::size_t m = 0; m < k; ++m) {
      const Vector3d n = p - lights[by_distance[m].second];  // closer to p than to light j
      poly = clip(poly, Vector2d(n.dot(e1), n.dot(e2)), n.dot(p));
    }
    if (k == by_distance.size()) break;
    const double next_angle = std::acos(std::clamp(
        -std::min_element(by_distance.begin() + k, by_distance.end())->first, -1.0, 1.0));
    if (next_angle > 2 * radius_of(poly) + 1e-9) break;
  }
  DomeCell cell;
  cell.dir_enu = p;
  for (const auto& t : poly) {
    Vector3d v = lift(t);
    if (std::abs(v.z()) < 1e-12) {  // on the horizon: make it exactly so
      v.z() = 0;
      v.normalize();
    }
    cell.polygon.push_back(v);
    cell.radius_rad = std::max(cell.radius_rad, std::acos(std::clamp(p.dot(v), -1.0, 1.0)));
  }
  cell.solid_angle_sr = solid_angle(p, cell.polygon);
  return cell;
}

// The octahedral chart of the upper hemisphere and its inverse within a quadrant.
Vector2d chart(const Vector3d& d) {
  const double s = std::abs(d.x()) + std::abs(d.y()) + d.z();
  return {d.x() / s, d.y() / s};
}
Vector3d unchart(const Vector2d& t) {
  return Vector3d(t.x(), t.y(), 1 - std::abs(t.x()) - std::abs(t.y())).normalized();
}

}  // namespace

namespace {

// The integer after `prefix` in `spec`, in [lo, hi]; InvalidArgument naming the spec otherwise.
int spec_number(std::string_view spec, std::string_view prefix, int lo, int hi, const char* what) {
  const std::string_view number = spec.substr(prefix.size());
  // Appended, not chained with +: GCC 12 reports a false -Wrestrict on the chain (bug 105329).
  std::string range = "[";
  range.append(std::to_string(lo)).append(", ").append(std::to_string(hi)).append("]");
  int value = 0;
  const auto [end, error] = std::from_chars(number.data(), number.data() + number.size(), value);
  if (error != std::errc() || end != number.data() + number.size() || number.empty()) {
    throw InvalidArgument("bad " + std::string(what) + " in dome spec '" + std::string(spec) +
                          "': expected an integer in " + range);
  }
  if (value < lo || value > hi) {
    throw InvalidArgument("dome " + std::string(what) + " out of range " + range + " in spec '" +
                          std::string(spec) + "': " + std::to_string(value));
  }
  return value;
}

}  // namespace

Dome Dome::from_spec(std::string_view spec) {
  constexpr std::string_view geodesic_prefix = "geodesic:", reinhart_prefix = "reinhart:";
  if (spec.substr(0, geodesic_prefix.size()) == geodesic_prefix)
    return geodesic(spec_number(spec, geodesic_prefix, kMinFrequency, kMaxFrequency, "frequency"));
  if (spec == "tregenza") return reinhart(1);
  if (spec.substr(0, reinhart_prefix.size()) == reinhart_prefix)
    return reinhart(spec_number(spec, reinhart_prefix, 1, kMaxReinhart, "Reinhart subdivision MF"));
  throw InvalidArgument("unknown dome spec '" + std::string(spec) +
                        "': expected geodesic:F with F in [1, 32], tregenza, or reinhart:MF with MF in [1, " +
                        std::to_string(kMaxReinhart) + "]");
}

Dome Dome::geodesic(int frequency) {
  if (frequency < kMinFrequency || frequency > kMaxFrequency) {
    throw InvalidArgument("dome frequency out of range [1, 32]: " + std::to_string(frequency));
  }
  std::vector<Vector3d> lights;
  for (Vector3d v : geodesic_vertices(frequency)) {
    if (v.z() < -1e-12) continue;
    if (std::abs(v.z()) <= 1e-12) v = Vector3d(v.x(), v.y(), 0).normalized();
    lights.push_back(v);
  }
  // Deterministic order: by zenith angle (rounded), then azimuth from north clockwise.
  std::sort(lights.begin(), lights.end(), [](const Vector3d& a, const Vector3d& b) {
    const long long za = std::llround(std::acos(std::clamp(a.z(), -1.0, 1.0)) * 1e9);
    const long long zb = std::llround(std::acos(std::clamp(b.z(), -1.0, 1.0)) * 1e9);
    if (za != zb) return za < zb;
    return azimuth_rad(a) < azimuth_rad(b);
  });
  Dome dome;
  dome.frequency_ = frequency;
  dome.cells_.reserve(lights.size());
  double total = 0;
  for (std::size_t i = 0; i < lights.size(); ++i) {
    dome.cells_.push_back(voronoi_cell(lights, i));
    total += dome.cells_.back().solid_angle_sr;
  }
  if (std::abs(total - 2 * kPi) > 1e-9) {
    throw Error("internal: dome cells of geodesic:" + std::to_string(frequency) +
                " cover " + format_value(total) + " sr, not 2 pi");
  }
  dome.build_lookup();
  return dome;
}

namespace {

// Radiance's Tregenza row counts (reinhartb.cal's tnaz), horizon up; each is repeated MF times
// with MF times the patches, then the zenith cap.
constexpr std::array<int, 7> kTregenzaRowPatches = {30, 30, 24, 24, 18, 12, 6};

Vector3d from_azimuth_elevation(double azimuth_rad, double elevation_rad) {
  return {std::sin(azimuth_rad) * std::cos(elevation_rad), std::cos(azimuth_rad) * std::cos(elevation_rad),
          std::sin(elevation_rad)};
}

// Chords per parallel edge so that the lenses between the parallel (geodesic curvature
// tan e) and its chords, ~ (chord^3 tan e / 12) each, sum to at most `area_sr`.
int chords_for(double elevation_rad, double azimuth_span_rad, double area_sr) {
  if (elevation_rad <= 0) return 1;  // the horizon is a great circle
  const double length = azimuth_span_rad * std::cos(elevation_rad);
  const double m = std::sqrt(length * length * length * std::tan(elevation_rad) / (12 * area_sr));
  return std::max(1, static_cast<int>(std::ceil(m)));
}

// A patch's cell: light at its centre, exact solid angle, outline polygon (parallels cut into
// chords so that polygon and patch differ by < 1e-6 of the patch), radius from the outline
// (the farthest point of a lat-long patch from its centre is a corner or on the cap's rim).
DomeCell band_cell(const DomeBand& b, const Vector3d& centre) {
  DomeCell cell;
  cell.band = b;
  cell.dir_enu = centre;
  const double span = b.azimuth_hi_rad - b.azimuth_lo_rad;
  const bool cap = b.elevation_hi_rad >= kPi / 2;
  cell.solid_angle_sr = span * (std::sin(b.elevation_hi_rad) - std::sin(b.elevation_lo_rad));
  constexpr double kLensFraction = 2.5e-7;  // per edge; the estimate is asymptotic, so 4x margin
  const double lens_sr = kLensFraction * cell.solid_angle_sr;
  if (cap) {
    const int m = std::max(8, chords_for(b.elevation_lo_rad, span, lens_sr));
    for (int k = 0; k < m; ++k)
      cell.polygon.push_back(from_azimuth_elevation(b.azimuth_lo_rad + span * k / m, b.elevation_lo_rad));
  } else {
    const int m_lo = chords_for(b.elevation_lo_rad, span, lens_sr), m_hi = chords_for(b.elevation_hi_rad, span, lens_sr);
    for (int k = 0; k <= m_lo; ++k)
      cell.polygon.push_back(from_azimuth_elevation(b.azimuth_lo_rad + span * k / m_lo, b.elevation_lo_rad));
    for (int k = 0; k <= m_hi; ++k)
      cell.polygon.push_back(from_azimuth_elevation(b.azimuth_hi_rad - span * k / m_hi, b.elevation_hi_rad));
  }
  if (solid_angle(centre, cell.polygon) < 0) std::reverse(cell.polygon.begin(), cell.polygon.end());
  const double polygon_sr = solid_angle(centre, cell.polygon);
  if (!(std::abs(polygon_sr - cell.solid_angle_sr) <= 1e-6 * cell.solid_angle_sr)) {
    throw Error("internal: the outline of a Radiance patch covers " + format_value(polygon_sr) + " sr, the patch " +
                format_value(cell.solid_angle_sr) + " sr");
  }
  for (const auto& v : cell.polygon)
    cell.radius_rad = std::max(cell.radius_rad, std::acos(std::clamp(centre.dot(v), -1.0, 1.0)));
  return cell;
}

}  // namespace

Dome Dome::reinhart(int mf) {
  if (mf < 1 || mf > kMaxReinhart) {
    throw InvalidArgument("Reinhart subdivision MF out of range [1, " + std::to_string(kMaxReinhart) +
                          "]: " + std::to_string(mf));
  }
  Dome dome;
  dome.kind_ = DomeKind::kRadiance;
  dome.frequency_ = mf;
  const int rows = 7 * mf;  // then the cap
  const double alpha = (kPi / 2) / (rows + 0.5);
  dome.row_height_rad_ = alpha;
  double total = 0;
  for (int r = 0; r < rows; ++r) {
    const int n = mf * kTregenzaRowPatches[static_cast<std::size_t>(r / mf)];
    const double width = 2 * kPi / n;
    dome.row_patches_.push_back(n);
    dome.row_first_.push_back(static_cast<int>(dome.cells_.size()));
    for (int c = 0; c < n; ++c) {
      const DomeBand b{r * alpha, (r + 1) * alpha, (c - 0.5) * width, (c + 0.5) * width};
      dome.cells_.push_back(band_cell(b, from_azimuth_elevation(c * width, (r + 0.5) * alpha)));
      total += dome.cells_.back().solid_angle_sr;
    }
  }
  dome.row_patches_.push_back(1);
  dome.row_first_.push_back(static_cast<int>(dome.cells_.size()));
  dome.cells_.push_back(band_cell(DomeBand{rows * alpha, kPi / 2, 0, 2 * kPi}, Vector3d::UnitZ()));
  total += dome.cells_.back().solid_angle_sr;
  if (std::abs(total - 2 * kPi) > 1e-9) {
    throw Error("internal: the patches of " + dome.spec() + " cover " + format_value(total) + " sr, not 2 pi");
  }
  return dome;
}

int Dome::radiance_cell_of(const Eigen::Vector3d& d) const {
  if (!d.allFinite() || d.z() < 0) return -1;
  const double h = std::hypot(d.x(), d.y());
  if (!(h > 0 || d.z() > 0)) return -1;
  const double e = std::atan2(d.z(), h);
  const int rows = static_cast<int>(row_patches_.size()) - 1;
  const int row = std::min(static_cast<int>(std::floor(e / row_height_rad_)), rows);
  if (row == rows) return row_first_[static_cast<std::size_t>(row)];
  const int n = row_patches_[static_cast<std::size_t>(row)];
  int c = static_cast<int>(std::floor(azimuth_rad(d) * n / (2 * kPi) + 0.5));
  if (c >= n) c -= n;
  return row_first_[static_cast<std::size_t>(row)] + c;
}

double Dome::radiance_distance_to_boundary_rad(const Eigen::Vector3d& d, int cell) const {
  const DomeBand& b = *cells_[static_cast<std::size_t>(cell)].band;
  const double e = std::atan2(d.z(), std::hypot(d.x(), d.y()));
  // Along a meridian the angular distance to a parallel is the elevation difference.
  double best = e - b.elevation_lo_rad;
  if (b.elevation_hi_rad < kPi / 2) {
    best = std::min(best, b.elevation_hi_rad - e);
    // The meridians' great circles: normal (cos a, -sin a, 0) is perpendicular to azimuth a.
    for (const double a : {b.azimuth_lo_rad, b.azimuth_hi_rad}) {
      const Vector3d n(std::cos(a), -std::sin(a), 0);
      best = std::min(best, std::asin(std::clamp(std::abs(d.dot(n)), 0.0, 1.0)));
    }
  }
  return std::clamp(best, 0.0, kCandidateMargin_rad);
}

std::string Dome::spec() const {
  if (kind_ == DomeKind::kRadiance) return frequency_ == 1 ? "tregenza" : "reinhart:" + std::to_string(frequency_);
  return "geodesic:" + std::to_string(frequency_);
}

void Dome::build_lookup() {
  const std::size_t n = cells_.size();
  light_xyz_.resize(3 * n);
  for (std::size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) light_xyz_[3 * i + k] = cells_[i].dir_enu[k];

  // About two bins per cell width; even, so that the chart's quadrant axes are bin edges.
  grid_size_ = std::max(8, 2 * static_cast<int>(std::ceil(2.0 * frequency_)));
  grid_size_ += grid_size_ % 2;
  const int G = grid_size_;
  bin_offsets_.assign(static_cast<std::size_t>(G) * G + 1, 0);
  bin_candidates_.clear();
  for (int by = 0; by < G; ++by) {
    for (int bx = 0; bx < G; ++bx) {
      const double x0 = -1 + 2.0 * bx / G, x1 = -1 + 2.0 * (bx + 1) / G;
      const double y0 = -1 + 2.0 * by / G, y1 = -1 + 2.0 * (by + 1) / G;
      // The bin lies in one quadrant; clip it to the chart's diamond there.
      const double sx = x0 + x1 >= 0 ? 1 : -1, sy = y0 + y1 >= 0 ? 1 : -1;
      std::vector<Vector2d> poly = {{x0, y0}, {x1, y0}, {x1, y1}, {x0, y1}};
      poly = clip(poly, Vector2d(-sx, -sy), 1.0);
      if (poly.size() >= 3) {
        // Within a quadrant the chart is a central projection: the bin maps to a convex
        // spherical polygon whose farthest point from its centre is a vertex.
        Vector3d centre = Vector3d::Zero();
        std::vector<Vector3d> corners;
        for (const auto& t : poly) corners.push_back(unchart(t)), centre += corners.back();
        centre.normalize();
        double r_bin = 0;
        for (const auto& c : corners)
          r_bin = std::max(r_bin, std::acos(std::clamp(centre.dot(c), -1.0, 1.0)));
        for (std::size_t i = 0; i < n; ++i) {
          // Light i can own a point of the bin only if it is within r_bin + its cell radius.
          // (+ kCandidateMargin_rad: distance_to_boundary_rad relies on every light within that
          // margin of the bin being listed.)
          const double limit = r_bin + cells_[i].radius_rad + kCandidateMargin_rad + 1e-9;
          if (limit >= kPi || centre.dot(cells_[i].dir_enu) >= std::cos(limit))
            bin_candidates_.push_back(static_cast<std::uint32_t>(i));
        }
      }
      bin_offsets_[static_cast<std::size_t>(by) * G + bx + 1] =
          static_cast<std::uint32_t>(bin_candidates_.size());
    }
  }
}

int Dome::cell_of(const Eigen::Vector3d& d) const {
  if (kind_ == DomeKind::kRadiance) return radiance_cell_of(d);
  if (!d.allFinite() || d.z() < 0) return -1;
  const double s = std::abs(d.x()) + std::abs(d.y()) + d.z();
  if (!(s > 0)) return -1;
  const Vector2d t = chart(d);
  const int G = grid_size_;
  const int bx = std::clamp(static_cast<int>((t.x() + 1) * 0.5 * G), 0, G - 1);
  const int by = std::clamp(static_cast<int>((t.y() + 1) * 0.5 * G), 0, G - 1);
  const std::size_t bin = static_cast<std::size_t>(by) * G + bx;
  int best = -1;
  double best_dot = -2;
  for (std::uint32_t k = bin_offsets_[bin]; k < bin_offsets_[bin + 1]; ++k) {
    const std::uint32_t i = bin_candidates_[k];
    const double* l = &light_xyz_[3 * i];
    const double dot = l[0] * d.x() + l[1] * d.y() + l[2] * d.z();
    if (dot > best_dot || (dot == best_dot && static_cast<int>(i) < best)) best_dot = dot, best = static_cast<int>(i);
  }
  return best;
}

double Dome::distance_to_boundary_rad(const Eigen::Vector3d& d, int cell) const {
  if (kind_ == DomeKind::kRadiance) return radiance_distance_to_boundary_rad(d, cell);
  double best = std::asin(std::clamp(d.z(), -1.0, 1.0));  // the horizon
  const Vector2d t = chart(d);
  const int G = grid_size_;
  const int bx = std::clamp(static_cast<int>((t.x() + 1) * 0.5 * G), 0, G - 1);
  const int by = std::clamp(static_cast<int>((t.y() + 1) * 0.5 * G), 0, G - 1);
  const std::size_t bin = static_cast<std::size_t>(by) * G + bx;
  // Every light whose cell can reach this bin is a candidate; the bisectors of the true
  // neighbours are among them, and the others are further away than the true edges.
  const Vector3d& p = cells_[cell].dir_enu;
  for (std::uint32_t k = bin_offsets_[bin]; k < bin_offsets_[bin + 1]; ++k) {
    const std::uint32_t j = bin_candidates_[k];
    if (static_cast<int>(j) == cell) continue;
    const Vector3d n = (p - cells_[j].dir_enu).normalized();
    best = std::min(best, std::asin(std::clamp(d.dot(n), -1.0, 1.0)));
  }
  // Lights owning points within kCandidateMargin_rad of d are all candidates (triangle
  // inequality), so the answer is exact up to that margin and a lower bound beyond it.
  return std::min(best, kCandidateMargin_rad);
}

int Dome::cell_of_brute_force(const Eigen::Vector3d& d) const {
  if (!d.allFinite() || d.z() < 0) return -1;
  if (!(std::abs(d.x()) + std::abs(d.y()) + d.z() > 0)) return -1;
  if (kind_ == DomeKind::kRadiance) {  // the patch whose bounds hold it, by testing every patch
    const double e = std::atan2(d.z(), std::hypot(d.x(), d.y())), a = azimuth_rad(d);
    for (std::size_t i = 0; i < cells_.size(); ++i) {
      const DomeBand& b = *cells_[i].band;
      const bool top = b.elevation_hi_rad >= kPi / 2;
      if (e < b.elevation_lo_rad || (e >= b.elevation_hi_rad && !top)) continue;
      // Azimuth in [lo, hi): lo may be negative (the patch centred on north).
      const double a_shift = a - b.azimuth_lo_rad < 0 ? a + 2 * kPi : a - b.azimuth_lo_rad >= 2 * kPi ? a - 2 * kPi : a;
      if (a_shift >= b.azimuth_lo_rad && a_shift < b.azimuth_hi_rad) return static_cast<int>(i);
    }
    return -1;
  }
  int best = -1;
  double best_dot = -2;
  for (std::size_t i = 0; i < cells_.size(); ++i) {
    const double dot = cells_[i].dir_enu.dot(d);
    if (dot > best_dot) best_dot = dot, best = static_cast<int>(i);
  }
  return best;
}

}  // namespace skyshade::luminance
