#include "skyshade/calib/registration.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <sstream>

#include <ceres/ceres.h>
#include <ceres/manifold.h>
#include <ceres/rotation.h>
#include <Eigen/SVD>

#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool finite(const Eigen::Vector3d& v) { return v.allFinite(); }

std::string fmt(double v, int precision = 4) {
  std::ostringstream s;
  s.precision(precision);
  s << v;
  return s.str();
}

// Exp of a rotation vector (rad), safe at zero.
Eigen::Matrix3d exp_so3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-300) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

// Nearest rotation (det +1) to M in the Frobenius norm.
Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& M) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

ceres::LossFunction* make_loss(const RobustLossOptions& o) {
  switch (o.kind) {
    case RobustLoss::kNone: return nullptr;
    case RobustLoss::kHuber: return new ceres::HuberLoss(o.scale_sigma);
    case RobustLoss::kCauchy: return new ceres::CauchyLoss(o.scale_sigma);
  }
  return nullptr;
}

ceres::Solver::Options solver_options(int max_iterations) {
  ceres::Solver::Options s;
  s.linear_solver_type = ceres::DENSE_QR;
  s.max_num_iterations = max_iterations;
  s.logging_type = ceres::SILENT;
  s.minimizer_progress_to_stdout = false;
  s.function_tolerance = 1e-12;
  s.gradient_tolerance = 1e-14;
  s.parameter_tolerance = 1e-12;
  s.num_threads = 1;
  return s;
}

// Covariance of the given blocks (each of the given sizes), stacked; false where ceres says the
// problem is rank-deficient.
bool covariance_of(ceres::Problem& problem, const std::vector<std::pair<double*, int>>& blocks, Eigen::MatrixXd* out) {
  ceres::Covariance::Options o;
  o.algorithm_type = ceres::DENSE_SVD;
  o.num_threads = 1;
  ceres::Covariance cov(o);
  std::vector<std::pair<const double*, const double*>> pairs;
  for (std::size_t i = 0; i < blocks.size(); ++i)
    for (std::size_t j = i; j < blocks.size(); ++j) pairs.emplace_back(blocks[i].first, blocks[j].first);
  if (!cov.Compute(pairs, &problem)) return false;
  int n = 0;
  for (const auto& b : blocks) n += b.second;
  out->setZero(n, n);
  int oi = 0;
  for (std::size_t i = 0; i < blocks.size(); ++i) {
    int oj = oi;
    for (std::size_t j = i; j < blocks.size(); ++j) {
      Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> c(blocks[i].second, blocks[j].second);
      cov.GetCovarianceBlock(blocks[i].first, blocks[j].first, c.data());
      out->block(oi, oj, blocks[i].second, blocks[j].second) = c;
      out->block(oj, oi, blocks[j].second, blocks[i].second) = c.transpose();
      oj += blocks[j].second;
    }
    oi += blocks[i].second;
  }
  return out->allFinite();
}

// RMS distance of points from their best-fit line and the singular values of the centred set.
struct Spread {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Vector3d sv = Eigen::Vector3d::Zero();  // RMS extent along the principal axes
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();  // columns, det +1
  double from_line_m = 0;
};
Spread spread_of(const std::vector<Eigen::Vector3d>& p) {
  Spread s;
  if (p.empty()) return s;
  for (const auto& x : p) s.centroid += x;
  s.centroid /= static_cast<double>(p.size());
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  for (const auto& x : p) C += (x - s.centroid) * (x - s.centroid).transpose();
  C /= static_cast<double>(p.size());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
  // Eigen sorts ascending.
  for (int k = 0; k < 3; ++k) s.sv[k] = std::sqrt(std::max(0.0, es.eigenvalues()[2 - k]));
  s.axes.col(0) = es.eigenvectors().col(2);
  s.axes.col(1) = es.eigenvectors().col(1);
  s.axes.col(2) = s.axes.col(0).cross(s.axes.col(1));
  s.from_line_m = std::hypot(s.sv[1], s.sv[2]);
  return s;
}

// Rotation residual building block: the angle (as a 2-vector in the target's tangent plane,
// in sigmas) between Exp(w) * u0 and the unit target.
struct DirectionResidual {
  Eigen::Vector3d u0, e1, e2;
  double inv_sigma;
  DirectionResidual(const Eigen::Vector3d& u, const Eigen::Vector3d& target, double sigma_rad)
      : u0(u), inv_sigma(1 / sigma_rad) {
    e1 = target.unitOrthogonal();
    e2 = target.cross(e1);
  }
  template <typename T>
  bool operator()(const T* w, T* r) const {
    const T p[3] = {T(u0.x()), T(u0.y()), T(u0.z())};
    T q[3];
    ceres::AngleAxisRotatePoint(w, p, q);
    r[0] = (T(e1.x()) * q[0] + T(e1.y()) * q[1] + T(e1.z()) * q[2]) * T(inv_sigma);
    r[1] = (T(e2.x()) * q[0] + T(e2.y()) * q[1] + T(e2.z()) * q[2]) * T(inv_sigma);
    return true;
  }
};

double angle_between_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) / kDeg;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

void RobustLossOptions::validate() const {
  if (kind != RobustLoss::kNone && kind != RobustLoss::kHuber && kind != RobustLoss::kCauchy)
    throw InvalidArgument("loss.kind: unknown robust loss " + std::to_string(static_cast<int>(kind)));
  if (!(std::isfinite(scale_sigma) && scale_sigma > 0))
    throw InvalidArgument("loss.scale_sigma must be finite and > 0, got " + format_value(scale_sigma));
}

std::string_view to_string(RegistrationStatus s) {
  switch (s) {
    case RegistrationStatus::kOk: return "ok";
    case RegistrationStatus::kTooFewInputs: return "too_few_inputs";
    case RegistrationStatus::kDegenerate: return "degenerate";
    case RegistrationStatus::kPoorlyConstrained: return "poorly_constrained";
    case RegistrationStatus::kSolverFailed: return "solver_failed";
  }
  return "unknown";
}

