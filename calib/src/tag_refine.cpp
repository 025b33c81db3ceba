// Tag corners from curved edge fits (docs/DETECTION.md, "Tag corner refinement").
#include "tag_refine.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Dense>

namespace skyshade::calib::detail {

bool sample_bilinear(const GrayImage& im, double x, double y, double* value) {
  if (!(x >= 0 && y >= 0 && x <= im.width - 1 && y <= im.height - 1)) return false;
  const int x0 = std::min(static_cast<int>(x), im.width - 2 < 0 ? 0 : im.width - 2);
  const int y0 = std::min(static_cast<int>(y), im.height - 2 < 0 ? 0 : im.height - 2);
  if (im.width < 2 || im.height < 2) return false;
  const double fx = x - x0, fy = y - y0;
  const std::uint8_t* p = im.pixels.data() + static_cast<std::size_t>(y0) * im.width + x0;
  const double a = p[0] + fx * (p[1] - p[0]);
  const double b = p[im.width] + fx * (p[im.width + 1] - p[im.width]);
  *value = a + fy * (b - a);
  return true;
}

namespace {

// Below these the step cannot be located without the data bits or the neighbouring edge in its
// window (measured, docs/DETECTION.md "Tag corner refinement"): such corners keep AprilTag's.
constexpr double kMinHalfWindow_px = 1.25;  // +-0.55 bit along the normal: a bit of >= 2.3 px
constexpr double kCornerClearance_px = 1.5;   // samples stay this far from the adjacent edge
constexpr double kMaxFitRms_px = 0.25;       // residual RMS of an edge's accepted samples
constexpr double kMinInliers = 0.6;          // fraction of an edge's samples the fit keeps

// One edge: from corner A to corner B, outward normal n (towards the white outside).
struct EdgeCurve {
  Eigen::Vector2d a, u, n;
  double length = 0;
  // Width of the tag's black border along n at each end, in px (a foreshortened tag is thinner
  // across some edges than others), and the interior angle of the quad at each end.
  double depth_a = 0, depth_b = 0, angle_a = 0, angle_b = 0;
  Eigen::VectorXd coef;  // offset along n as a polynomial in tau = t / length - 0.5
  bool ok = false;

