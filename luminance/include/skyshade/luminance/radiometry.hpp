#pragma once
// The radiometric model of the sky camera: raw DN -> calibrated radiance, and HDR merging of
// exposure brackets. Own implementations (OpenCV 4.6's MergeDebevec is biased: ../shared/FACTS.md).
//
// Chain, per pixel and channel (c), for a frame of exposure t and gain g:
//   linear_c  = inverse_response[DN - black_level]            (identity when the table is empty)
//   relative  = linear_c / (t * g * vignetting(x, y) * nd_transmittance * nd_colour_c)
//   radiance  = camera_to_rgb * relative  * scale              (cd/m^2 per channel; Y = luminance)
// with luminance Y = 0.2126 R + 0.7152 G + 0.0722 B (linear Rec. 709 / sRGB primaries).
//
// The inverse-response table: N >= 2 knots equally spaced over x = DN - black_level in
// [0, saturation_dn - black_level_dn], knot i at x_i = i (saturation - black) / (N - 1),
// linearly interpolated between knots and extrapolated along the end segments. With
// N = saturation - black + 1 this is plain indexing, inverse_response[DN - black]. Tables from
// recover_inverse_response are normalised so that linear(x_mid) = x_mid at x_mid = (saturation -
// black) / 2 and linear(0) = 0: the identity obeys the same normalisation, so a recovered table
// and "linear" give radiances on the same scale; the absolute scale is `scale`.
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/image.hpp"

namespace skyshade::luminance {

struct Vignetting {
  // Relative transmission v(r) = 1 + a1 r^2 + a2 r^4 + a3 r^6, r = distance from centre_px
  // divided by radius_px. Empty coefficients = no vignetting.
  Eigen::Vector2d centre_px{0, 0};
  double radius_px = 1;
  std::vector<double> coefficients;  // a1, a2, a3 (any count): every channel, or mono frames
  // Each camera channel's own falloff (R, G, B; a real lens's differs by colour, a few per cent
  // at the edge of a fisheye), about the same centre and radius; all three or none. Empty = every
  // channel falls off as `coefficients`. Colour frames (RGB and raw Bayer) use these where given;
  // mono frames use `coefficients` (fit_flat_field stores the channels' mean there).
  std::array<std::vector<double>, 3> channel_coefficients;
  // Where each channel's value of a pixel was sampled, relative to the pixel's centre (pixels):
  // zero for RGB frames and superpixels; a sky table's Bayer blocks set it (their R and B means
  // sit half a raw pixel off the block centre), so the falloff is undone where the light was
  // seen. Not part of the model's file.
  std::array<Eigen::Vector2d, 3> channel_shift_px{Eigen::Vector2d::Zero(), Eigen::Vector2d::Zero(), Eigen::Vector2d::Zero()};
  bool per_channel() const { return !channel_coefficients[0].empty() || !channel_coefficients[1].empty() || !channel_coefficients[2].empty(); }
  bool shifted() const { return !channel_shift_px[0].isZero() || !channel_shift_px[1].isZero() || !channel_shift_px[2].isZero(); }
  bool empty() const { return coefficients.empty() && !per_channel(); }
  void clear() {
    coefficients.clear();
    for (auto& c : channel_coefficients) c.clear();
  }
  double at(double x, double y) const;               // the common falloff
  // Channel 0..2's (the common one without per_channel), at its sample's shifted position.
  double at(double x, double y, int channel) const;
};

struct RadiometricModel {
  static constexpr int kFormatVersion = 1;
  double black_level_dn = 0;      // subtracted first
  double saturation_dn = 65535;   // raw values >= this are clipped (no information); <= 65535
  // DN above black -> linear sensor signal (arbitrary unit); knots as described at the top.
  // Empty = linear (identity).
  std::vector<double> inverse_response;
  Vignetting vignetting;
  Eigen::Matrix3d camera_to_rgb = Eigen::Matrix3d::Identity();  // camera RGB -> linear Rec. 709
  double scale = 1;              // cd/m^2 per (linear unit / (s * gain))
  double nd_transmittance = 1;   // of a neutral-density filter, (0, 1]
  // The filter's transmission per camera channel relative to nd_transmittance (a real "neutral"
  // filter is a few per cent off neutral): channel c transmits nd_transmittance * nd_colour[c].
  // Each in [1e-3, 1e3]; (1, 1, 1) = neutral, and then not written to the file. Mono frames use
  // nd_transmittance alone.
  Eigen::Vector3d nd_colour{1, 1, 1};
  // Colour filter array of the raw frames: "none" (RGB or mono frames), "RGGB", "GRBG", "GBRG"
  // or "BGGR" (1-channel mosaics; luminance/ reads them as 2x2 superpixels).
  std::string cfa = "none";
  // Noise model for merge weights, in linear units (= DN above black for a linear camera):
  // variance = read_noise_dn^2 + linear * gain / gain_e_per_dn + quantisation (linear'(x)^2 / 12).
  double read_noise_dn = 2;
  double gain_e_per_dn = 1;      // electrons per DN at gain 1, for shot-noise weights

