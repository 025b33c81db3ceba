#pragma once
// The bake (docs/RUNTIME.md): for every shadowing plane j, dome cell i and texel,
//   f_ij = (integral over the cell of max(0, n.d) * blocked(d) dOmega) / (integral of max(0, n.d))
// the cosine-weighted fraction of the cell's light that the virtual model blocks, and per
// (plane, cell) C_ij = (1 / Omega_i) * integral over the cell of max(0, n.d) dOmega, the mean
// cosine: a cell of uniform radiance gives the plane S_i * C_ij. The paper's basis image is
// Ibasis_ij = C_ij * f_ij. With proxy geometry, a second layer d_ij holds the fraction the proxy
// already blocks (rays the proxy blocks do not count in f).
#include <cstdint>
#include <functional>
#include <string>
#include <optional>
#include <vector>

#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::runtime {

struct BakeOptions {
  int samples_per_cell = 16;  // rays per texel and cell: Latin-hypercube stratified directions over
                              // the cell polygon, each from its own jittered position in the texel
  int tile_size = 64;         // texels a side; (cell, tile) pairs with no shadow are not stored
  int threads = 0;            // 0: std::thread::hardware_concurrency()
  std::uint64_t seed = 1;     // same seed -> same bytes, whatever the thread count
  bool packets = true;        // rtcOccluded16 packets; false: one rtcOccluded1 per ray (benchmark)
  std::function<void(double fraction_done)> progress;  // called from the calling thread
  void validate() const;  // InvalidArgument
};

struct BakedTile {
  std::uint32_t cell = 0;
  std::uint32_t tile = 0;   // ty * tiles_x + tx
  std::uint8_t layer = 0;   // 0: blocked by the model (f), 1: blocked by the proxy (d)
  std::vector<float> values;  // tile_size^2, row-major (row = v); texels off the plane are 0
};

struct BakedPlane {
  ShadowPlane plane;
  int tiles_x = 0, tiles_y = 0;
  std::vector<double> cos_weight;  // C_ij per cell (0: the cell is below the plane's horizon)
  std::vector<BakedTile> tiles;    // sorted by (tile, layer, cell)
};

struct BakeStats {
  double seconds = 0;
  std::uint64_t rays = 0;
  double rays_per_s = 0;      // wall clock
  double cpu_seconds = 0;     // summed over tracing threads
  double rays_per_cpu_s = 0;  // per core, whatever else the machine is doing
  std::uint64_t pairs = 0;               // (plane, cell, tile)
  std::uint64_t pairs_below_horizon = 0;
  std::uint64_t pairs_culled = 0;        // no ray from the tile within the cell can reach the model
  std::uint64_t pairs_traced_empty = 0;  // traced, no shadow found
  std::uint64_t tiles_stored = 0;
  int threads = 0;
};

struct Basis {
  std::string dome_spec;
  std::size_t cells = 0;
  int tile_size = 64;
  int samples_per_cell = 0;
  std::uint64_t seed = 0;
  Mesh model_enu, proxy_enu;  // kept for the sun's shadow rays at run time
  std::vector<BakedPlane> planes;
  BakeStats stats;
};

Basis bake(const Scene& scene, const luminance::Dome& dome, const BakeOptions& options = {});

// Samples a cell uniformly by area: (u1, u2) in [0,1)^2 -> a unit direction inside the cell.
// Area-preserving (Arvo 1995 on the cell's fan of spherical triangles; a Radiance patch, bounded
// by parallels, is uniform in azimuth and sin(elevation) over its exact bounds), so a stratified
// (u1, u2) gives stratified directions.
class CellSampler {
 public:
  explicit CellSampler(const luminance::DomeCell& cell);
  Eigen::Vector3d sample(double u1, double u2) const;
  // Mean of max(0, n.d) over the cell by a deterministic midpoint rule on a k x k grid
  // (a cross-check of exact_mean_cosine).
  double mean_cosine(const Eigen::Vector3d& n, int k = 64) const;
  // The same, exactly: the polygon clipped to n.d >= 0 (a great circle), then Lambert's
  // formula (1/2) sum_k theta_k n.(unit normal of edge k), over the cell's solid angle. A Radiance
  // patch wholly in front of n: the closed-form integral over its exact bounds; one that n.d = 0
  // cuts: its outline polygon (within 1e-6 of the patch, dome.hpp).
  static double exact_mean_cosine(const luminance::DomeCell& cell, const Eigen::Vector3d& n);

 private:
  struct Tri {
    Eigen::Vector3d a, b, c;
    double area, alpha, cos_c, sin_alpha, cos_alpha;
  };
  std::vector<Tri> tris_;
  std::vector<double> cdf_;
  std::optional<luminance::DomeBand> band_;
};

}  // namespace skyshade::runtime
