#pragma once
// Sky simulator with exact ground truth, shared by tests, benchmarks and the demo:
// the 15 CIE standard general skies (ISO 15469 / CIE S 011), a sun disc with limb darkening,
// horizon obstructions, rendered through any mrcal model and orientation with the camera's
// radiometric chain (exposure, response, vignetting, shot and read noise, clipping,
// quantisation, optional Bayer mosaic).
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiometry.hpp"

namespace skyshade::luminance {

// (a, b, c, d, e) of ISO 15469's gradation and indicatrix functions.
struct CieSkyParameters {
  double a, b, c, d, e;
  // type in [1, 15]; throws InvalidArgument.
  static CieSkyParameters of_type(int type);
};

// L / L_zenith for a sky element at zenith angle zeta with angular distance chi from the sun,
// the sun at zenith angle sun_zenith (radians). Horizon (zeta = pi/2) is handled as the limit.
double cie_relative_luminance(const CieSkyParameters& p, double zeta_rad, double chi_rad, double sun_zenith_rad);

struct SkyScene {
  int cie_type = 12;                            // 1..15
  Eigen::Vector3d sun_dir_enu{0, -0.5, 0.866};  // unit
  double zenith_luminance_cd_m2 = 5000;         // sky luminance at the zenith
  Eigen::Vector3d sky_rgb{1, 1, 1};             // sky colour; scaled so its luminance is 1
  bool sun_visible = true;
  double sun_illuminance_lux = 80000;           // direct normal illuminance of the disc
  double sun_radius_deg = 0.2666;
  double limb_darkening = 0.6;                  // linear law I(mu) = 1 - u (1 - mu)
  Eigen::Vector3d sun_rgb{1, 1, 1};             // scaled so its luminance is 1
  // Horizon obstruction: elevation (deg) of the skyline at equally spaced azimuths from north,
  // clockwise, piecewise linear and periodic. Empty = open horizon. Below it: obstruction_rgb.
  std::vector<double> horizon_elevation_deg;
  Eigen::Vector3d obstruction_rgb_cd_m2{0, 0, 0};

  void validate() const;  // throws InvalidArgument
  // Radiance (cd/m^2 per channel) of the sky alone (sun excluded, obstruction applied), the sun
  // disc alone, and both, in ENU direction dir (unit). Below the horizon: 0 (or obstruction).
  Eigen::Vector3d sky_radiance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d sun_radiance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d radiance(const Eigen::Vector3d& dir) const { return sky_radiance(dir) + sun_radiance(dir); }
  bool obstructed(const Eigen::Vector3d& dir) const;
};

// Exact truth, by adaptive quadrature converged to <= 1e-6 relative per cell.
struct SkyTruth {
  std::vector<Eigen::Vector3d> S_rgb;  // per dome cell: integral of sky_radiance over the cell
  std::vector<double> S;               // luminance of S_rgb
  Eigen::Vector3d sun_dir_enu;
  double sun_illuminance_lux = 0;      // normal, of the disc (0 when not visible or below)
  double horizontal_illuminance_sky_lux = 0;  // integral of L cos(zenith) over the sky
  double horizontal_illuminance_lux = 0;      // sky + sun * max(0, sun z)
};
SkyTruth sky_truth(const SkyScene& scene, const Dome& dome);

struct SimulatedCamera {
  calib::CameraModel model;
  Eigen::Matrix3d R_enu_cam = Eigen::Matrix3d::Identity();  // camera-frame vectors -> ENU
  RadiometricModel radiometry;        // its chain is applied forwards (inverse_response inverted)
  int bit_depth = 12;                 // DN in [0, 2^bit_depth - 1]
  bool shot_noise = true;             // Poisson-like (Gaussian, variance = signal in electrons)
  bool read_noise = true;             // Gaussian, radiometry.read_noise_dn
  bool bayer = false;                 // RGGB mosaic: one channel per pixel, 1-channel frames
  int supersample = 2;                // samples per pixel per axis (more within 1 deg of the sun)
  std::uint64_t seed = 1;
};

// Noise-free mean radiance over each pixel's footprint (RGB). Pixels that see no valid ray
// (outside the lens's valid region) are 0.
ImageF render_radiance(const SkyScene& scene, const SimulatedCamera& camera);
// A bracket: one frame per exposure, through the full radiometric chain, clipped and quantised.
std::vector<BracketFrame> render_bracket(const SkyScene& scene, const SimulatedCamera& camera,
                                         const std::vector<double>& exposures_s);

}  // namespace skyshade::luminance
