#pragma once
// Auto-exposure for a fisheye sky camera: a percentile of the pixel values inside the lens's
// image circle with the sun masked out, and a controller that drives the exposure so that
// percentile sits at a target fraction of full scale without oscillating. docs/CAPTURE.md
// ("Aravis, brackets and auto-exposure") explains the choices.
#include <cstddef>
#include <cstdint>
#include <optional>

#include "skyshade/capture/frame.hpp"

namespace skyshade::capture {

// The part of the sensor the lens lights (pixel centres, CONVENTIONS: (0,0) = centre of the
// top-left pixel). radius_px <= 0 means the whole frame.
struct ImageCircle {
  double cx_px = 0;
  double cy_px = 0;
  double radius_px = 0;
};

struct AutoExposureOptions {
  double percentile = 0.95;       // which percentile of the (sun-free) sky is controlled, (0, 1]
  double target_fraction = 0.70;  // where that percentile should sit, fraction of full scale
  double saturated_fraction_of_full = 0.99;  // a sample >= this * full scale counts as clipped
  double black_fraction_of_full = 0.02;      // a sample <= this * full scale counts as black
  // Sun: the connected blob of the brightest pixels (>= sun_relative_threshold * the frame's
  // peak) is the sun when it is clipped or at least sun_contrast times the sky median, and
  // covers at most max_sun_fraction of the circle (a larger blob is over-exposed sky, which the
  // controller must see). Masked as a disc around its centroid: radius of the blob + margin.
  bool mask_sun = true;
  double sun_relative_threshold = 0.9;
  double sun_contrast = 4.0;
  double max_sun_fraction = 0.05;
  double sun_margin_px = 8.0;
  double sun_margin_factor = 1.0;  // margin also >= this * blob radius (glare grows with it)
  int stride = 1;                  // sample every stride-th pixel in x and y (speed)

  // Controller: log(e') = log(e) + damping * log(target / measured), clamped to the bounds
  // and to a factor max_step per update; within deadband (relative) nothing changes.
  double min_exposure_s = 1e-6;
  double max_exposure_s = 1.0;
  double damping = 0.7;  // < 1: approaches from one side under a linear response, no overshoot
  double deadband = 0.05;
  double max_step = 8.0;

  void validate() const;  // throws InvalidArgument naming the bad value
};

struct ExposureMeasurement {
  double percentile_value = 0;      // fraction of full scale, sun excluded
  double saturated_fraction = 0;    // of the sky samples (sun excluded)
  double black_fraction = 0;        // of the sky samples (sun excluded)
  double saturated_fraction_all = 0;  // of every sample in the circle, sun included
  std::size_t samples = 0;          // sky samples used (circle minus sun mask)
  std::size_t samples_in_circle = 0;
  bool sun_found = false;
  double sun_x_px = 0, sun_y_px = 0;  // centroid
  double sun_radius_px = 0;           // blob radius (before the margin)
  double sun_mask_radius_px = 0;      // what was masked
  bool sun_clipped = false;
};

// Measures one frame (Mono8/Mono16/Bayer*: every sample; RGB8: every channel; YUYV: luma).
// Throws InvalidArgument for MJPEG, empty or inconsistent frames, or a circle off the image.
ExposureMeasurement measure_exposure(const Frame& frame, const AutoExposureOptions& options,
                                     const ImageCircle& circle = {});

class AutoExposureController {
 public:
  explicit AutoExposureController(AutoExposureOptions options);
  // The exposure to use next, given the one the measured frame was taken with.
  double update(double frame_exposure_s, const ExposureMeasurement& m);
  // True after an update found the percentile inside the deadband.
  bool converged() const { return converged_; }
  int updates() const { return updates_; }
  const AutoExposureOptions& options() const { return options_; }

 private:
  AutoExposureOptions options_;
  bool converged_ = false;
  int updates_ = 0;
};

}  // namespace skyshade::capture
