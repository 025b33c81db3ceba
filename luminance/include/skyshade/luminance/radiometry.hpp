#pragma once
// The radiometric model of the sky camera: raw DN -> calibrated radiance, and HDR merging of
// exposure brackets. Own implementations (OpenCV 4.6's MergeDebevec is biased: ../shared/FACTS.md).
//
// Chain, per pixel and channel (c), for a frame of exposure t and gain g:
//   linear_c  = inverse_response[DN - black_level]            (identity when the table is empty)
//   relative  = linear_c / (t * g * vignetting(x, y) * nd_transmittance)
//   radiance  = camera_to_rgb * relative  * scale              (cd/m^2 per channel; Y = luminance)
// with luminance Y = 0.2126 R + 0.7152 G + 0.0722 B (linear Rec. 709 / sRGB primaries).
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
  std::vector<double> coefficients;  // a1, a2, a3 (any count)
  double at(double x, double y) const;
};

struct RadiometricModel {
  static constexpr int kFormatVersion = 1;
  double black_level_dn = 0;      // subtracted first
  double saturation_dn = 65535;   // raw values >= this are clipped (no information)
  // DN above black -> linear sensor signal (arbitrary unit). Empty = linear (identity).
  std::vector<double> inverse_response;
  Vignetting vignetting;
  Eigen::Matrix3d camera_to_rgb = Eigen::Matrix3d::Identity();  // camera RGB -> linear Rec. 709
  double scale = 1;              // cd/m^2 per (linear unit / (s * gain))
  double nd_transmittance = 1;   // of a neutral-density filter, (0, 1]
  double read_noise_dn = 2;      // for merge weights
  double gain_e_per_dn = 1;      // electrons per DN at gain 1, for shot-noise weights

  // Throws InvalidArgument naming the bad field.
  void validate() const;
  // JSON file, documented in docs/LUMINANCE.md. Throws IoError/ParseError.
  static RadiometricModel load(const std::string& path);
  void save(const std::string& path) const;
};

inline double luminance_of(const float* rgb) {
  return 0.2126 * double(rgb[0]) + 0.7152 * double(rgb[1]) + 0.0722 * double(rgb[2]);
}

struct MergeOptions {
  // A value within this fraction of saturation counts as clipped.
  double saturation_margin = 0.02;
  // Reject an exposure's estimate further than this many sigma from the consensus (moving
  // clouds between exposures).
  double outlier_sigma = 6;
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
MergeResult merge_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& model,
                          const MergeOptions& options = {});

// Converts one frame alone (no merge): the radiance of every pixel, clipped ones flagged.
MergeResult radiance_of_frame(const BracketFrame& frame, const RadiometricModel& model,
                              const MergeOptions& options = {});

}  // namespace skyshade::luminance
