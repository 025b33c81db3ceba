#include "skyshade/sim/sky_simulator.hpp"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <numbers>
#include <random>
#include <string>
#include <thread>
#include <utility>

#include "skyshade/base/parallel.hpp"
#include "skyshade/error.hpp"

namespace skyshade::sim {

using namespace luminance;  // the simulator speaks the luminance module's types throughout

namespace {

using Eigen::Vector3d;
using Eigen::Vector4d;

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double luminance3(const Vector3d& c) { return 0.2126 * c.x() + 0.7152 * c.y() + 0.0722 * c.z(); }

// Appended piece by piece: GCC 12's -O3 warns (-Wrestrict, GCC bug 105329) on
// "literal" + std::string&&, which inserts at the front.
std::string vec_str(const Vector3d& v) {
  std::string s = "(";
  s += format_value(v.x());
  s += ", ";
  s += format_value(v.y());
  s += ", ";
  s += format_value(v.z());
  s += ")";
  return s;
}

// Angle between unit vectors; the chord form keeps digits at small angles, where acos loses them.
double angle_between(const Vector3d& a, const Vector3d& b) {
  const double d = a.dot(b);
  if (d > 0.99) return 2 * std::asin(std::min(1.0, 0.5 * (a - b).norm()));
  return std::acos(std::max(-1.0, d));
}

// Solid angle of the spherical triangle with unit vertices a, b, c (Van Oosterom & Strackee).
double triangle_solid_angle(const Vector3d& a, const Vector3d& b, const Vector3d& c) {
  const double triple = std::abs(a.dot(b.cross(c)));
  const double denom = 1 + a.dot(b) + b.dot(c) + c.dot(a);
  return 2 * std::atan2(triple, denom);
}

double elevation_deg(const Vector3d& d) { return std::asin(std::clamp(d.z(), -1.0, 1.0)) / kDeg; }
double azimuth_deg(const Vector3d& d) {
  double a = std::atan2(d.x(), d.y()) / kDeg;
  return a < 0 ? a + 360 : a;
}
double wrap180(double a) { return a - 360 * std::floor((a + 180) / 360); }

// Gauss-Legendre nodes and weights on [-1, 1] (Newton on P_n; exact to rounding for n <= 100).
struct GaussLegendre {
  std::vector<double> x, w;
  explicit GaussLegendre(int n) : x(static_cast<std::size_t>(n)), w(static_cast<std::size_t>(n)) {
    for (int i = 0; i < n; ++i) {
      double z = std::cos(kPi * (i + 0.75) / (n + 0.5)), dp = 0;
      for (int it = 0; it < 100; ++it) {
        double p0 = 1, p1 = z;
        for (int k = 2; k <= n; ++k) {
          const double p2 = ((2 * k - 1) * z * p1 - (k - 1) * p0) / k;
          p0 = p1, p1 = p2;
        }
        dp = n * (z * p1 - p0) / (z * z - 1);
        const double dz = p1 / dp;
        z -= dz;
        if (std::abs(dz) < 1e-16) break;
      }
      x[static_cast<std::size_t>(i)] = z;
      w[static_cast<std::size_t>(i)] = 2 / ((1 - z * z) * dp * dp);
    }
  }
};
const GaussLegendre& gauss_legendre_32() {
  static const GaussLegendre rule(32);
  return rule;
}

void check_rgb(const Vector3d& rgb, const char* name, bool need_luminance) {
  if (!rgb.allFinite() || rgb.minCoeff() < 0)
    throw InvalidArgument(std::string("SkyScene: ") + name + " " + vec_str(rgb) + " must be finite and >= 0");
  if (need_luminance && !(luminance3(rgb) > 0))
    throw InvalidArgument(std::string("SkyScene: ") + name + " " + vec_str(rgb) + " has no luminance");
}

void check_rotation(const Eigen::Matrix3d& R, const char* what) {
  const double orthogonality = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (!R.allFinite() || !(orthogonality <= 1e-6) || !(std::abs(R.determinant() - 1) <= 1e-6)) {
    std::string m;
    for (int k = 0; k < 9; ++k) {
      if (k) m += ',';
      m += format_value(R(k / 3, k % 3));
    }
    throw InvalidArgument(std::string(what) + " is not a rotation: [" + m + "]");
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// CIE standard general sky

CieSkyParameters CieSkyParameters::of_type(int type) {
  static constexpr CieSkyParameters kTable[15] = {
      {4, -0.7, 0, -1, 0},       {4, -0.7, 2, -1.5, 0.15},   {1.1, -0.8, 0, -1, 0},
      {1.1, -0.8, 2, -1.5, 0.15}, {0, -1, 0, -1, 0},         {0, -1, 2, -1.5, 0.15},
      {0, -1, 5, -2.5, 0.3},     {0, -1, 10, -3, 0.45},      {-1, -0.55, 2, -1.5, 0.15},
      {-1, -0.55, 5, -2.5, 0.3}, {-1, -0.55, 10, -3, 0.45},  {-1, -0.32, 10, -3, 0.45},
      {-1, -0.32, 16, -3, 0.3},  {-1, -0.15, 16, -3, 0.3},   {-1, -0.15, 24, -2.8, 0.15}};
  if (type < 1 || type > 15)
    throw InvalidArgument("CIE sky type " + std::to_string(type) + " is not in [1, 15]");
  return kTable[type - 1];
}

namespace {
// Gradation phi(Z) = 1 + a exp(b / cos Z); its limit at and below the horizon is 1 (b < 0).
double gradation(const CieSkyParameters& p, double cos_zeta) {
  return cos_zeta > 0 ? 1 + p.a * std::exp(p.b / cos_zeta) : 1.0;
}
// Indicatrix f(chi) = 1 + c (exp(d chi) - exp(d pi/2)) + e cos^2 chi.
double indicatrix(const CieSkyParameters& p, double chi, double cos_chi) {
  return 1 + p.c * (std::exp(p.d * chi) - std::exp(p.d * kPi / 2)) + p.e * cos_chi * cos_chi;
}
}  // namespace

double cie_relative_luminance(const CieSkyParameters& p, double zeta_rad, double chi_rad, double sun_zenith_rad) {
  const double cz = zeta_rad >= kPi / 2 ? 0.0 : std::cos(zeta_rad);
  return indicatrix(p, chi_rad, std::cos(chi_rad)) * gradation(p, cz) /
         (indicatrix(p, sun_zenith_rad, std::cos(sun_zenith_rad)) * gradation(p, 1.0));
}

// ---------------------------------------------------------------------------------------------
// Scene

void SkyScene::validate() const {
  const auto bad = [](const std::string& m) { throw InvalidArgument("SkyScene: " + m); };
  if (cie_type < 1 || cie_type > 15) bad("cie_type " + std::to_string(cie_type) + " is not in [1, 15]");
  if (!sun_dir_enu.allFinite()) bad("sun_dir_enu " + vec_str(sun_dir_enu) + " is not finite");
  if (!(std::abs(sun_dir_enu.norm() - 1) <= 1e-6))
    bad("sun_dir_enu " + vec_str(sun_dir_enu) + " is not a unit vector (norm " + format_value(sun_dir_enu.norm()) + ")");
  if (!(std::isfinite(zenith_luminance_cd_m2) && zenith_luminance_cd_m2 >= 0))
    bad("zenith_luminance_cd_m2 " + format_value(zenith_luminance_cd_m2) + " must be finite and >= 0");
  check_rgb(sky_rgb, "sky_rgb", true);
  if (!(std::isfinite(sun_illuminance_lux) && sun_illuminance_lux >= 0))
    bad("sun_illuminance_lux " + format_value(sun_illuminance_lux) + " must be finite and >= 0");
  if (!(sun_radius_deg > 0 && sun_radius_deg <= 5))
    bad("sun_radius_deg " + format_value(sun_radius_deg) + " is not in (0, 5]");
  if (!(limb_darkening >= 0 && limb_darkening <= 1))
    bad("limb_darkening " + format_value(limb_darkening) + " is not in [0, 1]");
  check_rgb(sun_rgb, "sun_rgb", true);
  for (std::size_t k = 0; k < horizon_elevation_deg.size(); ++k) {
    const double h = horizon_elevation_deg[k];
    if (!(h >= -90 && h <= 90))
      bad("horizon_elevation_deg[" + std::to_string(k) + "] " + format_value(h) + " is not in [-90, 90]");
  }
  check_rgb(obstruction_rgb_cd_m2, "obstruction_rgb_cd_m2", false);
}

namespace {
Vector3d checked_unit(const Vector3d& dir) {
  const double n = dir.norm();
  if (!dir.allFinite() || !(n > 0)) throw InvalidArgument("sky direction " + vec_str(dir) + " is not finite and non-zero");
  return dir / n;
}
}  // namespace

Vector3d SkyScene::sky_radiance(const Vector3d& dir) const { return SkyEvaluator(*this).sky_radiance(checked_unit(dir)); }
Vector3d SkyScene::sun_radiance(const Vector3d& dir) const { return SkyEvaluator(*this).sun_radiance(checked_unit(dir)); }
bool SkyScene::obstructed(const Vector3d& dir) const { return SkyEvaluator(*this).obstructed(checked_unit(dir)); }

SkyEvaluator::SkyEvaluator(const SkyScene& scene) : scene_(scene) {
  scene_.validate();
  p_ = CieSkyParameters::of_type(scene_.cie_type);
  sun_dir_ = scene_.sun_dir_enu.normalized();
  sky_rgb_ = scene_.sky_rgb / luminance3(scene_.sky_rgb);
  sun_rgb_ = scene_.sun_rgb / luminance3(scene_.sun_rgb);
  // f(Zs) phi(0): the zenith's own angle from the sun is the sun's zenith angle.
  const double cos_zs = std::clamp(sun_dir_.z(), -1.0, 1.0);
  sky_scale_ = scene_.zenith_luminance_cd_m2 / (indicatrix(p_, std::acos(cos_zs), cos_zs) * gradation(p_, 1.0));
  sun_radius_rad_ = scene_.sun_radius_deg * kDeg;
  cos_sun_radius_ = std::cos(sun_radius_rad_);
  // Normalisation: E = L_c * 2 pi int_0^R I(theta / R) cos(theta) sin(theta) d theta. With
  // theta = R sin t the square-root edge of mu becomes smooth (I = 1 - u + u cos t) and 32-point
  // Gauss-Legendre is exact to rounding. (u = 0 gives pi sin^2 R, checked in the tests.)
  const GaussLegendre& gl = gauss_legendre_32();
  const double u = scene_.limb_darkening, R = sun_radius_rad_;
  double integral = 0;
  for (std::size_t i = 0; i < gl.x.size(); ++i) {
    const double t = (gl.x[i] + 1) * kPi / 4, wt = gl.w[i] * kPi / 4;
    const double theta = R * std::sin(t);
    integral += wt * (1 - u + u * std::cos(t)) * std::cos(theta) * std::sin(theta) * R * std::cos(t);
  }
  sun_centre_luminance_ = scene_.sun_illuminance_lux / (2 * kPi * integral);
  sun_on_ = scene_.sun_visible && scene_.sun_illuminance_lux > 0;
  for (double h : scene_.horizon_elevation_deg) skyline_max_deg_ = std::max(skyline_max_deg_, h);
  // Without a skyline every z passes the quick reject in obstructed().
  sin_skyline_max_ = scene_.horizon_elevation_deg.empty() ? -2.0 : std::sin(skyline_max_deg_ * kDeg);
}

double SkyEvaluator::skyline_elevation_deg(double azimuth) const {
  const auto& h = scene_.horizon_elevation_deg;
  if (h.empty()) return -90;
  const double n = static_cast<double>(h.size());
  const double pos = azimuth / 360 * n;
  const double k = std::floor(pos);
  const double t = pos - k;
  const long long m = static_cast<long long>(h.size());
  const long long i0 = ((static_cast<long long>(k) % m) + m) % m, i1 = (i0 + 1) % m;
  return h[static_cast<std::size_t>(i0)] + t * (h[static_cast<std::size_t>(i1)] - h[static_cast<std::size_t>(i0)]);
}

bool SkyEvaluator::obstructed(const Vector3d& dir) const {
  // z >= sin(max skyline) is above every skyline (also the quick reject without one).
  if (dir.z() < 0 || dir.z() >= sin_skyline_max_) return false;
  return elevation_deg(dir) < skyline_elevation_deg(azimuth_deg(dir));
}

double SkyEvaluator::open_sky_luminance(const Vector3d& dir) const {
  const double z = dir.z();
  if (z < 0) return 0;
  const double cos_chi = std::clamp(dir.dot(sun_dir_), -1.0, 1.0);
  const double chi = cos_chi > 0.99 ? 2 * std::asin(std::min(1.0, 0.5 * (dir - sun_dir_).norm())) : std::acos(cos_chi);
  return sky_scale_ * indicatrix(p_, chi, cos_chi) * gradation(p_, z);
}

Vector3d SkyEvaluator::open_sky_radiance(const Vector3d& dir) const { return open_sky_luminance(dir) * sky_rgb_; }

Vector3d SkyEvaluator::sky_radiance(const Vector3d& dir) const {
  if (dir.z() < 0) return Vector3d::Zero();
  if (obstructed(dir)) return scene_.obstruction_rgb_cd_m2;
  return open_sky_radiance(dir);
}

Vector3d SkyEvaluator::sun_radiance(const Vector3d& dir) const {
  if (!sun_on_ || dir.z() < 0) return Vector3d::Zero();
  if (dir.dot(sun_dir_) < cos_sun_radius_ - 1e-12) return Vector3d::Zero();  // quick reject
  const double theta = 2 * std::asin(std::min(1.0, 0.5 * (dir - sun_dir_).norm()));
  if (theta >= sun_radius_rad_) return Vector3d::Zero();
  const double s = theta / sun_radius_rad_;
  const double mu = std::sqrt(std::max(0.0, 1 - s * s));
  if (obstructed(dir)) return Vector3d::Zero();
  return sun_centre_luminance_ * (1 - scene_.limb_darkening * (1 - mu)) * sun_rgb_;
}

// ---------------------------------------------------------------------------------------------
// Truth: adaptive quadrature over each dome cell

namespace {

// The integrand vector: radiance R, G, B and luminance * z (for the horizontal illuminance).
using Quad4 = Vector4d;

double max_abs(const Quad4& v) { return v.cwiseAbs().maxCoeff(); }
double luminance4(const Quad4& v) { return 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]; }

struct Triangle {
  Vector3d a, b, c;
};

enum class Side { kOpen, kObstructed, kMixed };

class CellIntegrator {
 public:
  CellIntegrator(const SkyEvaluator& ev, const SkyTruthOptions& options) : ev_(ev), options_(options) {
    const auto& h = ev.scene().horizon_elevation_deg;
    obstruction_ = Quad4(ev.scene().obstruction_rgb_cd_m2.x(), ev.scene().obstruction_rgb_cd_m2.y(),
                         ev.scene().obstruction_rgb_cd_m2.z(), 0);
    obstruction_luminance_ = luminance3(ev.scene().obstruction_rgb_cd_m2);
    if (!h.empty()) {
      skyline_min_ = *std::min_element(h.begin(), h.end());
      skyline_max_ = *std::max_element(h.begin(), h.end());
    }
  }

  struct Result {
    Quad4 integral = Quad4::Zero();
    double error = 0;  // estimate, absolute (units of S)
    std::size_t triangles = 0;
  };

  Result integrate(const DomeCell& cell) const;

 private:
  // What a triangle can contain: open sky, obstruction, or both (a skyline may cross it), and
  // whether a skyline knot (a kink) may lie inside.
  struct Classification {
    Side side = Side::kOpen;
    bool knot_inside = false;
  };
  Classification classify(const Triangle& t) const;
  Quad4 open_integrand(const Vector3d& d) const {
    const double L = ev_.open_sky_luminance(d);
    const Vector3d rgb = L * ev_.sky_rgb_unit();
    return Quad4(rgb.x(), rgb.y(), rgb.z(), L * d.z());
  }
  Quad4 obstructed_integrand(const Vector3d& d) const {
    Quad4 q = obstruction_;
    q[3] = obstruction_luminance_ * d.z();
    return q;
  }
  // Degree-5 7-point rule (Radon) on the flat triangle, radially projected: dOmega =
  // (x . n) / |x|^3 dA, and x . n is constant on the flat triangle, so the weights are w / |x|^3;
  // normalised to the exact solid angle so that a constant integrates exactly.
  template <typename G>
  Quad4 rule(const Triangle& t, G&& g) const {
    const double omega = triangle_solid_angle(t.a, t.b, t.c);
    if (!(omega > 0)) return Quad4::Zero();
    static constexpr double kS15 = 3.872983346207417;  // sqrt(15)
    static constexpr double kA1 = (6 - kS15) / 21, kW1 = (155 - kS15) / 1200;
    static constexpr double kA2 = (6 + kS15) / 21, kW2 = (155 + kS15) / 1200;
    static constexpr double kBary[7][3] = {{1.0 / 3, 1.0 / 3, 1.0 / 3},
                                           {kA1, kA1, 1 - 2 * kA1}, {kA1, 1 - 2 * kA1, kA1}, {1 - 2 * kA1, kA1, kA1},
                                           {kA2, kA2, 1 - 2 * kA2}, {kA2, 1 - 2 * kA2, kA2}, {1 - 2 * kA2, kA2, kA2}};
    static constexpr double kW[7] = {0.225, kW1, kW1, kW1, kW2, kW2, kW2};
    Quad4 acc = Quad4::Zero();
    double wsum = 0;
    for (int i = 0; i < 7; ++i) {
      const Vector3d x = kBary[i][0] * t.a + kBary[i][1] * t.b + kBary[i][2] * t.c;
      const double r = x.norm();
      const double w = kW[i] / (r * r * r);
      acc += w * g(Vector3d(x / r));
      wsum += w;
    }
    return omega * acc / wsum;
  }
  // Skyline test function: negative where obstructed.
  double skyline_gap(const Vector3d& d) const {
    return elevation_deg(d) - ev_.skyline_elevation_deg(azimuth_deg(d));
  }
  // The point on the arc a -> b where the skyline gap changes sign (bisection on the chord).
  Vector3d crossing(const Vector3d& a, const Vector3d& b, bool a_obstructed) const {
    double lo = 0, hi = 1;
    for (int it = 0; it < 48; ++it) {
      const double mid = 0.5 * (lo + hi);
      const bool obs = skyline_gap(((1 - mid) * a + mid * b).normalized()) < 0;
      (obs == a_obstructed ? lo : hi) = mid;
    }
    const double t = 0.5 * (lo + hi);
    return ((1 - t) * a + t * b).normalized();
  }
  // cut_error: where the skyline is cut by a chord, the lens between chord and skyline times
  // the jump (sagitta from the skyline gap at the chord's midpoint): a direct error indicator
  // that cannot cancel the way |fine - coarse| can.
  Quad4 estimate(const Triangle& t, const Classification& cls, bool* signs_differ, double* cut_error) const;

  const SkyEvaluator& ev_;
  SkyTruthOptions options_;
  Quad4 obstruction_;
  double obstruction_luminance_ = 0;
  double skyline_min_ = -90, skyline_max_ = -90;
};

CellIntegrator::Classification CellIntegrator::classify(const Triangle& t) const {
  Classification out;
  if (ev_.scene().horizon_elevation_deg.empty() || skyline_max_ <= 0) return out;  // open above z = 0
  const Vector3d* v[3] = {&t.a, &t.b, &t.c};
  // Elevation range: z is linear, so its minimum over the triangle is at a vertex; the maximum
  // is at a vertex, the crest of an edge's great circle, or the zenith when it is inside.
  double el_min = 90, el_max = -90;
  for (const Vector3d* p : v) {
    el_min = std::min(el_min, elevation_deg(*p));
    el_max = std::max(el_max, elevation_deg(*p));
  }
  const double orient = t.a.dot(t.b.cross(t.c)) >= 0 ? 1 : -1;
  const Vector3d ez = Vector3d::UnitZ();
  bool zenith_inside = true;
  for (int k = 0; k < 3; ++k) {
    const Vector3d& p = *v[k];
    const Vector3d& q = *v[(k + 1) % 3];
    const Vector3d n = p.cross(q);
    if (orient * n.dot(ez) < 0) zenith_inside = false;
    const double nn = n.norm();
    if (nn < 1e-300) continue;
    const Vector3d nu = n / nn;
    Vector3d crest = ez - nu.z() * nu;
    if (crest.norm() < 1e-12) continue;  // the horizon itself
    crest.normalize();
    if (p.cross(crest).dot(nu) >= 0 && crest.cross(q).dot(nu) >= 0) el_max = std::max(el_max, elevation_deg(crest));
  }
  double s_lo = skyline_min_, s_hi = skyline_max_;
  bool full = zenith_inside;
  double az_lo = 0, az_hi = 360;
  for (const Vector3d* p : v)
    if (std::hypot(p->x(), p->y()) < 1e-12) full = true;
  if (zenith_inside) el_max = 90;
  const auto& h = ev_.scene().horizon_elevation_deg;
  const double n = static_cast<double>(h.size()), step = 360 / n;
  if (!full) {
    // Azimuth is monotonic along an arc that misses the zenith, so the span is the vertices'.
    const double a0 = azimuth_deg(t.a);
    const double d1 = wrap180(azimuth_deg(t.b) - a0), d2 = wrap180(azimuth_deg(t.c) - a0);
    az_lo = a0 + std::min({0.0, d1, d2});
    az_hi = a0 + std::max({0.0, d1, d2});
    if ((az_hi - az_lo) / step < n) {
      s_lo = std::min(ev_.skyline_elevation_deg(az_lo), ev_.skyline_elevation_deg(az_hi));
      s_hi = std::max(ev_.skyline_elevation_deg(az_lo), ev_.skyline_elevation_deg(az_hi));
      const long long m = static_cast<long long>(h.size());
      for (long long k = static_cast<long long>(std::ceil(az_lo / step)); static_cast<double>(k) * step <= az_hi; ++k) {
        const double hk = h[static_cast<std::size_t>(((k % m) + m) % m)];
        s_lo = std::min(s_lo, hk), s_hi = std::max(s_hi, hk);
        if (hk >= el_min && hk <= el_max) out.knot_inside = true;
      }
    } else {
      full = true;
    }
  }
  if (full) {
    for (double hk : h)
      if (hk >= el_min && hk <= el_max) out.knot_inside = true;
  }
  if (el_min >= s_hi) out.side = Side::kOpen;            // above every skyline point it spans
  else if (el_max < s_lo) out.side = Side::kObstructed;  // below all of them
  else out.side = Side::kMixed;
  return out;
}

Quad4 CellIntegrator::estimate(const Triangle& t, const Classification& cls, bool* signs_differ,
                               double* cut_error) const {
  *signs_differ = false;
  *cut_error = 0;
  const auto open = [this](const Vector3d& d) { return open_integrand(d); };
  const auto obstructed = [this](const Vector3d& d) { return obstructed_integrand(d); };
  if (cls.side == Side::kOpen) return rule(t, open);
  if (cls.side == Side::kObstructed) return rule(t, obstructed);
  const Vector3d v[3] = {t.a, t.b, t.c};
  bool obs[3];
  for (int k = 0; k < 3; ++k) obs[k] = skyline_gap(v[k]) < 0;
  if (obs[0] == obs[1] && obs[1] == obs[2]) return obs[0] ? rule(t, obstructed) : rule(t, open);
  *signs_differ = true;
  // The odd vertex out and the other two (cyclic order kept). The skyline is cut by the chord
  // (a great-circle arc) between its crossings of the two edges: the error is the sliver between
  // the skyline and that arc, O(curvature * edge^3), which subdivision drives down.
  int odd = 0;
  if (obs[0] == obs[1]) odd = 2;
  else if (obs[0] == obs[2]) odd = 1;
  const Vector3d& p = v[odd];
  const Vector3d& o1 = v[(odd + 1) % 3];
  const Vector3d& o2 = v[(odd + 2) % 3];
  const Vector3d P = crossing(p, o1, obs[odd]);
  const Vector3d Q = crossing(p, o2, obs[odd]);
  const Triangle corner{p, P, Q}, rest1{P, o1, o2}, rest2{P, o2, Q};
  const Vector3d M = (P + Q).normalized();
  const double sagitta = std::abs(skyline_gap(M)) * kDeg;
  *cut_error = 2.0 / 3 * (P - Q).norm() * sagitta * max_abs(open_integrand(M) - obstructed_integrand(M));
  if (obs[odd]) return rule(corner, obstructed) + rule(rest1, open) + rule(rest2, open);
  return rule(corner, open) + rule(rest1, obstructed) + rule(rest2, obstructed);
}

CellIntegrator::Result CellIntegrator::integrate(const DomeCell& cell) const {
  struct Node {
    Triangle t;
    Classification cls;
    Triangle kids[4];
    Quad4 kid_q[4];
    Classification kid_cls[4];
    bool kid_differs[4] = {};
    double kid_cut_error[4] = {};
    Quad4 fine = Quad4::Zero();  // sum of the kids' estimates (what this node contributes)
    double error = 0;
  };
  Result result;
  const auto split = [](const Triangle& t, Triangle out[4]) {
    const Vector3d ab = (t.a + t.b).normalized(), bc = (t.b + t.c).normalized(), ca = (t.c + t.a).normalized();
    out[0] = {t.a, ab, ca};
    out[1] = {ab, t.b, bc};
    out[2] = {ca, bc, t.c};
    out[3] = {ab, bc, ca};
  };
  // Large or knot-holding mixed triangles whose vertices agree may hide skyline they never
  // sample; their error is at least (area x jump) until they are small enough.
  constexpr double kAmbiguousChord = 1.0 * kDeg;  // a skyline between knots is smooth below this
  constexpr double kKnotChord = 3e-5;             // a kink's hidden area is < 1e-9 sr below this
  const auto make_node = [&](const Triangle& t, const Classification& cls, const Quad4& coarse, bool coarse_differs) {
    Node n;
    n.t = t;
    n.cls = cls;
    split(t, n.kids);
    for (int k = 0; k < 4; ++k) {
      n.kid_cls[k] = classify(n.kids[k]);
      n.kid_q[k] = estimate(n.kids[k], n.kid_cls[k], &n.kid_differs[k], &n.kid_cut_error[k]);
      n.fine += n.kid_q[k];
    }
    result.triangles += 4;
    n.error = std::max(max_abs(n.fine - coarse),
                       n.kid_cut_error[0] + n.kid_cut_error[1] + n.kid_cut_error[2] + n.kid_cut_error[3]);
    if (cls.side == Side::kMixed && !coarse_differs) {
      const double chord = std::max({(t.a - t.b).norm(), (t.b - t.c).norm(), (t.c - t.a).norm()});
      if (chord > kAmbiguousChord || (cls.knot_inside && chord > kKnotChord)) {
        const Vector3d centroid = (t.a + t.b + t.c).normalized();
        const double jump = max_abs(open_integrand(centroid) - obstructed_integrand(centroid));
        n.error = std::max(n.error, triangle_solid_angle(t.a, t.b, t.c) * jump);
      }
    }
    return n;
  };

  // Fan from the centroid, then two levels of midpoint subdivision so that no starting
  // triangle is coarse enough to agree with its children by accident.
  std::vector<Triangle> start;
  Vector3d centre = Vector3d::Zero();
  for (const auto& v : cell.polygon) centre += v;
  centre.normalize();
  for (std::size_t k = 0; k < cell.polygon.size(); ++k)
    start.push_back({centre, cell.polygon[k], cell.polygon[(k + 1) % cell.polygon.size()]});
  for (int level = 0; level < 2; ++level) {
    std::vector<Triangle> next;
    for (const auto& t : start) {
      Triangle kids[4];
      split(t, kids);
      next.insert(next.end(), kids, kids + 4);
    }
    start = std::move(next);
  }
  std::vector<Node> heap;
  heap.reserve(start.size() * 4);
  for (const auto& t : start) {
    const Classification cls = classify(t);
    bool differs = false;
    double cut_error = 0;
    const Quad4 q = estimate(t, cls, &differs, &cut_error);
    ++result.triangles;
    heap.push_back(make_node(t, cls, q, differs));
  }
  const auto less = [](const Node& x, const Node& y) { return x.error < y.error; };
  std::make_heap(heap.begin(), heap.end(), less);
  const double reference = ev_.scene().zenith_luminance_cd_m2 + obstruction_luminance_;
  const auto totals = [&](Quad4* sum, double* err) {
    *sum = Quad4::Zero(), *err = 0;
    for (const Node& n : heap) *sum += n.fine, *err += n.error;
  };
  Quad4 sum;
  double err;
  totals(&sum, &err);
  // Globally adaptive (QUADPACK-style): always refine the worst triangle until the summed
  // estimate (|fine - coarse|, the skyline lenses, the ambiguity bounds) is within tolerance.
  // It bounds the error of the fine sum (each level gains ~2^5 on the smooth part, 4 on the
  // lenses), so the result is better than stated: 6e-7 measured for a 1e-6 request.
  for (std::size_t iteration = 1;; ++iteration) {
    const double tol = options_.relative_tolerance *
                       std::max(std::abs(luminance4(sum)), 1e-6 * reference * cell.solid_angle_sr);
    if (result.triangles >= options_.max_triangles_per_cell) break;
    if (err <= tol) {
      totals(&sum, &err);  // the running sum loses digits when large errors were subtracted
      if (err <= tol) break;
    }
    std::pop_heap(heap.begin(), heap.end(), less);
    Node worst = std::move(heap.back());
    heap.pop_back();
    sum -= worst.fine, err -= worst.error;
    for (int k = 0; k < 4; ++k) {
      heap.push_back(make_node(worst.kids[k], worst.kid_cls[k], worst.kid_q[k], worst.kid_differs[k]));
      sum += heap.back().fine, err += heap.back().error;
      std::push_heap(heap.begin(), heap.end(), less);
    }
    if (iteration % 512 == 0) totals(&sum, &err);  // no drift in the running sums
  }
  totals(&sum, &err);
  result.integral = sum;
  result.error = err;
  return result;
}

// Fraction of the disc's illuminance that is rendered (above the horizon and the skyline).
double visible_sun_fraction(const SkyEvaluator& ev) {
  const SkyScene& s = ev.scene();
  if (!s.sun_visible || !(s.sun_illuminance_lux > 0)) return 0;
  const Vector3d& sun = ev.sun_dir();
  const double R = ev.sun_radius_rad();
  const double el = elevation_deg(sun);
  const double margin_deg = R / kDeg * 1.001 + 1e-9;
  if (el - margin_deg >= std::max(0.0, s.horizon_elevation_deg.empty() ? 0.0 : *std::max_element(s.horizon_elevation_deg.begin(), s.horizon_elevation_deg.end())))
    return 1;
  // Partly hidden. Along each of 1440 radii (angle psi about the centre, t with theta = R sin t
  // as in the normalisation), find where visibility changes (probes at 64 Gauss nodes, then
  // bisection) and integrate the radial weight over the visible pieces by Gauss-Legendre: exact
  // per radius, so only the psi sum (trapezoid, periodic) is approximate, ~1e-5.
  const Vector3d e1 = (std::abs(sun.z()) < 0.9 ? Vector3d::UnitZ() : Vector3d::UnitX()).cross(sun).normalized();
  const Vector3d e2 = sun.cross(e1);
  static const GaussLegendre probes(64);
  const GaussLegendre& gl = gauss_legendre_32();
  const double u = s.limb_darkening;
  const auto weight = [&](double t) {
    const double theta = R * std::sin(t);
    return (1 - u + u * std::cos(t)) * std::cos(theta) * std::sin(theta) * std::cos(t);
  };
  const auto integral = [&](double t0, double t1) {
    double sum = 0;
    for (std::size_t i = 0; i < gl.x.size(); ++i) sum += gl.w[i] * weight(t0 + (gl.x[i] + 1) * 0.5 * (t1 - t0));
    return sum * 0.5 * (t1 - t0);
  };
  const double all = integral(0, kPi / 2);
  constexpr int kAngles = 1440;
  double seen = 0;
  std::vector<double> ts;
  ts.push_back(0);
  for (double x : probes.x) ts.push_back((x + 1) * kPi / 4);
  ts.push_back(kPi / 2);
  for (int k = 0; k < kAngles; ++k) {
    const double psi = 2 * kPi * (k + 0.5) / kAngles;
    const Vector3d side = std::cos(psi) * e1 + std::sin(psi) * e2;
    const auto visible = [&](double t) {
      const double theta = R * std::sin(t);
      const Vector3d d = (std::cos(theta) * sun + std::sin(theta) * side).normalized();
      return d.z() >= 0 && !ev.obstructed(d);
    };
    double start = 0;
    bool vis = visible(0);
    for (std::size_t i = 1; i < ts.size(); ++i) {
      const bool next = visible(ts[i]);
      if (next == vis) continue;
      double lo = ts[i - 1], hi = ts[i];
      for (int it = 0; it < 40; ++it) {
        const double mid = 0.5 * (lo + hi);
        (visible(mid) == vis ? lo : hi) = mid;
      }
      const double change = 0.5 * (lo + hi);
      if (vis) seen += integral(start, change);
      start = change;
      vis = next;
    }
    if (vis) seen += integral(start, kPi / 2);
  }
  return seen / (all * kAngles);
}

}  // namespace

SkyTruth sky_truth(const SkyScene& scene, const Dome& dome, const SkyTruthOptions& options) {
  if (!(options.relative_tolerance > 0 && options.relative_tolerance < 1))
    throw InvalidArgument("SkyTruthOptions: relative_tolerance " + format_value(options.relative_tolerance) +
                          " is not in (0, 1)");
  const SkyEvaluator ev(scene);
  const CellIntegrator integrator(ev, options);
  std::vector<CellIntegrator::Result> cells(dome.size());
  parallel_for(dome.size(), resolve_threads(options.threads),
               [&](std::size_t i) { cells[i] = integrator.integrate(dome.cell(i)); });
  SkyTruth t;
  t.sun_dir_enu = ev.sun_dir();
  for (const auto& c : cells) {
    t.S_rgb.emplace_back(c.integral.head<3>());
    t.S.push_back(luminance3(t.S_rgb.back()));
    t.horizontal_illuminance_sky_lux += c.integral[3];
    t.triangles += c.triangles;
    const double rel = t.S.back() > 0 ? c.error / t.S.back() : (c.error > 0 ? 1.0 : 0.0);
    t.relative_error_estimate.push_back(rel);
    t.max_relative_error_estimate = std::max(t.max_relative_error_estimate, rel);
  }
  t.sun_illuminance_lux = scene.sun_illuminance_lux * visible_sun_fraction(ev);
  t.sun_visible = t.sun_illuminance_lux > 0;
  t.horizontal_illuminance_lux = t.horizontal_illuminance_sky_lux + t.sun_illuminance_lux * std::max(0.0, ev.sun_dir().z());
  return t;
}

// ---------------------------------------------------------------------------------------------
// Pixel rays

namespace {
// Cubic Lagrange weights for nodes 0, 1, 2, 3 at position p.
inline void cubic_weights(double p, double w[4]) {
  w[0] = -(p - 1) * (p - 2) * (p - 3) / 6;
  w[1] = p * (p - 2) * (p - 3) / 2;
  w[2] = -p * (p - 1) * (p - 3) / 2;
  w[3] = p * (p - 1) * (p - 2) / 6;
}
}  // namespace

PixelRays::PixelRays(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam, int stride_px,
                     double max_error_rad)
    : model_(model), R_enu_cam_(R_enu_cam) {
  if (stride_px < 1 || stride_px > 256)
    throw InvalidArgument("PixelRays: stride_px " + std::to_string(stride_px) + " is not in [1, 256]");
  if (!(max_error_rad > 0)) throw InvalidArgument("PixelRays: max_error_rad " + format_value(max_error_rad) + " must be > 0");
  check_rotation(R_enu_cam, "R_enu_cam");
  width_ = model.width_px();
  height_ = model.height_px();
  const auto unproject = [&](std::vector<Grid*> grids) {
    std::vector<double> q;
    for (Grid* g : grids)
      for (int j = 0; j < g->ny; ++j)
        for (int i = 0; i < g->nx; ++i)
          q.push_back(g->i0 + i * g->step - 0.5), q.push_back(g->j0 + j * g->step - 0.5);
    const std::size_t n = q.size() / 2;
    std::vector<double> v(3 * n);
    std::vector<calib::PointStatus> status(n);
    model_.unproject(q.data(), n, v.data(), status.data());
    std::size_t k = 0;
    for (Grid* g : grids) {
      const std::size_t count = static_cast<std::size_t>(g->nx) * g->ny;
      g->rays.resize(count);
      g->valid.resize(count);
      for (std::size_t m = 0; m < count; ++m, ++k) {
        const bool ok = calib::has_value(status[k]);
        g->valid[m] = ok;
        g->rays[m] = ok ? Vector3d(R_enu_cam_ * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2])) : Vector3d(kNaN, kNaN, kNaN);
      }
    }
  };
  // The error of cubic interpolation grows as (stride / focal length)^4: 8 px is ample for a
  // 2048 px all-sky lens and far too coarse for a 256 px one. Halve the stride until the error
  // measured at block centres (where the cubic is worst) is within max_error_rad.
  std::vector<std::size_t> edge_blocks;
  for (int s = stride_px;; s = std::max(1, s / 2)) {
    stride_ = s;
    blocks_x_ = (width_ + s - 1) / s;
    blocks_y_ = (height_ + s - 1) / s;
    coarse_ = Grid{};
    coarse_.step = s;
    coarse_.nx = blocks_x_ + 1;
    coarse_.ny = blocks_y_ + 1;
    unproject({&coarse_});
    // A block is interior when the whole 4 x 4 stencil of its cubic is valid.
    block_edge_.assign(static_cast<std::size_t>(blocks_x_) * blocks_y_, kInterior);
    const bool cubic_possible = coarse_.nx >= 4 && coarse_.ny >= 4;
    edge_blocks.clear();
    std::vector<std::size_t> interior_blocks;
    for (int by = 0; by < blocks_y_; ++by) {
      for (int bx = 0; bx < blocks_x_; ++bx) {
        const std::size_t b = static_cast<std::size_t>(by) * blocks_x_ + bx;
        bool interior = cubic_possible;
        if (interior) {
          const int si = std::clamp(bx - 1, 0, coarse_.nx - 4), sj = std::clamp(by - 1, 0, coarse_.ny - 4);
          for (int j = sj; j < sj + 4 && interior; ++j)
            for (int i = si; i < si + 4 && interior; ++i) interior = coarse_.ok(i, j);
        }
        if (interior) {
          interior_blocks.push_back(b);
          continue;
        }
        // Outside the valid region (all four corners invalid): no rays. A valid sliver could
        // only hide inside if the region's edge curved by more than the block, e.g. 0.008 px
        // for a 1000 px image circle at stride 8; unprojecting such blocks costs seconds (mrcal
        // iterates long on rays it cannot represent).
        if (!coarse_.ok(bx, by) && !coarse_.ok(bx + 1, by) && !coarse_.ok(bx, by + 1) && !coarse_.ok(bx + 1, by + 1)) {
          block_edge_[b] = kOutside;
          continue;
        }
        edge_blocks.push_back(b);
      }
    }
    measured_error_rad_ = 0;
    if (s == 1 || interior_blocks.empty()) break;
    // ~400 probes spread over the interior: block centres and a quarter point.
    std::vector<double> q;
    const std::size_t every = std::max<std::size_t>(1, interior_blocks.size() / 200);
    for (std::size_t k = 0; k < interior_blocks.size(); k += every) {
      const int bx = static_cast<int>(interior_blocks[k] % blocks_x_), by = static_cast<int>(interior_blocks[k] / blocks_x_);
      for (const double f : {0.5, 0.25}) {
        q.push_back(std::min((bx + f) * s, width_ * 1.0) - 0.5);
        q.push_back(std::min((by + 1 - f) * s, height_ * 1.0) - 0.5);
      }
    }
    const std::size_t n = q.size() / 2;
    std::vector<double> v(3 * n);
    std::vector<calib::PointStatus> status(n);
    model_.unproject(q.data(), n, v.data(), status.data());
    for (std::size_t k = 0; k < n; ++k) {
      Vector3d r;
      if (!calib::has_value(status[k]) || !interpolate(coarse_, q[2 * k], q[2 * k + 1], &r)) continue;
      const Vector3d exact = R_enu_cam_ * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
      measured_error_rad_ = std::max(measured_error_rad_, angle_between(exact.normalized(), r));
    }
    if (measured_error_rad_ <= max_error_rad) break;
  }
  edges_.resize(edge_blocks.size());
  std::vector<Grid*> grids;
  for (std::size_t e = 0; e < edge_blocks.size(); ++e) {
    const int bx = static_cast<int>(edge_blocks[e] % blocks_x_), by = static_cast<int>(edge_blocks[e] / blocks_x_);
    // Exact corners every pixel, with two more on each side so that a cubic stencil fits at
    // the block's own edges too (fewer than 4 corners would leave only bilinear, ~1e-5 rad for
    // 1 deg pixels).
    Grid& g = edges_[e];
    g.i0 = std::max(0, bx * stride_ - 2);
    g.j0 = std::max(0, by * stride_ - 2);
    g.nx = std::min(width_, (bx + 1) * stride_ + 2) - g.i0 + 1;
    g.ny = std::min(height_, (by + 1) * stride_ + 2) - g.j0 + 1;
    g.step = 1;
    grids.push_back(&g);
    block_edge_[edge_blocks[e]] = static_cast<std::int32_t>(e);
  }
  unproject(grids);
}

bool PixelRays::interpolate(const Grid& g, double u, double v, Vector3d* out) {
  const double x = (u + 0.5 - g.i0) / g.step, y = (v + 0.5 - g.j0) / g.step;
  if (!(x >= 0 && y >= 0 && x <= g.nx - 1 && y <= g.ny - 1)) return false;
  const int ci = std::min(static_cast<int>(x), g.nx - 2), cj = std::min(static_cast<int>(y), g.ny - 2);
  if (!(g.ok(ci, cj) && g.ok(ci + 1, cj) && g.ok(ci, cj + 1) && g.ok(ci + 1, cj + 1))) return false;
  // The centred stencil, or, next to invalid corners (the rim), one shifted away from them.
  bool cubic = false;
  int si = 0, sj = 0;
  if (g.nx >= 4 && g.ny >= 4) {
    for (const int dj : {1, 0, 2}) {
      for (const int di : {1, 0, 2}) {
        si = std::clamp(ci - di, 0, g.nx - 4), sj = std::clamp(cj - dj, 0, g.ny - 4);
        cubic = true;
        for (int j = sj; j < sj + 4 && cubic; ++j)
          for (int i = si; i < si + 4 && cubic; ++i) cubic = g.ok(i, j);
        if (cubic) break;
      }
      if (cubic) break;
    }
  }
  Vector3d r = Vector3d::Zero();
  if (cubic) {
    double wx[4], wy[4];
    cubic_weights(x - si, wx);
    cubic_weights(y - sj, wy);
    for (int j = 0; j < 4; ++j) {
      Vector3d row = Vector3d::Zero();
      for (int i = 0; i < 4; ++i) row += wx[i] * g.at(si + i, sj + j);
      r += wy[j] * row;
    }
  } else {  // the rim: the stencil reaches outside the valid region
    const double tx = x - ci, ty = y - cj;
    r = (1 - ty) * ((1 - tx) * g.at(ci, cj) + tx * g.at(ci + 1, cj)) + ty * ((1 - tx) * g.at(ci, cj + 1) + tx * g.at(ci + 1, cj + 1));
  }
  const double n = r.norm();
  if (!(n > 0) || !std::isfinite(n)) return false;
  *out = r / n;
  return true;
}

bool PixelRays::exact_ray(double u, double v, Vector3d* out) const {
  const double q[2] = {u, v};
  double p[3];
  calib::PointStatus status;
  model_.unproject(q, 1, p, &status);
  if (!calib::has_value(status)) return false;
  *out = R_enu_cam_ * Vector3d(p[0], p[1], p[2]);
  return true;
}

int PixelRays::block_of(int px, int py) const {
  return block_edge_[static_cast<std::size_t>(std::min(py / stride_, blocks_y_ - 1)) * blocks_x_ +
                     std::min(px / stride_, blocks_x_ - 1)];
}

bool PixelRays::ray(double u, double v, Vector3d* dir_enu) const {
  if (!(u >= -0.5 && u <= width_ - 0.5 && v >= -0.5 && v <= height_ - 0.5)) return false;
  const int px = std::clamp(static_cast<int>(std::floor(u + 0.5)), 0, width_ - 1);
  const int py = std::clamp(static_cast<int>(std::floor(v + 0.5)), 0, height_ - 1);
  const int e = block_of(px, py);
  if (e == kOutside) return false;
  if (e < 0) return interpolate(coarse_, u, v, dir_enu);
  const Grid& g = edges_[static_cast<std::size_t>(e)];
  const int li = px - g.i0, lj = py - g.j0;
  if (g.ok(li, lj) && g.ok(li + 1, lj) && g.ok(li, lj + 1) && g.ok(li + 1, lj + 1)) return interpolate(g, u, v, dir_enu);
  return exact_ray(u, v, dir_enu);
}

bool PixelRays::corner_ray(int i, int j, Vector3d* dir_enu) const {
  if (i < 0 || j < 0 || i > width_ || j > height_) return false;
  const int bx = std::min(i / stride_, blocks_x_ - 1), by = std::min(j / stride_, blocks_y_ - 1);
  const int e = block_edge_[static_cast<std::size_t>(by) * blocks_x_ + bx];
  if (e == kOutside) return false;
  if (e < 0) {
    if (i % stride_ == 0 && j % stride_ == 0) {
      *dir_enu = coarse_.at(i / stride_, j / stride_);
      return true;  // interior blocks have valid corners
    }
    return interpolate(coarse_, i - 0.5, j - 0.5, dir_enu);
  }
  const Grid& g = edges_[static_cast<std::size_t>(e)];
  if (!g.ok(i - g.i0, j - g.j0)) return false;
  *dir_enu = g.at(i - g.i0, j - g.j0);
  return true;
}

bool PixelRays::pixel_valid(int x, int y) const {
  Vector3d r;
  return corner_ray(x, y, &r) && corner_ray(x + 1, y, &r) && corner_ray(x, y + 1, &r) && corner_ray(x + 1, y + 1, &r);
}

double PixelRays::pixel_solid_angle_sr(int x, int y) const {
  Vector3d c00, c10, c01, c11;
  if (!(corner_ray(x, y, &c00) && corner_ray(x + 1, y, &c10) && corner_ray(x, y + 1, &c01) && corner_ray(x + 1, y + 1, &c11)))
    return 0;
  return triangle_solid_angle(c00, c10, c11) + triangle_solid_angle(c00, c11, c01);
}

ImageF PixelRays::solid_angle_image() const {
  ImageF out(width_, height_, 1);
  std::vector<Vector3d> above(static_cast<std::size_t>(width_) + 1), below(above.size());
  std::vector<std::uint8_t> ok_above(above.size()), ok_below(above.size());
  for (int i = 0; i <= width_; ++i) ok_above[static_cast<std::size_t>(i)] = corner_ray(i, 0, &above[static_cast<std::size_t>(i)]);
  for (int y = 0; y < height_; ++y) {
    for (int i = 0; i <= width_; ++i) ok_below[static_cast<std::size_t>(i)] = corner_ray(i, y + 1, &below[static_cast<std::size_t>(i)]);
    for (int x = 0; x < width_; ++x) {
      const auto k = static_cast<std::size_t>(x);
      const bool ok = ok_above[k] && ok_above[k + 1] && ok_below[k] && ok_below[k + 1];
      out.pixel(x, y)[0] = ok ? static_cast<float>(triangle_solid_angle(above[k], above[k + 1], below[k + 1]) +
                                                   triangle_solid_angle(above[k], below[k + 1], below[k]))
                              : 0.0f;
    }
    std::swap(above, below);
    std::swap(ok_above, ok_below);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Rendering

class SkyImageRenderer {
 public:
  SkyImageRenderer(const SkyEvaluator& ev, const PixelRays& rays, int supersample)
      : ev_(ev), rays_(rays), n_(supersample), W_(rays.width_px()), H_(rays.height_px()) {
    const PixelRays::Grid& g = rays.coarse_;
    const int s = rays.stride_;
    // Per pixel column x and sample m (and likewise per row): the stencil's first column and
    // the four cubic weights, shared by every row.
    const auto tables = [&](int size, int blocks, int nodes, std::vector<int>* first, std::vector<double>* weights) {
      first->assign(static_cast<std::size_t>(size) * n_, 0);
      weights->assign(static_cast<std::size_t>(size) * n_ * 4, 0.0);
      if (nodes < 4) return;
      for (int x = 0; x < size; ++x) {
        const int b = std::min(x / s, blocks - 1);
        const int si = std::clamp(b - 1, 0, nodes - 4);
        for (int m = 0; m < n_; ++m) {
          const double pos = (x + (m + 0.5) / n_) / s - si;
          const std::size_t k = static_cast<std::size_t>(x) * n_ + m;
          (*first)[k] = si;
          cubic_weights(pos, &(*weights)[4 * k]);
        }
      }
    };
    tables(W_, rays.blocks_x_, g.nx, &x_first_, &x_weights_);
    tables(H_, rays.blocks_y_, g.ny, &y_first_, &y_weights_);
    // Pixels near the sun get many more samples: they go through the per-pixel path, and so
    // does every block that might hold one (by its centre's angle and its corner radius).
    near_sun_rad_ = ev.sun_radius_rad() + 1.0 * kDeg;
    fast_block_.assign(static_cast<std::size_t>(rays.blocks_x_) * rays.blocks_y_, 0);
    for (int by = 0; by < rays.blocks_y_; ++by) {
      for (int bx = 0; bx < rays.blocks_x_; ++bx) {
        const std::size_t b = static_cast<std::size_t>(by) * rays.blocks_x_ + bx;
        if (rays.block_edge_[b] != PixelRays::kInterior) continue;
        Vector3d centre;
        const double cu = std::min((bx + 0.5) * s, W_ * 1.0) - 0.5, cv = std::min((by + 0.5) * s, H_ * 1.0) - 0.5;
        if (!PixelRays::interpolate(g, cu, cv, &centre)) continue;
        double radius = 0;
        for (int dj = 0; dj <= 1; ++dj)
          for (int di = 0; di <= 1; ++di) radius = std::max(radius, angle_between(centre, g.at(bx + di, by + dj)));
        fast_block_[b] = angle_between(centre, ev.sun_dir()) > near_sun_rad_ + 2.5 * radius;
      }
    }
  }

  ImageF render(int threads, const std::function<void(double)>& progress) const {
    ImageF out(W_, H_, 3);
    parallel_for(static_cast<std::size_t>(H_), threads, [&](std::size_t y) { render_row(static_cast<int>(y), &out); },
                 progress);
    return out;
  }

 private:
  void render_row(int y, ImageF* out) const {
    const PixelRays::Grid& g = rays_.coarse_;
    const int s = rays_.stride_;
    const int by = std::min(y / s, rays_.blocks_y_ - 1);
    std::vector<Vector3d> sum(static_cast<std::size_t>(W_), Vector3d::Zero());
    std::vector<Vector3d> row(static_cast<std::size_t>(g.nx));
    bool any_fast = false;
    for (int bx = 0; bx < rays_.blocks_x_; ++bx) any_fast = any_fast || fast_block_[static_cast<std::size_t>(by) * rays_.blocks_x_ + bx];
    if (any_fast) {
      for (int k = 0; k < n_; ++k) {
        // The cubic along y once per grid column for this sample row, then along x per sample.
        const std::size_t yk = static_cast<std::size_t>(y) * n_ + k;
        const int sj = y_first_[yk];
        const double* wy = &y_weights_[4 * yk];
        for (int i = 0; i < g.nx; ++i)
          row[static_cast<std::size_t>(i)] = wy[0] * g.at(i, sj) + wy[1] * g.at(i, sj + 1) + wy[2] * g.at(i, sj + 2) + wy[3] * g.at(i, sj + 3);
        for (int x = 0; x < W_; ++x) {
          if (!fast_block_[static_cast<std::size_t>(by) * rays_.blocks_x_ + std::min(x / s, rays_.blocks_x_ - 1)]) continue;
          Vector3d acc = Vector3d::Zero();
          for (int m = 0; m < n_; ++m) {
            const std::size_t xm = static_cast<std::size_t>(x) * n_ + m;
            const int si = x_first_[xm];
            const double* wx = &x_weights_[4 * xm];
            const Vector3d r = wx[0] * row[static_cast<std::size_t>(si)] + wx[1] * row[static_cast<std::size_t>(si) + 1] +
                               wx[2] * row[static_cast<std::size_t>(si) + 2] + wx[3] * row[static_cast<std::size_t>(si) + 3];
            acc += ev_.radiance(r.normalized());
          }
          sum[static_cast<std::size_t>(x)] += acc;
        }
      }
    }
    const double inv = 1.0 / (n_ * n_);
    for (int x = 0; x < W_; ++x) {
      float* p = out->pixel(x, y);
      Vector3d mean;
      if (fast_block_[static_cast<std::size_t>(by) * rays_.blocks_x_ + std::min(x / s, rays_.blocks_x_ - 1)]) mean = sum[static_cast<std::size_t>(x)] * inv;
      else mean = render_pixel(x, y);
      for (int c = 0; c < 3; ++c) p[c] = static_cast<float>(mean[c]);
    }
  }

  // The per-pixel path: the rim of the valid region, and the sun's neighbourhood.
  Vector3d render_pixel(int x, int y) const {
    Vector3d corner[4];
    int valid = 0;
    for (int k = 0; k < 4; ++k) valid += rays_.corner_ray(x + (k & 1), y + (k >> 1), &corner[k]);
    if (valid == 0) return Vector3d::Zero();
    if (valid < 4) {
      // Partly outside the lens's valid region: exact rays per sample, the mean of the valid
      // ones (the model says nothing about the rest, and zeros would fake a dark rim).
      std::vector<double> q;
      for (int j = 0; j < n_; ++j)
        for (int i = 0; i < n_; ++i) q.push_back(x - 0.5 + (i + 0.5) / n_), q.push_back(y - 0.5 + (j + 0.5) / n_);
      const std::size_t count = q.size() / 2;
      std::vector<double> v(3 * count);
      std::vector<calib::PointStatus> status(count);
      rays_.model_.unproject(q.data(), count, v.data(), status.data());
      Vector3d acc = Vector3d::Zero();
      int used = 0;
      for (std::size_t k = 0; k < count; ++k) {
        if (!calib::has_value(status[k])) continue;
        acc += ev_.radiance((rays_.R_enu_cam_ * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2])).normalized());
        ++used;
      }
      return used ? Vector3d(acc / used) : Vector3d::Zero();
    }
    Vector3d centre;
    if (!rays_.ray(x, y, &centre)) centre = (corner[0] + corner[1] + corner[2] + corner[3]).normalized();
    double radius = 0;
    for (const auto& c : corner) radius = std::max(radius, angle_between(centre, c));
    const double to_sun = angle_between(centre, ev_.sun_dir());
    int n = n_;
    if (to_sun < near_sun_rad_ + radius) n = std::max(n, 16);  // the circumsolar peak
    if (to_sun < ev_.sun_radius_rad() + 1.5 * radius + 1e-9) {
      // The disc: >= 128 samples per disc radius (jittered, below), so that its edge (a step)
      // integrates to ~2e-4.
      const double pixel_rad = std::sqrt(triangle_solid_angle(corner[0], corner[1], corner[3]) +
                                         triangle_solid_angle(corner[0], corner[3], corner[2]));
      n = std::max(n, static_cast<int>(std::clamp(std::ceil(128 * pixel_rad / ev_.sun_radius_rad()), 16.0, 256.0)));
    }
    Vector3d acc = Vector3d::Zero();
    if (to_sun >= near_sun_rad_ + radius) {
      int used = 0;
      for (int j = 0; j < n; ++j) {
        for (int i = 0; i < n; ++i) {
          Vector3d r;
          if (!rays_.ray(x - 0.5 + (i + 0.5) / n, y - 0.5 + (j + 0.5) / n, &r)) continue;
          acc += ev_.radiance(r);
          ++used;
        }
      }
      return used ? Vector3d(acc / used) : Vector3d::Zero();
    }
    // Near the sun each sample is weighted by its sub-cell's solid angle (from the sub-cell
    // corners' rays): the mean over the footprint is per steradian, and a disc smaller than a
    // pixel would otherwise take the Jacobian at its own spot for the pixel's mean (~1 % at
    // 1 deg per pixel).
    std::vector<Vector3d> sub((static_cast<std::size_t>(n) + 1) * (n + 1));
    std::vector<std::uint8_t> sub_ok(sub.size());
    for (int j = 0; j <= n; ++j)
      for (int i = 0; i <= n; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * (n + 1) + i;
        sub_ok[k] = rays_.ray(x - 0.5 + static_cast<double>(i) / n, y - 0.5 + static_cast<double>(j) / n, &sub[k]);
      }
    double weight = 0;
    for (int j = 0; j < n; ++j) {
      for (int i = 0; i < n; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * (n + 1) + i, k1 = k + 1, k2 = k + n + 1, k3 = k2 + 1;
        // One sample per sub-cell at a quasi-random spot (R2 sequence, Roberts 2018): a grid of
        // cell centres aliases with straight edges parallel to it (the horizon, a skyline)
        // and missed 0.6 % of a disc the horizon halves; jittered, the edge errors cancel.
        const double m = static_cast<double>(j * n + i + 1);
        const double fx = 0.5 + m * 0.7548776662466927, fy = 0.5 + m * 0.5698402909980532;
        Vector3d r;
        if (!(sub_ok[k] && sub_ok[k1] && sub_ok[k2] && sub_ok[k3]) ||
            !rays_.ray(x - 0.5 + (i + fx - std::floor(fx)) / n, y - 0.5 + (j + fy - std::floor(fy)) / n, &r))
          continue;
        const double w = triangle_solid_angle(sub[k], sub[k1], sub[k3]) + triangle_solid_angle(sub[k], sub[k3], sub[k2]);
        acc += w * ev_.radiance(r);
        weight += w;
      }
    }
    return weight > 0 ? Vector3d(acc / weight) : Vector3d::Zero();
  }

  const SkyEvaluator& ev_;
  const PixelRays& rays_;
  int n_, W_, H_;
  double near_sun_rad_ = 0;
  std::vector<int> x_first_, y_first_;
  std::vector<double> x_weights_, y_weights_;
  std::vector<std::uint8_t> fast_block_;
};

namespace {
void check_camera(const SimulatedCamera& camera) {
  if (camera.supersample < 1 || camera.supersample > 64)
    throw InvalidArgument("SimulatedCamera: supersample " + std::to_string(camera.supersample) + " is not in [1, 64]");
  if (camera.bit_depth < 1 || camera.bit_depth > 16)
    throw InvalidArgument("SimulatedCamera: bit_depth " + std::to_string(camera.bit_depth) + " is not in [1, 16]");
  if (!(camera.gain > 0 && std::isfinite(camera.gain)))
    throw InvalidArgument("SimulatedCamera: gain " + format_value(camera.gain) + " must be finite and > 0");
  check_rotation(camera.R_enu_cam, "SimulatedCamera: R_enu_cam");
  if (!(std::isfinite(camera.dark_current_e_per_s) && camera.dark_current_e_per_s >= 0))
    throw InvalidArgument("SimulatedCamera: dark_current_e_per_s " + format_value(camera.dark_current_e_per_s) +
                          " must be finite and >= 0");
}
}  // namespace

// ---------------------------------------------------------------------------------------------
// The sensor's noise in electrons

void SensorNoise::validate() const {
  const auto check = [](const char* field, double v, double lo, double hi, const char* unit) {
    if (!(std::isfinite(v) && v >= lo && v <= hi))
      throw InvalidArgument(std::string("SensorNoise: ") + field + " " + format_value(v) + " is not in [" + format_value(lo) +
                            ", " + format_value(hi) + "] " + unit);
  };
  check("full_well_e", full_well_e, 1, 1e7, "e-");
  check("read_noise_e", read_noise_e, 0, 1e4, "e-");
  check("dark_current_e_per_s", dark_current_e_per_s, 0, 1e7, "e-/s");
}

SensorNoise SensorNoise::from_spec(const std::string& spec) {
  SensorNoise n;
  if (spec == "realistic") return n;
  if (spec == "none") {
    n.enabled = false;
    return n;
  }
  if (spec == "low-light") {
    n.full_well_e = 2500, n.read_noise_e = 8, n.dark_current_e_per_s = 100;
    return n;
  }
  // FULLWELL_E,READ_E,DARK_E_PER_S: three finite numbers, nothing else.
  double v[3];
  std::size_t pos = 0;
  for (int k = 0; k < 3; ++k) {
    const std::size_t end = k < 2 ? spec.find(',', pos) : spec.size();
    const std::string field = end == std::string::npos ? std::string() : spec.substr(pos, end - pos);
    std::size_t used = 0;
    bool ok = !field.empty();
    try {
      if (ok) v[k] = std::stod(field, &used);
    } catch (const std::exception&) {
      ok = false;
    }
    if (!ok || used != field.size() || (k < 2 && end == std::string::npos))
      throw InvalidArgument("noise spec '" + spec +
                            "' is not none, realistic, low-light or FULLWELL_E,READ_E,DARK_E_PER_S (e.g. 10000,5,20)");
    pos = end + 1;
  }
  n.full_well_e = v[0], n.read_noise_e = v[1], n.dark_current_e_per_s = v[2];
  n.validate();
  return n;
}

std::string SensorNoise::spec() const {
  if (!enabled) return "none";
  return format_value(full_well_e) + "," + format_value(read_noise_e) + "," + format_value(dark_current_e_per_s);
}

void apply_sensor_noise(SimulatedCamera& camera, const SensorNoise& noise) {
  noise.validate();
  RadiometricModel& rm = camera.radiometry;
  const double range_dn = rm.saturation_dn - rm.black_level_dn;
  if (!(std::isfinite(range_dn) && range_dn > 0))
    throw InvalidArgument("apply_sensor_noise: saturation_dn " + format_value(rm.saturation_dn) +
                          " must be above black_level_dn " + format_value(rm.black_level_dn));
  rm.gain_e_per_dn = noise.full_well_e / range_dn;
  // The merge's weights need some read noise even for noise-free frames (its noise floor): keep
  // the sensor's value, only the switches go off.
  rm.read_noise_dn = noise.read_noise_e / rm.gain_e_per_dn;
  camera.shot_noise = camera.read_noise = noise.enabled;
  camera.dark_current_e_per_s = noise.enabled ? noise.dark_current_e_per_s : 0;
  camera.dark_black_clamp = noise.black_clamp;
}

ImageF render_radiance(const SkyScene& scene, const SimulatedCamera& camera, const std::function<void(double)>& progress) {
  check_camera(camera);
  const SkyEvaluator ev(scene);
  const PixelRays rays(camera.model, camera.R_enu_cam, camera.ray_grid_stride_px);
  const SkyImageRenderer renderer(ev, rays, camera.supersample);
  return renderer.render(resolve_threads(camera.threads), progress);
}

// ---------------------------------------------------------------------------------------------
// The radiometric chain, forwards

namespace {

std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Normal deviates from mt19937_64 by Marsaglia's polar form of Box-Muller (no trigonometry): the
// same numbers on every standard library, which std::normal_distribution does not promise.
class Normal {
 public:
  explicit Normal(std::uint64_t seed) : gen_(seed) {}
  double operator()() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u, v, s;
    do {
      u = static_cast<double>(gen_() >> 11) * 0x1.0p-52 - 1;  // [-1, 1)
      v = static_cast<double>(gen_() >> 11) * 0x1.0p-52 - 1;
      s = u * u + v * v;
    } while (s >= 1 || s == 0);
    const double f = std::sqrt(-2 * std::log(s) / s);
    spare_ = v * f;
    has_spare_ = true;
    return u * f;
  }