std::string_view to_string(ItemStatus s) {
  switch (s) {
    case ItemStatus::kUsed: return "used";
    case ItemStatus::kNotFinite: return "not_finite";
    case ItemStatus::kOutlier: return "outlier";
    case ItemStatus::kSunBelowHorizon: return "sun_below_horizon";
    case ItemStatus::kUnprojectFailed: return "unproject_failed";
    case ItemStatus::kNotSurveyed: return "not_surveyed";
    case ItemStatus::kDuplicate: return "duplicate";
    case ItemStatus::kInvalid: return "invalid";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------------
// Placement

void PlacementOptions::validate() const {
  loss.validate();
  if (!(std::isfinite(outlier_threshold_sigma) && outlier_threshold_sigma > 0))
    throw InvalidArgument("outlier_threshold_sigma must be > 0, got " + format_value(outlier_threshold_sigma));
  if (!(std::isfinite(min_spread_m) && min_spread_m >= 0))
    throw InvalidArgument("min_spread_m must be >= 0, got " + format_value(min_spread_m));
  if (max_iterations < 1) throw InvalidArgument("max_iterations must be >= 1, got " + std::to_string(max_iterations));
}

namespace {

struct PlacementResidual {
  Eigen::Vector3d q0;  // R0 * p_model
  Eigen::Vector3d p_enu, inv_sigma;
  template <typename T>
  bool operator()(const T* w, const T* t, const T* log_s, T* r) const {
    const T p[3] = {T(q0.x()), T(q0.y()), T(q0.z())};
    T q[3];
    ceres::AngleAxisRotatePoint(w, p, q);
    const T s = exp(log_s[0]);
    for (int k = 0; k < 3; ++k) r[k] = (s * q[k] + t[k] - T(p_enu[k])) * T(inv_sigma[k]);
    return true;
  }
};

// Weighted Umeyama (1991): closed-form similarity / rigid fit of model -> ENU.
void umeyama(const std::vector<Eigen::Vector3d>& a, const std::vector<Eigen::Vector3d>& b,
             const std::vector<double>& w, bool with_scale, Eigen::Matrix3d* R, Eigen::Vector3d* t, double* s) {
  double W = 0;
  Eigen::Vector3d ca = Eigen::Vector3d::Zero(), cb = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < a.size(); ++i) W += w[i], ca += w[i] * a[i], cb += w[i] * b[i];
  ca /= W, cb /= W;
  Eigen::Matrix3d S = Eigen::Matrix3d::Zero();
  double var_a = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    S += w[i] * (b[i] - cb) * (a[i] - ca).transpose();
    var_a += w[i] * (a[i] - ca).squaredNorm();
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(S, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) D(2, 2) = -1;
  *R = svd.matrixU() * D * svd.matrixV().transpose();
  *s = with_scale && var_a > 0 ? (svd.singularValues().asDiagonal() * D).trace() / var_a : 1.0;
  *t = cb - *s * *R * ca;
}

}  // namespace

PlacementResult estimate_model_placement(const std::vector<PlacementCorrespondence>& input,
                                         const PlacementOptions& options) {
  options.validate();
  PlacementResult res;
  res.points.resize(input.size());
  std::vector<std::size_t> idx;
  for (std::size_t i = 0; i < input.size(); ++i) {
    const auto& c = input[i];
    res.points[i].name = c.name;
    if (!finite(c.p_model_m) || !finite(c.p_enu_m) || !finite(c.sigma_enu_m)) {
      res.points[i].status = ItemStatus::kNotFinite;
    } else if (!(c.sigma_enu_m.minCoeff() > 0)) {
      res.points[i].status = ItemStatus::kInvalid;
    } else {
      idx.push_back(i);
    }
  }
  auto check_geometry = [&](const std::vector<std::size_t>& use) -> bool {
    if (use.size() < 3) {
      res.status = RegistrationStatus::kTooFewInputs;
      res.message = "model placement needs at least 3 non-collinear control points that mark model anchors; " +
                    std::to_string(use.size()) + " usable of " + std::to_string(input.size());
      return false;
    }
    std::vector<Eigen::Vector3d> pm;
    for (auto i : use) pm.push_back(input[i].p_model_m);
    const Spread s = spread_of(pm);
    if (s.from_line_m < options.min_spread_m) {
      res.status = RegistrationStatus::kDegenerate;
      res.message = "the model anchors are collinear (RMS distance from their best-fit line " + fmt(s.from_line_m) +
                    " m < min_spread_m " + fmt(options.min_spread_m) +
                    " m): the rotation about that line is not fixed; survey a point off the line";
      return false;
    }
    return true;
  };
  if (!check_geometry(idx)) return res;

  // Closed-form seed, weights 1 / mean variance.
  std::vector<Eigen::Vector3d> a, b;
  std::vector<double> w;
  for (auto i : idx) {
    a.push_back(input[i].p_model_m);
    b.push_back(input[i].p_enu_m);
    w.push_back(1 / input[i].sigma_enu_m.squaredNorm());
  }
  Eigen::Matrix3d R0;
  Eigen::Vector3d t0;
  double s0 = 1;
  umeyama(a, b, w, options.estimate_scale, &R0, &t0, &s0);
  if (!(s0 > 0)) s0 = 1;

  std::vector<std::size_t> use = idx;
  double wv[3] = {0, 0, 0}, tv[3] = {t0.x(), t0.y(), t0.z()}, log_s[1] = {std::log(s0)};
  for (int pass = 0; pass < 2; ++pass) {
    ceres::Problem problem;
    for (auto i : use) {
      auto* f = new PlacementResidual{R0 * input[i].p_model_m, input[i].p_enu_m, input[i].sigma_enu_m.cwiseInverse()};
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<PlacementResidual, 3, 3, 3, 1>(f), make_loss(options.loss),
                               wv, tv, log_s);
    }
    if (!options.estimate_scale) problem.SetParameterBlockConstant(log_s);
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options(options.max_iterations), &problem, &summary);
    if (!summary.IsSolutionUsable()) {
      res.status = RegistrationStatus::kSolverFailed;
      res.message = "Ceres: " + summary.message;
      return res;
    }
    const Eigen::Matrix3d R = exp_so3({wv[0], wv[1], wv[2]}) * R0;
    const Eigen::Vector3d t(tv[0], tv[1], tv[2]);
    const double s = std::exp(log_s[0]);
    // Residuals of every finite point (outliers included), flags from the robust fit.
    std::vector<std::size_t> inliers;
    double chi2 = 0, sq = 0;
    for (auto i : idx) {
      auto& pr = res.points[i];
      pr.residual_enu_m = s * R * input[i].p_model_m + t - input[i].p_enu_m;
      pr.residual_sigma = pr.residual_enu_m.cwiseQuotient(input[i].sigma_enu_m).norm();
      const bool in = std::find(use.begin(), use.end(), i) != use.end();
      if (in && pr.residual_sigma <= options.outlier_threshold_sigma) {
        inliers.push_back(i);
        pr.status = ItemStatus::kUsed;
        chi2 += pr.residual_sigma * pr.residual_sigma;
        sq += pr.residual_enu_m.squaredNorm();
      } else {
        pr.status = ItemStatus::kOutlier;
      }
    }
    res.T_enu_model.linear() = R;
    res.T_enu_model.translation() = t;
    res.scale = s;
    res.used = static_cast<int>(inliers.size());
    res.rms_m = inliers.empty() ? kNaN : std::sqrt(sq / static_cast<double>(inliers.size()));
    const int dof = 3 * res.used - (options.estimate_scale ? 7 : 6);
    res.chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    if (inliers.size() != use.size() && pass == 0) {
      // Re-solve without the outliers, so they do not bend the fit or the covariance.
      use = inliers;
      if (!check_geometry(use)) {
        res.message += " (after dropping outliers)";
        return res;
      }
      continue;
    }
    Eigen::MatrixXd C;
    std::vector<std::pair<double*, int>> blocks = {{wv, 3}, {tv, 3}};
    if (options.estimate_scale) blocks.push_back({log_s, 1});
    if (!covariance_of(problem, blocks, &C)) {
      res.status = RegistrationStatus::kDegenerate;
      res.message = "the covariance of the placement is rank-deficient (control points do not fix it)";
      return res;
    }
    res.covariance = C.topLeftCorner<6, 6>();
    if (options.estimate_scale) res.scale_sigma = s * std::sqrt(C(6, 6));  // d s = s d log s
    for (int k = 0; k < 3; ++k) {
      res.rotation_sigma_deg[k] = std::sqrt(C(k, k)) / kDeg;
      res.translation_sigma_m[k] = std::sqrt(C(3 + k, 3 + k));
    }
    break;
  }
  // A rotation's translation here is about the model origin; inliers drive all of it.
  res.status = RegistrationStatus::kOk;
  int outliers = 0;
  for (const auto& p : res.points) outliers += p.status == ItemStatus::kOutlier;
  res.message = "placement from " + std::to_string(res.used) + " control points, RMS " + fmt(res.rms_m) + " m" +
                (outliers ? ", " + std::to_string(outliers) + " outlier(s) flagged and left out" : "");
  return res;
}

