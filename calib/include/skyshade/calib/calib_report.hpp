#pragma once
// The report of a calibration: a directory with report.md, report.json and SVG plots (residual
// vectors and magnitudes over the image, coverage, per-view RMS, projection uncertainty), and a
// plain verdict with next steps.
#include <string>
#include <vector>

#include "skyshade/calib/calibrate.hpp"

namespace skyshade::calib {

struct ReportOptions {
  std::string title = "Calibration";
  std::string model_path;         // shown in the report when set
  double edge_fraction = 0.15;    // "near the edge": within this fraction of the image size
  double good_uncertainty_px = 0.5;  // projection uncertainty above this is called out
  // A cross-validation difference (median where both halves saw the board) above this is called
  // out (mrcal's tour: about 0.2 px on a real fisheye).
  double good_cross_validation_px = 0.2;
  void validate() const;          // throws InvalidArgument
};

struct Verdict {
  bool good = false;               // a model to use as it is
  std::string headline;            // one line
  std::vector<std::string> findings;    // what was seen ("no observations within 15 % of ...")
  std::vector<std::string> next_steps;  // what to do about it
};

Verdict calibration_verdict(const CalibrationResult& result, const ReportOptions& options = {});

// One JSON object: rms_px, worst_px, noutliers, nobservations, nviews_used, wall_s, ok, problems,
// notes, verdict, stages, views (per-view RMS, outliers, range, tilt), uncertainty summary.
std::string calibration_json(const CalibrationResult& result, const ReportOptions& options = {});

// Writes DIR/report.md, DIR/report.json, DIR/residuals.svg, DIR/residual_magnitudes.svg,
// DIR/coverage.svg, DIR/view_rms.svg and (when computed) DIR/uncertainty.svg. Creates DIR.
// Throws IoError.
void write_calibration_report(const CalibrationResult& result, const std::string& dir,
                              const ReportOptions& options = {});

}  // namespace skyshade::calib