 private:
  std::mt19937_64 gen_;
  double spare_ = 0;
  bool has_spare_ = false;
};

// Vignetting v(r) = 1 + a1 r^2 + a2 r^4 + ... (radiometry.hpp), evaluated here from the fields so
// that the simulator does not depend on radiometry.cpp.
// channel < 0: the common falloff; else channel c's where the model has per-channel ones.
double vignetting_at(const Vignetting& v, double x, double y, int channel = -1) {
  const std::vector<double>& k =
      channel >= 0 && v.per_channel() ? v.channel_coefficients[static_cast<std::size_t>(channel)] : v.coefficients;
  if (k.empty()) return 1;
  const double r2 = ((x - v.centre_px.x()) * (x - v.centre_px.x()) + (y - v.centre_px.y()) * (y - v.centre_px.y())) /
                    (v.radius_px * v.radius_px);
  double acc = 1, p = r2;
  for (double a : k) acc += a * p, p *= r2;
  return std::max(acc, 0.0);
}

// The camera's forward response: linear signal -> DN above black, the inverse of the table's
// map (radiometry.hpp: N knots equally spaced over [0, saturation - black], linear between them,
// extrapolated along the end segments). Identity without a table.
class ForwardResponse {
 public:
  explicit ForwardResponse(const RadiometricModel& m) : table_(m.inverse_response) {
    if (table_.empty()) return;
    if (table_.size() < 2) throw InvalidArgument("radiometry: inverse_response needs >= 2 knots, got 1");
    for (std::size_t i = 0; i < table_.size(); ++i) {
      if (!std::isfinite(table_[i]) || (i > 0 && !(table_[i] > table_[i - 1])))
        throw InvalidArgument("radiometry: inverse_response[" + std::to_string(i) + "] " + format_value(table_[i]) +
                              " is not finite and increasing (it cannot be inverted)");
    }
    knot_dn_ = (m.saturation_dn - m.black_level_dn) / static_cast<double>(table_.size() - 1);
  }
  double operator()(double linear) const {
    if (table_.empty()) return linear;
    const std::size_t n = table_.size();
    std::size_t k;
    if (linear <= table_[0]) k = 0;
    else if (linear >= table_[n - 1]) k = n - 2;
    else k = static_cast<std::size_t>(std::upper_bound(table_.begin(), table_.end(), linear) - table_.begin()) - 1;
    k = std::min(k, n - 2);
    const double t = (linear - table_[k]) / (table_[k + 1] - table_[k]);
    return (static_cast<double>(k) + t) * knot_dn_;
  }

