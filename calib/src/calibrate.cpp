#include "skyshade/base/resource_limits.hpp"
#include "skyshade/calib/calibrate.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <numeric>
#include <sstream>

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "calibrate_problem.hpp"
#include "lm_solve.hpp"
#include "uncertainty.hpp"
#include "skyshade/error.hpp"
#include "skyshade/ignore_leaks.hpp"

namespace skyshade::calib {
namespace detail {

mrcal_lensmodel_t parse_lensmodel(const std::string& name) {
  validate_lensmodel_name(name);  // mrcal aborts on splines outside its domain
  mrcal_lensmodel_t lensmodel{};
  if (!mrcal_lensmodel_from_name(&lensmodel, name.c_str()) ||
      !mrcal_lensmodel_type_is_valid(lensmodel.type))
    throw InvalidArgument("unknown or badly configured lens model '" + name + "'");
  return lensmodel;
}

std::string lensmodel_name(const mrcal_lensmodel_t& lensmodel) {
  char buffer[1024];
  if (!mrcal_lensmodel_name(buffer, sizeof buffer, &lensmodel))
    throw InvalidArgument("mrcal could not name lens model type " +
                          std::to_string(static_cast<int>(lensmodel.type)));
  return buffer;
}

int MrcalProblem::nstate() const {
  return mrcal_num_states(1, 0, nframes(), 0, 0, static_cast<int>(observations.size()), selections,
                          &lensmodel);
}

int MrcalProblem::nmeasurements() const {
  return mrcal_num_measurements(static_cast<int>(observations.size()), 0, width_n, height_n, 1, 0,
                                nframes(), 0, 0, selections, &lensmodel);
}

int MrcalProblem::nmeasurements_boards() const {
  return mrcal_num_measurements_boards(static_cast<int>(observations.size()), width_n, height_n);
}

int MrcalProblem::jacobian_nonzeros() const {
  return _mrcal_num_j_nonzero(static_cast<int>(observations.size()), 0, width_n, height_n, 1, 0,
                              nframes(), 0, 0, observations.data(), nullptr, selections, &lensmodel);
}

bool MrcalProblem::evaluate(std::vector<double>& b, std::vector<double>& x, cholmod_sparse* Jt) const {
  const int ns = nstate(), nm = nmeasurements();
  b.resize(static_cast<std::size_t>(ns));
  x.resize(static_cast<std::size_t>(nm));
  mrcal_pose_t no_extrinsics{};
  return mrcal_optimizer_callback(b.data(), ns * static_cast<int>(sizeof(double)), x.data(),
                                  nm * static_cast<int>(sizeof(double)), Jt, intrinsics.data(), &no_extrinsics,
                                  frames.data(), nullptr, selections.do_optimize_calobject_warp ? &warp : nullptr,
                                  1, 0, nframes(), 0, 0, observations.data(), nullptr,
                                  static_cast<int>(observations.size()), 0, pool.data(), &lensmodel, imagersize,
                                  selections, &constants, spacing_m, width_n, height_n, false);
}

CholmodCommon::CholmodCommon() {
  cholmod_start(&common_);
  common_.print = 0;  // failures are reported by the callers
}

CholmodCommon::~CholmodCommon() { cholmod_finish(&common_); }

CholmodJt::CholmodJt(const MrcalProblem& p, CholmodCommon& common) : common_(common.get()) {
  m_ = cholmod_allocate_sparse(static_cast<std::size_t>(p.nstate()), static_cast<std::size_t>(p.nmeasurements()),
                               static_cast<std::size_t>(p.jacobian_nonzeros()), 1, 1, 0, CHOLMOD_REAL, common_);
}

CholmodJt::~CholmodJt() {
  if (m_) cholmod_free_sparse(&m_, common_);
}

}  // namespace detail

namespace {

using detail::MrcalProblem;
using Clock = std::chrono::steady_clock;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;
// The knot limit (resource_limits().max_knots, default 2500 = 5004 intrinsics): the dense
// intrinsics block of the normal equations is then 200 MB, and grows with its square.

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string fmt(double v, int precision = 3) {
  std::ostringstream s;
  s.precision(precision);
  s << v;
  return s.str();
}

bool is_splined(const mrcal_lensmodel_t& m) {
  return m.type == MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC;
}

Eigen::Matrix3d R_from_r(const Eigen::Vector3d& r) {
  const double angle = r.norm();
  if (angle < 1e-14) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, r / angle).toRotationMatrix();
}

Eigen::Vector3d r_from_R(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

// Stereographic seed unprojection: u = (q - c) / f, |u| = 2 tan(theta/2) -> (u, 1 - |u|^2/4).
Eigen::Vector3d unproject_stereographic(const Eigen::Vector2d& q, double f, double cx, double cy) {
  const Eigen::Vector2d u((q.x() - cx) / f, (q.y() - cy) / f);
  return Eigen::Vector3d(u.x(), u.y(), 1.0 - u.squaredNorm() / 4.0).normalized();
}

struct SeedPose {
  bool ok = false;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double residual_rad = kNaN;  // RMS angle between seed rays and the posed board's rays
  bool from_behind = false;    // the board's front faces away from the camera (mirrored)
};

// Board pose from unit rays v_i to the board points (X_i, Y_i, 0): rotate so the rays' mean is
// the optical axis, fit a homography in that frame (normalised DLT), decompose it.
SeedPose seed_pose(const std::vector<Eigen::Vector2d>& board_xy, const std::vector<Eigen::Vector3d>& rays) {
  SeedPose out;
  const std::size_t n = rays.size();
  if (n < 4) return out;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& v : rays) mean += v;
  if (mean.norm() < 1e-9) return out;
  mean.normalize();
  // R0 maps the camera frame into a frame whose z is the mean ray.
  const Eigen::Matrix3d R0 =
      Eigen::Quaterniond::FromTwoVectors(mean, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  std::vector<Eigen::Vector2d> img;
  std::vector<Eigen::Vector2d> obj;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d v = R0 * rays[i];
    if (v.z() < 0.1) continue;
    img.emplace_back(v.x() / v.z(), v.y() / v.z());
    obj.push_back(board_xy[i]);
  }
  if (img.size() < 4) return out;
  // Hartley normalisation of both point sets.
  auto normaliser = [](const std::vector<Eigen::Vector2d>& pts) {
    Eigen::Vector2d c = Eigen::Vector2d::Zero();
    for (const auto& p : pts) c += p;
    c /= static_cast<double>(pts.size());
    double d = 0;
    for (const auto& p : pts) d += (p - c).norm();
    d /= static_cast<double>(pts.size());
    const double s = d > 0 ? std::sqrt(2.0) / d : 1.0;
    Eigen::Matrix3d T;
    T << s, 0, -s * c.x(), 0, s, -s * c.y(), 0, 0, 1;
    return T;
  };
  const Eigen::Matrix3d Ti = normaliser(img), To = normaliser(obj);
  Eigen::MatrixXd A(2 * img.size(), 9);
  for (std::size_t i = 0; i < img.size(); ++i) {
    const Eigen::Vector3d X = To * Eigen::Vector3d(obj[i].x(), obj[i].y(), 1);
    const Eigen::Vector3d x = Ti * Eigen::Vector3d(img[i].x(), img[i].y(), 1);
    A.row(2 * i) << X.transpose(), 0, 0, 0, -x.x() * X.transpose();
    A.row(2 * i + 1) << 0, 0, 0, X.transpose(), -x.y() * X.transpose();
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
  const Eigen::VectorXd h = svd.matrixV().col(8);
  Eigen::Matrix3d Hn;
  Hn << h(0), h(1), h(2), h(3), h(4), h(5), h(6), h(7), h(8);
  Eigen::Matrix3d H = Ti.inverse() * Hn * To;
  // H ~ [r1 r2 t] (the board is at z = 0).
  double scale = 2.0 / (H.col(0).norm() + H.col(1).norm());
  H *= scale;
  if (H(2, 2) < 0) H = -H;  // board in front (t_z > 0 in the rotated frame)
  Eigen::Matrix3d M;
  M.col(0) = H.col(0);
  M.col(1) = H.col(1);
  M.col(2) = H.col(0).cross(H.col(1));
  const Eigen::JacobiSVD<Eigen::Matrix3d> svdR(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d Rr = svdR.matrixU() * svdR.matrixV().transpose();
  if (Rr.determinant() < 0) {
    Eigen::Matrix3d U = svdR.matrixU();
    U.col(2) *= -1;
    Rr = U * svdR.matrixV().transpose();
  }
  const Eigen::Vector3d tr = H.col(2);
  out.R = R0.transpose() * Rr;
  out.t = R0.transpose() * tr;
  // The board's front (z of the board frame points away from the viewer, as for a camera looking
  // at it): a board centre c has n . c > 0. A mirrored view fits only with the board seen from
  // behind.
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& p : obj) centre += p;
  centre /= static_cast<double>(obj.size());
  const Eigen::Vector3d c = out.R * Eigen::Vector3d(centre.x(), centre.y(), 0) + out.t;
  out.from_behind = out.R.col(2).dot(c) < 0;
  double sum = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d p = (out.R * Eigen::Vector3d(board_xy[i].x(), board_xy[i].y(), 0) + out.t).normalized();
    const double a = std::atan2(p.cross(rays[i]).norm(), p.dot(rays[i]));
    sum += a * a;
  }
  out.residual_rad = std::sqrt(sum / static_cast<double>(n));
  out.ok = std::isfinite(out.residual_rad);
  return out;
}

mrcal_stats_t optimize(MrcalProblem& p, std::vector<double>* x_out, bool verbose) {
  const int nobs = static_cast<int>(p.observations.size());
  std::vector<double> x;
  if (x_out) x.resize(static_cast<std::size_t>(p.nmeasurements()));
  mrcal_pose_t dummy_extrinsics{};
  // mrcal 2.2 leaks libdogleg's solver context (and its CHOLMOD factorisation) when its outlier
  // rejection goes round again: 13 MB in 4 contexts for a lean model on a 200-degree lens
  // (tests/test_calibrate.cpp, ALeanModelThatRejectsTheEdge...). Not ours to free: ignored
  // under LeakSanitizer so the suite can check everything else.
  const IgnoreLeaksInScope ignore_mrcal_leaks;
  const mrcal_stats_t stats = mrcal_optimize(
      nullptr, 0, x_out ? x.data() : nullptr,
      x_out ? static_cast<int>(x.size() * sizeof(double)) : 0,
      p.intrinsics.data(), &dummy_extrinsics, p.frames.data(), nullptr,
      p.selections.do_optimize_calobject_warp ? &p.warp : nullptr, 1, 0, p.nframes(), 0, 0,
      p.observations.data(), nullptr, nobs, 0, p.pool.data(), &p.lensmodel, p.imagersize,
      p.selections, &p.constants, p.spacing_m, p.width_n, p.height_n, verbose, false);
  if (x_out) *x_out = std::move(x);
  return stats;
}

// Residuals (projected - observed) of every point of the problem, by our own projection.
struct Reprojection {
  std::vector<Eigen::Vector2d> residual;  // per pool entry; NaN where the point was not observed
};

Reprojection reproject(const MrcalProblem& p) {
  Reprojection out;
  const int per_view = p.width_n * p.height_n;
  const auto board = calibration_object_points(p.width_n, p.height_n, p.spacing_m,
                                               {p.warp.x2, p.warp.y2});
  out.residual.resize(p.pool.size(), Eigen::Vector2d(kNaN, kNaN));
  std::vector<mrcal_point3_t> pc(static_cast<std::size_t>(per_view));
  std::vector<mrcal_point2_t> q(static_cast<std::size_t>(per_view));
  for (int v = 0; v < p.nframes(); ++v) {
    const Eigen::Matrix3d R = R_from_r(Eigen::Vector3d(p.frames[v].r.xyz));
    const Eigen::Vector3d t(p.frames[v].t.xyz);
    for (int i = 0; i < per_view; ++i) {
      const Eigen::Vector3d c = R * board[i] + t;
      pc[i].x = c.x();
      pc[i].y = c.y();
      pc[i].z = c.z();
    }
    if (!mrcal_project(q.data(), nullptr, nullptr, pc.data(), per_view, &p.lensmodel,
                       p.intrinsics.data()))
      continue;
    for (int i = 0; i < per_view; ++i) {
      const std::size_t k = static_cast<std::size_t>(v) * per_view + i;
      const mrcal_point3_t& o = p.pool[k];
      out.residual[k] = Eigen::Vector2d(q[i].x - o.x, q[i].y - o.y);
    }
  }
  return out;
}

// mrcal's statistic over the inliers, per coordinate: sqrt(sum (w |r|)^2 / (2 Ninliers)) (what
// mrcal_optimize's rms_reproj_error__pixels and mrcal-calibrate-cameras report, measured here).
double weighted_rms(const MrcalProblem& p, const Reprojection& r) {
  double sum = 0;
  std::size_t n = 0;
  for (std::size_t k = 0; k < p.pool.size(); ++k) {
    if (p.pool[k].z < 0) continue;
    sum += p.pool[k].z * p.pool[k].z * r.residual[k].squaredNorm();
    ++n;
  }
  return n ? std::sqrt(sum / (2.0 * static_cast<double>(n))) : kNaN;
}

mrcal_problem_selections_t selections(bool core, bool distortions, bool frames, bool warp,
                                      bool regularization, bool outliers) {
  mrcal_problem_selections_t s{};
  s.do_optimize_intrinsics_core = core;
  s.do_optimize_intrinsics_distortions = distortions;
  s.do_optimize_extrinsics = false;
  s.do_optimize_frames = frames;
  s.do_optimize_calobject_warp = warp;
  s.do_apply_regularization = regularization;
  s.do_apply_outlier_rejection = outliers;
  return s;
}

// Intrinsics of `to` seeded from a solved `from`: the core carries over, distortions that share
// a prefix (OPENCV4 -> OPENCV8) carry over, the rest start at zero (a splined model with zero
// deltas is exactly the stereographic model of its core).
std::vector<double> carry_intrinsics(const mrcal_lensmodel_t& from, const std::vector<double>& values,
                                     const mrcal_lensmodel_t& to) {
  std::vector<double> out(static_cast<std::size_t>(mrcal_lensmodel_num_params(&to)), 0.0);
  std::copy(values.begin(), values.begin() + 4, out.begin());
  const bool opencv_from = from.type >= MRCAL_LENSMODEL_OPENCV4 && from.type <= MRCAL_LENSMODEL_OPENCV12;
  const bool opencv_to = to.type >= MRCAL_LENSMODEL_OPENCV4 && to.type <= MRCAL_LENSMODEL_OPENCV12;
  if (opencv_from && opencv_to) {
    const std::size_t n = std::min(values.size(), out.size());
    std::copy(values.begin() + 4, values.begin() + static_cast<long>(n), out.begin() + 4);
  }
  return out;
}

}  // namespace

