#include "lm_solve.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Dense>

namespace skyshade::calib::detail {
namespace {

constexpr double kInitialLambda = 1e-4;  // Marquardt damping at the start of a pass (Jacobi-scaled)

// One evaluation of mrcal's cost at a state: packed state, measurements, J^T (nstate x nmeas).
struct Point {
  std::vector<double> b, x;
  std::unique_ptr<CholmodJt> Jt;
  double cost = std::numeric_limits<double>::infinity();
};

bool evaluate(const MrcalProblem& p, Point& e) {
  if (!p.evaluate(e.b, e.x, e.Jt->m())) return false;
  double cost = 0;
  for (double v : e.x) cost += v * v;
  e.cost = cost;
  return std::isfinite(cost);
}

// Writes a packed state into the problem's arrays (the inverse of what the callback packs).
void set_state(MrcalProblem& p, std::vector<double> b) {
  const int nobs = static_cast<int>(p.observations.size()), nf = p.nframes();
  const mrcal_problem_selections_t& s = p.selections;
  mrcal_unpack_solver_state_vector(b.data(), 1, 0, nf, 0, 0, s, &p.lensmodel);
  const int i_intr = mrcal_state_index_intrinsics(0, 1, 0, nf, 0, 0, nobs, s, &p.lensmodel);
  if (i_intr >= 0) {
    std::size_t k = static_cast<std::size_t>(i_intr);
    for (std::size_t a = 0; a < p.intrinsics.size(); ++a) {
      const bool core = a < 4;
      if ((core && s.do_optimize_intrinsics_core) || (!core && s.do_optimize_intrinsics_distortions))
        p.intrinsics[a] = b[k++];
    }
  }
  const int i_frame = mrcal_state_index_frames(0, 1, 0, nf, 0, 0, nobs, s, &p.lensmodel);
  if (i_frame >= 0)
    for (int f = 0; f < nf; ++f)
      for (int c = 0; c < 3; ++c) {
        p.frames[f].r.xyz[c] = b[static_cast<std::size_t>(i_frame + 6 * f + c)];
        p.frames[f].t.xyz[c] = b[static_cast<std::size_t>(i_frame + 6 * f + 3 + c)];
      }
  const int i_warp = mrcal_state_index_calobject_warp(1, 0, nf, 0, 0, nobs, s, &p.lensmodel);
  if (i_warp >= 0) {
    p.warp.x2 = b[static_cast<std::size_t>(i_warp)];
    p.warp.y2 = b[static_cast<std::size_t>(i_warp + 1)];
  }
}

int count_outliers(const MrcalProblem& p) {
  return static_cast<int>(std::count_if(p.pool.begin(), p.pool.end(),
                                        [](const mrcal_point3_t& o) { return o.z < 0; }));
}

// mrcal's rule on the weighted residuals of the inliers: if any coordinate is beyond 5 sigma, mark
// every point with a coordinate beyond 4 sigma (sigma^2 = their mean square per coordinate) and
// solve again. Returns how many points it marked (0: the set is final).
int mark_outliers(MrcalProblem& p, const std::vector<double>& x) {
  constexpr double k_resolve = 5.0, k_drop = 4.0;
  double sum = 0;
  std::size_t n = 0;
  for (std::size_t k = 0; k < p.pool.size(); ++k) {
    if (p.pool[k].z < 0) continue;
    sum += x[2 * k] * x[2 * k] + x[2 * k + 1] * x[2 * k + 1];
    ++n;
  }
  if (n == 0) return 0;
  const double var = sum / (2.0 * static_cast<double>(n));
  auto beyond = [&](std::size_t k, double kk) {
    const double t = kk * kk * var;
    return x[2 * k] * x[2 * k] > t || x[2 * k + 1] * x[2 * k + 1] > t;
  };
  bool any = false;
  for (std::size_t k = 0; k < p.pool.size() && !any; ++k)
    if (p.pool[k].z >= 0 && beyond(k, k_resolve)) any = true;
  if (!any) return 0;
  int marked = 0;
  for (std::size_t k = 0; k < p.pool.size(); ++k)
    if (p.pool[k].z >= 0 && beyond(k, k_drop)) {
      p.pool[k].z = -1.0;
      ++marked;
    }
  return marked;
}

// The normal equations J^T J d = -J^T x with the board poses eliminated (Schur complement): a
// board's points depend on its own pose (6 states) and on the global states (intrinsics, warp)
// only, so J^T J is a dense global block U, 6x6 pose blocks V_f and couplings W_f that touch only
// the knots the board's points fall on. The solve is one dense Cholesky of
// U - sum_f W_f V_f^-1 W_f^T over the global states. The damping is Marquardt's (lambda times the
// diagonal of J^T J: scale-free, and a knot only the regularization pins is damped in proportion
// to its own curvature).
class NormalEquations {
 public:
  NormalEquations(int nstate, int i_frame0, int nframes)
      : n_(nstate), i_f0_(i_frame0 >= 0 ? i_frame0 : 0), nf_(i_frame0 >= 0 ? nframes : 0) {
    global_of_.assign(static_cast<std::size_t>(n_), -1);
    for (int i = 0; i < n_; ++i)
      if (frame_of(i) < 0) {
        global_of_[static_cast<std::size_t>(i)] = ng_;
        global_state_.push_back(i);
        ++ng_;
      }
    U_.resize(ng_, ng_);
    V_.resize(static_cast<std::size_t>(nf_));
    Vinv_.resize(static_cast<std::size_t>(nf_));
    W_.resize(static_cast<std::size_t>(nf_));
    support_.resize(static_cast<std::size_t>(nf_));
  }

