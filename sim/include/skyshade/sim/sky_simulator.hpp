#pragma once
// Sky simulator with exact ground truth, shared by tests, benchmarks and the demo:
// the 15 CIE standard general skies (ISO 15469 / CIE S 011), a sun disc with limb darkening,
// horizon obstructions, rendered through any mrcal model and orientation with the camera's
// radiometric chain (exposure, response, vignetting, shot and read noise, clipping,
// quantisation, optional Bayer mosaic).
#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiometry.hpp"

namespace skyshade::sim {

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
  int cie_type = 12;                            // 1..15 (type 5 is a uniform sky)
  // Unit (|norm - 1| <= 1e-6). Below the horizon is accepted: the disc is then invisible and the
  // CIE formula is extrapolated (ISO 15469 defines it for the sun above the horizon).
  Eigen::Vector3d sun_dir_enu{0, -0.5, 0.8660254037844386};  // azimuth 180, elevation 60
  double zenith_luminance_cd_m2 = 5000;         // sky luminance at the zenith, >= 0
  Eigen::Vector3d sky_rgb{1, 1, 1};             // sky colour; scaled so its luminance is 1
  bool sun_visible = true;
  double sun_illuminance_lux = 80000;           // direct normal illuminance of the disc, >= 0
  double sun_radius_deg = 0.2666;               // (0, 5]
  double limb_darkening = 0.6;                  // linear law I(mu) = 1 - u (1 - mu), u in [0, 1]
  Eigen::Vector3d sun_rgb{1, 1, 1};             // scaled so its luminance is 1
  // Horizon obstruction: elevation (deg) of the skyline at equally spaced azimuths from north,
  // clockwise, piecewise linear and periodic. Empty = open horizon. Below it: obstruction_rgb.
  std::vector<double> horizon_elevation_deg;
  Eigen::Vector3d obstruction_rgb_cd_m2{0, 0, 0};

  void validate() const;  // throws InvalidArgument
  // Radiance (cd/m^2 per channel) of the sky alone (sun excluded, obstruction applied), the sun
  // disc alone, and both, in ENU direction dir (any length > 0, normalised here). Below the
  // horizon: 0; below the skyline: obstruction (the sun too is hidden there). Each call
  // validates the scene; use SkyEvaluator for many directions.
  Eigen::Vector3d sky_radiance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d sun_radiance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d radiance(const Eigen::Vector3d& dir) const { return sky_radiance(dir) + sun_radiance(dir); }
  bool obstructed(const Eigen::Vector3d& dir) const;
};

// One validated scene, precomputed for many evaluations (the renderer's and the quadrature's
// inner loops). Directions must be unit ENU vectors (not checked here: this is the hot path).
class SkyEvaluator {
 public:
  explicit SkyEvaluator(const SkyScene& scene);  // validates; throws InvalidArgument
  const SkyScene& scene() const { return scene_; }

  Eigen::Vector3d sky_radiance(const Eigen::Vector3d& dir) const;
  // The CIE sky without the obstruction (0 below the horizon).
  Eigen::Vector3d open_sky_radiance(const Eigen::Vector3d& dir) const;
  double open_sky_luminance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d sun_radiance(const Eigen::Vector3d& dir) const;
  Eigen::Vector3d radiance(const Eigen::Vector3d& dir) const { return sky_radiance(dir) + sun_radiance(dir); }
  bool obstructed(const Eigen::Vector3d& dir) const;
  // Skyline elevation (deg) at an azimuth (deg, any value; periodic). -90 when open.
  double skyline_elevation_deg(double azimuth_deg) const;

  const Eigen::Vector3d& sun_dir() const { return sun_dir_; }
  double sun_radius_rad() const { return sun_radius_rad_; }
  // Luminance at the disc's centre: sun_illuminance / integral of I(mu) cos over the disc.
  double sun_centre_luminance_cd_m2() const { return sun_centre_luminance_; }
  const Eigen::Vector3d& sky_rgb_unit() const { return sky_rgb_; }    // luminance 1
  const Eigen::Vector3d& sun_rgb_unit() const { return sun_rgb_; }    // luminance 1

