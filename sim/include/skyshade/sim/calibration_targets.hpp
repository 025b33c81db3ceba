#pragma once
// What a technician points the sky camera at to calibrate it (luminance/radiometry_fit.hpp),
// as radiance images with known truth: a flat field (an integrating sphere, or a sky with a
// linear gradient seen at a heading) and a reflectance chart. Expose them with
// expose_bracket (sky_simulator.hpp), whose camera applies the vignetting, ND filter (nd_colour
// included), colour matrix and noise of its radiometric model.
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiometry_fit.hpp"

namespace skyshade::sim {

// W x H RGB radiance rgb * (1 + gradient . R(heading) (p - c)), c = the image centre, R the
// rotation by heading_deg (the camera turned about its optical axis by -heading: the source's
// gradient turns in the image). gradient = 0: an integrating sphere. Throws InvalidArgument
// (size < 1, negative radiance anywhere).
luminance::ImageF flat_field_radiance(int width, int height, const Eigen::Vector3d& rgb_cd_m2,
                                      const Eigen::Vector2d& gradient_per_px = Eigen::Vector2d::Zero(),
                                      double heading_deg = 0);

// The ColorChecker's 24 patches (Chart::colour_checker_24) laid out 4 x 6, square patches of
// patch_px with gap_px between them, the grid's top-left corner at origin_px.
std::vector<luminance::ChartPatch> chart_layout(const Eigen::Vector2d& origin_px, double patch_px, double gap_px);

// A chart lit by white light of white_cd_m2 (the radiance of a perfect white reflector, RGB):
// pixels whose centre lies inside a patch get reference_rgb * white, the rest background.
// Throws InvalidArgument (size < 1).
luminance::ImageF chart_radiance(int width, int height, const std::vector<luminance::ChartPatch>& patches,
                                 const Eigen::Vector3d& white_cd_m2, const Eigen::Vector3d& background_cd_m2);

}  // namespace skyshade::sim