  // J^T J's blocks, J^T x and diag(J^T J) at one evaluation.
  void accumulate(const cholmod_sparse* Jt, const std::vector<double>& x) {
    const auto* cp = static_cast<const int*>(Jt->p);
    const auto* ri = static_cast<const int*>(Jt->i);
    const auto* v = static_cast<const double*>(Jt->x);
    const int nmeas = static_cast<int>(Jt->ncol);
    g_.assign(static_cast<std::size_t>(n_), 0.0);
    diag_.assign(static_cast<std::size_t>(n_), 0.0);
    U_.setZero();
    for (auto& s : support_) s.clear();
    // The global states each board touches (the W_f's rows). A board's measurements are
    // contiguous, so marking a state with the last board that listed it keeps the lists short;
    // sort + unique below makes them exact either way.
    mark_.assign(static_cast<std::size_t>(ng_), -1);
    for (int j = 0; j < nmeas; ++j) {
      const int f = column_frame(cp, ri, j);
      if (f < 0) continue;
      for (int k = cp[j]; k < cp[j + 1]; ++k) {
        const int gi = global_of_[static_cast<std::size_t>(ri[k])];
        if (gi < 0 || mark_[static_cast<std::size_t>(gi)] == f) continue;
        mark_[static_cast<std::size_t>(gi)] = f;
        support_[static_cast<std::size_t>(f)].push_back(gi);
      }
    }
    for (int f = 0; f < nf_; ++f) {
      auto& s = support_[static_cast<std::size_t>(f)];
      std::sort(s.begin(), s.end());
      s.erase(std::unique(s.begin(), s.end()), s.end());
      W_[static_cast<std::size_t>(f)].setZero(static_cast<Eigen::Index>(s.size()), 6);
      V_[static_cast<std::size_t>(f)].setZero();
    }
    std::vector<int> gk;      // a column's global entries: index into G, value
    std::vector<double> gv;
    int fk[6];
    double fv[6];
    for (int j = 0; j < nmeas; ++j) {
      gk.clear();
      gv.clear();
      int nfk = 0, f = -1;
      const double xj = x[static_cast<std::size_t>(j)];
      for (int k = cp[j]; k < cp[j + 1]; ++k) {
        const int i = ri[k];
        const double val = v[k];
        if (val == 0) continue;
        g_[static_cast<std::size_t>(i)] += val * xj;
        diag_[static_cast<std::size_t>(i)] += val * val;
        const int gi = global_of_[static_cast<std::size_t>(i)];
        if (gi >= 0) {
          gk.push_back(gi);
          gv.push_back(val);
        } else if (nfk < 6) {
          f = frame_of(i);
          fk[nfk] = i - i_f0_ - 6 * f;
          fv[nfk++] = val;
        }
      }
      // U's lower triangle (rows >= columns; a column's entries are sorted by state).
      for (std::size_t a = 0; a < gk.size(); ++a) {
        double* col = U_.col(gk[a]).data();
        const double va = gv[a];
        for (std::size_t b = a; b < gk.size(); ++b) col[gk[b]] += va * gv[b];
      }
      if (f < 0) continue;
      auto& V = V_[static_cast<std::size_t>(f)];
      for (int a = 0; a < nfk; ++a)
        for (int b = 0; b < nfk; ++b) V(fk[a], fk[b]) += fv[a] * fv[b];
      auto& W = W_[static_cast<std::size_t>(f)];
      const auto& sup = support_[static_cast<std::size_t>(f)];
      for (std::size_t a = 0; a < gk.size(); ++a) {
        const auto local = static_cast<Eigen::Index>(std::lower_bound(sup.begin(), sup.end(), gk[a]) - sup.begin());
        for (int b = 0; b < nfk; ++b) W(local, fk[b]) += gv[a] * fv[b];
      }
    }
  }