std::vector<PlacementCorrespondence> placement_correspondences(const SiteFile& site) {
  std::vector<PlacementCorrespondence> out;
  for (const ControlPoint* p : site.points(ControlMark::kModelAnchor))
    out.push_back({p->name, p->p_model_m, p->p_enu_m, p->sigma_enu_m});
  return out;
}

// ---------------------------------------------------------------------------------------------
// Sky camera orientation

void SkyOrientationOptions::validate() const {
  sun.validate();
  loss.validate();
  if (gravity_prior) {
    if (!(gravity_prior->up_cam.allFinite() && gravity_prior->up_cam.norm() > 1e-9))
      throw InvalidArgument("gravity_prior.up_cam must be a finite non-zero vector");
    if (!(std::isfinite(gravity_prior->sigma_deg) && gravity_prior->sigma_deg > 0 && gravity_prior->sigma_deg <= 90))
      throw InvalidArgument("gravity_prior.sigma_deg must be in (0, 90], got " + format_value(gravity_prior->sigma_deg));
  }
  if (heading_only && !gravity_prior) throw InvalidArgument("heading_only needs a gravity_prior (the tilt comes from it)");
  if (heading_guess_deg && !std::isfinite(*heading_guess_deg))
    throw InvalidArgument("heading_guess_deg must be finite, got " + format_value(*heading_guess_deg));
  if (!(heading_axis_cam.allFinite() && heading_axis_cam.norm() > 1e-9))
    throw InvalidArgument("heading_axis_cam must be a finite non-zero vector");
  if (!(std::isfinite(min_sun_elevation_deg) && std::abs(min_sun_elevation_deg) <= 90))
    throw InvalidArgument("min_sun_elevation_deg must be in [-90, 90], got " + format_value(min_sun_elevation_deg));
  if (!(std::isfinite(outlier_threshold_sigma) && outlier_threshold_sigma > 0))
    throw InvalidArgument("outlier_threshold_sigma must be > 0, got " + format_value(outlier_threshold_sigma));
  if (!(std::isfinite(min_track_span_deg) && min_track_span_deg >= 0))
    throw InvalidArgument("min_track_span_deg must be >= 0, got " + format_value(min_track_span_deg));
  if (!(std::isfinite(max_heading_sigma_deg) && max_heading_sigma_deg > 0))
    throw InvalidArgument("max_heading_sigma_deg must be > 0, got " + format_value(max_heading_sigma_deg));
  if (max_iterations < 1) throw InvalidArgument("max_iterations must be >= 1, got " + std::to_string(max_iterations));
}

double heading_of(const Eigen::Matrix3d& R_enu_cam, const Eigen::Vector3d& axis_cam) {
  const Eigen::Vector3d a = R_enu_cam * axis_cam.normalized();
  if (std::hypot(a.x(), a.y()) < 1e-12) return kNaN;
  double az = std::atan2(a.x(), a.y()) / kDeg;
  if (az < 0) az += 360;
  if (az >= 360) az -= 360;
  return az;
}

SkyOrientationOptions sky_orientation_options(const SiteFile& site) {
  SkyOrientationOptions o;
  o.sun.latitude_deg = site.origin.latitude_deg;
  o.sun.longitude_deg = site.origin.longitude_deg;
  o.sun.height_m = site.origin.height_m;
  o.gravity_prior = site.sky_camera.gravity_prior;
  o.heading_only = site.sky_camera.heading_only;
  o.heading_guess_deg = site.sky_camera.heading_guess_deg;
  return o;
}

