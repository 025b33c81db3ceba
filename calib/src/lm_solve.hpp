#pragma once
// Private: skyshade's own Levenberg-Marquardt over mrcal's cost (mrcal_optimizer_callback: the
// same measurements, Jacobian, state packing and regularization as mrcal_optimize), for the solves
// where mrcal 2.2's solver is slow: libdogleg factorises J^T J simplicially (its CHOLMOD
// supernodal path is switched off) and iterates to a fixed update threshold, ~250 iterations of
// ~0.4 s on the figueroa splined problem, most improving the cost by < 1e-6 of itself. Here the
// board poses are eliminated (Schur complement) and the rest is one dense Cholesky, and the solve
// stops when a step moves the solution by a small fraction of its own uncertainty
// (docs/CALIBRATION.md).
#include <string>

#include "calibrate_problem.hpp"

namespace skyshade::calib::detail {

struct LmOptions {
  int max_iterations = 100;  // per outlier pass
  // Converged when an accepted step lowers the cost by less than this times sigma^2 (the noise
  // variance per measurement, cost / (Nmeasurements - Nstate)): the step moved the state by
  // sqrt(2 * this) standard deviations of its own covariance, and the steps left shrink.
  double min_decrease_sigma2 = 1e-3;
  // The same for a pass that outlier rejection may redo (it only has to rank the residuals).
  double coarse_decrease_sigma2 = 0.05;
  bool outlier_rejection = true;  // mrcal's rule: re-solve when a point is > 5 sigma, drop > 4
  int max_outlier_passes = 50;
  bool verbose = false;           // one line per iteration on stderr
};

struct LmStats {
  bool ok = false;
  std::string failure;            // why not ok (a factorisation that failed, a callback error)
  // false: a pass ran out of max_iterations, or rejection out of max_outlier_passes, before the
  // tolerance was met (the state is the last accepted one).
  bool converged = false;
  int iterations = 0;             // accepted and rejected steps, all passes
  int passes = 0;                 // solves (1 + re-solves after outlier rejection)
  int noutliers = 0;              // points with weight < 0 in the pool at the end
  double rms_px = 0;              // as mrcal_optimize's rms_reproj_error__pixels
};

// Solves p in place (intrinsics, frames, warp as p.selections says); marks outliers in p.pool
// (weight -1) like mrcal. Never throws for a numerical failure: ok = false with the reason, p
// holding the best state reached.
LmStats solve_lm(MrcalProblem& p, const LmOptions& options);

}  // namespace skyshade::calib::detail
