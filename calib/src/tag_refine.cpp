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

// One edge: from corner A to corner B, outward normal n (towards the white outside).
struct EdgeCurve {
  Eigen::Vector2d a, u, n;
  double length = 0;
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
    if (!sample_bilinear(im, q.x(), q.y(), &prof[static_cast<std::size_t>(i + m)])) return NAN;
  }
  // Levels: mean of the outermost quarter on each side.
  const int nq = std::max(2, (2 * m + 1) / 6);
  double black = 0, white = 0;
  for (int i = 0; i < nq; ++i) {
    black += prof[static_cast<std::size_t>(i)];
    white += prof[prof.size() - 1 - static_cast<std::size_t>(i)];
  }
  black /= nq;
  white /= nq;
  const double contrast = white - black;
  if (contrast < 15) return NAN;  // no clear step here
  // Area above black over [-hw, hw] (trapezoid) = contrast * (hw - e).
  double area = 0;
  for (std::size_t i = 0; i + 1 < prof.size(); ++i)
    area += 0.5 * ds * ((prof[i] - black) + (prof[i + 1] - black));
  const double hw = m * ds;
  const double e = hw - area / contrast;
  if (!(std::abs(e) < hw * 0.8)) return NAN;
  return e;
}

// Samples one edge against a predicted curve and fits the offset polynomial.
bool fit_edge(const GrayImage& im, EdgeCurve& edge, int degree, double half_width,
              const EdgeCurve* predicted) {
  const double L = edge.length;
  const double end_gap = std::max(2.5, 0.08 * L);
  if (L < 2 * end_gap + 4) return false;
  std::vector<double> taus, offs;
  const int ns = std::max(8, static_cast<int>((L - 2 * end_gap) / 0.75));
  for (int i = 0; i <= ns; ++i) {
    const double t = end_gap + (L - 2 * end_gap) * i / ns;
    const double tau = t / L - 0.5;
    Eigen::Vector2d base = edge.a + t * edge.u;
    Eigen::Vector2d nn = edge.n;
    double pred = 0;
    if (predicted) {
      pred = predicted->offset(tau);
      base += pred * edge.n;
      // Sample along the predicted curve's own normal (accurate where the edge curves).
      const Eigen::Vector2d tg = predicted->tangent(tau).normalized();
      nn = Eigen::Vector2d(tg.y(), -tg.x());
      if (nn.dot(edge.n) < 0) nn = -nn;
    }
    const double e = step_position(im, base, nn, half_width);
    if (!std::isfinite(e)) continue;
    const Eigen::Vector2d q = base + e * nn;  // the edge point in the image
    const Eigen::Vector2d d = q - edge.a;
    taus.push_back(d.dot(edge.u) / L - 0.5);
    offs.push_back(d.dot(edge.n));
  }
  const int ncoef = degree + 1;
  if (static_cast<int>(taus.size()) < std::max(6, 2 * ncoef)) return false;
  std::vector<double> w(taus.size(), 1.0);
  Eigen::VectorXd coef;
  for (int iter = 0; iter < 3; ++iter) {
    Eigen::MatrixXd A(taus.size(), ncoef);
    Eigen::VectorXd b(taus.size());
    for (std::size_t i = 0; i < taus.size(); ++i) {
      double p = 1;
      for (int k = 0; k < ncoef; ++k, p *= taus[i]) A(static_cast<Eigen::Index>(i), k) = w[i] * p;
      b[static_cast<Eigen::Index>(i)] = w[i] * offs[i];
    }
    coef = A.colPivHouseholderQr().solve(b);
    // Down-weight outliers (a data bit leaking into the profile, a specular spot): Tukey-like.
    std::vector<double> res(taus.size());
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
  edge.coef = coef;
  edge.ok = coef.allFinite();
  return edge.ok;
}

}  // namespace

void refine_tag_corners_edgefit(const GrayImage& im, std::array<Eigen::Vector2d, 4>& corners,
                                int border_cells, int degree, std::array<bool, 4>& ok) {
  ok = {false, false, false, false};
  const Eigen::Vector2d centre = 0.25 * (corners[0] + corners[1] + corners[2] + corners[3]);
  std::array<EdgeCurve, 4> edges;
  double perimeter = 0;
  for (int i = 0; i < 4; ++i) {
    EdgeCurve& e = edges[static_cast<std::size_t>(i)];
    e.a = corners[static_cast<std::size_t>(i)];
    const Eigen::Vector2d d = corners[static_cast<std::size_t>((i + 1) % 4)] - e.a;
    e.length = d.norm();
    perimeter += e.length;
    if (!(e.length > 1e-6)) return;
    e.u = d / e.length;
    e.n = Eigen::Vector2d(e.u.y(), -e.u.x());
    if (e.n.dot(e.a + 0.5 * d - centre) < 0) e.n = -e.n;  // outward
  }
  const double cell_px = perimeter / 4 / border_cells;
  const double half_width = std::clamp(0.55 * cell_px, 1.5, 5.0);
  for (auto& e : edges) {
    EdgeCurve first = e;
    // Pass 1 around the straight quad edge, pass 2 around the fitted curve.
    if (!fit_edge(im, first, degree, half_width, nullptr)) continue;
    EdgeCurve second = e;
    if (fit_edge(im, second, degree, half_width, &first)) e = second;
  }
  const double max_move = std::max(1.0, 0.6 * cell_px);
  std::array<Eigen::Vector2d, 4> out = corners;
  for (int i = 0; i < 4; ++i) {
    const EdgeCurve& p = edges[static_cast<std::size_t>((i + 3) % 4)];  // ends at corner i
    const EdgeCurve& q = edges[static_cast<std::size_t>(i)];            // starts at corner i
    if (!p.ok || !q.ok) continue;
    double t1 = 0.5, t2 = -0.5;
    bool conv = false;
    for (int it = 0; it < 20; ++it) {
      const Eigen::Vector2d f = p.point(t1) - q.point(t2);
      Eigen::Matrix2d J;
      J.col(0) = p.tangent(t1);
      J.col(1) = -q.tangent(t2);
      if (std::abs(J.determinant()) < 1e-9) break;
      const Eigen::Vector2d step = J.inverse() * f;
      t1 -= step.x();
      t2 -= step.y();
      if (step.norm() < 1e-10) {
        conv = true;
        break;
      }
    }
    if (!conv) continue;
    const Eigen::Vector2d c = 0.5 * (p.point(t1) + q.point(t2));
    if (!c.allFinite() || (c - corners[static_cast<std::size_t>(i)]).norm() > max_move) continue;
    out[static_cast<std::size_t>(i)] = c;
    ok[static_cast<std::size_t>(i)] = true;
  }
  corners = out;
}

}  // namespace skyshade::calib::detail
