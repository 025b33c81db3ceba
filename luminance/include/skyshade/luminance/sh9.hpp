#pragma once
// The one SH9 basis of the project: real spherical harmonics l <= 2 in ENU, used by luminance to
// project the sky (SkyTable's per-cell integrals, point lights) and by runtime to evaluate it
// (shading). docs/LUMINANCE.md "Definitions".
//
// Order Y00, Y1-1 (y), Y10 (z), Y11 (x), Y2-2 (xy), Y2-1 (yz), Y20, Y21 (xz), Y22 (x^2 - y^2), with
// Ramamoorthi & Hanrahan's (2001) normalisation, written as the exact expressions
//   Y00 = 1/2 sqrt(1/pi)            Y1m = sqrt(3/(4 pi)) {y, z, x}
//   Y2-2, Y2-1, Y21 = 1/2 sqrt(15/pi) {xy, yz, xz}
//   Y20 = 1/4 sqrt(5/pi) (3 z^2 - 1)  Y22 = 1/4 sqrt(15/pi) (x^2 - y^2)
// (0.282095, 0.488603, 1.092548, 0.315392, 0.546274 to 6 digits). Coefficients are integrals of
// L * Y_k over the sphere.
#include <array>
#include <cstddef>
#include <numbers>
#include <vector>

#include <Eigen/Core>

namespace skyshade::luminance {

// SH9 of an RGB radiance: coefficient k per channel.
using Sh9Rgb = std::array<Eigen::Vector3d, 9>;

// Eigen's vectors start uninitialised, also inside std::array{}: this one starts at zero.
inline Sh9Rgb zero_sh9() {
  Sh9Rgb a;
  for (auto& v : a) v.setZero();
  return a;
}

// Band l of coefficient k.
inline constexpr std::array<int, 9> kSh9Band = {0, 1, 1, 1, 2, 2, 2, 2, 2};
// Ramamoorthi & Hanrahan's convolution constants A_l of the clamped cosine, per band.
inline constexpr std::array<double, 3> kSh9CosineLobe = {std::numbers::pi, 2 * std::numbers::pi / 3,
                                                         std::numbers::pi / 4};

// The 9 basis functions at a unit direction (not normalised here: pass a unit vector).
std::array<double, 9> sh9_basis(const Eigen::Vector3d& dir);

// Projection of point lights: c_k = sum_i Y_k(dir_i) value_i (a cell of S_i lux as a delta at its
// direction). dir and value_rgb have the same length (InvalidArgument otherwise).
Sh9Rgb sh9_project_points(const std::vector<Eigen::Vector3d>& dir, const std::vector<Eigen::Vector3d>& value_rgb);

// Irradiance on a surface of unit normal n from SH9 radiance coefficients:
// E(n) = sum_k A_l(k) c_k Y_k(n). Not clamped (a truncated SH can dip below 0 facing away from
// all light).
Eigen::Vector3d sh9_irradiance(const Sh9Rgb& sh9, const Eigen::Vector3d& n);

}  // namespace skyshade::luminance