 private:
  SkyScene scene_;
  CieSkyParameters p_{};
  Eigen::Vector3d sun_dir_, sky_rgb_, sun_rgb_;
  double sky_scale_ = 0;             // zenith luminance / (f(Zs) phi(0))
  double sun_radius_rad_ = 0, cos_sun_radius_ = 1, sun_centre_luminance_ = 0;
  bool sun_on_ = false;
  double skyline_max_deg_ = -90;     // max of horizon_elevation_deg (quick reject)
  double sin_skyline_max_ = -1;
};

struct SkyTruthOptions {
  double relative_tolerance = 1e-6;   // per cell, of the cell's luminance integral
  std::size_t max_triangles_per_cell = 400000;
  int threads = 0;                    // 0 = hardware concurrency (results do not depend on it)
};

// Exact truth, by adaptive quadrature converged to <= relative_tolerance per cell: each cell
// fanned from its centroid into spherical triangles, subdivided at edge midpoints, a degree-5
// 7-point rule on each with its exact solid angle; globally adaptive (the worst triangle is
// refined until the summed error estimate is within tolerance). Triangles that the skyline
// crosses are cut along the great-circle chord between its edge crossings, and refined by the
// lens between chord and skyline as well as by |fine - coarse|. Measured (geodesic:8, CIE 15):
// open sky 0.08 s, 160k triangles; with a 12-knot skyline 0.3 s, 200k triangles, actual error
// 6e-7 against a 3e-8 run; sum of S = hemisphere integral within 1e-7.
struct SkyTruth {
  std::vector<Eigen::Vector3d> S_rgb;  // per dome cell: integral of sky_radiance over the cell
  std::vector<double> S;               // luminance of S_rgb
  Eigen::Vector3d sun_dir_enu;
  bool sun_visible = false;            // some of the disc is rendered (above horizon and skyline)
  double sun_illuminance_lux = 0;      // normal, of the disc as rendered (0 when not visible)
  double horizontal_illuminance_sky_lux = 0;  // integral of L cos(zenith) over the sky
  double horizontal_illuminance_lux = 0;      // sky + sun * max(0, sun z)
  // Convergence: the largest per-cell error estimate (summed over the final triangles)
  // relative to the cell's S, and the triangles the quadrature evaluated. Above the tolerance
  // only when max_triangles_per_cell stopped it.
  double max_relative_error_estimate = 0;
  std::vector<double> relative_error_estimate;  // per cell
  std::size_t triangles = 0;
};
SkyTruth sky_truth(const SkyScene& scene, const luminance::Dome& dome, const SkyTruthOptions& options = {});

// The sensor's noise in physical units (electrons), mapped onto a SimulatedCamera by
// apply_sensor_noise. Defaults ("realistic"): a 12-bit machine-vision CMOS sensor of the
// all-sky kind, 10 000 e- at saturation, 5 e- rms read noise, 20 e-/s dark current (a warm
// enclosure in the sun), its mean removed by the sensor's optical-black clamp (its shot noise
// stays). Shot noise of the photo-electrons is always on unless `enabled` is false.
struct SensorNoise {
  bool enabled = true;               // false = noise-free frames (only clipping and rounding)
  double full_well_e = 10000;        // electrons at saturation (saturation - black DN) at gain 1
  double read_noise_e = 5;           // rms, per frame read
  double dark_current_e_per_s = 20;  // mean dark electrons per pixel per second (Poisson)
  bool black_clamp = true;           // the dark current's mean is subtracted (optical-black rows)

  // Throws InvalidArgument naming the field: full well in [1, 1e7] e-, read noise in [0, 1e4] e-,
  // dark current in [0, 1e7] e-/s, all finite.
  void validate() const;
  // "none", "realistic" (the defaults), "low-light" (a small-pixel sensor: 2500 e-, 8 e- read,
  // 100 e-/s) or "FULLWELL_E,READ_E,DARK_E_PER_S" (e.g. "10000,5,20"). Throws InvalidArgument
  // naming the spec; validates.
  static SensorNoise from_spec(const std::string& spec);
  std::string spec() const;  // "none" or "FULLWELL_E,READ_E,DARK_E_PER_S"
};