namespace {

// The sightings that can be used (finite, valid, a time SPA knows, the sun above
// min_sun_elevation_deg), with their unit directions in v_cam; the others get their status.
std::vector<std::size_t> usable_sightings(const std::vector<SunSighting>& input, const SkyOrientationOptions& options,
                                          SkyOrientationResult& res, std::vector<Eigen::Vector3d>& v_cam) {
  std::vector<std::size_t> idx;
  for (std::size_t i = 0; i < input.size(); ++i) {
    auto& sr = res.sightings[i];
    const auto& s = input[i];
    if (!s.dir_cam.allFinite() || !std::isfinite(s.sigma_deg)) {
      sr.status = ItemStatus::kNotFinite;
      continue;
    }
    if (!(s.dir_cam.norm() > 1e-12 && s.sigma_deg > 0 && s.sigma_deg < 90)) {
      sr.status = ItemStatus::kInvalid;
      continue;
    }
    v_cam[i] = s.dir_cam.normalized();
    SunPosition sun;
    try {
      sun = sun_position(julian_day_from_unix_ns(s.wall_ns), options.sun);
    } catch (const InvalidArgument&) {
      sr.status = ItemStatus::kInvalid;  // a time outside SPA's years
      continue;
    }
    sr.sun_enu = sun.dir_enu;
    sr.azimuth_deg = sun.azimuth_deg;
    sr.elevation_deg = sun.elevation_deg;
    if (sun.elevation_deg < options.min_sun_elevation_deg) {
      sr.status = ItemStatus::kSunBelowHorizon;
      continue;
    }
    idx.push_back(i);
  }
  return idx;
}

// The angle the sun's track spans over the sightings `use`. Two sweeps: the farthest from the
// first, then the farthest from that (exact for an arc).
double track_span_deg(const SkyOrientationResult& res, const std::vector<std::size_t>& use) {
  std::size_t far = use.front();
  double best = 0;
  for (int sweep = 0; sweep < 2; ++sweep) {
    const Eigen::Vector3d ref = res.sightings[far].sun_enu;
    best = 0;
    for (auto i : use) {
      const double a = angle_between_deg(ref, res.sightings[i].sun_enu);
      if (a > best) best = a, far = i;
    }
  }
  return best;
}

// Whether the sightings `use` fix the orientation; when not, res says why (kDegenerate). Sets
// the track's span and duration.
bool check_sky_geometry(const std::vector<SunSighting>& input, const SkyOrientationOptions& options,
                        const std::vector<std::size_t>& use, SkyOrientationResult& res) {
  const bool prior = options.gravity_prior.has_value();
  res.track_span_deg = track_span_deg(res, use);
  std::int64_t t0 = input[use.front()].wall_ns, t1 = t0;
  for (auto i : use) t0 = std::min(t0, input[i].wall_ns), t1 = std::max(t1, input[i].wall_ns);
  res.duration_s = static_cast<double>(t1 - t0) * 1e-9;
  if (!prior && res.track_span_deg < options.min_track_span_deg) {
    res.status = RegistrationStatus::kDegenerate;
    res.message = "the sun moved " + fmt(res.track_span_deg) + " deg over the track (" + fmt(res.duration_s) +
                  " s) < min_track_span_deg " + fmt(options.min_track_span_deg) +
                  ": with a single sun direction the rotation about that direction is unobservable; record "
                  "a longer track (the sun moves about 0.25 deg a minute) or give a gravity prior";
    return false;
  }
  if (prior) {
    // The sun and gravity must not be parallel (the sun near the zenith).
    double best = 0;
    for (auto i : use) best = std::max(best, angle_between_deg(res.sightings[i].sun_enu, Eigen::Vector3d::UnitZ()));
    if (best < 1 && res.track_span_deg < options.min_track_span_deg) {
      res.status = RegistrationStatus::kDegenerate;
      res.message = "the sun is within 1 deg of the zenith and hardly moved: it and gravity are parallel, "
                    "the heading is unobservable";
      return false;
    }
  }
  return true;
}

// Closed-form seed: 1-D Wahba about up (heading only), else Wahba via SVD.
Eigen::Matrix3d seed_sky_rotation(const std::vector<SunSighting>& input, const SkyOrientationOptions& options,
                                  const std::vector<std::size_t>& idx, const std::vector<Eigen::Vector3d>& v_cam,
                                  const SkyOrientationResult& res) {
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  if (options.heading_only) {
    const Eigen::Matrix3d R_tilt =
        Eigen::Quaterniond::FromTwoVectors(options.gravity_prior->up_cam.normalized(), up).toRotationMatrix();
    double sn = 0, cs = 0;  // 1-D Wahba about up: angle maximising sum w s . Rz(theta) u
    for (auto i : idx) {
      const Eigen::Vector3d u = R_tilt * v_cam[i];
      const Eigen::Vector3d& s = res.sightings[i].sun_enu;
      const double w = 1 / (input[i].sigma_deg * input[i].sigma_deg);
      sn += w * (s.y() * u.x() - s.x() * u.y());
      cs += w * (s.x() * u.x() + s.y() * u.y());
    }
    return Eigen::AngleAxisd(std::atan2(sn, cs), up).toRotationMatrix() * R_tilt;
  }
  // Wahba via SVD of B = sum w s v^T (+ the gravity pair).
  Eigen::Matrix3d B = Eigen::Matrix3d::Zero();
  for (auto i : idx)
    B += (1 / (input[i].sigma_deg * input[i].sigma_deg)) * res.sightings[i].sun_enu * v_cam[i].transpose();
  if (options.gravity_prior)
    B += (1 / (options.gravity_prior->sigma_deg * options.gravity_prior->sigma_deg)) * up *
         options.gravity_prior->up_cam.normalized().transpose();
  return nearest_rotation(B);
}

// The solve, twice when the first pass found outliers: R_enu_skycam, the residuals, the
// covariance. False when res already holds the failure.
bool solve_sky_rotation(const std::vector<SunSighting>& input, const SkyOrientationOptions& options,
                        const std::vector<std::size_t>& idx, const std::vector<Eigen::Vector3d>& v_cam,
                        const Eigen::Matrix3d& R0, SkyOrientationResult& res) {
  const bool prior = options.gravity_prior.has_value();
  const std::size_t need = prior ? 1 : 2;
  const Eigen::Vector3d up = Eigen::Vector3d::UnitZ();
  std::vector<std::size_t> use = idx;
  double w[3] = {0, 0, 0};
  for (int pass = 0; pass < 2; ++pass) {
    ceres::Problem problem;
    for (auto i : use)
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<DirectionResidual, 2, 3>(new DirectionResidual(
                                   R0 * v_cam[i], res.sightings[i].sun_enu, input[i].sigma_deg * kDeg)),
                               make_loss(options.loss), w);
    if (prior)  // the prior is a measurement of its own, never robustified away
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<DirectionResidual, 2, 3>(new DirectionResidual(
                                   R0 * options.gravity_prior->up_cam.normalized(), up, options.gravity_prior->sigma_deg * kDeg)),
                               nullptr, w);
    if (options.heading_only) problem.SetManifold(w, new ceres::SubsetManifold(3, {0, 1}));
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options(options.max_iterations), &problem, &summary);
    if (!summary.IsSolutionUsable()) {
      res.status = RegistrationStatus::kSolverFailed;
      res.message = "Ceres: " + summary.message;
      return false;
    }
    const Eigen::Matrix3d R = exp_so3({w[0], w[1], w[2]}) * R0;
    std::vector<std::size_t> inliers;
    double chi2 = 0, sq = 0;
    for (auto i : idx) {
      auto& sr = res.sightings[i];
      sr.residual_deg = angle_between_deg(R * v_cam[i], sr.sun_enu);
      const bool in = std::find(use.begin(), use.end(), i) != use.end();
      if (in && sr.residual_deg / input[i].sigma_deg <= options.outlier_threshold_sigma) {
        inliers.push_back(i);
        sr.status = ItemStatus::kUsed;
        chi2 += std::pow(sr.residual_deg / input[i].sigma_deg, 2);
        sq += sr.residual_deg * sr.residual_deg;
      } else {
        sr.status = ItemStatus::kOutlier;
      }
    }
    res.R_enu_skycam = R;
    res.used = static_cast<int>(inliers.size());
    res.rms_deg = inliers.empty() ? kNaN : std::sqrt(sq / static_cast<double>(inliers.size()));
    const int dof = 2 * res.used + (prior ? 2 : 0) - (options.heading_only ? 1 : 3);
    res.chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    if (inliers.size() != use.size() && pass == 0) {
      use = inliers;
      if (use.size() < need || !check_sky_geometry(input, options, use, res)) {
        if (use.size() < need) {
          res.status = RegistrationStatus::kTooFewInputs;
          res.message = "too few sun sightings left after dropping outliers";
        } else {
          res.message += " (after dropping outliers)";
        }
        return false;
      }
      continue;
    }
    Eigen::MatrixXd C;
    if (!covariance_of(problem, {{w, 3}}, &C)) {
      res.status = RegistrationStatus::kDegenerate;
      res.message = "the orientation's covariance is rank-deficient: the sun's track does not fix the rotation "
                    "(with a single sun direction the rotation about it is unobservable)";
      return false;
    }
    res.covariance = C;
    break;
  }
  return true;
}