 private:
  std::vector<double> table_;
  double knot_dn_ = 1;
};

void check_radiometry(const RadiometricModel& m) {
  const auto bad = [](const std::string& field, double v, const char* rule) {
    throw InvalidArgument("radiometry: " + field + " " + format_value(v) + " " + rule);
  };
  if (!(std::isfinite(m.black_level_dn) && m.black_level_dn >= 0)) bad("black_level_dn", m.black_level_dn, "must be finite and >= 0");
  if (!(std::isfinite(m.saturation_dn) && m.saturation_dn > m.black_level_dn))
    bad("saturation_dn", m.saturation_dn, "must be finite and above black_level_dn");
  if (!(std::isfinite(m.scale) && m.scale > 0)) bad("scale", m.scale, "must be finite and > 0");
  if (!(m.nd_transmittance > 0 && m.nd_transmittance <= 1)) bad("nd_transmittance", m.nd_transmittance, "is not in (0, 1]");
  for (int c = 0; c < 3; ++c)
    if (!(m.nd_colour[c] > 0 && std::isfinite(m.nd_colour[c]))) bad("nd_colour", m.nd_colour[c], "must be finite and > 0");
  if (!(std::isfinite(m.read_noise_dn) && m.read_noise_dn >= 0)) bad("read_noise_dn", m.read_noise_dn, "must be finite and >= 0");
  if (!(std::isfinite(m.gain_e_per_dn) && m.gain_e_per_dn > 0)) bad("gain_e_per_dn", m.gain_e_per_dn, "must be finite and > 0");
  if (!m.camera_to_rgb.allFinite() || !(std::abs(m.camera_to_rgb.determinant()) > 1e-12))
    bad("camera_to_rgb determinant", m.camera_to_rgb.determinant(), "must be finite and non-zero (it is inverted)");
  if (!m.vignetting.empty()) {
    if (!(std::isfinite(m.vignetting.radius_px) && m.vignetting.radius_px > 0))
      bad("vignetting.radius_px", m.vignetting.radius_px, "must be finite and > 0");
    if (!m.vignetting.centre_px.allFinite()) bad("vignetting.centre_px x", m.vignetting.centre_px.x(), "must be finite");
    for (double a : m.vignetting.coefficients)
      if (!std::isfinite(a)) bad("vignetting coefficient", a, "must be finite");
    for (const auto& k : m.vignetting.channel_coefficients)
      for (double a : k)
        if (!std::isfinite(a)) bad("vignetting channel coefficient", a, "must be finite");
  }
}

}  // namespace