struct SimulatedCamera {
  calib::CameraModel model;
  Eigen::Matrix3d R_enu_cam = Eigen::Matrix3d::Identity();  // camera-frame vectors -> ENU
  luminance::RadiometricModel radiometry{};      // its chain is applied forwards (inverse_response inverted)
  double gain = 1;                    // analogue gain of every frame (> 0)
  int bit_depth = 12;                 // DN in [0, 2^bit_depth - 1], 1..16
  bool shot_noise = true;             // Poisson-like (Gaussian, variance = signal in electrons)
  bool read_noise = true;             // Gaussian, radiometry.read_noise_dn
  // Dark current, electrons per second per pixel (to DN like the signal's electrons: x gain /
  // gain_e_per_dn): its shot noise is added when shot_noise is on; its mean too unless
  // dark_black_clamp (the sensor's optical-black clamp removes it).
  double dark_current_e_per_s = 0;    // >= 0, finite
  bool dark_black_clamp = true;
  bool bayer = false;                 // RGGB mosaic: one channel per pixel, 1-channel frames
  int supersample = 2;                // samples per pixel per axis (more within 1 deg of the sun)
  int ray_grid_stride_px = 8;         // exact unprojection every <= this many px (see PixelRays)
  std::uint64_t seed = 1;
  int threads = 0;                    // 0 = hardware concurrency (results do not depend on it)
};

// Sets camera.radiometry's gain_e_per_dn = full_well_e / (saturation_dn - black_level_dn) and
// read_noise_dn = read_noise_e / gain_e_per_dn (so the merge's weights see the same sensor), and
// the camera's shot/read noise switches and dark current. Call after black and saturation are
// set. Validates noise; throws InvalidArgument (also when saturation <= black).
void apply_sensor_noise(SimulatedCamera& camera, const SensorNoise& noise);

// The ENU ray through any imager point, without unprojecting every sample (mrcal: ~1 us a
// point): mrcal unprojects a grid of pixel corners every stride px; in between, rays are
// interpolated by tensor cubic Lagrange (4 x 4 corners) and normalised. Blocks whose stencil
// touches a corner without a valid ray (the rim of the lens's valid region) get exact corners
// at every pixel (with a 2-corner margin), cubic between them with the stencil shifted away
// from invalid corners, bilinear only where no stencil fits; pixels with some invalid corner
// are unprojected exactly per sample; blocks whose four corners are all invalid have no rays.
// Largest angle to mrcal's own unprojection (tests/test_sky_simulator.cpp asserts < 1e-6):
//  - fixtures/camera-models/fisheye200-splined (2048^2, 200 deg, ~430 px/rad): stride 8 kept,
//    5.4e-9 rad (stride 4: 3.5e-10, 16: 8.7e-8). Bilinear instead would be 3.5e-6 rad at stride 4
//    and 1.4e-5 at stride 8: too coarse.
//  - a 256^2 200-degree fisheye (54 px/rad): stride 8 measures 2e-5, so it drops to 2:
//    8e-8 rad; its rim (16 x 12 knots) 5e-8 rad.
class PixelRays {
 public:
  // stride_px is where the search starts: the stride is halved until the error measured at
  // ~400 block centres (where the cubic is worst) is <= max_error_rad. Throws InvalidArgument
  // (stride not in [1, 256], R_enu_cam not a rotation).
  PixelRays(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam, int stride_px = 8,
            double max_error_rad = 1e-7);
  int width_px() const { return width_; }
  int height_px() const { return height_; }
  int stride_px() const { return stride_; }           // the stride chosen
  double measured_error_rad() const { return measured_error_rad_; }  // at that stride (0 at 1)
  // The ray at imager point (u, v) (pixel coordinates, (0,0) = centre of the top-left pixel).
  // False where there is no valid ray (outside the imager or the lens's valid region).
  bool ray(double u, double v, Eigen::Vector3d* dir_enu) const;
  // The ray at pixel corner (i, j), i in [0, W], j in [0, H] (imager point (i - 0.5, j - 0.5)),
  // the same one whichever pixel asks, so pixel footprints tile the sphere.
  bool corner_ray(int i, int j, Eigen::Vector3d* dir_enu) const;
  // Solid angle (sr) of pixel (x, y): the spherical quad of its corner rays; 0 where a corner
  // has no valid ray.
  double pixel_solid_angle_sr(int x, int y) const;
  luminance::ImageF solid_angle_image() const;  // 1 channel
  // Whether pixel (x, y)'s four corners all have valid rays.
  bool pixel_valid(int x, int y) const;