// Per-axis rotation sigmas, the heading and the tilt with theirs, from R_enu_skycam and its
// covariance.
void sky_orientation_sigmas(const SkyOrientationOptions& options, SkyOrientationResult& res) {
  const Eigen::Matrix3d& R = res.R_enu_skycam;
  const Eigen::Matrix3d& C = res.covariance;
  for (int k = 0; k < 3; ++k) res.rotation_sigma_deg[k] = std::sqrt(std::max(0.0, C(k, k))) / kDeg;
  // Heading: azimuth of a = R axis; d az = (a_x a_z w_x + a_y a_z w_y) / h^2 - w_z.
  const Eigen::Vector3d a = R * options.heading_axis_cam.normalized();
  const double h2 = a.x() * a.x() + a.y() * a.y();
  res.heading_deg = heading_of(R, options.heading_axis_cam);
  if (h2 > 1e-12) {
    const Eigen::RowVector3d J(a.x() * a.z() / h2, a.y() * a.z() / h2, -1);
    res.heading_sigma_deg = std::sqrt(std::max(0.0, (J * C * J.transpose())(0, 0))) / kDeg;
  }
  // Tilt: angle of the optical axis c = R z from up; d tilt = (c_x w_y - c_y w_x) / sin(tilt).
  const Eigen::Vector3d c = R.col(2);
  res.tilt_deg = angle_between_deg(c, Eigen::Vector3d::UnitZ());
  const double st = std::hypot(c.x(), c.y());
  if (st > 1e-3) {
    const Eigen::RowVector3d J(-c.y() / st, c.x() / st, 0);
    res.tilt_sigma_deg = std::sqrt(std::max(0.0, (J * C * J.transpose())(0, 0))) / kDeg;
  } else {  // nearly level: the worst horizontal direction
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(C.topLeftCorner<2, 2>());
    res.tilt_sigma_deg = std::sqrt(std::max(0.0, es.eigenvalues()[1])) / kDeg;
  }
}

}  // namespace

SkyOrientationResult estimate_sky_orientation(const std::vector<SunSighting>& input,
                                              const SkyOrientationOptions& options) {
  options.validate();
  SkyOrientationResult res;
  res.sightings.resize(input.size());
  std::vector<Eigen::Vector3d> v_cam(input.size(), Eigen::Vector3d::Zero());
  const std::vector<std::size_t> idx = usable_sightings(input, options, res, v_cam);
  const bool prior = options.gravity_prior.has_value();
  const std::size_t need = prior ? 1 : 2;
  if (idx.size() < need) {
    std::size_t night = 0;
    for (const auto& s : res.sightings) night += s.status == ItemStatus::kSunBelowHorizon;
    res.status = RegistrationStatus::kTooFewInputs;
    res.message = "the sky camera's orientation needs at least " + std::to_string(need) + " sun sighting(s) " +
                  (prior ? "(with the gravity prior)" : "(2 with the sun moved, or 1 with a gravity prior)") + "; " +
                  std::to_string(idx.size()) + " usable of " + std::to_string(input.size()) +
                  (night ? " (" + std::to_string(night) + " with the sun below " + fmt(options.min_sun_elevation_deg) +
                               " deg elevation: night frames)"
                         : "");
    return res;
  }
  if (!check_sky_geometry(input, options, idx, res)) return res;
  const Eigen::Matrix3d R0 = seed_sky_rotation(input, options, idx, v_cam, res);
  if (!solve_sky_rotation(input, options, idx, v_cam, R0, res)) return res;
  sky_orientation_sigmas(options, res);
  int outliers = 0;
  for (const auto& s : res.sightings) outliers += s.status == ItemStatus::kOutlier;
  const std::string summary = std::to_string(res.used) + " sun sightings over " + fmt(res.duration_s) + " s (track " +
                              fmt(res.track_span_deg) + " deg" + (prior ? ", gravity prior" : "") + "), heading " +
                              fmt(res.heading_deg, 8) + " +- " + fmt(res.heading_sigma_deg) + " deg, RMS " +
                              fmt(res.rms_deg) + " deg" +
                              (outliers ? ", " + std::to_string(outliers) + " outlier(s) left out" : "");
  if (!(res.heading_sigma_deg <= options.max_heading_sigma_deg)) {
    res.status = RegistrationStatus::kPoorlyConstrained;
    res.message = "heading sigma " + fmt(res.heading_sigma_deg) + " deg > max_heading_sigma_deg " +
                  fmt(options.max_heading_sigma_deg) + " (" + summary + "): the track is too short to fix the heading";
    return res;
  }
  res.status = RegistrationStatus::kOk;
  res.message = summary;
  return res;
}

// ---------------------------------------------------------------------------------------------
// HMD pose

