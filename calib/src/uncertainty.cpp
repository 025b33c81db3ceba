#include "uncertainty.hpp"

#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>

#include <Eigen/Dense>
#include <Eigen/Sparse>

extern "C" {
#include <suitesparse/cholmod.h>
}

#include "calibrate_problem.hpp"

namespace skyshade::calib::detail {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

Eigen::Matrix3d R_from_r(const Eigen::Vector3d& r) {
  const double angle = r.norm();
  if (angle < 1e-14) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, r / angle).toRotationMatrix();
}

// The projection's Jacobian A^T (nstate x 2 per grid point, in the packed state's units) at the
// grid points' rays v, placed range_m from the camera (0: at infinity). valid: the grid points
// it has (status ok and projectable).
struct ProjectionJacobian {
  Eigen::MatrixXd At;
  std::vector<int> valid;
};

ProjectionJacobian projection_jacobian(const MrcalProblem& p, const std::vector<Eigen::Vector2d>& q,
                                       const std::vector<Eigen::Vector3d>& v, const std::vector<PointStatus>& status,
                                       double range_m, const std::vector<double>& scale) {
  const int nobs = static_cast<int>(p.observations.size());
  const int nstate = p.nstate();
  const int nintr = static_cast<int>(p.intrinsics.size());
  const int i_intr = mrcal_state_index_intrinsics(0, 1, 0, p.nframes(), 0, 0, nobs, p.selections, &p.lensmodel);
  const bool opt_core = p.selections.do_optimize_intrinsics_core;
  const bool opt_dist = p.selections.do_optimize_intrinsics_distortions;
  const int i_frame0 = mrcal_state_index_frames(0, 1, 0, p.nframes(), 0, 0, nobs, p.selections, &p.lensmodel);
  std::vector<Eigen::Matrix3d> R(static_cast<std::size_t>(p.nframes()));
  std::vector<Eigen::Vector3d> t(static_cast<std::size_t>(p.nframes()));
  for (int f = 0; f < p.nframes(); ++f) {
    R[f] = R_from_r(Eigen::Vector3d(p.frames[f].r.xyz));
    t[f] = Eigen::Vector3d(p.frames[f].t.xyz);
  }
  const bool at_infinity = !(range_m > 0);
  const double nf = p.nframes();
  ProjectionJacobian out;
  std::vector<int>& valid = out.valid;
  Eigen::MatrixXd& At = out.At;
  At.resize(nstate, 2 * static_cast<Eigen::Index>(q.size()));
  At.setZero();
  std::vector<double> dq_dintr(static_cast<std::size_t>(2 * nintr));
  for (std::size_t k = 0; k < q.size(); ++k) {
    if (status[k] != PointStatus::kOk) continue;
    const Eigen::Vector3d pc = at_infinity ? v[k] : Eigen::Vector3d(v[k] * range_m);
    // The point is fixed relative to the boards: p_frame_f = T_frame_f_cam p_cam; the perturbed
    // camera sees the mean over the frames of T_cam_frame_f' p_frame_f.
    mrcal_point3_t pm{};
    for (int c = 0; c < 3; ++c) pm.xyz[c] = pc[c];
    mrcal_point2_t qq{};
    mrcal_point3_t dq_dp[2];
    if (!mrcal_project(&qq, dq_dp, dq_dintr.data(), &pm, 1, &p.lensmodel, p.intrinsics.data())) continue;
    Eigen::Matrix<double, 2, 3> Dp;
    for (int r = 0; r < 2; ++r) Dp.row(r) << dq_dp[r].x, dq_dp[r].y, dq_dp[r].z;
    const Eigen::Index col = 2 * static_cast<Eigen::Index>(k);
    if (i_intr >= 0) {
      int s = i_intr;
      for (int a = 0; a < nintr; ++a) {
        const bool core = a < 4;
        if ((core && !opt_core) || (!core && !opt_dist)) continue;
        for (int r = 0; r < 2; ++r) At(s, col + r) = dq_dintr[static_cast<std::size_t>(r * nintr + a)] * scale[s];
        ++s;
      }
    }
    if (i_frame0 >= 0) {
      for (int f = 0; f < p.nframes(); ++f) {
        // d(R_f p_f + t_f)/d r_f with p_f = R_f^T (p - t_f): -[R_f p_f]x dR; for a Rodrigues
        // vector perturbation near the solution use mrcal's own Jacobian.
        const Eigen::Vector3d pf = at_infinity ? Eigen::Vector3d(R[f].transpose() * pc)
                                               : Eigen::Vector3d(R[f].transpose() * (pc - t[f]));
        double rt[6];
        for (int c = 0; c < 3; ++c) {
          rt[c] = p.frames[f].r.xyz[c];
          rt[3 + c] = p.frames[f].t.xyz[c];
        }
        mrcal_point3_t xin{}, xout{};
        for (int c = 0; c < 3; ++c) xin.xyz[c] = pf[c];
        double J_rt[18];
        mrcal_transform_point_rt(xout.xyz, J_rt, nullptr, rt, xin.xyz);
        Eigen::Map<const Eigen::Matrix<double, 3, 6, Eigen::RowMajor>> Jrt(J_rt);
        Eigen::Matrix<double, 2, 6> D = Dp * Jrt / nf;
        if (at_infinity) D.rightCols<3>().setZero();
        const int s = i_frame0 + 6 * f;
        for (int c = 0; c < 6; ++c)
          for (int r = 0; r < 2; ++r) At(s + c, col + r) = D(r, c) * scale[static_cast<std::size_t>(s + c)];
      }
    }
    valid.push_back(static_cast<int>(k));
  }
  return out;
}

}  // namespace