std::vector<Eigen::Vector3d> calibration_object_points(int width_n, int height_n, double spacing_m,
                                                       const std::array<double, 2>& warp) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(static_cast<std::size_t>(width_n) * height_n);
  for (int row = 0; row < height_n; ++row) {
    for (int col = 0; col < width_n; ++col) {
      // mrcal's warp: z = x2 * 4 xr (1 - xr) + y2 * 4 yr (1 - yr), xr, yr in [0, 1].
      const double xr = width_n > 1 ? static_cast<double>(col) / (width_n - 1) : 0.0;
      const double yr = height_n > 1 ? static_cast<double>(row) / (height_n - 1) : 0.0;
      out.emplace_back(col * spacing_m, row * spacing_m,
                       warp[0] * 4 * xr * (1 - xr) + warp[1] * 4 * yr * (1 - yr));
    }
  }
  return out;
}

void CalibrateOptions::validate() const {
  if (lensmodel.empty()) throw InvalidArgument("calibrate: no lens model given");
  const mrcal_lensmodel_t m = detail::parse_lensmodel(lensmodel);
  if (m.type == MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC) {
    // A resource limit: the solver's normal equations are dense in the intrinsics (2 per knot),
    // so 400 x 300 knots would ask for terabytes (std::bad_alloc) long after the start.
    const auto& c = m.LENSMODEL_SPLINED_STEREOGRAPHIC__config;
    const long knots = long{c.Nx} * long{c.Ny};
    const std::uint64_t max_knots = resource_limits().max_knots;
    if (static_cast<std::uint64_t>(knots) > max_knots)
      throw LimitExceeded("max_knots", "calibrate: " + lensmodel + " has " + std::to_string(c.Nx) + " x " +
                                           std::to_string(c.Ny) + " = " + std::to_string(knots) + " knots; at most " +
                                           std::to_string(max_knots) + " are solved (mrcal recommends about 30 x 20)");
  }
  if (m.type == MRCAL_LENSMODEL_CAHVORE)
    throw InvalidArgument("calibrate: " + lensmodel +
                          " cannot be solved by mrcal 2.2 (no CAHVORE gradients); use "
                          "LENSMODEL_SPLINED_STEREOGRAPHIC_... or LENSMODEL_OPENCV8");
  if (imager_width_px <= 0 || imager_height_px <= 0)
    throw InvalidArgument("calibrate: imager size must be positive, got " +
                          std::to_string(imager_width_px) + " x " + std::to_string(imager_height_px));
  if (object_width_n < 2 || object_height_n < 0 || height_n() < 2)
    throw InvalidArgument("calibrate: the board grid must be at least 2 x 2, got " +
                          std::to_string(object_width_n) + " x " + std::to_string(height_n()));
  if (!(object_spacing_m > 0) || !std::isfinite(object_spacing_m))
    throw InvalidArgument("calibrate: object spacing must be positive and finite, got " +
                          format_value(object_spacing_m));
  if (!std::isfinite(focal_px) || focal_px < 0)
    throw InvalidArgument("calibrate: focal must be >= 0 (0 = from the field of view), got " +
                          format_value(focal_px));
  if (!std::isfinite(seed_fov_deg) || seed_fov_deg < 0 || seed_fov_deg >= 360)
    throw InvalidArgument("calibrate: seed field of view must be in [0, 360) deg, got " +
                          format_value(seed_fov_deg));
  if (min_views < 1) throw InvalidArgument("calibrate: min_views must be >= 1");
  if (min_points_per_view < 4) throw InvalidArgument("calibrate: min_points_per_view must be >= 4");
  if (!(max_rms_px > 0)) throw InvalidArgument("calibrate: max_rms_px must be > 0");
  if (!(max_edge_outlier_fraction > 0 && max_edge_outlier_fraction <= 1))
    throw InvalidArgument("calibrate: max_edge_outlier_fraction must be in (0, 1], got " + fmt(max_edge_outlier_fraction));
  if (max_solver_iterations < 1)
    throw InvalidArgument("calibrate: max_solver_iterations must be >= 1, got " + std::to_string(max_solver_iterations));
  if (!(max_outlier_fraction > 0 && max_outlier_fraction <= 1))
    throw InvalidArgument("calibrate: max_outlier_fraction must be in (0, 1]");
  if (uncertainty_grid_nx < 2 || uncertainty_grid_nx > 400)
    throw InvalidArgument("calibrate: uncertainty_grid_nx must be in [2, 400], got " +
                          std::to_string(uncertainty_grid_nx));
  if (!std::isfinite(uncertainty_range_m) || uncertainty_range_m < 0)
    throw InvalidArgument("calibrate: uncertainty_range_m must be >= 0 (0 = infinity)");
  if (!std::isfinite(observed_pixel_uncertainty_px) || observed_pixel_uncertainty_px < 0)
    throw InvalidArgument("calibrate: observed_pixel_uncertainty_px must be >= 0");
  for (const auto& q : uncertainty_query_px)
    if (!std::isfinite(q[0]) || !std::isfinite(q[1]))
      throw InvalidArgument("calibrate: an uncertainty query pixel is not finite: (" + format_value(q[0]) + ", " +
                            format_value(q[1]) + ")");
}

