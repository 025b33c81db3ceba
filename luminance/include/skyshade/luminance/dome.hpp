#pragma once
// The geodesic dome shared by luminance/ (S_i per cell) and runtime/ (one basis per cell).
//
// Lights: the vertices of an icosahedron (one vertex at the zenith, one upper-ring vertex due
// north) subdivided at frequency F, normalised to the unit sphere, kept where z >= 0
// (10 F^2 + 2 vertices on the sphere; 5 F of them on the horizon when F is even).
// Cells: the spherical Voronoi cell of each light among the kept lights, clipped at the horizon.
// The cells partition the upper hemisphere exactly; their edges are great-circle arcs, so each
// cell is a convex spherical polygon and its solid angle is exact to rounding.
// Directions are ENU unit vectors (docs/CONVENTIONS.md).
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

namespace skyshade::luminance {

struct DomeCell {
  Eigen::Vector3d dir_enu;               // the light's direction (unit)
  double solid_angle_sr = 0;             // of the clipped Voronoi cell
  double radius_rad = 0;                 // largest angle from dir_enu to a cell vertex
  std::vector<Eigen::Vector3d> polygon;  // unit vertices, counter-clockwise seen from above
};

class Dome {
 public:
  static constexpr int kMinFrequency = 1;
  static constexpr int kMaxFrequency = 32;

  // "geodesic:F", F in [1, 32]. Throws InvalidArgument.
  static Dome from_spec(std::string_view spec);
  static Dome geodesic(int frequency);

  std::string spec() const;
  int frequency() const { return frequency_; }
  std::size_t size() const { return cells_.size(); }
  const DomeCell& cell(std::size_t i) const { return cells_[i]; }
  const std::vector<DomeCell>& cells() const { return cells_; }

  // The cell holding a direction (need not be unit): the nearest light. -1 when the direction
  // is below the horizon (z < 0), zero or not finite. Ties go to the lower index.
  int cell_of(const Eigen::Vector3d& dir_enu) const;
  // The same answer by testing every light; for tests and benchmarks.
  int cell_of_brute_force(const Eigen::Vector3d& dir_enu) const;
  // Angular distance (rad) from a unit direction inside cell `cell` to that cell's boundary
  // (its Voronoi edges and the horizon). Exact for a convex cell: the minimum distance to the
  // great circles that bound it, up to 1 deg; beyond that it returns 1 deg (a lower bound).
  // Used to find the pixels that straddle a cell boundary.
  double distance_to_boundary_rad(const Eigen::Vector3d& dir_enu, int cell) const;

 private:
  Dome() = default;
  void build_lookup();
  // Lookup grid over the upper hemisphere's octahedral map
  // (px, py) = (x, y) / (|x| + |y| + z), a G x G grid over [-1, 1]^2.
  int grid_size_ = 0;
  std::vector<std::uint32_t> bin_offsets_;     // G*G + 1 (CSR)
  std::vector<std::uint32_t> bin_candidates_;  // light indices per bin
  std::vector<double> light_xyz_;              // n x 3, contiguous for the inner loop
  int frequency_ = 0;
  std::vector<DomeCell> cells_;
};

}  // namespace skyshade::luminance
