#pragma once
// A shadowing plane (Kakuta et al. 2005): a rectangle in ENU over a real surface, textured by
// the shadow the virtual model casts on it. Texel (0,0) is the square at the origin corner;
// columns run along u_axis, rows along v_axis (docs/CONVENTIONS.md).
#include <string>

#include <Eigen/Core>

namespace skyshade::runtime {

struct ShadowPlane {
  std::string name;
  Eigen::Vector3d origin_enu = Eigen::Vector3d::Zero();  // corner of texel (0,0), metres
  Eigen::Vector3d u_axis = Eigen::Vector3d::UnitX();     // unit, along columns
  Eigen::Vector3d v_axis = Eigen::Vector3d::UnitY();     // unit, along rows, orthogonal to u
  Eigen::Vector2d size_m{1, 1};                          // extent along u and v
  double texel_m = 0.1;                                  // texel edge

  // Throws InvalidArgument (zero or non-finite size, non-unit or non-orthogonal axes,
  // a texel larger than the plane or giving more than 16384 texels a side).
  void validate() const;
  int columns() const;  // ceil(size_m.x / texel_m)
  int rows() const;
  // The plane's normal u x v (points to the side the shadows are seen from).
  Eigen::Vector3d normal() const;
  // ENU position of the centre of texel (column, row).
  Eigen::Vector3d texel_centre_enu(int column, int row) const;
  // Texel coordinates (fractional, texel (c, r) spans [c, c+1) x [r, r+1)) of an ENU point
  // projected onto the plane.
  Eigen::Vector2d texel_coordinates(const Eigen::Vector3d& p_enu) const;
};

}  // namespace skyshade::runtime
