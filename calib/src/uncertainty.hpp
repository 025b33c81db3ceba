#pragma once
// Projection uncertainty of a solved calibration, following mrcal's published method
// (docs/CALIBRATION.md): the covariance of the optimised state from the solver's Jacobian,
//   Var(b) = s^2 (J^T J)^-1 (J_obs^T J_obs) (J^T J)^-1   (s = observed-pixel noise),
// propagated to the projection of a fixed point seen at a grid of pixels, through the intrinsics
// and through the mean of the board poses (the camera frame is only known relative to the boards).
// The factorisation is a sparse Cholesky (Eigen's SimplicialLDLT) of J^T J.
#include "skyshade/calib/calibrate.hpp"

namespace skyshade::calib {

namespace detail {
struct MrcalProblem;
// Fills the map for a solved problem; never throws for numerical failure (map.ok = false and
// map.failure says why). The model is the solved one (for unprojecting the grid).
UncertaintyMap projection_uncertainty(const MrcalProblem& problem, const CameraModel& model,
                                      int grid_nx, double range_m,
                                      double observed_pixel_uncertainty_px,
                                      const std::vector<std::array<double, 2>>& query_px = {});
}  // namespace detail

}  // namespace skyshade::calib
