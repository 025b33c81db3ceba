#pragma once
// Cross-validation of a calibration (mrcal's recommended check, mrcal.secretsauce.net
// differencing.html): the views in two halves (alternating: a capture's halves both span the
// dance), each solved alone with the same options, then the projection difference between the
// two models where both saw the board. A good calibration keeps it near the difference the two
// models' uncertainties predict (mrcal's tour: about 0.2 px on a real fisheye). docs/CALIBRATION.md.
#include <array>

#include "skyshade/calib/calibrate.hpp"

namespace skyshade::calib {

struct CrossValidationOptions {
  int grid_nx = 40;                 // grid points across the imager (ny from the aspect), as mrcal's gridn
  void validate() const;            // throws InvalidArgument
};

struct CrossValidationRun {
  CrossValidation summary;
  std::array<CalibrationResult, 2> halves;  // each half's full result (its model with optimization_inputs)
};

// Splits the views with a board (alternately), solves each half with `options` (the uncertainty at
// the grid added to each half's), and compares. Throws InvalidArgument as calibrate() does (e.g. a
// half with too few views); a difference that cannot be computed gives summary.ok = false.
CrossValidationRun cross_validate(const std::vector<ViewCorners>& views, const CalibrateOptions& options,
                                  const CrossValidationOptions& cv_options = {},
                                  const CalibrateProgress& progress = {});

}  // namespace skyshade::calib