  const std::vector<double>& gradient() const { return g_; }
  // The damping's weight per state: diag(J^T J), or 1 where a state has no curvature at all.
  double damping_weight(int i) const {
    const double d = diag_[static_cast<std::size_t>(i)];
    return d > 0 ? d : 1.0;
  }

  // (J^T J + lambda D) delta = -J^T x. False when the damped system is not positive definite.
  bool solve(double lambda, std::vector<double>& delta) {
    Eigen::MatrixXd S = U_;
    Eigen::VectorXd rhs(ng_);
    for (int a = 0; a < ng_; ++a) {
      const int i = global_state_[static_cast<std::size_t>(a)];
      S(a, a) += lambda * damping_weight(i);
      rhs[a] = -g_[static_cast<std::size_t>(i)];
    }
    for (int f = 0; f < nf_; ++f) {
      Eigen::Matrix<double, 6, 6> V = V_[static_cast<std::size_t>(f)];
      Eigen::Matrix<double, 6, 1> gf;
      for (int c = 0; c < 6; ++c) {
        V(c, c) += lambda * damping_weight(i_f0_ + 6 * f + c);
        gf[c] = g_[static_cast<std::size_t>(i_f0_ + 6 * f + c)];
      }
      const Eigen::LLT<Eigen::Matrix<double, 6, 6>> llt(V);
      if (llt.info() != Eigen::Success) return false;
      Vinv_[static_cast<std::size_t>(f)] = llt.solve(Eigen::Matrix<double, 6, 6>::Identity());
      const auto& W = W_[static_cast<std::size_t>(f)];
      const auto& sup = support_[static_cast<std::size_t>(f)];
      const Eigen::MatrixXd M = W * Vinv_[static_cast<std::size_t>(f)];  // k x 6
      const Eigen::MatrixXd T = M * W.transpose();                       // k x k
      const Eigen::VectorXd r = M * gf;
      for (std::size_t c = 0; c < sup.size(); ++c) {
        rhs[sup[c]] += r[static_cast<Eigen::Index>(c)];
        for (std::size_t q = c; q < sup.size(); ++q)
          S(sup[q], sup[c]) -= T(static_cast<Eigen::Index>(q), static_cast<Eigen::Index>(c));
      }
    }
    Eigen::LLT<Eigen::Ref<Eigen::MatrixXd>, Eigen::Lower> llt(S);
    if (llt.info() != Eigen::Success) return false;
    const Eigen::VectorXd dg = llt.solve(rhs);
    if (!dg.allFinite()) return false;
    delta.assign(static_cast<std::size_t>(n_), 0.0);
    for (int a = 0; a < ng_; ++a) delta[static_cast<std::size_t>(global_state_[static_cast<std::size_t>(a)])] = dg[a];
    for (int f = 0; f < nf_; ++f) {
      const auto& sup = support_[static_cast<std::size_t>(f)];
      const auto& W = W_[static_cast<std::size_t>(f)];
      Eigen::Matrix<double, 6, 1> rf;
      for (int c = 0; c < 6; ++c) rf[c] = -g_[static_cast<std::size_t>(i_f0_ + 6 * f + c)];
      for (std::size_t a = 0; a < sup.size(); ++a) rf -= W.row(static_cast<Eigen::Index>(a)).transpose() * dg[sup[a]];
      const Eigen::Matrix<double, 6, 1> df = Vinv_[static_cast<std::size_t>(f)] * rf;
      for (int c = 0; c < 6; ++c) delta[static_cast<std::size_t>(i_f0_ + 6 * f + c)] = df[c];
    }
    return true;
  }