std::vector<BracketFrame> expose_bracket(const ImageF& radiance, const SimulatedCamera& camera,
                                         const std::vector<double>& exposures_s) {
  check_camera(camera);
  const RadiometricModel& rm = camera.radiometry;
  check_radiometry(rm);
  if (exposures_s.empty()) throw InvalidArgument("render_bracket: no exposures");
  for (double t : exposures_s)
    if (!(std::isfinite(t) && t > 0)) throw InvalidArgument("render_bracket: exposure " + format_value(t) + " s must be finite and > 0");
  const int W = camera.model.width_px(), H = camera.model.height_px();
  if (radiance.width != W || radiance.height != H || radiance.channels != 3)
    throw InvalidArgument("expose_bracket: radiance is " + std::to_string(radiance.width) + "x" + std::to_string(radiance.height) +
                          "x" + std::to_string(radiance.channels) + ", the camera needs " + std::to_string(W) + "x" +
                          std::to_string(H) + "x3");
  const ForwardResponse response(rm);
  const bool identity = rm.camera_to_rgb == Eigen::Matrix3d::Identity();
  const Eigen::Matrix3d rgb_to_camera = identity ? Eigen::Matrix3d::Identity() : Eigen::Matrix3d(rm.camera_to_rgb.inverse());
  const bool neutral_nd = rm.nd_colour == Eigen::Vector3d::Ones();
  const double max_dn = std::floor(std::min(rm.saturation_dn, std::ldexp(1.0, camera.bit_depth) - 1));
  // DN per electron at this gain: electrons = DN * gain_e_per_dn / gain.
  const double dn_per_electron = camera.gain / rm.gain_e_per_dn;
  const double read_var = camera.read_noise ? rm.read_noise_dn * rm.read_noise_dn : 0.0;
  const int channels = camera.bayer ? 1 : 3;
  std::vector<BracketFrame> frames(exposures_s.size());
  const int threads = resolve_threads(camera.threads);
  for (std::size_t f = 0; f < exposures_s.size(); ++f) {
    BracketFrame& frame = frames[f];
    frame.exposure_s = exposures_s[f];
    frame.gain = camera.gain;
    frame.image = Image16(W, H, channels);
    const double factor = exposures_s[f] * camera.gain * rm.nd_transmittance / rm.scale;
    const bool colour_falloff = (camera.bayer || channels == 3) && rm.vignetting.per_channel();
    // Dark electrons over this exposure, in DN; the black clamp removes their mean, not their noise.
    const double dark_dn = camera.dark_current_e_per_s * exposures_s[f] * dn_per_electron;
    const double dark_offset_dn = camera.dark_black_clamp ? 0.0 : dark_dn;
    // One generator per (frame, row), seeded from the camera's seed: rows can run on any thread
    // and the frames stay identical for a seed.
    parallel_for(static_cast<std::size_t>(H), threads, [&](std::size_t yy) {
      const int y = static_cast<int>(yy);
      Normal normal(splitmix64(splitmix64(splitmix64(camera.seed) ^ f) ^ yy));
      for (int x = 0; x < W; ++x) {
        const float* L = radiance.pixel(x, y);
        Vector3d cam = luminance::rgb_of(L);
        if (!identity) cam = rgb_to_camera * cam;
        if (!neutral_nd) cam = cam.cwiseProduct(rm.nd_colour);  // a coloured ND filter, per camera channel
        const double k_common = factor * vignetting_at(rm.vignetting, x, y);
        std::uint16_t* out = frame.image.pixel(x, y);
        for (int o = 0; o < channels; ++o) {
          // RGGB: R at (even, even), B at (odd, odd), G elsewhere.
          const int c = camera.bayer ? ((y & 1) == 0 ? ((x & 1) == 0 ? 0 : 1) : ((x & 1) == 0 ? 1 : 2)) : o;
          // Colour frames: each channel's own falloff where the model has them (mono: the common one).
          const double k = colour_falloff ? factor * vignetting_at(rm.vignetting, x, y, c) : k_common;
          const double dn_above = response(std::max(0.0, cam[c] * k));
          double var = read_var;
          if (camera.shot_noise) var += (std::max(0.0, dn_above) + dark_dn) * dn_per_electron;  // electrons' variance, in DN^2
          double value = dn_above + rm.black_level_dn + dark_offset_dn;
          // Far above the clip (the sun, long exposures) noise cannot change the result: skip
          // drawing it (the stream stays a function of the data, so frames stay deterministic).
          if (var > 0 && !(value - 12 * std::sqrt(var) > max_dn)) value += std::sqrt(var) * normal();
          value = std::clamp(std::floor(value + 0.5), 0.0, max_dn);
          out[o] = static_cast<std::uint16_t>(value);
        }
      }
    });
  }
  return frames;
}

std::vector<BracketFrame> render_bracket(const SkyScene& scene, const SimulatedCamera& camera,
                                         const std::vector<double>& exposures_s,
                                         const std::function<void(double)>& progress) {
  check_camera(camera);
  check_radiometry(camera.radiometry);
  if (exposures_s.empty()) throw InvalidArgument("render_bracket: no exposures");
  for (double t : exposures_s)
    if (!(std::isfinite(t) && t > 0)) throw InvalidArgument("render_bracket: exposure " + format_value(t) + " s must be finite and > 0");
  return expose_bracket(render_radiance(scene, camera, progress), camera, exposures_s);
}

}  // namespace skyshade::sim