UncertaintyMap projection_uncertainty(const MrcalProblem& p, const CameraModel& model, int grid_nx,
                                      double range_m, double sigma_px,
                                      const std::vector<std::array<double, 2>>& query_px) {
  const auto t0 = std::chrono::steady_clock::now();
  UncertaintyMap map;
  map.range_m = range_m;
  map.observed_pixel_uncertainty_px = sigma_px;
  const int W = p.imagersize[0], H = p.imagersize[1];
  map.nx = grid_nx;
  map.ny = std::max(2, static_cast<int>(std::lround(grid_nx * static_cast<double>(H) / W)));
  for (int i = 0; i < map.nx; ++i) map.u_px.push_back(-0.5 + (i + 0.5) * W / map.nx);
  for (int j = 0; j < map.ny; ++j) map.v_px.push_back(-0.5 + (j + 0.5) * H / map.ny);
  map.sigma_px.assign(static_cast<std::size_t>(map.nx) * map.ny, kNaN);
  map.query_sigma_px.assign(query_px.size(), kNaN);
  auto finish = [&](const std::string& failure) {
    map.failure = failure;
    map.ok = failure.empty();
    map.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return map;
  };

  const int nstate = p.nstate();
  const int nmeas = p.nmeasurements();
  const int nmeas_boards = p.nmeasurements_boards();
  CholmodCommon common;
  const CholmodJt Jt_holder(p, common);
  if (!Jt_holder.m())
    return finish("could not allocate the Jacobian (" + std::to_string(p.jacobian_nonzeros()) + " nonzeros)");
  std::vector<double> b, x;
  if (!p.evaluate(b, x, Jt_holder.m()))
    return finish("mrcal_optimizer_callback failed");

  // J^T as CHOLMOD gives it: nstate x nmeas, compressed columns (one column per measurement).
  const auto* colp = static_cast<const int*>(Jt_holder.m()->p);
  const auto* rowi = static_cast<const int*>(Jt_holder.m()->i);
  const auto* val = static_cast<const double*>(Jt_holder.m()->x);
  const Eigen::Map<const Eigen::SparseMatrix<double, Eigen::ColMajor, int>> Jt(
      nstate, nmeas, colp[nmeas], colp, rowi, val);
  const Eigen::SparseMatrix<double> JtJ = (Jt * Jt.transpose()).pruned();
  const Eigen::SparseMatrix<double> Jt_obs = Jt.leftCols(nmeas_boards);
  const Eigen::SparseMatrix<double> JobsTJobs = (Jt_obs * Jt_obs.transpose()).pruned();
  // Dense: a splined model's intrinsics block fills in completely, and Eigen's blocked dense
  // Cholesky beats a simplicial sparse one on it (the whole uncertainty: 2.0 -> 1.6 s on figueroa).
  const Eigen::LLT<Eigen::MatrixXd> llt{Eigen::MatrixXd(JtJ)};
  if (llt.info() != Eigen::Success)
    return finish("the factorisation of J^T J failed: it is not positive definite (some parameters are "
                  "unobservable: too little data for this lens model)");

  // Packed state = unpacked / scale; the scale of each state variable:
  std::vector<double> scale(static_cast<std::size_t>(nstate), 1.0);
  mrcal_unpack_solver_state_vector(scale.data(), 1, 0, p.nframes(), 0, 0, p.selections, &p.lensmodel);

  // Grid pixels -> camera-frame rays through the solved model.
  std::vector<Eigen::Vector2d> q;
  for (int j = 0; j < map.ny; ++j)
    for (int i = 0; i < map.nx; ++i) q.emplace_back(map.u_px[i], map.v_px[j]);
  const std::size_t ngrid = q.size();
  for (const auto& p_px : query_px) q.emplace_back(p_px[0], p_px[1]);
  std::vector<PointStatus> status;
  const std::vector<Eigen::Vector3d> v = model.unproject(q, &status);

  const ProjectionJacobian pj = projection_jacobian(p, q, v, status, range_m, scale);
  const Eigen::MatrixXd& At = pj.At;
  const std::vector<int>& valid = pj.valid;
  // Var(q) = s^2 A (JtJ)^-1 (Jobs^T Jobs) (JtJ)^-1 A^T.
  const Eigen::MatrixXd Y = llt.solve(At);
  if (llt.info() != Eigen::Success || !Y.allFinite())
    return finish("solving with the factorisation of J^T J failed");
  const Eigen::MatrixXd Z = JobsTJobs * Y;
  const double s2 = sigma_px * sigma_px;
  double worst = 0;
  for (int k : valid) {
    const Eigen::Index col = 2 * static_cast<Eigen::Index>(k);
    const Eigen::Matrix2d V = s2 * Y.middleCols(col, 2).transpose() * Z.middleCols(col, 2);
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(0.5 * (V + V.transpose()));
    const double lmax = es.eigenvalues().maxCoeff();
    const double sd = std::sqrt(std::max(0.0, lmax));
    const std::size_t u = static_cast<std::size_t>(k);
    if (u >= ngrid) {
      map.query_sigma_px[u - ngrid] = sd;
      continue;
    }
    map.sigma_px[u] = sd;
    worst = std::max(worst, sd);
  }
  map.worst_px = worst;
  const int ci = map.nx / 2, cj = map.ny / 2;
  map.centre_px = map.sigma_px[static_cast<std::size_t>(cj * map.nx + ci)];
  double sum = 0;
  int n = 0;
  for (int k : {0, map.nx - 1, (map.ny - 1) * map.nx, map.ny * map.nx - 1}) {
    const double s = map.sigma_px[static_cast<std::size_t>(k)];
    if (std::isfinite(s)) {
      sum += s;
      ++n;
    }
  }
  map.corners_px = n ? sum / n : kNaN;
  if (valid.empty() || static_cast<std::size_t>(valid.front()) >= ngrid)
    return finish("no grid pixel could be unprojected through the model");
  return finish("");
}

}  // namespace skyshade::calib::detail