  double offset(double tau) const {
    double v = 0, p = 1;
    for (int i = 0; i < coef.size(); ++i, p *= tau) v += coef[i] * p;
    return coef.size() ? v : 0.0;
  }
  double doffset(double tau) const {
    double v = 0, p = 1;
    for (int i = 1; i < coef.size(); ++i, p *= tau) v += i * coef[i] * p;
    return v;
  }
  Eigen::Vector2d point(double tau) const { return a + (tau + 0.5) * length * u + offset(tau) * n; }
  Eigen::Vector2d tangent(double tau) const { return length * u + doffset(tau) * n; }
};

// Position of the black-to-white step along the normal through `base` (signed, along n),
// from the area under the profile between levels measured at both ends. NaN if unusable.
double step_position(const GrayImage& im, const Eigen::Vector2d& base, const Eigen::Vector2d& n,
                     double half_width) {
  constexpr double ds = 0.25;
  const int m = static_cast<int>(std::ceil(half_width / ds));
  std::vector<double> prof(2 * m + 1);
  for (int i = -m; i <= m; ++i) {
    const Eigen::Vector2d q = base + (i * ds) * n;
    if (!sample_bilinear(im, q.x(), q.y(), &prof[static_cast<std::size_t>(i + m)])) return static_cast<double>(NAN);
  }
  // Levels: mean of the outermost sixth on each side.
  const int nq = std::max(2, (2 * m + 1) / 6);
  double black = 0, white = 0;
  for (int i = 0; i < nq; ++i) {
    black += prof[static_cast<std::size_t>(i)];
    white += prof[prof.size() - 1 - static_cast<std::size_t>(i)];
  }
  black /= nq;
  white /= nq;
  const double contrast = white - black;
  if (contrast < 15) return static_cast<double>(NAN);  // no clear step here
  // Area above black over [-hw, hw] (trapezoid) = contrast * (hw - e).
  double area = 0;
  for (std::size_t i = 0; i + 1 < prof.size(); ++i)
    area += 0.5 * ds * ((prof[i] - black) + (prof[i + 1] - black));
  const double hw = m * ds;
  const double e = hw - area / contrast;
  if (!(std::abs(e) < hw * 0.8)) return static_cast<double>(NAN);
  return e;
}

// The half window at position t along the edge: +-0.55 of a bit measured along this edge's
// normal there (the window must stay inside the 1-bit black border and its white surround).
double half_window(const EdgeCurve& e, double t, int border_cells) {
  const double depth = e.depth_a + (e.depth_b - e.depth_a) * t / e.length;
  return std::min(5.0, 0.55 * depth / border_cells);
}

// Distance along the edge the samples keep from a corner of interior angle `angle` so that the
// window (half width hw, on the black side) stays kCornerClearance_px from the adjacent edge.
double end_gap(double angle, double hw) {
  const double s = std::max(0.2, std::sin(angle));
  return std::max((kCornerClearance_px + hw * std::abs(std::cos(angle))) / s, 2.0);
}

// The step's offsets along the edge: (tau, offset along n) of each usable sample.
void sample_edge(const GrayImage& im, const EdgeCurve& edge, int border_cells, const EdgeCurve* predicted,
                 std::vector<double>& taus, std::vector<double>& offs) {
  const double L = edge.length;
  const double g0 = end_gap(edge.angle_a, half_window(edge, 0, border_cells));
  const double g1 = end_gap(edge.angle_b, half_window(edge, L, border_cells));
  const int ns = static_cast<int>((L - g0 - g1) / 0.75);
  for (int i = 0; i <= ns; ++i) {
    const double t = g0 + (L - g0 - g1) * i / std::max(1, ns);
    const double tau = t / L - 0.5;
    Eigen::Vector2d base = edge.a + t * edge.u;
    Eigen::Vector2d nn = edge.n;
    if (predicted) {
      base += predicted->offset(tau) * edge.n;
      // Sample along the predicted curve's own normal (accurate where the edge curves).
      const Eigen::Vector2d tg = predicted->tangent(tau).normalized();
      nn = Eigen::Vector2d(tg.y(), -tg.x());
      if (nn.dot(edge.n) < 0) nn = -nn;
    }
    const double e = step_position(im, base, nn, half_window(edge, t, border_cells));
    if (!std::isfinite(e)) continue;
    const Eigen::Vector2d d = base + e * nn - edge.a;  // the edge point, from corner A
    taus.push_back(d.dot(edge.u) / L - 0.5);
    offs.push_back(d.dot(edge.n));
  }
}

// Fits the offset polynomial to the samples with outliers (a data bit leaking into the profile,
// a specular spot) beyond 3 MAD dropped; false when too few samples survive or they scatter.
bool fit_offsets(const std::vector<double>& taus, const std::vector<double>& offs, int degree, Eigen::VectorXd& coef) {
  const int ncoef = degree + 1;
  if (static_cast<int>(taus.size()) < std::max(6, 3 * ncoef)) return false;
  std::vector<double> w(taus.size(), 1.0), res(taus.size());
  for (int iter = 0; iter < 3; ++iter) {
    Eigen::MatrixXd A(taus.size(), ncoef);
    Eigen::VectorXd b(taus.size());
    for (std::size_t i = 0; i < taus.size(); ++i) {
      double p = 1;
      for (int k = 0; k < ncoef; ++k, p *= taus[i]) A(static_cast<Eigen::Index>(i), k) = w[i] * p;
      b[static_cast<Eigen::Index>(i)] = w[i] * offs[i];
    }
    coef = A.colPivHouseholderQr().solve(b);
    for (std::size_t i = 0; i < taus.size(); ++i) {
      double v = 0, p = 1;
      for (int k = 0; k < ncoef; ++k, p *= taus[i]) v += coef[k] * p;
      res[i] = std::abs(offs[i] - v);
    }
    std::vector<double> sorted = res;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2), sorted.end());
    const double mad = std::max(0.02, 1.4826 * sorted[sorted.size() / 2]);
    for (std::size_t i = 0; i < taus.size(); ++i) w[i] = res[i] < 3 * mad ? 1.0 : 0.0;
  }
  double n = 0, ss = 0;
  for (std::size_t i = 0; i < taus.size(); ++i) n += w[i], ss += w[i] * res[i] * res[i];
  return coef.allFinite() && n >= kMinInliers * static_cast<double>(taus.size()) && n >= 3 * ncoef &&
         std::sqrt(ss / n) <= kMaxFitRms_px;
}

// Samples one edge against a predicted curve (or the straight quad edge) and fits it. A short
// edge is fitted as a line: its curvature is below the noise, and a parabola extrapolated from
// its middle to the corners amplifies the noise.
bool fit_edge(const GrayImage& im, EdgeCurve& edge, int degree, int border_cells, const EdgeCurve* predicted) {
  if (half_window(edge, 0, border_cells) < kMinHalfWindow_px ||
      half_window(edge, edge.length, border_cells) < kMinHalfWindow_px)
    return false;
  std::vector<double> taus, offs;
  sample_edge(im, edge, border_cells, predicted, taus, offs);
  if (taus.empty()) return false;
  const double span = edge.length * (*std::max_element(taus.begin(), taus.end()) - *std::min_element(taus.begin(), taus.end()));
  const int deg = span >= 20 ? degree : 1;
  edge.ok = fit_offsets(taus, offs, deg, edge.coef);
  return edge.ok;
}

