#pragma once
// Intrinsic calibration of one camera from views of one planar board: mrcal 2.2's C solver
// (mrcal_optimize) with the project's own seeding, staging and diagnosis. docs/CALIBRATION.md.
//
// The board is ONE regular width_n x height_n grid of pitch spacing_m (what mrcal's C API takes);
// point (col, row) sits at (col * spacing, row * spacing, warp) in the board frame, row-major.
// Board poses are rt_cam_board (mrcal's frames_toref with the camera at the reference).
#include <array>
#include <cstddef>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/corners_vnl.hpp"

namespace skyshade::calib {

// Who solves the final (full) stage; the lean stages before it always go through mrcal_optimize.
enum class CalibrateSolver {
  kSkyshade,  // own Levenberg-Marquardt over mrcal's cost (board poses eliminated, dense Cholesky)
  kMrcal,     // mrcal_optimize (libdogleg): the reference, ~20x slower on the figueroa splined solve
};

struct CalibrateOptions {
  // Final lens model, a full mrcal name, e.g.
  // "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170" or "LENSMODEL_OPENCV8".
  std::string lensmodel;
  int imager_width_px = 0;
  int imager_height_px = 0;
  int object_width_n = 0;     // grid points along a row
  int object_height_n = 0;    // 0 = same as width_n
  double object_spacing_m = 0;
  // Seed focal length (stereographic). 0 = from seed_fov_deg: f = W / (4 tan(FOV/4)).
  double focal_px = 0;
  // Horizontal field of view for the seed when focal_px == 0; 0 = the splined model's fov_x_deg,
  // else 180.
  double seed_fov_deg = 0;
  bool optimize_warp = true;       // solve the board's 2-parameter parabolic warp
  bool outlier_rejection = true;   // mrcal's (re-solve above 5 sigma, then drop above 4 sigma)
  bool regularization = true;      // mrcal's regularization (needed by splined models)
  int min_views = 6;               // fewer usable views: refused
  int min_points_per_view = 12;    // a view with fewer usable points is dropped (with a note)
  // Quality gate: the result is marked !ok (never silently accepted) when the final RMS exceeds
  // this or more than max_outlier_fraction of the points were rejected.
  double max_rms_px = 2.0;
  double max_outlier_fraction = 0.2;
  // ... or when at least this fraction of the outermost 10 % of the points was rejected, 5x the
  // rate of the inner half: a lens model that cannot fit the edge (the real figueroa set's good
  // splined solve: 6.1 %; STEREOGRAPHIC on a 200-degree lens: 25 %).
  double max_edge_outlier_fraction = 0.15;
  // Projection uncertainty over the image (docs/CALIBRATION.md): computed when true.
  bool compute_uncertainty = true;
  int uncertainty_grid_nx = 24;    // grid points across the image (ny from the aspect)
  double uncertainty_range_m = 0;  // range of the projected points; 0 = infinity
  // Noise of an observation with weight 1, px per coordinate; 0 = estimated from the residuals.
  double observed_pixel_uncertainty_px = 0;
  // Pixels where the uncertainty is wanted besides the grid (UncertaintyMap::query_sigma_px):
  // the cross-validation's diff grid.
  std::vector<std::array<double, 2>> uncertainty_query_px;
  CalibrateSolver solver = CalibrateSolver::kSkyshade;
  // The own solver's steps per outlier pass; a pass that needs more marks the result !ok (the
  // figueroa splined solve takes 50 over 4 passes).
  int max_solver_iterations = 100;
  bool verbose_solver = false;     // the solvers' traces on stderr
  void validate() const;           // throws InvalidArgument
  int height_n() const { return object_height_n > 0 ? object_height_n : object_width_n; }
};

// Progress: a stage name and a fraction in [0,1] (not a promise of remaining time).
using CalibrateProgress = std::function<void(const std::string& stage, double fraction)>;

struct ViewResult {
  std::string image;
  bool used = false;              // false: dropped before the solve (reason says why)
  std::string reason;             // why dropped, or empty
  int npoints = 0;                // points observed (weight >= 0 on input)
  int noutliers = 0;              // of those, rejected by the solve
  double rms_px = 0;              // over the inliers, per coordinate: sqrt(sum |r|^2 / (2 n))
  double worst_px = 0;
  std::array<double, 6> rt_cam_board{};  // solved pose
  double range_m = 0;             // distance to the board centre
  double tilt_deg = 0;            // angle between the board normal and the ray to its centre
};

// One observed board point.
struct PointResidual {
  int view = 0;                   // index into CalibrationResult::views
  int index = 0;                  // grid index (row-major)
  double x_px = 0, y_px = 0;      // observed
  double weight = 0;
  double dx_px = 0, dy_px = 0;    // projected - observed
  bool outlier = false;
};

struct StageResult {
  std::string name;
  std::string lensmodel;
  std::string solver = "mrcal";   // "mrcal" (mrcal_optimize) or "skyshade" (own LM)
  // mrcal_optimize's statistic: sqrt(|x|^2 / Nmeasurements), regularization and outliers counted
  // (so a little below CalibrationResult::rms_px).
  double rms_px = 0;
  int noutliers = 0;
  int iterations = -1;            // the own solver's steps (-1: mrcal's, not reported)
  int passes = -1;                // solves, 1 + re-solves after outlier rejection (-1: mrcal's)
  double wall_s = 0;
};

// Projection uncertainty: the worst-direction standard deviation (px) of projecting a fixed
// point at range_m (0 = infinity) seen at each grid pixel, from the intrinsics' and board poses'
// covariance (mrcal's method, see docs/CALIBRATION.md).
struct UncertaintyMap {
  bool ok = false;
  std::string failure;            // why not computed (e.g. the factorisation failed)
  int nx = 0, ny = 0;
  std::vector<double> u_px, v_px; // grid pixel coordinates (nx, ny entries)
  std::vector<double> sigma_px;   // ny * nx, row-major; NaN where the pixel cannot be unprojected
  double range_m = 0;
  double observed_pixel_uncertainty_px = 0;
  double centre_px = 0;           // at the image centre
  double worst_px = 0;            // largest over the grid
  double corners_px = 0;          // mean over the four image corners (NaN if none valid)
  // At CalibrateOptions::uncertainty_query_px, in order (NaN where it cannot be unprojected).
  std::vector<double> query_sigma_px;
  double wall_s = 0;
};

// `skyshade calibrate --cross-validate` (cross_validate.hpp): the views split into two halves,
// each solved alone, and the projection difference between the two models as mrcal's
// projection_diff computes it (at infinity: a rotation between the two camera frames fitted over
// the imager, weighted by both models' uncertainty, then |project_b(R unproject_a(q)) - q|).
struct CrossValidationHalf {
  int nviews_used = 0;
  double rms_px = 0;
  int noutliers = 0;
  bool ok = false;                   // passed the quality gate
  std::vector<std::string> problems;
  std::string model_path;            // where the CLI wrote it (empty: not written)
};

struct CrossValidation {
  bool ok = false;
  std::string failure;               // why no difference could be computed
  std::array<CrossValidationHalf, 2> halves;
  // The grid: nx x ny pixels from (0, 0) to (W-1, H-1), as mrcal's sample_imager.
  int nx = 0, ny = 0;
  std::vector<double> u_px, v_px;
  std::vector<double> diff_px;       // ny * nx, row-major; NaN where a model cannot (un)project
  std::vector<char> observed;        // ny * nx: an inlier corner of each half in the point's grid cell
  // sqrt(sigma_a^2 + sigma_b^2) of the two models' worst-direction uncertainties: the size of
  // difference noise alone would give (NaN where unknown).
  std::vector<double> expected_px;
  bool weighted_by_uncertainty = false;  // false: fitted within min(W,H)/6 of the centre, unweighted
  std::array<double, 3> r_ba{};      // fitted rotation, camera a -> camera b (Rodrigues)
  int nobserved = 0;                 // observed grid points with a difference
  double median_px = 0, p95_px = 0, max_px = 0;  // over those
  double expected_median_px = 0;     // median of expected_px over those
  double median_all_px = 0;          // over every grid point with a difference
  double wall_s = 0;
};

struct CalibrationResult {
  std::optional<CameraModel> model;  // always set when calibrate() returns
  bool ok = false;                   // passed the quality gate
  std::vector<std::string> problems; // why !ok
  std::vector<std::string> notes;    // diagnoses that do not fail the result (dropped views, ...)
  std::vector<ViewResult> views;     // one per input view, in input order
  std::vector<PointResidual> residuals;
  std::vector<StageResult> stages;
  std::array<double, 2> calobject_warp_m{};
  // Per coordinate over the inliers: sqrt(sum (w |r|)^2 / (2 Ninliers)). mrcal's own statistic
  // (StageResult::rms_px, what mrcal-calibrate-cameras prints) divides by every measurement,
  // outliers and regularization terms included: ~2 % lower on the figueroa set.
  double rms_px = 0;
  double worst_px = 0;               // largest inlier |residual|
  int noutliers = 0;
  int nobservations = 0;             // points observed in the used views
  int nviews_used = 0;
  double wall_s = 0;
  UncertaintyMap uncertainty;
  std::optional<CrossValidation> cross_validation;  // set by the caller of cross_validate()
  CalibrateOptions options;          // as used (with the seed focal filled in)
};

// Solves. Throws InvalidArgument for input that cannot make a model (too few usable views,
// non-finite or out-of-image points, swapped grid dimensions, an unsupported lens model). A
// solve that runs but is poor returns ok == false with the problems named.
CalibrationResult calibrate(const std::vector<ViewCorners>& views, const CalibrateOptions& options,
                            const CalibrateProgress& progress = {});

// The board's points in its own frame (row-major, z = warp), as mrcal places them.
std::vector<Eigen::Vector3d> calibration_object_points(int width_n, int height_n, double spacing_m,
                                                       const std::array<double, 2>& warp = {});

}  // namespace skyshade::calib
