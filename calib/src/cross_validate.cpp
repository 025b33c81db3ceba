#include "skyshade/calib/cross_validate.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;

double quantile(std::vector<double> a, double q) {
  if (a.empty()) return kNaN;
  std::sort(a.begin(), a.end());
  const double pos = q * static_cast<double>(a.size() - 1);
  const std::size_t i = static_cast<std::size_t>(std::floor(pos));
  const std::size_t j = std::min(i + 1, a.size() - 1);
  return a[i] + (pos - static_cast<double>(i)) * (a[j] - a[i]);
}

// The rotation R (camera a -> camera b) that mrcal's implied_Rt10__from_unprojections fits at
// infinity: residuals x_i = w_i * 2 (1 - <R v_a,i, v_b,i>) (about w_i theta_i^2), Huber loss with
// scale (5 deg)^2 as its scipy least_squares call. Gauss-Newton on a rotation increment with the
// Huber weights re-evaluated each step (iteratively reweighted), each step accepted only if it
// lowers the robust cost. False when fewer than three points carry weight.
bool fit_rotation(const std::vector<Eigen::Vector3d>& va, const std::vector<Eigen::Vector3d>& vb,
                  const std::vector<double>& w, Eigen::Matrix3d& R) {
  const double f = std::pow(5.0 * kPi / 180.0, 2);
  const auto n = static_cast<int>(std::count_if(w.begin(), w.end(), [](double x) { return x > 0; }));
  if (n < 3) return false;
  auto cost = [&](const Eigen::Matrix3d& Rt) {
    double c = 0;
    for (std::size_t i = 0; i < va.size(); ++i) {
      if (!(w[i] > 0)) continue;
      const double x = std::abs(w[i] * 2.0 * (1.0 - (Rt * va[i]).dot(vb[i])));
      c += x <= f ? x * x : 2 * f * x - f * f;
    }
    return c;
  };
  R.setIdentity();
  double c = cost(R);
  for (int it = 0; it < 100; ++it) {
    Eigen::Matrix3d JtJ = Eigen::Matrix3d::Zero();
    Eigen::Vector3d Jtx = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < va.size(); ++i) {
      if (!(w[i] > 0)) continue;
      const Eigen::Vector3d p = R * va[i];
      const double x = w[i] * 2.0 * (1.0 - p.dot(vb[i]));
      // R' = exp([d]x) R: <R' v_a, v_b> grows by d . (p x v_b).
      const Eigen::Vector3d J = -2.0 * w[i] * p.cross(vb[i]);
      const double huber = std::abs(x) <= f ? 1.0 : f / std::abs(x);
      JtJ += huber * J * J.transpose();
      Jtx += huber * J * x;
    }
    Eigen::Vector3d d = JtJ.ldlt().solve(-Jtx);
    if (!d.allFinite()) return false;
    bool accepted = false;
    for (int halve = 0; halve < 30 && !accepted; ++halve, d *= 0.5) {
      const double angle = d.norm();
      const Eigen::Matrix3d Rn =
          (angle > 0 ? Eigen::AngleAxisd(angle, d / angle).toRotationMatrix() : Eigen::Matrix3d::Identity()) * R;
      const double cn = cost(Rn);
      if (cn <= c) {
        R = Rn;
        accepted = true;
        const bool done = c - cn <= 1e-15 * c || angle < 1e-13;
        c = cn;
        if (done) return true;
      }
    }
    if (!accepted) return true;  // no step lowers the cost: at the minimum to round-off
  }
  return true;
}

// Grid points whose cell (the pixels nearer to it than to any other grid point) holds an inlier
// corner of `r`.
std::vector<char> observed_nodes(const CalibrationResult& r, const CrossValidation& cv, double W, double H) {
  std::vector<char> mark(static_cast<std::size_t>(cv.nx) * cv.ny, 0);
  const double sx = (W - 1) / (cv.nx - 1), sy = (H - 1) / (cv.ny - 1);
  for (const auto& p : r.residuals) {
    if (p.outlier) continue;
    const int i = std::clamp(static_cast<int>(std::lround(p.x_px / sx)), 0, cv.nx - 1);
    const int j = std::clamp(static_cast<int>(std::lround(p.y_px / sy)), 0, cv.ny - 1);
    mark[static_cast<std::size_t>(j) * cv.nx + i] = 1;
  }
  return mark;
}

