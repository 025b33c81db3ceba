#pragma once
// Field calibration of the sky camera's radiometric model (radiometry.hpp) from images a
// technician can take: vignetting from flat fields, the colour matrix from a chart of known
// reflectances, an ND filter's transmission per channel from frames with and without it, and the
// absolute scale from a luxmeter's horizontal illuminance. Each fit returns its residuals and
// refuses degenerate input with InvalidArgument naming the value or file; none changes a model:
// apply_* writes a fit's result into one. The worked example is docs/LUMINANCE.md "Radiometric
// calibration in the field". Raw Bayer frames (1 channel, the model's cfa not "none") are read
// as 2x2 superpixels (bin_bayer, as the sky table reads them); corners and centres stay in
// imager pixels.
#include <array>
#include <cstddef>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sky_cells.hpp"

namespace skyshade::luminance {

// --- Vignetting from flat fields -------------------------------------------------------------
// Views of a uniform source: an integrating sphere's port, or a uniform overcast sky seen with
// the camera turned to several headings about its optical axis (a linear gradient of the sky
// across the field turns with the camera and cancels in the mean of evenly spaced headings; a
// radial gradient does not: see docs/LUMINANCE.md). Each view is a bracket (one or more
// exposures), merged with the model's levels and response; the model's own vignetting, colour
// matrix, ND and scale are not applied (the fit is in relative camera units).
struct FlatFieldOptions {
  // Centre of the falloff: NaN = the image centre ((W - 1) / 2, (H - 1) / 2).
  Eigen::Vector2d centre_px{std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN()};
  double radius_px = 0;            // r = 1 here; 0 = the farthest lit pixel from the centre
  int terms = 3;                   // a1 r^2 .. a_terms r^(2 terms), 1..4
  int min_frames = 3;              // views (sphere: repeated; sky: evenly spaced headings)
  // A view with more than this fraction of its lit pixels clipped in every exposure is refused.
  double max_clipped_fraction = 1e-3;
  // Pixels of the mean view below this fraction of its centre level are outside the lens's
  // image circle (or behind the sphere's port rim) and not fitted.
  double min_relative_signal = 0.05;
  // Refused when the mean view's azimuthal RMS deviation (rings x sectors against the radial
  // fit) exceeds this fraction: the source was not uniform (or the headings did not cancel it).
  double max_nonuniformity = 0.01;
  int radial_bins = 128;
  int azimuth_sectors = 16;
  // Colour views: store each channel's falloff in the model (Vignetting::channel_coefficients);
  // false = the channels' mean for all (their difference then stays in channel_deviation).
  bool per_channel = true;
  void validate() const;  // throws InvalidArgument naming the field
};

struct FlatFieldFit {
  // What the model stores: the channels' mean falloff, and each channel's own with colour views
  // (unless FlatFieldOptions::per_channel is false).
  Vignetting vignetting;
  std::array<std::vector<double>, 3> channel_coefficients;  // each channel's own fit
  // Largest |v_c(r) / v(r) - 1| over the fitted range, per channel: how far each channel's
  // falloff is from the mean (the colour error at the edge that one falloff for all would leave).
  Eigen::Vector3d channel_deviation = Eigen::Vector3d::Zero();
  double rms_residual = 0;        // rings (radial means) against the fit, relative
  double max_residual = 0;
  double nonuniformity = 0;       // azimuthal RMS of the mean view, relative (see the options)
  double r_max = 0;               // the largest fitted r (units of radius_px)
  double edge_falloff = 1;        // v(r_max)
  std::size_t frames = 0, pixels_used = 0;
  std::vector<double> frame_level; // each view's centre level relative to the first (stability)
};

// Throws InvalidArgument: fewer than min_frames views, views of different sizes, a clipped view
// (naming its first frame's file), too few lit pixels, a non-uniform source, a fit that leaves
// v(r) <= 0 within r <= 1.5 (the model's validity range).
FlatFieldFit fit_flat_field(const std::vector<std::vector<BracketFrame>>& views, const RadiometricModel& model,
                            const FlatFieldOptions& options = {});

// --- Colour matrix from a chart --------------------------------------------------------------
struct ChartPatch {
  std::string name;
  // Corners in pixels, in order around the patch (top-left, top-right, bottom-right,
  // bottom-left as seen), (0, 0) = centre of the top-left pixel.
  std::array<Eigen::Vector2d, 4> corners_px;
  Eigen::Vector3d reference_rgb = Eigen::Vector3d::Zero();  // linear Rec. 709 reflectance (white ~ 0.9)
};

struct Chart {
  std::vector<ChartPatch> patches;
  // Reads a chart JSON (docs/LUMINANCE.md): {"patches": [{"name", "corners_px" [[x, y] x 4],
  // "rgb" [r, g, b]}, ...]} or {"grid": {"corners_px" [[x, y] x 4] of the whole patch grid,
  // "rows", "cols"}, "rgb": [[r, g, b] x rows*cols] row by row, "names" (optional)}. Unknown
  // fields are refused. Throws IoError / ParseError naming the file and field.
  static Chart load(const std::string& path);
  // The 24-patch ColorChecker's linear Rec. 709 reflectances (the published sRGB values under
  // D65, linearised), row by row from "dark skin" to "black".
  static std::vector<ChartPatch> colour_checker_24();
};

struct ChartOptions {
  double inset = 0.25;             // fraction of each patch side left out at each edge
  int min_patches = 6;
  // A patch with more than this fraction of its pixels clipped (or dark) in every exposure is
  // refused: saturated (too dark).
  double max_bad_fraction = 0.01;
  // Constrain the fit so the neutral patches' mean (reference r = g = b within 2 %) maps exactly
  // onto its reference: grey stays grey.
  bool white_balance = false;
  double max_condition = 1e4;      // of the patches' camera RGB moment matrix
  // A patch whose pixels spread by more than this (robust: 1.4826 MAD over the median of their
  // channel sum) is not one patch: the grid is shifted or rotated off the chart (photon noise
  // at a usable exposure gives ~1-3 %, a patch across two colours tens of per cent).
  double max_patch_spread = 0.1;
  // Refused when the fitted patches miss their references by more than this (dE*ab RMS): the
  // grid is on the wrong patches (turned by 180 deg, mirrored) or the chart is another one.
  double max_rms_delta_e = 10;
  void validate() const;
};

struct PatchResidual {
  std::string name;
  Eigen::Vector3d camera = Eigen::Vector3d::Zero();     // measured, relative camera units
  Eigen::Vector3d fitted = Eigen::Vector3d::Zero();     // matrix x camera, reflectance units
  Eigen::Vector3d reference = Eigen::Vector3d::Zero();
  double delta_e = 0;              // CIE 1976 dE*ab (D65 white = reflectance 1)
  double spread = 0;               // of its pixels, relative (see ChartOptions::max_patch_spread)
  std::size_t pixels = 0;
};

struct ColourFit {
  // camera -> linear Rec. 709, normalised so that the patches' summed luminance is what the
  // model's previous matrix gave them: the fit changes colour, not the absolute scale (the
  // luxmeter's job).
  Eigen::Matrix3d camera_to_rgb = Eigen::Matrix3d::Identity();
  std::vector<PatchResidual> patches;
  double rms_delta_e = 0, max_delta_e = 0;
  double rms_rgb = 0;              // RMS of fitted - reference over patches and channels
  bool white_balanced = false;
};

// frames: one bracket of the chart (merged with the model's levels, response and vignetting;
// its colour matrix, ND and scale not applied). Throws InvalidArgument "chart not found" when a
// patch lies outside the image, is not uniform (the grid shifted or turned off the patches), or
// the fit misses the references by more than max_rms_delta_e (the grid on the wrong patches); a
// patch saturated or too dark (naming it), too few patches, colours too alike to fit a matrix.
ColourFit fit_colour_matrix(const std::vector<BracketFrame>& frames, const Chart& chart, const RadiometricModel& model,
                            const ChartOptions& options = {});

// --- ND filter transmission ------------------------------------------------------------------
struct NdOptions {
  std::size_t min_pixels = 1000;   // valid (neither clipped nor dark) in both brackets
  // Refused when a channel's robust spread of per-pixel ratios (1.4826 MAD / median) exceeds
  // this: the scene changed between the brackets.
  double max_spread = 0.1;
  void validate() const;
};

struct NdFit {
  Eigen::Vector3d transmittance = Eigen::Vector3d::Ones();  // per camera channel
  double mean_transmittance = 1;   // luminance-weighted through the colour matrix: nd_transmittance
  Eigen::Vector3d colour = Eigen::Vector3d::Ones();         // transmittance / mean: nd_colour
  Eigen::Vector3d spread = Eigen::Vector3d::Zero();         // robust relative spread of the ratios
  std::size_t pixels_valid = 0, pixels = 0;
  std::size_t with_clipped = 0, with_dark = 0, without_clipped = 0, without_dark = 0;
};

// The same scene with and without the filter (exposures known; the model's levels, response
// and vignetting apply, its ND does not). Ratio of sums over the pixels valid in both: clipped
// and dark pixels are left out, per pixel. Throws InvalidArgument when the brackets differ in
// size, do not overlap in valid range (fewer than min_pixels valid in both), the spread exceeds
// max_spread, or a transmittance is not in (0, 1.02].
NdFit fit_nd_filter(const std::vector<BracketFrame>& with_nd, const std::vector<BracketFrame>& without_nd,
                    const RadiometricModel& model, const NdOptions& options = {});

// --- Absolute scale from a luxmeter ----------------------------------------------------------
struct LuxmeterOptions {
  // Refused when the frames' horizontal illuminance (with the model's present scale) and the
  // luxmeter differ by more than this factor either way; 0 = no check (a first calibration).
  double max_factor = 3;
  // Refused below this cosine-weighted fraction of the upper hemisphere seen by the frames.
  double min_coverage = 0.98;
  void validate() const;
};

struct LuxmeterFit {
  double scale = 1;                // the new RadiometricModel::scale
  double previous_scale = 1;
  double luxmeter_lux = 0;
  double frames_lux = 0;           // with the previous scale: sky + sun
  double frames_sky_lux = 0;
  double frames_sun_lux = 0;       // the disc's horizontal share
  double ratio = 1;                // frames_lux / luxmeter_lux before the fit
  double coverage = 0;             // cosine-weighted seen fraction of the upper hemisphere
  bool sun_visible = false;
};

// measured: measure_sky / measure_sky_bracket of the sky beside the luxmeter with the model's
// present scale (previous_scale). Linear in the scale, so one reading sets it. Throws
// InvalidArgument: a luxmeter value not finite or <= 0, a sun clipped in every exposure (its
// illuminance would be a model estimate), coverage below min_coverage, no light measured, or a
// disagreement beyond max_factor.
LuxmeterFit fit_scale_to_luxmeter(const SkyMeasurement& measured, const Dome& dome, double previous_scale,
                                  double luxmeter_lux, const LuxmeterOptions& options = {});

// The fits written into a model (the other fields kept).
void apply(const FlatFieldFit& fit, RadiometricModel& model);
void apply(const ColourFit& fit, RadiometricModel& model);
void apply(const NdFit& fit, RadiometricModel& model);
void apply(const LuxmeterFit& fit, RadiometricModel& model);

// CIE 1976 L*a*b* of linear Rec. 709 values (white = (1, 1, 1), D65).
Eigen::Vector3d lab_of_linear_rgb(const Eigen::Vector3d& rgb);

}  // namespace skyshade::luminance