// A lens bends a small tag's opposite edges alike: their curvature vectors (in the image) point
// roughly the same way with sizes of the same order. Where a pair disagrees (opposite ways, or
// one over 6x the other), what the parabolas fitted is not the lens but the data bits beside
// the border, sharpening or a bent print: both become lines. Measured (bench_refine, judge):
// on AprilTag's real images the parabolas moved corners away from the best blurred quad, lines
// towards it; through the fisheye the rule keeps the curvature it needs.
std::array<int, 4> pass2_degrees(const std::array<EdgeCurve, 4>& first, int degree) {
  constexpr double kMinCos = -0.3, kMinRatio = 0.15;
  std::array<int, 4> deg = {degree, degree, degree, degree};
  if (degree < 2) return deg;
  for (std::size_t i = 0; i < 2; ++i) {
    const EdgeCurve &a = first[i], &b = first[i + 2];
    bool agree = a.ok && b.ok && a.coef.size() > 2 && b.coef.size() > 2;
    if (agree) {
      // Curvature ~ the tau^2 coefficient over the length squared, along each outward normal.
      const Eigen::Vector2d va = a.coef[2] / (a.length * a.length) * a.n, vb = b.coef[2] / (b.length * b.length) * b.n;
      const double na = va.norm(), nb = vb.norm();
      agree = va.dot(vb) > kMinCos * na * nb && std::min(na, nb) > kMinRatio * std::max(na, nb);
    }
    if (!agree) deg[i] = deg[i + 2] = 1;
  }
  return deg;
}

// The four edges of AprilTag's quad with their normals, border widths and corner angles.
bool quad_edges(const std::array<Eigen::Vector2d, 4>& c, std::array<EdgeCurve, 4>& edges) {
  const Eigen::Vector2d centre = 0.25 * (c[0] + c[1] + c[2] + c[3]);
  for (std::size_t i = 0; i < 4; ++i) {
    EdgeCurve& e = edges[i];
    e.a = c[i];
    const Eigen::Vector2d d = c[(i + 1) % 4] - e.a;
    e.length = d.norm();
    if (!(e.length > 1e-6)) return false;
    e.u = d / e.length;
    e.n = Eigen::Vector2d(e.u.y(), -e.u.x());
    if (e.n.dot(e.a + 0.5 * d - centre) < 0) e.n = -e.n;  // outward
    // Across the tag from each end: the far corner of the adjacent edge.
    e.depth_a = std::max(0.0, -(c[(i + 3) % 4] - e.a).dot(e.n));
    e.depth_b = std::max(0.0, -(c[(i + 2) % 4] - e.a).dot(e.n));
    const Eigen::Vector2d da = (c[(i + 3) % 4] - c[i]).normalized(), db = (c[(i + 2) % 4] - c[(i + 1) % 4]).normalized();
    e.angle_a = std::acos(std::clamp(da.dot(e.u), -1.0, 1.0));
    e.angle_b = std::acos(std::clamp(db.dot(-e.u), -1.0, 1.0));
  }
  return true;
}

// Where the curve ending at a corner (p) meets the one starting there (q): 2-D Newton from the
// quad's corner. False when they do not meet.
bool intersect(const EdgeCurve& p, const EdgeCurve& q, Eigen::Vector2d& corner) {
  double t1 = 0.5, t2 = -0.5;
  for (int it = 0; it < 20; ++it) {
    const Eigen::Vector2d f = p.point(t1) - q.point(t2);
    Eigen::Matrix2d J;
    J.col(0) = p.tangent(t1);
    J.col(1) = -q.tangent(t2);
    if (std::abs(J.determinant()) < 1e-9) return false;
    const Eigen::Vector2d step = J.inverse() * f;
    t1 -= step.x();
    t2 -= step.y();
    if (step.norm() < 1e-10) {
      corner = 0.5 * (p.point(t1) + q.point(t2));
      return corner.allFinite();
    }
  }
  return false;
}

}  // namespace

void refine_tag_corners_edgefit(const GrayImage& im, std::array<Eigen::Vector2d, 4>& corners,
                                int border_cells, int degree, std::array<bool, 4>& ok) {
  ok = {false, false, false, false};
  std::array<EdgeCurve, 4> edges;
  if (!quad_edges(corners, edges)) return;
  // Pass 1 around the straight quad edges, pass 2 around the fitted curves.
  std::array<EdgeCurve, 4> first = edges;
  for (auto& e : first) fit_edge(im, e, degree, border_cells, nullptr);
  const std::array<int, 4> deg2 = pass2_degrees(first, degree);
  for (std::size_t i = 0; i < 4; ++i) {
    edges[i].ok = false;
    if (!first[i].ok) continue;
    EdgeCurve second = edges[i];
    if (fit_edge(im, second, deg2[i], border_cells, &first[i])) edges[i] = second;
  }
  std::array<Eigen::Vector2d, 4> out = corners;
  for (std::size_t i = 0; i < 4; ++i) {
    const EdgeCurve& p = edges[(i + 3) % 4];  // ends at corner i
    const EdgeCurve& q = edges[i];            // starts at corner i
    Eigen::Vector2d c;
    if (!p.ok || !q.ok || !intersect(p, q, c)) continue;
    // AprilTag's corner is within a pixel or so; a larger move is a fit gone wrong.
    const double bit = std::min(p.depth_b, q.depth_a) / border_cells;
    if ((c - corners[i]).norm() > std::max(1.0, 0.6 * bit)) continue;
    out[i] = c;
    ok[i] = true;
  }
  corners = out;
}

}  // namespace skyshade::calib::detail
