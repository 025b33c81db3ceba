#pragma once
// The dome shared by luminance/ (S_i per cell) and runtime/ (one basis per cell): the geodesic
// dome, or Radiance's Tregenza / Reinhart sky patches (below).
//
// Geodesic ("geodesic:F"):
// Lights: the vertices of an icosahedron (one vertex at the zenith, one upper-ring vertex due
// north) subdivided at frequency F, normalised to the unit sphere, kept where z >= 0
// (10 F^2 + 2 vertices on the sphere; 5 F of them on the horizon when F is even).
// Cells: the spherical Voronoi cell of each light among the kept lights, clipped at the horizon.
// The cells partition the upper hemisphere exactly; their edges are great-circle arcs, so each
// cell is a convex spherical polygon and its solid angle is exact to rounding.
// Directions are ENU unit vectors (docs/CONVENTIONS.md).
//
// Radiance ("tregenza" = "reinhart:1", "reinhart:MF"): the patches of Radiance's daylight
// coefficients (reinhartb.cal, genskyvec), in Radiance's order without its ground patch (bin 0):
// cell i is Radiance's bin i + 1. Rows of alpha = 90 / (7 MF + 0.5) deg from the horizon up,
// MF * (30, 30, 24, 24, 18, 12, 6) patches in each group of MF rows, then one zenith cap of
// half-angle alpha / 2 (144 MF^2 + 1 cells). In a row of n patches, patch c spans azimuths
// [(c - 0.5), (c + 0.5)] * 360 / n from north clockwise (patch 0 centred on north); its light is
// the centre (mid elevation, mid azimuth), as Radiance's. The patches are bounded by parallels
// (small circles) and meridians, not by great circles: each carries its exact bounds (`band`),
// its solid angle is exact (dphi (sin e1 - sin e0)), cell_of and distance_to_boundary_rad are
// exact, and `polygon` traces the outline with the parallels cut into great-circle chords fine
// enough that polygon and patch differ by < 1e-6 of the patch's solid angle (for code that needs a
// polygon: drawing, the simulator's truth, clipping).
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

namespace skyshade::luminance {

// A patch bounded by two parallels and two meridians (Radiance's), exactly.
struct DomeBand {
  double elevation_lo_rad = 0, elevation_hi_rad = 0;
  // Azimuth from north clockwise: [azimuth_lo_rad, azimuth_hi_rad), lo may be negative (the
  // patch centred on north); hi - lo = 2 pi for the zenith cap.
  double azimuth_lo_rad = 0, azimuth_hi_rad = 0;
  bool operator==(const DomeBand&) const = default;
};

struct DomeCell {
  Eigen::Vector3d dir_enu;               // the light's direction (unit)
  double solid_angle_sr = 0;             // of the clipped Voronoi cell, or the band (exact)
  double radius_rad = 0;                 // largest angle from dir_enu to a point of the cell
  std::vector<Eigen::Vector3d> polygon;  // unit vertices, counter-clockwise seen from above
                                         // (a band's: its outline, see above)
  std::optional<DomeBand> band;          // set for Radiance's patches
};

enum class DomeKind { kGeodesic, kRadiance };

class Dome {
 public:
  static constexpr int kMinFrequency = 1;
  static constexpr int kMaxFrequency = 32;
  // Reinhart MF: 16 gives 36 865 patches (0.35 deg rows), far finer than any sky camera
  // resolves per patch; Radiance's users take 1 to 6.
  static constexpr int kMaxReinhart = 16;

  // "geodesic:F" (F in [1, 32]), "tregenza", "reinhart:MF" (MF in [1, 16]; reinhart:1 is
  // tregenza and its spec() says "tregenza"). Throws InvalidArgument naming the spec.
  static Dome from_spec(std::string_view spec);
  static Dome geodesic(int frequency);
  static Dome reinhart(int mf);

  std::string spec() const;
  DomeKind kind() const { return kind_; }
  // The geodesic frequency F, or Reinhart's MF.
  int frequency() const { return frequency_; }
  std::size_t size() const { return cells_.size(); }
  const DomeCell& cell(std::size_t i) const { return cells_[i]; }
  const std::vector<DomeCell>& cells() const { return cells_; }

  // The cell holding a direction (need not be unit): the nearest light (geodesic; ties go to
  // the lower index) or the patch it lies in (Radiance: a direction on a patch boundary goes to
  // the patch above it or clockwise of it, up to the rounding of its elevation and azimuth).
  // -1 when the direction is below the horizon (z < 0), zero or not finite.
  int cell_of(const Eigen::Vector3d& dir_enu) const;
  // The same answer by testing every light (Radiance: every patch's bounds); for tests and
  // benchmarks.
  int cell_of_brute_force(const Eigen::Vector3d& dir_enu) const;
  // Angular distance (rad) from a unit direction inside cell `cell` to that cell's boundary
  // (its Voronoi edges and the horizon). Exact for a convex cell: the minimum distance to the
  // great circles that bound it, up to 1 deg; beyond that it returns 1 deg (a lower bound).
  // Used to find the pixels that straddle a cell boundary. Radiance patches: the elevation
  // distances to its parallels and the angular distances to its meridians' great circles (a
  // lower bound where the nearest point of the great circle is beyond the patch), also capped at
  // 1 deg.
  double distance_to_boundary_rad(const Eigen::Vector3d& dir_enu, int cell) const;

 private:
  Dome() = default;
  void build_lookup();
  int radiance_cell_of(const Eigen::Vector3d& dir_enu) const;
  double radiance_distance_to_boundary_rad(const Eigen::Vector3d& dir_enu, int cell) const;
  // Lookup grid over the upper hemisphere's octahedral map
  // (px, py) = (x, y) / (|x| + |y| + z), a G x G grid over [-1, 1]^2.
  int grid_size_ = 0;
  std::vector<std::uint32_t> bin_offsets_;     // G*G + 1 (CSR)
  std::vector<std::uint32_t> bin_candidates_;  // light indices per bin
  std::vector<double> light_xyz_;              // n x 3, contiguous for the inner loop
  DomeKind kind_ = DomeKind::kGeodesic;
  int frequency_ = 0;
  std::vector<DomeCell> cells_;
  // Radiance: per row (horizon up), its patch count and the index of its first cell.
  std::vector<int> row_patches_, row_first_;
  double row_height_rad_ = 0;
};

}  // namespace skyshade::luminance