void HmdPoseOptions::validate() const {
  loss.validate();
  if (!(std::isfinite(corner_sigma_px) && corner_sigma_px > 0))
    throw InvalidArgument("corner_sigma_px must be > 0, got " + format_value(corner_sigma_px));
  if (!(std::isfinite(outlier_threshold_sigma) && outlier_threshold_sigma > 0))
    throw InvalidArgument("outlier_threshold_sigma must be > 0, got " + format_value(outlier_threshold_sigma));
  if (min_points < 4) throw InvalidArgument("min_points must be >= 4, got " + std::to_string(min_points));
  if (!(std::isfinite(min_spread_m) && min_spread_m >= 0))
    throw InvalidArgument("min_spread_m must be >= 0, got " + format_value(min_spread_m));
  if (!(max_position_sigma_m > 0)) throw InvalidArgument("max_position_sigma_m must be > 0, got " + format_value(max_position_sigma_m));
  if (!(max_rotation_sigma_deg > 0))
    throw InvalidArgument("max_rotation_sigma_deg must be > 0, got " + format_value(max_rotation_sigma_deg));
  if (max_iterations < 1) throw InvalidArgument("max_iterations must be >= 1, got " + std::to_string(max_iterations));
}

namespace {

// Kabsch: R minimising sum |R (p - cp) - (q - cq)|^2.
Eigen::Matrix3d kabsch(const std::vector<Eigen::Vector3d>& p, const std::vector<Eigen::Vector3d>& q) {
  Eigen::Vector3d cp = Eigen::Vector3d::Zero(), cq = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < p.size(); ++i) cp += p[i], cq += q[i];
  cp /= static_cast<double>(p.size()), cq /= static_cast<double>(p.size());
  Eigen::Matrix3d S = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < p.size(); ++i) S += (q[i] - cq) * (p[i] - cp).transpose();
  return nearest_rotation(S);
}

// Lu, Hager & Mjolsness (2000) orthogonal iteration on lines of sight: works for any bearing,
// including behind the image plane. Polishes (R, t) of T_cam_world.
void orthogonal_iteration(const std::vector<Eigen::Vector3d>& b, const std::vector<Eigen::Vector3d>& P,
                          Eigen::Matrix3d* R, Eigen::Vector3d* t, int iterations) {
  const std::size_t n = b.size();
  std::vector<Eigen::Matrix3d> V(n);
  Eigen::Matrix3d Vsum = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < n; ++i) V[i] = b[i] * b[i].transpose(), Vsum += V[i];
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  const Eigen::Matrix3d M = I - Vsum / static_cast<double>(n);
  if (std::abs(M.determinant()) < 1e-12) return;
  const Eigen::Matrix3d F = M.inverse() / static_cast<double>(n);
  auto t_of = [&](const Eigen::Matrix3d& Rm) {
    Eigen::Vector3d acc = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < n; ++i) acc += (V[i] - I) * Rm * P[i];
    return Eigen::Vector3d(F * acc);
  };
  std::vector<Eigen::Vector3d> q(n);
  double prev = std::numeric_limits<double>::infinity();
  for (int it = 0; it < iterations; ++it) {
    *t = t_of(*R);
    double err = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d pc = *R * P[i] + *t;
      q[i] = V[i] * pc;
      err += (pc - q[i]).squaredNorm();
    }
    if (prev - err <= 1e-15 * std::max(1.0, err)) break;
    prev = err;
    *R = kabsch(P, q);
  }
  *t = t_of(*R);
}

// Cross-product rows of b x (M xh) = 0 for a row-major M of `cols` columns.
void add_dlt_rows(Eigen::MatrixXd& A, Eigen::Index row, const Eigen::Vector3d& b, const Eigen::VectorXd& xh) {
  const Eigen::Index c = xh.size();
  A.row(row).setZero(), A.row(row + 1).setZero(), A.row(row + 2).setZero();
  // (b x m)_0 = b_y m_z - b_z m_y, _1 = b_z m_x - b_x m_z, _2 = b_x m_y - b_y m_x.
  A.block(row, 2 * c, 1, c) += b.y() * xh.transpose();
  A.block(row, 1 * c, 1, c) -= b.z() * xh.transpose();
  A.block(row + 1, 0, 1, c) += b.z() * xh.transpose();
  A.block(row + 1, 2 * c, 1, c) -= b.x() * xh.transpose();
  A.block(row + 2, 1 * c, 1, c) += b.x() * xh.transpose();
  A.block(row + 2, 0, 1, c) -= b.y() * xh.transpose();
}

// Numeric-diff cost: pixel reprojection through the mrcal model of a surveyed corner.
// Parameters: w (rotation on the left of R0 = R_enu_cam seed), c (camera centre in ENU).
struct CornerCost {
  const CameraModel* model;
  Eigen::Matrix3d R0t;  // R0^T
  Eigen::Vector3d P;
  Eigen::Vector2d q;
  double inv_sigma;
  bool operator()(const double* w, const double* c, double* r) const {
    const double d[3] = {P.x() - c[0], P.y() - c[1], P.z() - c[2]};
    const double mw[3] = {-w[0], -w[1], -w[2]};
    double e[3];
    ceres::AngleAxisRotatePoint(mw, d, e);
    const Eigen::Vector3d p_cam = R0t * Eigen::Vector3d(e[0], e[1], e[2]);
    double uv[2];
    PointStatus st;
    model->project(p_cam.data(), 1, uv, &st);
    if (!has_value(st)) return false;
    r[0] = (uv[0] - q.x()) * inv_sigma;
    r[1] = (uv[1] - q.y()) * inv_sigma;
    return true;
  }
};

}  // namespace

