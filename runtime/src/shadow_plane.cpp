#include "skyshade/runtime/shadow_plane.hpp"

#include <Eigen/Geometry>
#include <cmath>

#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {
constexpr double kAxisTolerance = 1e-9;
constexpr int kMaxTexelsPerSide = 16384;
}  // namespace

void ShadowPlane::validate() const {
  const std::string what = "shadow plane '" + name + "': ";
  if (!origin_enu.allFinite()) throw InvalidArgument(what + "origin_enu is not finite");
  if (!u_axis.allFinite() || std::abs(u_axis.norm() - 1) > kAxisTolerance)
    throw InvalidArgument(what + "u_axis must be a unit vector, |u| = " + format_value(u_axis.norm()));
  if (!v_axis.allFinite() || std::abs(v_axis.norm() - 1) > kAxisTolerance)
    throw InvalidArgument(what + "v_axis must be a unit vector, |v| = " + format_value(v_axis.norm()));
  if (std::abs(u_axis.dot(v_axis)) > kAxisTolerance)
    throw InvalidArgument(what + "u_axis and v_axis must be orthogonal, u.v = " +
                          format_value(u_axis.dot(v_axis)));
  for (int k = 0; k < 2; ++k)
    if (!(std::isfinite(size_m[k]) && size_m[k] > 0))
      throw InvalidArgument(what + "size_m must be positive, got " + format_value(size_m[k]));
  if (!(std::isfinite(texel_m) && texel_m > 0))
    throw InvalidArgument(what + "texel_m must be positive, got " + format_value(texel_m));
  for (int k = 0; k < 2; ++k) {
    const double texels = std::ceil(size_m[k] / texel_m);
    if (texels > kMaxTexelsPerSide)
      throw InvalidArgument(what + "size_m / texel_m gives " + format_value(texels) +
                            " texels a side (at most 16384)");
  }
}

int ShadowPlane::columns() const { return static_cast<int>(std::ceil(size_m.x() / texel_m - 1e-9)); }
int ShadowPlane::rows() const { return static_cast<int>(std::ceil(size_m.y() / texel_m - 1e-9)); }
Eigen::Vector3d ShadowPlane::normal() const { return u_axis.cross(v_axis); }

Eigen::Vector3d ShadowPlane::texel_centre_enu(int column, int row) const {
  return origin_enu + (column + 0.5) * texel_m * u_axis + (row + 0.5) * texel_m * v_axis;
}

Eigen::Vector2d ShadowPlane::texel_coordinates(const Eigen::Vector3d& p_enu) const {
  const Eigen::Vector3d d = p_enu - origin_enu;
  return {d.dot(u_axis) / texel_m, d.dot(v_axis) / texel_m};
}

}  // namespace skyshade::runtime
