#include "skyshade/luminance/sh9.hpp"

#include <cmath>
#include <string>

#include "skyshade/error.hpp"

namespace skyshade::luminance {
namespace {
constexpr double kPi = std::numbers::pi;
// The exact constants (sh9.hpp). These expressions are the ones runtime's shading used before the
// basis moved here, so that its results did not change by a bit.
const double kC0 = 0.5 / std::sqrt(kPi);              // 1/2 sqrt(1/pi)
const double kC1 = std::sqrt(3 / (4 * kPi));          // sqrt(3/(4 pi))
const double kC2 = 0.5 * std::sqrt(15 / kPi);         // 1/2 sqrt(15/pi)
const double kC3 = 0.25 * std::sqrt(5 / kPi);         // 1/4 sqrt(5/pi)
const double kC4 = 0.25 * std::sqrt(15 / kPi);        // 1/4 sqrt(15/pi)
}  // namespace

std::array<double, 9> sh9_basis(const Eigen::Vector3d& d) {
  const double x = d.x(), y = d.y(), z = d.z();
  return {kC0, kC1 * y, kC1 * z, kC1 * x, kC2 * x * y, kC2 * y * z, kC3 * (3 * z * z - 1), kC2 * x * z,
          kC4 * (x * x - y * y)};
}

Sh9Rgb sh9_project_points(const std::vector<Eigen::Vector3d>& dir, const std::vector<Eigen::Vector3d>& value_rgb) {
  if (dir.size() != value_rgb.size())
    throw InvalidArgument("sh9_project_points: " + std::to_string(dir.size()) + " directions but " +
                          std::to_string(value_rgb.size()) + " values");
  Sh9Rgb c = zero_sh9();
  for (std::size_t i = 0; i < dir.size(); ++i) {
    const std::array<double, 9> y = sh9_basis(dir[i]);
    for (std::size_t k = 0; k < 9; ++k) c[k] += y[k] * value_rgb[i];
  }
  return c;
}

Eigen::Vector3d sh9_irradiance(const Sh9Rgb& sh, const Eigen::Vector3d& n) {
  const std::array<double, 9> y = sh9_basis(n);
  Eigen::Vector3d e = Eigen::Vector3d::Zero();
  for (std::size_t k = 0; k < 9; ++k) e += kSh9CosineLobe[static_cast<std::size_t>(kSh9Band[k])] * y[k] * sh[k];
  return e;
}

}  // namespace skyshade::luminance
