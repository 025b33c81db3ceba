#pragma once
// Per-frame recombination (docs/RUNTIME.md): per plane j, texel and channel c
//   alpha = (sum_i S_ic C_ij f_ij + E_c cos * shadow) / (sum_i S_ic C_ij (1 - d_ij) + E_c cos * (1 - shadow_proxy))
// the fraction of the plane's sky + sun irradiance the virtual model removes (0 where the
// denominator is 0), in [0, 1]. The sun's shadow is ray-cast each frame at its true direction.
#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/runtime/basis_store.hpp"

namespace skyshade::runtime {

// One frame of sky: the luminance module's output (docs/LUMINANCE.md).
struct SkyFrame {
  std::string dome_spec;
  std::vector<std::array<double, 3>> S_rgb;  // per cell, lux per channel
  bool sun_visible = false;
  Eigen::Vector3d sun_dir_enu = Eigen::Vector3d::UnitZ();
  double sun_illuminance_lux = 0;  // direct normal; the same in R, G, B (the JSON has no sun colour)
  void validate() const;           // InvalidArgument: non-finite or negative S, non-unit sun dir
};
// Reads skyshade-sky JSON. IoError, ParseError (fields missing or of the wrong type).
SkyFrame read_sky(const std::string& path);
SkyFrame parse_sky(const std::string& json_text, const std::string& name);

struct RecombineOptions {
  double negligible_relative = 1e-4;  // skip cell i when max_c S_ic C_ij < this * sum over cells
  double unchanged_relative = 0;      // reuse the last result when every S and the sun moved less
                                      // than this times the largest S (0: only when identical)
  bool sun = true;                    // the sun's exact term (ray cast per frame)
  std::vector<bool> plane_visible;    // empty: all; else one flag per plane (the view's planes)
  int threads = 0;                    // 0: hardware concurrency
  void validate() const;
};

struct RecombineStats {
  std::uint64_t cells_used = 0, cells_skipped_negligible = 0, cells_below_horizon = 0;  // summed over planes
  std::uint64_t entries_used = 0, entries_skipped = 0;  // stored tiles read / skipped with their cell
  std::uint64_t tiles_empty = 0;                        // tiles with nothing stored: alpha filled
  std::uint64_t planes_skipped_view = 0;
  std::uint64_t sun_rays = 0;
  std::uint64_t bytes_read = 0;  // tile data only
  double skipped_weight_fraction = 0;  // largest over planes: bound on the alpha error the skip adds
  bool reused = false;                 // the sky had not changed: previous images returned
  std::uint64_t frames_reused = 0;     // over the Recombiner's life
  double ms_sum = 0, ms_sun = 0, ms_total = 0;
};

struct PlaneImage {
  int columns = 0, rows = 0;
  std::vector<float> alpha_rgb;  // rows x columns x 3, row-major (row = v), interleaved R, G, B
  float at(int column, int row, int c) const {
    return alpha_rgb[(static_cast<std::size_t>(row) * static_cast<std::size_t>(columns) + static_cast<std::size_t>(column)) * 3 +
                     static_cast<std::size_t>(c)];
  }
};

class Recombiner {
 public:
  // Keeps a reference to the store; builds the Embree scene for the sun's rays.
  explicit Recombiner(const BasisStore& store, RecombineOptions options = {});
  ~Recombiner();
  Recombiner(Recombiner&&) noexcept;

  // Throws InvalidArgument when the sky's dome differs from the basis's (spec or cell count).
  const std::vector<PlaneImage>& run(const SkyFrame& sky);
  const RecombineStats& stats() const { return stats_; }
  const RecombineOptions& options() const { return options_; }
  void set_plane_visible(std::vector<bool> visible);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  RecombineOptions options_;
  RecombineStats stats_;
};

}  // namespace skyshade::runtime
