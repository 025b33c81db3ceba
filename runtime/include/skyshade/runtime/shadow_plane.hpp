#pragma once
// A shadowing plane (Kakuta et al. 2005): a rectangle in ENU over a real surface, textured by
// the shadow the virtual model casts on it. Texel (0,0) is the square at the origin corner;
// columns run along u_axis, rows along v_axis (docs/CONVENTIONS.md).
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace skyshade::runtime {

struct ShadowPlane {
  // Sanity bounds for untrusted scenes and basis stores (issue 28): Embree aborts on rays from
  // an origin at 1e20 m, and a texel of 1e308 m gives a plane of zero texels.
  static constexpr double kMaxOriginDistance_m = 1e5;  // ENU is a local frame about the site
  static constexpr double kMinTexel_m = 1e-4;
  static constexpr double kMaxTexel_m = 1e3;
  static constexpr long long kMaxTexels = 1ll << 26;   // e.g. 8192 x 8192
  // From the model's bounding box: farther, no shadow of the model can reach the plane.
  static constexpr double kMaxModelDistance_m = 1e4;

  std::string name;
  Eigen::Vector3d origin_enu = Eigen::Vector3d::Zero();  // corner of texel (0,0), metres
  Eigen::Vector3d u_axis = Eigen::Vector3d::UnitX();     // unit, along columns
  Eigen::Vector3d v_axis = Eigen::Vector3d::UnitY();     // unit, along rows, orthogonal to u
  Eigen::Vector2d size_m{1, 1};                          // extent along u and v
  double texel_m = 0.1;                                  // texel edge

  // Throws InvalidArgument (zero or non-finite size, non-unit or non-orthogonal axes, an origin
  // more than kMaxOriginDistance_m from the ENU origin, texel_m outside [kMinTexel_m,
  // kMaxTexel_m], no texel, more than 16384 texels a side or kMaxTexels in all).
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

// Throws InvalidArgument unless `name` can name a plane's output file DIR/<name>.exr: not empty,
// at most 128 bytes, valid UTF-8 (it is stored in JSON), no '/', '\\', NUL or control
// character, and neither "." nor "..". The one check for scenes (bake) and basis stores (relight).
void validate_plane_name(const std::string& name);

// Throws InvalidArgument unless every plane is valid (ShadowPlane::validate), validly named,
// names are unique, and each plane lies within kMaxModelDistance_m of model_box_enu (the model's
// ENU bounding box; an empty box skips that check).
void validate_planes(const std::vector<ShadowPlane>& planes, const Eigen::AlignedBox3d& model_box_enu);

}  // namespace skyshade::runtime