  // Throws InvalidArgument naming the bad field.
  void validate() const;
  // JSON file (format_version 1; field names as the members, vignetting as {centre_px [x, y],
  // radius_px, coefficients []}, camera_to_rgb as 3 rows of 3, nd_colour as [r, g, b]). format_version, black_level_dn and
  // saturation_dn are required, the rest default as above; unknown fields are refused (a typo
  // would otherwise silently take the default). Throws IoError (unreadable) or ParseError (naming
  // the file: garbled, wrong type, non-finite, unknown version, invalid values, or values far
  // outside any camera's: scale outside [1e-15, 1e15], nd_transmittance below 1e-12, a colour
  // matrix entry beyond +-1e3 or an all-zero matrix, table values beyond +-1e15, vignetting
  // outside [1e-6, 1e6], gain_e_per_dn outside [1e-6, 1e6], read_noise_dn above 65535).
  static RadiometricModel load(const std::string& path);
  void save(const std::string& path) const;  // validates first; IoError if it cannot write

  // The table's map x = DN - black -> linear signal (identity without a table), and its inverse
  // (the camera's forward response, for simulators: linear signal -> x).
  double linear_of(double x_dn) const;
  double dn_of_linear(double linear) const;
};

// A float RGB triple (an ImageF pixel) as doubles, for sums and vector maths.
inline Eigen::Vector3d rgb_of(const float* rgb) {
  return {static_cast<double>(rgb[0]), static_cast<double>(rgb[1]), static_cast<double>(rgb[2])};
}
inline double luminance_of(const float* rgb) {
  return 0.2126 * double(rgb[0]) + 0.7152 * double(rgb[1]) + 0.0722 * double(rgb[2]);
}

struct MergeOptions {
  // A value within this fraction of (saturation - black) below saturation counts as clipped:
  // weight zero, measured DN >= saturation - margin (saturation - black).
  double saturation_margin = 0.02;
  // Reject an exposure's estimate further than this many sigma from the consensus (moving
  // clouds between exposures).
  double outlier_sigma = 6;
  // Samples whose linear signal is <= noise_floor_sigma * sigma(read + quantisation) get weight
  // zero (they are mostly noise and biased by the clamp at DN 0).
  double noise_floor_sigma = 3;
  // Weights taper linearly to zero over the top taper_fraction of the unclipped range and between
  // one and two noise floors, judged on the signal *predicted* from the consensus rather than on
  // the sample itself, so that a sample's own noise does not decide whether it is used
  // (selection bias at the cut-offs).
  double taper_fraction = 0.1;

  void validate() const;  // throws InvalidArgument
};

struct MergeResult {
  ImageF radiance;                     // RGB (3 channels) calibrated radiance, never NaN
  std::vector<std::uint8_t> clipped;   // per pixel: 1 = clipped in every exposure (value is a
                                       // lower bound from the shortest exposure)
  std::vector<std::uint8_t> dark;      // per pixel: 1 = below the noise floor in every exposure
  std::size_t clipped_pixels = 0;
  std::size_t dark_pixels = 0;
  std::size_t outliers_rejected = 0;   // exposure samples dropped as inconsistent
};

// Merges a bracket (frames of one size and channel count; mono frames give R = G = B).
// Throws InvalidArgument on an empty bracket, mismatched sizes or bad exposures.
//
// Per pixel and channel (a "sample" is one exposure's value of it):
//  - usable samples: measured DN below the saturation cut and linear signal above the noise floor;
//  - consensus: the estimate of the longest usable exposure (the lowest-variance one); if any
//    sample disagrees with it by more than outlier_sigma and at least 3 are usable, the median
//    instead (a cloud that moved in one exposure loses the vote);
//  - result: inverse-variance weighted mean of the usable samples within outlier_sigma of the
//    consensus, variances from the noise model at the consensus signal, times the tapers;
//  - a sample clipped while a longer exposure is usable (a stuck/hot pixel) also counts as an
//    outlier; decisions are per channel;
//  - no usable sample: clipped in some exposure -> L(saturation) of the shortest clipped exposure
//    (a lower bound), flagged `clipped`; otherwise the longest exposure's estimate clamped at 0,
//    flagged `dark`. Pixel flags are set when any channel is in that state.
// Mono frames ignore camera_to_rgb. 1-channel frames are treated as mono, not as a Bayer mosaic
// (demosaic first). Single-threaded; 8 float lanes (AVX2, chosen at run time) or 4 (SSE2/NEON);
// the environment variable SKYSHADE_DISABLE_AVX2=1 forces 4.
MergeResult merge_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& model,
                          const MergeOptions& options = {});