 private:
  int frame_of(int i) const { return i >= i_f0_ && i < i_f0_ + 6 * nf_ ? (i - i_f0_) / 6 : -1; }
  int column_frame(const int* cp, const int* ri, int j) const {
    for (int k = cp[j]; k < cp[j + 1]; ++k)
      if (const int f = frame_of(ri[k]); f >= 0) return f;
    return -1;
  }

  int n_ = 0, ng_ = 0, i_f0_ = 0, nf_ = 0;
  std::vector<int> global_of_, global_state_, mark_;
  Eigen::MatrixXd U_;
  std::vector<Eigen::Matrix<double, 6, 6>> V_, Vinv_;
  std::vector<Eigen::MatrixXd> W_;
  std::vector<std::vector<int>> support_;
  std::vector<double> g_, diag_;
};

}  // namespace

LmStats solve_lm(MrcalProblem& p, const LmOptions& options) {
  LmStats st;
  CholmodCommon common;
  const int nstate = p.nstate(), nmeas = p.nmeasurements();
  auto make_point = [&] {
    Point e;
    e.Jt = std::make_unique<CholmodJt>(p, common);
    return e;
  };
  Point cur = make_point(), trial = make_point();
  if (!cur.Jt->m() || !trial.Jt->m()) {
    st.failure = "could not allocate the Jacobian (" + std::to_string(p.jacobian_nonzeros()) + " nonzeros)";
    return st;
  }
  const int nobs = static_cast<int>(p.observations.size());
  NormalEquations normal(nstate, mrcal_state_index_frames(0, 1, 0, p.nframes(), 0, 0, nobs, p.selections, &p.lensmodel),
                         p.nframes());
  MrcalProblem next = p;
  std::vector<double> delta;

  bool stopped = false;  // a pass ended by a tolerance (not by the iteration cap)
  for (st.passes = 1; st.passes <= options.max_outlier_passes; ++st.passes) {
    next.pool = p.pool;  // the outliers marked by the last pass
    if (!evaluate(p, cur)) {
      st.failure = "mrcal_optimizer_callback failed or gave a non-finite cost at the start of a pass";
      return st;
    }
    const int ninliers = static_cast<int>(p.pool.size()) - count_outliers(p);
    const double dof = std::max(1, 2 * ninliers - nstate);
    double lambda = kInitialLambda, nu = 2;
    bool accumulated = false;
    int pass_iterations = 0;
    // A pass that outlier rejection will redo needs only residuals good enough to judge 4-5 sigma:
    // it runs to the coarse tolerance, and on to the fine one only when no point is rejected there.
    bool fine = !options.outlier_rejection;
    bool rejected = false, checked = false;
    stopped = false;
    while (pass_iterations < options.max_iterations) {
      ++pass_iterations;
      ++st.iterations;
      if (!accumulated) {
        normal.accumulate(cur.Jt->m(), cur.x);
        accumulated = true;
      }
      if (!normal.solve(lambda, delta)) {
        if (options.verbose)
          std::fprintf(stderr, "lm pass %d it %d: the damped normal equations are not positive definite at lambda %.3g\n",
                       st.passes, pass_iterations, lambda);
        lambda *= nu;
        nu *= 2;
        if (lambda > 1e16) {
          st.failure = "J^T J could not be factorised even with a large damping (the problem is singular)";
          break;
        }
        continue;
      }
      const std::vector<double>& g = normal.gradient();
      double g_dot_d = 0, damped = 0;
      std::vector<double> b_new = cur.b;
      for (int i = 0; i < nstate; ++i) {
        const std::size_t u = static_cast<std::size_t>(i);
        g_dot_d += g[u] * delta[u];
        damped += normal.damping_weight(i) * delta[u] * delta[u];
        b_new[u] += delta[u];
      }
      // Gauss-Newton's prediction for the damped step: cost - |x + J d|^2 = -g.d + lambda d'Dd.
      const double predicted = -g_dot_d + lambda * damped;
      next.intrinsics = p.intrinsics;
      next.frames = p.frames;
      next.warp = p.warp;
      set_state(next, b_new);
      const bool evaluated = evaluate(next, trial);
      const double decrease = cur.cost - trial.cost;
      if (options.verbose)
        std::fprintf(stderr, "lm pass %d it %d: cost %.10g -> %.10g (predicted -%.3g), lambda %.3g\n", st.passes,
                     pass_iterations, cur.cost, evaluated ? trial.cost : std::numeric_limits<double>::quiet_NaN(),
                     predicted, lambda);
      if (evaluated && decrease > 0 && predicted > 0) {
        const double rho = decrease / predicted;
        p.intrinsics = next.intrinsics;
        p.frames = next.frames;
        p.warp = next.warp;
        std::swap(cur, trial);
        accumulated = false;
        lambda *= std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3));
        lambda = std::max(lambda, 1e-12);
        nu = 2;
        const double sigma2 = cur.cost / dof;
        checked = false;
        if (decrease < (fine ? options.min_decrease_sigma2 : options.coarse_decrease_sigma2) * sigma2) {
          if (options.outlier_rejection) {
            checked = true;
            if (mark_outliers(p, cur.x) > 0) {
              rejected = stopped = true;
              break;
            }
          }
          if (fine) {
            stopped = true;
            break;
          }
          fine = true;
        }
      } else {
        lambda *= nu;
        nu *= 2;
        // No step the quadratic model trusts lowers the cost: at the minimum to round-off.
        if (predicted <= 1e-15 * cur.cost || lambda > 1e16) {
          stopped = true;
          break;
        }
      }
    }
    if (!st.failure.empty()) break;
    if (rejected) continue;
    if (!options.outlier_rejection || checked || mark_outliers(p, cur.x) == 0) break;
  }
  // Out of passes with outliers still being marked: the last set was never solved.
  const bool out_of_passes = st.passes > options.max_outlier_passes;
  st.passes = std::min(st.passes, options.max_outlier_passes);
  st.converged = stopped && !out_of_passes && st.failure.empty();
  st.noutliers = count_outliers(p);
  // mrcal's statistic: sqrt(|x|^2 / Nmeasurements), regularization and outliers (x = 0) counted.
  st.rms_px = std::sqrt(cur.cost / std::max(1, nmeas));
  st.ok = st.failure.empty();
  return st;
}

}  // namespace skyshade::calib::detail