namespace {

void report(const CalibrateProgress& progress, const std::string& stage, double f) {
  if (progress) progress(stage, f);
}

// The seed focal length when none was given: f = W / (4 tan(FOV/4)) for a stereographic lens.
void seed_focal(CalibrateOptions& options, const mrcal_lensmodel_t& final_model) {
  if (options.focal_px != 0) return;
  double fov = options.seed_fov_deg;
  if (fov == 0)
    fov = is_splined(final_model) ? final_model.LENSMODEL_SPLINED_STEREOGRAPHIC__config.fov_x_deg
                                  : 180.0;
  options.focal_px = options.imager_width_px / (4.0 * std::tan(fov * kPi / 180.0 / 4.0));
}

// The stereographic seed camera: focal length and centre (pixels).
struct SeedCamera {
  double f = 0, cx = 0, cy = 0;
};

// Input checks: every present point finite and on the imager; grid sizes. Fills result.views
// (image, npoints; reason for views without a board).
void check_input(const std::vector<ViewCorners>& input, const CalibrateOptions& options,
                 CalibrationResult& result) {
  const int W = options.object_width_n, H = options.object_height_n;
  const int per_view = W * H;
  result.views.resize(input.size());
  for (std::size_t v = 0; v < input.size(); ++v) {
    result.views[v].image = input[v].image;
    const auto& pts = input[v].points;
    if (pts.empty()) {
      result.views[v].reason = "board not detected";
      continue;
    }
    if (static_cast<int>(pts.size()) != per_view)
      throw InvalidArgument("calibrate: view '" + input[v].image + "' has " +
                            std::to_string(pts.size()) + " points; the " + std::to_string(W) +
                            " x " + std::to_string(H) + " board has " + std::to_string(per_view));
    for (std::size_t i = 0; i < pts.size(); ++i) {
      const auto& p = pts[i];
      if (!std::isfinite(p.z()))
        throw InvalidArgument("calibrate: view '" + input[v].image + "' point " + std::to_string(i) +
                              " has a non-finite weight");
      if (p.z() < 0) continue;
      if (!std::isfinite(p.x()) || !std::isfinite(p.y()))
        throw InvalidArgument("calibrate: view '" + input[v].image + "' point " + std::to_string(i) +
                              " is not finite: (" + format_value(p.x()) + ", " + format_value(p.y()) + ")");
      if (p.x() < -0.5 || p.y() < -0.5 || p.x() > options.imager_width_px - 0.5 ||
          p.y() > options.imager_height_px - 0.5)
        throw InvalidArgument("calibrate: view '" + input[v].image + "' point " + std::to_string(i) +
                              " (" + format_value(p.x()) + ", " + format_value(p.y()) +
                              ") is outside the " + std::to_string(options.imager_width_px) + "x" +
                              std::to_string(options.imager_height_px) + " imager");
      if (p.z() > 0) ++result.views[v].npoints;
    }
  }
}

// The reason view v duplicates an earlier one (same image name, or identical corners under
// another name), or "" when it does not. Duplicates would count the same evidence twice and
// shrink the uncertainty falsely.
std::string duplicate_reason(const std::vector<ViewCorners>& input, const CalibrationResult& result,
                             std::size_t v, std::map<std::string, std::size_t>& seen_names) {
  auto [it, inserted] = seen_names.emplace(input[v].image, v);
  if (!inserted) return "duplicate of view " + std::to_string(it->second) + " (same image name)";
  for (std::size_t u = 0; u < v; ++u) {
    if (!result.views[u].reason.empty() || input[u].points != input[v].points) continue;
    return "duplicate of view " + std::to_string(u) + " ('" + input[u].image + "': identical corners)";
  }
  return "";
}

double median_of_finite(std::vector<double> a) {
  a.erase(std::remove_if(a.begin(), a.end(), [](double x) { return !std::isfinite(x); }), a.end());
  if (a.empty()) return kNaN;
  std::nth_element(a.begin(), a.begin() + static_cast<long>(a.size() / 2), a.end());
  return a[a.size() / 2];
}

// Per-view seeds: rays through the stereographic seed, board pose by homography. Marks the views
// that cannot be used (too few points, duplicates, degenerate, seen from behind) with a reason;
// throws when the board fits much better with width and height swapped.
std::vector<SeedPose> seed_views(const std::vector<ViewCorners>& input, const CalibrateOptions& options,
                                 const SeedCamera& seed, CalibrationResult& result) {
  const int W = options.object_width_n, H = options.object_height_n;
  const int per_view = W * H;
  const auto board0 = calibration_object_points(W, H, options.object_spacing_m);
  std::vector<Eigen::Vector2d> board_xy(per_view);
  for (int i = 0; i < per_view; ++i) board_xy[i] = board0[i].head<2>();
  // The same board read as H x W (width and height swapped).
  std::vector<Eigen::Vector2d> board_xy_swapped(per_view);
  for (int i = 0; i < per_view; ++i) {
    const int row = i / H, col = i % H;  // as if each row held H points
    board_xy_swapped[i] = Eigen::Vector2d(col * options.object_spacing_m, row * options.object_spacing_m);
  }
  std::map<std::string, std::size_t> seen_names;
  std::vector<SeedPose> seeds(input.size());
  std::vector<double> seed_res, seed_res_swapped;
  for (std::size_t v = 0; v < input.size(); ++v) {
    ViewResult& vr = result.views[v];
    if (!vr.reason.empty()) continue;
    if (vr.npoints < options.min_points_per_view) {
      vr.reason = "only " + std::to_string(vr.npoints) + " usable points (need " +
                  std::to_string(options.min_points_per_view) + ")";
      continue;
    }
    vr.reason = duplicate_reason(input, result, v, seen_names);
    if (!vr.reason.empty()) continue;
    std::vector<Eigen::Vector2d> obj, obj_sw;
    std::vector<Eigen::Vector3d> rays;
    for (int i = 0; i < per_view; ++i) {
      const auto& p = input[v].points[i];
      if (p.z() <= 0) continue;
      rays.push_back(unproject_stereographic(p.head<2>(), seed.f, seed.cx, seed.cy));
      obj.push_back(board_xy[i]);
      obj_sw.push_back(board_xy_swapped[i]);
    }
    seeds[v] = seed_pose(obj, rays);
    if (!seeds[v].ok) {
      vr.reason = "no board pose fits its corners (degenerate layout)";
      continue;
    }
    if (W != H) {
      const SeedPose sw = seed_pose(obj_sw, rays);
      seed_res.push_back(seeds[v].residual_rad);
      seed_res_swapped.push_back(sw.ok ? sw.residual_rad : kNaN);
    }
    if (seeds[v].from_behind) {
      vr.reason = "the board is seen from behind: a mirrored image, or corners in the wrong order";
      continue;
    }
  }
  if (!seed_res.empty()) {
    const double m = median_of_finite(seed_res), ms = median_of_finite(seed_res_swapped);
    if (std::isfinite(ms) && ms * 5 < m)
      throw InvalidArgument("calibrate: the board looks like " + std::to_string(H) + " x " +
                            std::to_string(W) + ", not " + std::to_string(W) + " x " +
                            std::to_string(H) + " (object width/height swapped?): seed fit " +
                            fmt(m * 180 / kPi) + " deg as given, " + fmt(ms * 180 / kPi) +
                            " deg swapped");
  }
  return seeds;
}

// The stereographic problem over the usable views, seeded from their poses. frame_view[f] is the
// view of frame f. Marks the used views, notes the dropped ones; throws with too few views.
MrcalProblem build_problem(const std::vector<ViewCorners>& input, const CalibrateOptions& options,
                           const SeedCamera& seed, const std::vector<SeedPose>& seeds,
                           CalibrationResult& result, std::vector<int>& frame_view) {
  MrcalProblem p;
  p.lensmodel = detail::parse_lensmodel("LENSMODEL_STEREOGRAPHIC");
  p.intrinsics = {seed.f, seed.f, seed.cx, seed.cy};
  p.imagersize[0] = options.imager_width_px;
  p.imagersize[1] = options.imager_height_px;
  p.width_n = options.object_width_n;
  p.height_n = options.object_height_n;
  p.spacing_m = options.object_spacing_m;
  p.constants.point_min_range = 1e-3;
  p.constants.point_max_range = 1e12;
  for (std::size_t v = 0; v < input.size(); ++v) {
    if (!result.views[v].reason.empty()) continue;
    result.views[v].used = true;
    const int iframe = static_cast<int>(frame_view.size());
    frame_view.push_back(static_cast<int>(v));
    mrcal_pose_t pose{};
    const Eigen::Vector3d r = r_from_R(seeds[v].R);
    for (int k = 0; k < 3; ++k) {
      pose.r.xyz[k] = r[k];
      pose.t.xyz[k] = seeds[v].t[k];
    }
    p.frames.push_back(pose);
    mrcal_observation_board_t o{};
    o.icam.intrinsics = 0;
    o.icam.extrinsics = -1;
    o.iframe = iframe;
    p.observations.push_back(o);
    for (const auto& q : input[v].points) {
      mrcal_point3_t m{};
      m.x = q.z() > 0 ? q.x() : -1.0;
      m.y = q.z() > 0 ? q.y() : -1.0;
      m.z = q.z() > 0 ? q.z() : -1.0;
      p.pool.push_back(m);
    }
  }
  for (const auto& vr : result.views)
    if (!vr.used) result.notes.push_back("view '" + vr.image + "' dropped: " + vr.reason);
  result.nviews_used = static_cast<int>(frame_view.size());
  if (result.nviews_used < options.min_views)
    throw InvalidArgument("calibrate: " + std::to_string(result.nviews_used) +
                          " usable views of the board (of " + std::to_string(input.size()) +
                          " given); need at least " + std::to_string(options.min_views) +
                          ". Capture more views at several distances and tilts.");
  return p;
}

// One stage: mrcal_optimize, or (own_solver) skyshade's LM with sel's outlier rejection done by
// it. Appends a StageResult; false when the own solver failed or did not converge (the problem is
// recorded).
bool run_stage(MrcalProblem& p, const CalibrateOptions& options, const CalibrateProgress& progress,
               CalibrationResult& result, const std::string& name, mrcal_problem_selections_t sel,
               double fraction, bool own_solver = false) {
  report(progress, name, fraction);
  const auto t0 = Clock::now();
  StageResult s;
  s.name = name;
  bool ok = true;
  if (!own_solver) {
    p.selections = sel;
    const mrcal_stats_t stats = optimize(p, nullptr, options.verbose_solver);
    s.rms_px = stats.rms_reproj_error__pixels;
    s.noutliers = stats.Noutliers;
  } else {
    detail::LmOptions lo;
    lo.outlier_rejection = sel.do_apply_outlier_rejection;
    lo.verbose = options.verbose_solver;
    lo.max_iterations = options.max_solver_iterations;
    sel.do_apply_outlier_rejection = false;  // LM marks the outliers in the pool itself
    p.selections = sel;
    const detail::LmStats ls = detail::solve_lm(p, lo);
    s.solver = "skyshade";
    s.rms_px = ls.rms_px;
    s.noutliers = ls.noutliers;
    s.iterations = ls.iterations;
    s.passes = ls.passes;
    if (!ls.ok) {
      result.problems.push_back("the final solve failed: " + ls.failure);
      ok = false;
    } else if (!ls.converged) {
      result.problems.push_back("the final solve did not converge in " + std::to_string(options.max_solver_iterations) +
                                " steps per pass (" + std::to_string(ls.passes) +
                                " passes): the model is the last state reached; check the views and the lens model");
      ok = false;
    }
  }
  s.lensmodel = detail::lensmodel_name(p.lensmodel);
  s.wall_s = seconds_since(t0);
  result.stages.push_back(s);
  return ok;
}

// The chain of solves: geometry, the stereographic core, a lean intermediate model, the final one.
void solve(MrcalProblem& p, const CalibrateOptions& options, const mrcal_lensmodel_t& final_model,
           const CalibrateProgress& progress, CalibrationResult& result) {
  const auto stage = [&](const std::string& name, mrcal_problem_selections_t sel, double fraction,
                         bool own_solver = false) {
    return run_stage(p, options, progress, result, name, sel, fraction, own_solver);
  };
  const bool reg = options.regularization;
  // Geometry first (frames only), then the stereographic core with them.
  stage("geometry", selections(false, false, true, false, false, false), 0.05);
  stage("stereographic core", selections(true, false, true, false, reg, false), 0.15);

  // The lean intermediate model, then the final one seeded from it.
  std::vector<std::string> chain;
  const std::string final_name = detail::lensmodel_name(final_model);
  if (final_model.type >= MRCAL_LENSMODEL_OPENCV5 && final_model.type <= MRCAL_LENSMODEL_OPENCV12)
    chain.push_back("LENSMODEL_OPENCV4");
  if (final_model.type != MRCAL_LENSMODEL_STEREOGRAPHIC) chain.push_back(final_name);
  for (std::size_t c = 0; c < chain.size(); ++c) {
    const mrcal_lensmodel_t next = detail::parse_lensmodel(chain[c]);
    p.intrinsics = carry_intrinsics(p.lensmodel, p.intrinsics, next);
    p.lensmodel = next;
    const bool last = c + 1 == chain.size();
    const bool has_distortions = mrcal_lensmodel_num_params(&next) > 4;
    if (!last) {
      stage(chain[c], selections(true, has_distortions, true, false, reg, false), 0.3);
    }
  }
  // Final: everything, with the board warp and outlier rejection. A splined model is solved twice:
  // first with its core held at the lean solve's (as mrcal-calibrate-cameras does; the knots
  // then carry the lens, and the outlier passes converge fast), then with the core free from
  // there. The second is a superset model: on the same inliers it fits at least as well, and on
  // sparse views it is far closer to the truth (bench_calibrate's table: 0.39 against 1.0-1.6 px
  // median with the core held, whose error the regularized knots cannot take up).
  const bool has_distortions = mrcal_lensmodel_num_params(&p.lensmodel) > 4;
  const bool splined = p.lensmodel.type == MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC;
  std::vector<std::pair<std::string, bool>> finals;  // name, core free
  if (splined) finals.emplace_back("final " + final_name + " (core held)", false);
  finals.emplace_back("final " + final_name, true);
  for (std::size_t k = 0; k < finals.size(); ++k) {
    const auto& [name, core] = finals[k];
    if (!stage(name, selections(core, has_distortions, true, options.optimize_warp, reg, options.outlier_rejection),
               0.5 + 0.2 * static_cast<double>(k), options.solver == CalibrateSolver::kSkyshade))
      break;
  }
}

// Per-view poses, ranges, tilts and residuals of the solved problem, and the totals. False when
// any intrinsic or residual is not finite.
bool collect_results(const std::vector<ViewCorners>& input, const MrcalProblem& p,
                     const std::vector<int>& frame_view, CalibrationResult& result) {
  const int W = p.width_n, H = p.height_n;
  const int per_view = W * H;
  const Reprojection rep = reproject(p);
  result.rms_px = weighted_rms(p, rep);
  result.calobject_warp_m = {p.warp.x2, p.warp.y2};
  bool finite = std::all_of(p.intrinsics.begin(), p.intrinsics.end(),
                            [](double v) { return std::isfinite(v); });
  for (int f = 0; f < p.nframes(); ++f) {
    const int v = frame_view[f];
    ViewResult& vr = result.views[v];
    const Eigen::Vector3d r(p.frames[f].r.xyz), t(p.frames[f].t.xyz);
    for (int k = 0; k < 3; ++k) {
      vr.rt_cam_board[k] = r[k];
      vr.rt_cam_board[3 + k] = t[k];
    }
    const Eigen::Matrix3d R = R_from_r(r);
    const Eigen::Vector3d centre =
        R * Eigen::Vector3d((W - 1) * p.spacing_m / 2, (H - 1) * p.spacing_m / 2, 0) + t;
    vr.range_m = centre.norm();
    vr.tilt_deg = std::acos(std::clamp(std::abs(R.col(2).dot(centre.normalized())), 0.0, 1.0)) * 180 / kPi;
    double sum = 0;
    int n = 0;
    for (int i = 0; i < per_view; ++i) {
      const std::size_t k = static_cast<std::size_t>(f) * per_view + i;
      const auto& in = input[v].points[i];
      if (in.z() <= 0) continue;
      PointResidual pr;
      pr.view = v;
      pr.index = i;
      pr.x_px = in.x();
      pr.y_px = in.y();
      pr.weight = in.z();
      pr.dx_px = rep.residual[k].x();
      pr.dy_px = rep.residual[k].y();
      pr.outlier = p.pool[k].z < 0;
      if (!std::isfinite(pr.dx_px) || !std::isfinite(pr.dy_px)) finite = false;
      ++result.nobservations;
      if (pr.outlier) {
        ++vr.noutliers;
        ++result.noutliers;
      } else {
        const double e = rep.residual[k].norm();
        sum += e * e;
        ++n;
        vr.worst_px = std::max(vr.worst_px, e);
        result.worst_px = std::max(result.worst_px, e);
      }
      result.residuals.push_back(pr);
    }
    vr.rms_px = n ? std::sqrt(sum / (2.0 * n)) : kNaN;
  }
  return finite;
}

// A lens model too lean for the lens fits the centre and "rejects" the edge: a low RMS over
// the inliers with the misfit hidden in the outliers. Outliers of noise or bad corners fall
// anywhere; these pile up far from the centre.
void diagnose_edge_outliers(const CalibrateOptions& options, const MrcalProblem& p,
                            CalibrationResult& result) {
  const double cx = (options.imager_width_px - 1) / 2.0, cy = (options.imager_height_px - 1) / 2.0;
  std::vector<std::pair<double, const PointResidual*>> by_radius;
  for (const auto& pr : result.residuals) by_radius.push_back({std::hypot(pr.x_px - cx, pr.y_px - cy), &pr});
  std::sort(by_radius.begin(), by_radius.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  // The outermost 10 % of the points against the inner half: rejection rate and inlier RMS.
  const std::size_t n = by_radius.size(), outer_begin = n - n / 10, inner_end = n / 2;
  const auto band = [&](std::size_t b, std::size_t e, int& rejected, double& rms) {
    double sum = 0;
    int inliers = 0;
    rejected = 0;
    for (std::size_t k = b; k < e; ++k) {
      const PointResidual& pr = *by_radius[k].second;
      if (pr.outlier) {
        ++rejected;
      } else {
        sum += pr.dx_px * pr.dx_px + pr.dy_px * pr.dy_px;
        ++inliers;
      }
    }
    rms = inliers ? std::sqrt(sum / (2.0 * inliers)) : 0;
  };
  int outer_out = 0, inner_out = 0;
  double outer_rms = 0, inner_rms = 0;
  band(outer_begin, n, outer_out, outer_rms);
  band(0, inner_end, inner_out, inner_rms);
  const std::size_t outer = n - outer_begin, inner = inner_end;
  const double f_outer = outer ? double(outer_out) / double(outer) : 0, f_inner = inner ? double(inner_out) / double(inner) : 0;
  if (outer >= 50 && f_outer >= options.max_edge_outlier_fraction && f_outer >= 5 * f_inner)
    result.problems.push_back(
        std::to_string(outer_out) + " of the outermost " + std::to_string(outer) + " points (" + fmt(100 * f_outer) +
        " %) were rejected as outliers against " + fmt(100 * f_inner) + " % of the inner half: " +
        detail::lensmodel_name(p.lensmodel) +
        " cannot fit the edge of this lens (the misfit is hidden in the outliers); use a richer model, "
        "e.g. LENSMODEL_SPLINED_STEREOGRAPHIC for a fisheye");
}

// Notes on the views' geometry (all frontal, all at one distance) and on views much worse than
// the rest.
void diagnose_views(const MrcalProblem& p, CalibrationResult& result) {
  double tilt_max = 0, rmin = std::numeric_limits<double>::infinity(), rmax = 0;
  for (const auto& vr : result.views) {
    if (!vr.used) continue;
    tilt_max = std::max(tilt_max, vr.tilt_deg);
    rmin = std::min(rmin, vr.range_m);
    rmax = std::max(rmax, vr.range_m);
  }
  if (tilt_max < 15)
    result.notes.push_back("all views are nearly frontal (largest tilt " + fmt(tilt_max) +
                           " deg): focal length and distance are confounded; tilt the board "
                           "30-45 deg in some views");
  if (rmax < 1.2 * rmin)
    result.notes.push_back("every view is at about the same distance (" + fmt(rmin) + " to " +
                           fmt(rmax) + " m): capture some views nearer and farther");
  result.notes.push_back("board distances " + fmt(rmin) + " to " + fmt(rmax) +
                         " m follow from the given spacing " + fmt(p.spacing_m) +
                         " m (one camera cannot check the spacing: if the board was not that far, "
                         "the spacing is wrong)");
  // Views much worse than the rest.
  std::vector<double> rms;
  for (const auto& vr : result.views)
    if (vr.used && std::isfinite(vr.rms_px)) rms.push_back(vr.rms_px);
  if (rms.empty()) return;
  std::nth_element(rms.begin(), rms.begin() + static_cast<long>(rms.size() / 2), rms.end());
  const double med = rms[rms.size() / 2];
  for (std::size_t v = 0; v < result.views.size(); ++v) {
    const auto& vr = result.views[v];
    if (vr.used && (vr.rms_px > 3 * med && vr.rms_px > 0.5))
      result.notes.push_back("view " + std::to_string(v) + " ('" + vr.image + "') is an outlier: RMS " +
                             fmt(vr.rms_px) + " px against a median of " + fmt(med) + " px");
    if (vr.used && vr.npoints > 0 && vr.noutliers * 2 > vr.npoints)
      result.notes.push_back("view " + std::to_string(v) + " ('" + vr.image + "'): " +
                             std::to_string(vr.noutliers) + " of " + std::to_string(vr.npoints) +
                             " points rejected");
  }
}

// Quality gate and diagnoses: problems (not finite, RMS, outliers, edge misfit) and notes.
void diagnose(const CalibrateOptions& options, const MrcalProblem& p, bool finite,
              CalibrationResult& result) {
  if (!finite) result.problems.push_back("the solve produced non-finite values (diverged)");
  if (!(result.rms_px <= options.max_rms_px))
    result.problems.push_back("RMS reprojection error " + fmt(result.rms_px) + " px exceeds " +
                              fmt(options.max_rms_px) +
                              " px: the solve did not converge to a fit of this lens model (wrong "
                              "board size/spacing, a lens model that cannot fit, or bad corners)");
  const double outlier_fraction =
      result.nobservations ? static_cast<double>(result.noutliers) / result.nobservations : 1.0;
  if (outlier_fraction > options.max_outlier_fraction)
    result.problems.push_back(fmt(100 * outlier_fraction) + " % of the points were rejected as "
                              "outliers (more than " + fmt(100 * options.max_outlier_fraction) + " %)");
  diagnose_edge_outliers(options, p, result);
  diagnose_views(p, result);
}

}  // namespace

CalibrationResult calibrate(const std::vector<ViewCorners>& input, const CalibrateOptions& options_in,
                            const CalibrateProgress& progress) {
  const auto t_start = Clock::now();
  options_in.validate();
  CalibrationResult result;
  result.options = options_in;
  CalibrateOptions& options = result.options;
  if (options.object_height_n == 0) options.object_height_n = options.object_width_n;
  const mrcal_lensmodel_t final_model = detail::parse_lensmodel(options.lensmodel);
  seed_focal(options, final_model);
  const SeedCamera seed{options.focal_px, (options.imager_width_px - 1) / 2.0,
                        (options.imager_height_px - 1) / 2.0};

  check_input(input, options, result);
  report(progress, "seed", 0.0);
  const std::vector<SeedPose> seeds = seed_views(input, options, seed, result);
  std::vector<int> frame_view;
  MrcalProblem p = build_problem(input, options, seed, seeds, result, frame_view);
  solve(p, options, final_model, progress, result);

  report(progress, "results", 0.9);
  const bool finite = collect_results(input, p, frame_view, result);
  diagnose(options, p, finite, result);

  result.model = CameraModel::from_parameters(detail::lensmodel_name(p.lensmodel), p.intrinsics,
                                              options.imager_width_px, options.imager_height_px);
  // The solve as mrcal's tools need it (uncertainty, residuals, diffs, re-solves), at the state and
  // with the outliers the final solve left.
  std::vector<std::string> imagepaths;
  for (int v : frame_view) imagepaths.push_back(input[static_cast<std::size_t>(v)].image);
  result.model->set_optimization_inputs(detail::encode_optimization_inputs(p, imagepaths, options.outlier_rejection));
  result.ok = result.problems.empty();

  if (options.compute_uncertainty && finite) {
    report(progress, "uncertainty", 0.95);
    const double sigma = options.observed_pixel_uncertainty_px > 0
                             ? options.observed_pixel_uncertainty_px
                             : result.rms_px;  // per coordinate
    result.uncertainty = detail::projection_uncertainty(p, *result.model, options.uncertainty_grid_nx,
                                                        options.uncertainty_range_m, sigma,
                                                        options.uncertainty_query_px);
  } else {
    result.uncertainty.failure = finite ? "not requested" : "solve not finite";
  }
  report(progress, "done", 1.0);
  result.wall_s = seconds_since(t_start);
  return result;
}

}  // namespace skyshade::calib