// The same into `result`, reusing its buffers when the size is unchanged (no allocation): for a
// stream of brackets. On a throw, `result` is unchanged.
void merge_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& model, const MergeOptions& options,
                   MergeResult& result);

// Rows [y0, y1) only, into the same rows of `result`, which must already have the frames' size
// (from merge_bracket, or sized by hand: radiance W x H x 3, clipped and dark W x H): threads
// sharing one result merge disjoint rows, without copying the frames. The counts are those
// rows' (result's own counts are left alone). Throws as merge_bracket, and InvalidArgument for
// a result of another size or rows outside the frames.
struct MergeCounts {
  std::size_t clipped_pixels = 0, dark_pixels = 0, outliers_rejected = 0;
};
MergeCounts merge_bracket_rows(const std::vector<BracketFrame>& frames, const RadiometricModel& model,
                               const MergeOptions& options, int y0, int y1, MergeResult& result);

// Converts one frame alone (no merge): the radiance of every pixel, clipped ones flagged.
MergeResult radiance_of_frame(const BracketFrame& frame, const RadiometricModel& model,
                              const MergeOptions& options = {});

// Writes RGB radiance as a 32-bit float OpenEXR (.exr), channels reordered for OpenCV.
// Throws InvalidArgument (not 3 channels, other extension) or IoError.
void write_radiance_exr(const std::string& path, const ImageF& radiance);

// --- Response recovery (Debevec & Malik 1997) -------------------------------------------------
struct RecoverOptions {
  double black_level_dn = 0;
  double saturation_dn = 65535;   // the table spans [0, saturation - black]
  // Knots of the returned table; 0 = one per DN up to 4096 DN of range (8..12-bit data, plain
  // indexing), else 4096.
  int knots = 0;
  // Knots of the fit, equally spaced in ln(DN - black) from max(1, range / 4096) to the range.
  int fit_knots = 256;
  // Smoothness: rows lambda (ln r / ln 4)^2 sqrt(data weight per knot) d2g/du2 (g = ln linear,
  // u = ln(DN - black), in fit-knot steps, r = the median exposure ratio), so lambda is
  // independent of the sample count, image size and bracket spacing. Tuned on 8-bit sRGB and
  // 12/16-bit linear data.
  double lambda = 10;
  int max_pixels = 2000;          // sample elements (pixel, channel) used, stratified by DN
  void validate() const;          // throws InvalidArgument
};

struct RecoverReport {
  int knots = 0;
  std::size_t pixels_used = 0;         // (pixel, channel) elements in the fit
  std::size_t samples_used = 0;        // observations with non-zero weight
  std::size_t pixels_inconsistent = 0; // candidates refused: DN fell as exposure rose (motion)
  std::size_t pixels_rejected = 0;     // elements dropped after a fit: residual beyond 5 sigma
  double rms_log_residual = 0;         // weighted RMS of ln(linear) - ln(E t) over the samples
  double max_abs_log_residual = 0;     // over samples with weight >= 0.1
  bool monotonic = true;               // the solution rose at every knot before any repair
  int knots_adjusted = 0;              // knots raised to keep the table strictly increasing
  double dn_min_with_data = 0;         // DN (above black) range covered by weighted samples;
  double dn_max_with_data = 0;         // outside it the table is extrapolated by smoothness
  double exposure_ratio = 0;           // median ratio of consecutive exposures (fit only)
};

// Recovers the inverse response from a bracket of a static scene (frames of one size, exposures
// known): the table described at the top of this file, usable as RadiometricModel::
// inverse_response with the same black level and saturation. The least-squares system of
// Debevec & Malik with hat weights that are zero at DN = black and at saturation, but with g on
// knots equally spaced in ln(DN - black) and the smoothness prior on d2g/d(ln DN)2, which leaves
// power laws unbent; the per-sample log radiances are eliminated (Schur complement) so the solve
// is one dense fit_knots x fit_knots system.
// Throws InvalidArgument (fewer than 2 frames, mismatched sizes, bad options, too few samples).
std::vector<double> recover_inverse_response(const std::vector<BracketFrame>& frames,
                                             const RecoverOptions& options,
                                             RecoverReport* report = nullptr);

// The same fit statistics for a given table (empty = linear), for checking a model against a
// bracket without refitting.
RecoverReport evaluate_inverse_response(const std::vector<BracketFrame>& frames,
                                        const std::vector<double>& inverse_response,
                                        const RecoverOptions& options);

}  // namespace skyshade::luminance