Eigen::Isometry3d pnp_from_bearings(const std::vector<Eigen::Vector3d>& bearings, const std::vector<Eigen::Vector3d>& P) {
  if (bearings.size() != P.size())
    throw InvalidArgument("pnp_from_bearings: " + std::to_string(bearings.size()) + " bearings but " +
                          std::to_string(P.size()) + " points");
  const std::size_t n = P.size();
  if (n < 4) throw InvalidArgument("pnp_from_bearings: needs >= 4 points, got " + std::to_string(n));
  std::vector<Eigen::Vector3d> b(n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!bearings[i].allFinite() || !P[i].allFinite() || !(bearings[i].norm() > 0))
      throw InvalidArgument("pnp_from_bearings: point " + std::to_string(i) + " is not finite or zero");
    b[i] = bearings[i].normalized();
  }
  const Spread s = spread_of(P);
  if (!(s.from_line_m > 1e-9 * std::max(1.0, s.sv[0])))
    throw InvalidArgument("pnp_from_bearings: the points are collinear");
  const double scale = std::max(s.sv.norm(), 1e-12);
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  const bool planar = n < 6 || s.sv[2] < 0.02 * s.sv[0];
  bool done = false;
  if (!planar) {
    Eigen::MatrixXd A(3 * n, 12);
    for (std::size_t i = 0; i < n; ++i) {
      Eigen::VectorXd xh(4);
      xh << (P[i] - s.centroid) / scale, 1;
      add_dlt_rows(A, static_cast<Eigen::Index>(3 * i), b[i], xh);
    }
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
    Eigen::Matrix<double, 3, 4, Eigen::RowMajor> M;
    for (int k = 0; k < 12; ++k) M.data()[k] = svd.matrixV()(k, 11);
    double front = 0;
    for (std::size_t i = 0; i < n; ++i) {
      Eigen::Vector4d xh;
      xh << (P[i] - s.centroid) / scale, 1;
      front += b[i].dot(M * xh);
    }
    if (front < 0) M = -M;
    const Eigen::Matrix3d A3 = M.leftCols<3>();
    if (A3.determinant() > 0) {
      const Eigen::JacobiSVD<Eigen::Matrix3d> s3(A3);
      const double mu_scale = s3.singularValues().mean();
      R = nearest_rotation(A3);
      const Eigen::Vector3d tc = M.col(3) * scale / mu_scale;  // R * centroid + t
      t = tc - R * s.centroid;
      done = true;
    }
  }
  if (!done) {
    // Homography of the best-fit plane: p_cam = R_cp [x y 0] + t in plane coordinates.
    const Eigen::Matrix3d& B = s.axes;
    Eigen::MatrixXd A(3 * n, 9);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d x = B.transpose() * (P[i] - s.centroid) / scale;
      Eigen::VectorXd xh(3);
      xh << x.x(), x.y(), 1;
      add_dlt_rows(A, static_cast<Eigen::Index>(3 * i), b[i], xh);
    }
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
    Eigen::Matrix<double, 3, 3, Eigen::RowMajor> H;
    for (int k = 0; k < 9; ++k) H.data()[k] = svd.matrixV()(k, 8);
    double front = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d x = B.transpose() * (P[i] - s.centroid) / scale;
      front += b[i].dot(H * Eigen::Vector3d(x.x(), x.y(), 1));
    }
    if (front < 0) H = -H;
    const double mu = (H.col(0).norm() + H.col(1).norm()) / 2;
    const Eigen::Vector3d r1 = H.col(0) / mu, r2 = H.col(1) / mu;
    Eigen::Matrix3d Rcp;
    Rcp << r1, r2, r1.cross(r2);
    Rcp = nearest_rotation(Rcp);
    const Eigen::Vector3d tp = H.col(2) * scale / mu;  // camera-frame position of the centroid
    R = Rcp * B.transpose();
    t = tp - R * s.centroid;
  }
  orthogonal_iteration(b, P, &R, &t, 100);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R;
  T.translation() = t;
  return T;
}

std::vector<SurveyedCorner> surveyed_corners(const SiteFile& site) {
  std::vector<SurveyedCorner> out;
  for (const ControlPoint* p : site.points(ControlMark::kTagCorner)) out.push_back({p->tag_id, p->corner, p->p_enu_m});
  return out;
}

namespace {
HmdPoseResult estimate_hmd_pose_from(const CameraModel& model, const std::vector<TagObservation>& tags,
                                     const std::vector<SurveyedCorner>& survey, const HmdPoseOptions& options,
                                     const std::optional<Eigen::Isometry3d>& seed);
}  // namespace

HmdPoseResult estimate_hmd_pose(const CameraModel& model, const std::vector<TagObservation>& tags,
                                const std::vector<SurveyedCorner>& survey, const HmdPoseOptions& options,
                                const std::optional<Eigen::Isometry3d>& seed) {
  HmdPoseResult r = estimate_hmd_pose_from(model, tags, survey, options, seed);
  // A given seed (the previous frame's pose) is a poor start after a fast turn: tags behind it
  // leave the solver's residuals undefined. The closed-form seed from these tags alone, then.
  if (!r.ok() && seed) {
    HmdPoseResult unseeded = estimate_hmd_pose_from(model, tags, survey, options, std::nullopt);
    if (unseeded.ok() || r.status == RegistrationStatus::kSolverFailed) return unseeded;
  }
  return r;
}