 private:
  friend class SkyImageRenderer;
  struct Grid {  // corner rays at imager points (i0 + i * step - 0.5, j0 + j * step - 0.5)
    int i0 = 0, j0 = 0, nx = 0, ny = 0, step = 1;
    std::vector<Eigen::Vector3d> rays;  // ENU, NaN where invalid
    std::vector<std::uint8_t> valid;
    bool ok(int i, int j) const { return valid[static_cast<std::size_t>(j) * nx + i] != 0; }
    const Eigen::Vector3d& at(int i, int j) const { return rays[static_cast<std::size_t>(j) * nx + i]; }
  };
  // Cubic (or, where the stencil is invalid, bilinear) interpolation in a grid. False where the
  // cell's own corners are not all valid.
  static bool interpolate(const Grid& g, double u, double v, Eigen::Vector3d* out);
  bool exact_ray(double u, double v, Eigen::Vector3d* out) const;
  int block_of(int px, int py) const;

  calib::CameraModel model_;
  Eigen::Matrix3d R_enu_cam_;
  int width_ = 0, height_ = 0, stride_ = 1, blocks_x_ = 0, blocks_y_ = 0;
  double measured_error_rad_ = 0;
  Grid coarse_;                              // every stride px
  static constexpr std::int32_t kInterior = -1, kOutside = -2;
  std::vector<std::int32_t> block_edge_;     // per block: kInterior, kOutside or index in edges_
  std::vector<Grid> edges_;                  // exact corners of the rim blocks
};

// Noise-free mean radiance over each pixel's footprint (RGB). supersample^2 samples per pixel,
// uniform in pixel coordinates (the Jacobian's variation over a pixel moves a smooth sky's mean
// at second order only). Within 1 deg (+ a pixel) of the sun: >= 16^2 samples, each weighted by
// its own sub-cell's solid angle and jittered within it, and 128 samples per disc radius (at most
// 256 per pixel axis) where the disc may touch the pixel, so that sum(radiance * pixel solid
// angle) over the image gives sun_illuminance: measured within 4e-4 on 256^2..2048^2 fisheyes,
// discs cut by the horizon included. Pixels that see no valid ray (outside the lens's valid
// region) are 0; pixels on the rim of that region average their valid samples. 2048^2 at
// supersample 2 takes ~0.7 s of CPU (split over the threads).
// progress (optional) gets the fraction done, from the calling thread.
luminance::ImageF render_radiance(const SkyScene& scene, const SimulatedCamera& camera,
                       const std::function<void(double)>& progress = {});
// A bracket: one frame per exposure, through the full radiometric chain, clipped and quantised,
// per pixel and channel (radiometry.hpp's chain run forwards):
//   relative = camera_to_rgb^-1 (radiance / scale)      (the inverse skipped for the identity)
//   signal   = relative * exposure_s * gain * vignetting(x, y) * nd_transmittance * nd_colour_c
//   x        = forward response(signal)                  (inverse_response's table inverted by
//                                                         search; identity when empty)
//   dark     = dark_current_e_per_s * exposure_s electrons, d = dark * gain / gain_e_per_dn DN
//   DN       = round(x + black_level + d [unless dark_black_clamp]
//                    + N(0, (x + d) * gain / gain_e_per_dn [shot] + read_noise^2 [read]))
//   clipped to [0, min(saturation_dn, 2^bit_depth - 1)]
// Shot noise is added after the response (exact for a linear camera). Bayer: the pixel's RGGB
// channel only, 1-channel frames. Frames carry exposure_s and camera.gain; path is empty.
// Deterministic for camera.seed (one mt19937_64 per frame and row, own Box-Muller), whatever the
// thread count. Vignetting and the table are evaluated here from RadiometricModel's fields.
std::vector<luminance::BracketFrame> render_bracket(const SkyScene& scene, const SimulatedCamera& camera,
                                         const std::vector<double>& exposures_s,
                                         const std::function<void(double)>& progress = {});
// The same chain applied to an already rendered radiance image (RGB, the model's imager size).
std::vector<luminance::BracketFrame> expose_bracket(const luminance::ImageF& radiance, const SimulatedCamera& camera,
                                         const std::vector<double>& exposures_s);

}  // namespace skyshade::sim