// The difference of the two solved halves on the grid (mrcal's projection_diff at infinity).
void difference(const std::array<CalibrationResult, 2>& halves, CrossValidation& cv) {
  const CameraModel& a = *halves[0].model;
  const CameraModel& b = *halves[1].model;
  const double W = a.width_px(), H = a.height_px();
  std::vector<Eigen::Vector2d> q;
  for (double v : cv.v_px)
    for (double u : cv.u_px) q.emplace_back(u, v);
  const std::size_t n = q.size();
  std::vector<PointStatus> sa, sb;
  const auto va = a.unproject(q, &sa);
  const auto vb = b.unproject(q, &sb);
  const auto& ua = halves[0].uncertainty.query_sigma_px;
  const auto& ub = halves[1].uncertainty.query_sigma_px;
  cv.weighted_by_uncertainty = halves[0].uncertainty.ok && halves[1].uncertainty.ok && ua.size() == n && ub.size() == n;
  std::vector<double> w(n, 0.0);
  cv.expected_px.assign(n, kNaN);
  for (std::size_t k = 0; k < n; ++k) {
    if (sa[k] != PointStatus::kOk || sb[k] != PointStatus::kOk) continue;
    if (cv.weighted_by_uncertainty) {
      // mrcal: weights = 1 / (sigma_a sigma_b), squared ("discount the uncertain regions even more").
      const double s = ua[k] * ub[k];
      w[k] = std::isfinite(s) && s > 0 ? 1.0 / (s * s) : 0.0;
      cv.expected_px[k] = std::hypot(ua[k], ub[k]);
    } else {
      // mrcal without uncertainties: the pixels within min(W, H) / 6 of the centre, unweighted.
      const double r = std::min(W, H) / 6;
      w[k] = std::hypot(q[k].x() - (W - 1) / 2, q[k].y() - (H - 1) / 2) < r ? 1.0 : 0.0;
    }
  }
  Eigen::Matrix3d R;
  if (!fit_rotation(va, vb, w, R)) {
    cv.failure = "too few grid points where both halves' models unproject (and have an uncertainty) to fit "
                 "the rotation between them";
    return;
  }
  const Eigen::AngleAxisd aa(R);
  const Eigen::Vector3d r = aa.angle() * aa.axis();
  cv.r_ba = {r.x(), r.y(), r.z()};
  std::vector<Eigen::Vector3d> p(n);
  for (std::size_t k = 0; k < n; ++k) p[k] = R * va[k];
  std::vector<PointStatus> sp;
  const auto qb = b.project(p, &sp);
  cv.diff_px.assign(n, kNaN);
  const auto obs_a = observed_nodes(halves[0], cv, W, H), obs_b = observed_nodes(halves[1], cv, W, H);
  cv.observed.assign(n, 0);
  std::vector<double> inside, all, expected;
  for (std::size_t k = 0; k < n; ++k) {
    cv.observed[k] = obs_a[k] && obs_b[k];
    if (sa[k] != PointStatus::kOk || !has_value(sp[k])) continue;
    cv.diff_px[k] = (qb[k] - q[k]).norm();
    all.push_back(cv.diff_px[k]);
    if (!cv.observed[k]) continue;
    inside.push_back(cv.diff_px[k]);
    if (std::isfinite(cv.expected_px[k])) expected.push_back(cv.expected_px[k]);
  }
  cv.nobserved = static_cast<int>(inside.size());
  if (inside.empty()) {
    cv.failure = "no grid point where both halves saw the board has a projection difference";
    return;
  }
  cv.median_px = quantile(inside, 0.5);
  cv.p95_px = quantile(inside, 0.95);
  cv.max_px = *std::max_element(inside.begin(), inside.end());
  cv.expected_median_px = quantile(expected, 0.5);
  cv.median_all_px = quantile(all, 0.5);
  cv.ok = true;
}

CrossValidationHalf summary_of(const CalibrationResult& r) {
  CrossValidationHalf h;
  h.nviews_used = r.nviews_used;
  h.rms_px = r.rms_px;
  h.noutliers = r.noutliers;
  h.ok = r.ok;
  h.problems = r.problems;
  return h;
}

}  // namespace

void CrossValidationOptions::validate() const {
  if (grid_nx < 4 || grid_nx > 200)
    throw InvalidArgument("cross-validation: grid_nx must be in [4, 200], got " + std::to_string(grid_nx));
}

CrossValidationRun cross_validate(const std::vector<ViewCorners>& views, const CalibrateOptions& options,
                                  const CrossValidationOptions& cv_options, const CalibrateProgress& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  cv_options.validate();
  options.validate();
  CrossValidationRun run;
  CrossValidation& cv = run.summary;
  const int W = options.imager_width_px, H = options.imager_height_px;
  cv.nx = cv_options.grid_nx;
  cv.ny = std::max(2, static_cast<int>(std::lround(static_cast<double>(H) / W * cv.nx)));  // mrcal's rounding
  for (int i = 0; i < cv.nx; ++i) cv.u_px.push_back(static_cast<double>(i) * (W - 1) / (cv.nx - 1));
  for (int j = 0; j < cv.ny; ++j) cv.v_px.push_back(static_cast<double>(j) * (H - 1) / (cv.ny - 1));
  CalibrateOptions o = options;
  o.uncertainty_query_px.clear();
  for (double v : cv.v_px)
    for (double u : cv.u_px) o.uncertainty_query_px.push_back({u, v});
  // Alternate views (of those with a board): both halves span the whole capture.
  std::array<std::vector<ViewCorners>, 2> half;
  int k = 0;
  for (const auto& v : views)
    if (!v.points.empty()) half[static_cast<std::size_t>(k++ % 2)].push_back(v);
  for (std::size_t h = 0; h < 2; ++h) {
    const std::string name = "cross-validation half " + std::to_string(h + 1) + "/2: ";
    try {
      run.halves[h] = calibrate(half[h], o, [&](const std::string& stage, double f) {
        if (progress) progress(name + stage, f);
      });
    } catch (const InvalidArgument& e) {
      throw InvalidArgument("cross-validation half " + std::to_string(h + 1) + " of 2 (" +
                            std::to_string(half[h].size()) + " views): " + e.what());
    }
    cv.halves[h] = summary_of(run.halves[h]);
  }
  difference(run.halves, cv);
  cv.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return run;
}

}  // namespace skyshade::calib