namespace {
// The surveyed corners the detections see, unprojected in one batch: per usable corner its
// index into res.corners, its bearing and its surveyed point. res.corners gets every detected
// corner, with the status of those left out.
struct HmdCorners {
  std::vector<std::size_t> idx;  // into res.corners
  std::vector<Eigen::Vector3d> bearings, points;
};

HmdCorners usable_corners(const CameraModel& model, const std::vector<TagObservation>& tags,
                          const std::vector<SurveyedCorner>& survey, HmdPoseResult& res) {
  std::map<std::pair<int, int>, Eigen::Vector3d> where;
  for (const auto& c : survey)
    if (c.p_enu_m.allFinite()) where[{c.tag_id, c.corner}] = c.p_enu_m;
  std::map<int, int> seen;
  for (const auto& t : tags) ++seen[t.tag_id];

  // Unproject every usable corner in one batch.
  std::vector<Eigen::Vector2d> q;
  std::vector<std::size_t> q_index;  // into res.corners
  res.corners.reserve(4 * tags.size());
  for (const auto& t : tags) {
    for (int k = 0; k < 4; ++k) {
      CornerResult cr;
      cr.tag_id = t.tag_id;
      cr.corner = k;
      cr.observed_px = t.corners_px[static_cast<std::size_t>(k)];
      if (!cr.observed_px.allFinite()) cr.status = ItemStatus::kNotFinite;
      else if (seen[t.tag_id] > 1) cr.status = ItemStatus::kDuplicate;
      else if (!where.count({t.tag_id, k})) cr.status = ItemStatus::kNotSurveyed;
      else q_index.push_back(res.corners.size()), q.push_back(cr.observed_px);
      res.corners.push_back(cr);
    }
  }
  std::vector<PointStatus> st;
  const std::vector<Eigen::Vector3d> v = model.unproject(q, &st);
  HmdCorners out;
  std::vector<std::size_t>& idx = out.idx;
  std::vector<Eigen::Vector3d>& bearings = out.bearings;
  std::vector<Eigen::Vector3d>& points = out.points;
  for (std::size_t j = 0; j < q.size(); ++j) {
    auto& cr = res.corners[q_index[j]];
    if (!has_value(st[j])) {
      cr.status = ItemStatus::kUnprojectFailed;
      continue;
    }
    idx.push_back(q_index[j]);
    bearings.push_back(v[j]);
    points.push_back(where[{cr.tag_id, cr.corner}]);
  }
  return out;
}

// Whether the corners pts fix the pose; when not, res says why.
bool check_hmd_geometry(const HmdPoseOptions& options, const std::vector<Eigen::Vector3d>& pts, HmdPoseResult& res) {
  if (static_cast<int>(pts.size()) < options.min_points) {
    res.status = RegistrationStatus::kTooFewInputs;
    res.message = "the HMD pose needs at least " + std::to_string(options.min_points) +
                  " surveyed tag corners in view; " + std::to_string(pts.size()) + " usable of " +
                  std::to_string(res.corners.size()) + " detected";
    return false;
  }
  const Spread sp = spread_of(pts);
  if (sp.from_line_m < options.min_spread_m) {
    res.status = RegistrationStatus::kDegenerate;
    res.message = "the tag corners in view are collinear (RMS distance from their line " + fmt(sp.from_line_m) +
                  " m < min_spread_m " + fmt(options.min_spread_m) + " m)";
    return false;
  }
  return true;
}

HmdPoseResult estimate_hmd_pose_from(const CameraModel& model, const std::vector<TagObservation>& tags,
                                     const std::vector<SurveyedCorner>& survey, const HmdPoseOptions& options,
                                     const std::optional<Eigen::Isometry3d>& seed) {
  options.validate();
  HmdPoseResult res;
  const HmdCorners corners = usable_corners(model, tags, survey, res);
  const std::vector<std::size_t>& idx = corners.idx;
  const std::vector<Eigen::Vector3d>& bearings = corners.bearings;
  const std::vector<Eigen::Vector3d>& points = corners.points;
  const auto check_geometry = [&](const std::vector<Eigen::Vector3d>& pts) { return check_hmd_geometry(options, pts, res); };
  if (!check_geometry(points)) return res;

  // Seed: T_cam_enu from the bearings, unless given.
  Eigen::Matrix3d R0;  // R_enu_cam
  Eigen::Vector3d c0;  // camera centre in ENU
  if (seed) {
    R0 = nearest_rotation(seed->linear());
    c0 = seed->translation();
  } else {
    const Eigen::Isometry3d T_cam_enu = pnp_from_bearings(bearings, points);
    R0 = T_cam_enu.linear().transpose();
    c0 = -(R0 * T_cam_enu.translation());
  }
  res.T_enu_hmd_seed.linear() = R0;
  res.T_enu_hmd_seed.translation() = c0;

  std::vector<std::size_t> use(idx.size());
  for (std::size_t j = 0; j < idx.size(); ++j) use[j] = j;
  double w[3] = {0, 0, 0}, c[3] = {c0.x(), c0.y(), c0.z()};
  for (int pass = 0; pass < 2; ++pass) {
    ceres::Problem problem;
    for (auto j : use) {
      auto* f = new CornerCost{&model, R0.transpose(), points[j], res.corners[idx[j]].observed_px, 1 / options.corner_sigma_px};
      problem.AddResidualBlock(new ceres::NumericDiffCostFunction<CornerCost, ceres::CENTRAL, 2, 3, 3>(f),
                               make_loss(options.loss), w, c);
    }
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options(options.max_iterations), &problem, &summary);
    if (!summary.IsSolutionUsable()) {
      res.status = RegistrationStatus::kSolverFailed;
      res.message = "Ceres: " + summary.message;
      return res;
    }
    const Eigen::Matrix3d R = exp_so3({w[0], w[1], w[2]}) * R0;
    const Eigen::Vector3d cc(c[0], c[1], c[2]);
    std::vector<Eigen::Vector3d> p_cam(idx.size());
    for (std::size_t j = 0; j < idx.size(); ++j) p_cam[j] = R.transpose() * (points[j] - cc);
    std::vector<PointStatus> pst;
    const std::vector<Eigen::Vector2d> proj = model.project(p_cam, &pst);
    std::vector<std::size_t> inliers;
    std::vector<Eigen::Vector3d> inlier_points;
    double sq = 0;
    for (std::size_t j = 0; j < idx.size(); ++j) {
      auto& cr = res.corners[idx[j]];
      cr.residual_px = proj[j] - cr.observed_px;
      const bool in = std::find(use.begin(), use.end(), j) != use.end();
      if (in && has_value(pst[j]) && cr.residual_px.norm() / options.corner_sigma_px <= options.outlier_threshold_sigma) {
        cr.status = ItemStatus::kUsed;
        inliers.push_back(j);
        inlier_points.push_back(points[j]);
        sq += cr.residual_px.squaredNorm();
      } else {
        cr.status = ItemStatus::kOutlier;
      }
    }
    res.T_enu_hmd.linear() = R;
    res.T_enu_hmd.translation() = cc;
    res.used = static_cast<int>(inliers.size());
    res.rms_px = inliers.empty() ? kNaN : std::sqrt(sq / (2.0 * static_cast<double>(inliers.size())));
    if (inliers.size() != use.size() && pass == 0) {
      use = inliers;
      if (!check_geometry(inlier_points)) {
        res.message += " (after dropping outliers)";
        return res;
      }
      continue;
    }
    Eigen::MatrixXd C;
    if (!covariance_of(problem, {{w, 3}, {c, 3}}, &C)) {
      res.status = RegistrationStatus::kDegenerate;
      res.message = "the HMD pose's covariance is rank-deficient: the corners in view do not fix it";
      return res;
    }
    res.covariance = C;
    break;
  }
  for (int k = 0; k < 3; ++k) {
    res.rotation_sigma_deg[k] = std::sqrt(std::max(0.0, res.covariance(k, k))) / kDeg;
    res.position_sigma_m[k] = std::sqrt(std::max(0.0, res.covariance(3 + k, 3 + k)));
  }
  int outliers = 0;
  for (const auto& cr : res.corners) outliers += cr.status == ItemStatus::kOutlier;
  const std::string summary = std::to_string(res.used) + " corners, RMS " + fmt(res.rms_px) + " px, position sigma " +
                              fmt(res.position_sigma_m.norm()) + " m, rotation sigma " +
                              fmt(res.rotation_sigma_deg.maxCoeff()) + " deg" +
                              (outliers ? ", " + std::to_string(outliers) + " outlier(s) left out" : "");
  if (!(res.position_sigma_m.norm() <= options.max_position_sigma_m) ||
      !(res.rotation_sigma_deg.maxCoeff() <= options.max_rotation_sigma_deg)) {
    res.status = RegistrationStatus::kPoorlyConstrained;
    res.message = "the pose is poorly constrained (" + summary + "; limits " + fmt(options.max_position_sigma_m) +
                  " m, " + fmt(options.max_rotation_sigma_deg) + " deg): too few tags, or tags too far away";
    return res;
  }
  res.status = RegistrationStatus::kOk;
  res.message = summary;
  return res;
}
}  // namespace

}  // namespace skyshade::calib
