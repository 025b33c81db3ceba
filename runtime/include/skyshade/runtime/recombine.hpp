#pragma once
// Per-frame recombination (docs/RUNTIME.md): per plane j, texel and channel c
//   alpha = (sum_i S_ic C_ij f_ij + E_c cos * shadow) / (sum_i S_ic C_ij (1 - d_ij) + E_c cos * (1 - shadow_proxy))
// the fraction of the plane's sky + sun irradiance the virtual model removes (0 where the
// denominator is 0), in [0, 1]. The sun's shadow is ray-cast at its true direction, its edge
// texels resampled over texel and disc (the penumbra), and kept while the sun stands still.
#include <array>
#include <cstdint>
#include <cstddef>
#include <memory>
#include <new>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/sky.hpp"
#include "skyshade/runtime/basis_store.hpp"

namespace skyshade::runtime {

// One frame of sky as recombination reads it: a view of the luminance module's sky
// (luminance::Sky, docs/LUMINANCE.md), its dome, S_rgb and sun.
struct SkyFrame {
  std::string dome_spec;
  std::vector<std::array<double, 3>> S_rgb;  // per cell, lux per channel
  bool sun_visible = false;
  Eigen::Vector3d sun_dir_enu = Eigen::Vector3d::UnitZ();
  double sun_illuminance_lux = 0;  // direct normal; the same in R, G, B (the JSON has no sun colour)
  void validate() const;           // InvalidArgument: non-finite or negative S, non-unit sun dir
  static SkyFrame of(const luminance::Sky& sky);  // validated
};
// Reads skyshade-sky JSON through luminance::read_sky_json / parse_sky_json (their errors).
SkyFrame read_sky(const std::string& path);
SkyFrame parse_sky(const std::string& json_text, const std::string& name);

// The sums' kernel: automatic picks AVX-512, else AVX2 + FMA, by what the CPU has (checked at
// run time), else the portable scalar code; asking for one the CPU lacks is an InvalidArgument.
enum class RecombineKernel : std::uint8_t { automatic, scalar, avx2, avx512 };
std::string to_string(RecombineKernel k);
RecombineKernel parse_recombine_kernel(const std::string& name);  // InvalidArgument
bool kernel_supported(RecombineKernel k);  // this CPU runs it (automatic and scalar: always)


struct RecombineOptions {
  double negligible_relative = 1e-4;  // skip cell i when max_c S_ic C_ij < this * sum over cells
  double unchanged_relative = 0;      // reuse the last result when every S and the sun moved less
                                      // than this times the largest S (0: only when identical)
  bool sun = true;                    // the sun's exact term (ray cast at its true direction)
  // Rays per texel near the sun's shadow edges, spread over the texel and the sun's disc so that
  // edge texels get the penumbra's partial share (1: one ray per texel centre, a hard edge).
  int sun_edge_samples = 16;
  // Keep the sun's mask while the sun's move shifts its shadows by at most this many texels
  // (estimated from the model's reach up the ray); 0: cast every frame.
  double sun_reuse_texels = 0.05;
  // Beyond that, while the move shifts its shadows by at most this many texels, recast only the
  // texels within that shift (plus the penumbra) of the last mask's edges: no other texel's ray
  // can have crossed an edge (docs/RUNTIME.md "Sun band recast"). 0: the whole mask every time.
  double sun_band_max_texels = 8;
  std::vector<bool> plane_visible;    // empty: all; else one flag per plane (the view's planes)
  int threads = 0;                    // 0: hardware concurrency
  RecombineKernel kernel = RecombineKernel::automatic;
  // SIMD kernels: copy the streamed strips once, at construction, in the order the sums read
  // them (one forward run per strip instead of one stream per entry; costs a copy of the
  // streamed bytes in memory). Results are bit-identical either way.
  bool packed_layout = true;
  void validate() const;
};

struct RecombineStats {
  std::uint64_t cells_used = 0, cells_skipped_negligible = 0, cells_below_horizon = 0;  // summed over planes
  std::uint64_t entries_used = 0, entries_skipped = 0;  // stored tiles read / skipped with their cell
  std::uint64_t tiles_empty = 0;                        // tiles with nothing stored: alpha 0
  std::uint64_t tiles_empty_kept = 0;  // of those, already 0 from an earlier frame: not rewritten
  std::uint64_t planes_skipped_view = 0;
  std::uint64_t sun_rays = 0;
  std::uint64_t sun_edge_texels = 0;    // resampled over texel and disc
  std::uint64_t sun_masks_reused = 0;   // planes whose sun mask was kept from the last cast
  std::uint64_t sun_masks_band = 0;     // planes whose sun mask was recast in a band around its edges
  std::uint64_t sun_band_texels = 0;    // texels in those bands (the rest kept their values)
  std::uint64_t bytes_read = 0;  // tile data only: the strips streamed
  // Strips (256 texels of a 64 x 64 tile) of the entries used: streamed through the sums, one
  // constant value added once, or all zero and skipped (classified when the Recombiner is built).
  std::uint64_t strips_streamed = 0, strips_constant = 0, strips_zero = 0;
  double skipped_weight_fraction = 0;  // largest over planes: bound on the alpha error the skip adds
  bool reused = false;                 // the sky had not changed: previous images returned
  std::uint64_t frames_reused = 0;     // over the Recombiner's life
  double ms_sum = 0, ms_sun = 0, ms_total = 0;
  std::string kernel;  // "avx512", "avx2" or "scalar": what the sums ran on
  bool packed_layout = false;  // the sums read the packed copy (RecombineOptions::packed_layout)
  std::uint64_t tiles_planned = 0;  // packed tiles with every cell used: summed from their plan
};

// Storage aligned to a cache line (64 bytes), for the alpha images: each 64-texel row of a tile
// (384 bytes) then covers whole lines, so the non-temporal writes need no ordinary stores at
// its ends (a misaligned row left a partial line at each, read for ownership and shared with
// the neighbouring tile's row).
template <typename T>
struct CacheLineAllocator {
  using value_type = T;
  static constexpr std::align_val_t kAlignment{64};
  CacheLineAllocator() = default;
  template <typename U>
  CacheLineAllocator(const CacheLineAllocator<U>&) noexcept {}
  T* allocate(std::size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), kAlignment)); }
  void deallocate(T* p, std::size_t) noexcept { ::operator delete(p, kAlignment); }
  template <typename U>
  bool operator==(const CacheLineAllocator<U>&) const noexcept { return true; }
};

// alpha of one plane, stored as unorm16 (value / 65535): half the bytes of float, which the
// frame writes every time (8 planes of 512 x 512: 12.6 MB instead of 25.2), and the texture
// format the compositor samples directly. Rounding to nearest costs at most 0.5 / 65535 =
// 7.6e-6, 1/256 of the 0.5/255 budget; every kernel rounds the same float to the same value.
struct PlaneImage {
  static constexpr float kUnorm = 65535.f;
  int columns = 0, rows = 0;
  std::vector<std::uint16_t, CacheLineAllocator<std::uint16_t>> alpha_unorm16;  // rows x columns x 3, row-major (row = v), interleaved R, G, B
  float value(std::size_t k) const { return static_cast<float>(alpha_unorm16[k]) / kUnorm; }
  float at(int column, int row, int c) const {
    return value((static_cast<std::size_t>(row) * static_cast<std::size_t>(columns) + static_cast<std::size_t>(column)) * 3 +
                 static_cast<std::size_t>(c));
  }
  std::vector<float> alpha_float() const;  // decoded, same layout
};

// alpha in [0, 1] (NaN: 0) to unorm16, rounded to nearest (even), as the SIMD kernels round.
std::uint16_t to_unorm16(float alpha);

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
  friend struct RecombinerAccess;  // runtime's own code reaching Impl (defined in recombine.cpp)
  struct Impl;
  std::unique_ptr<Impl> impl_;
  RecombineOptions options_;
  RecombineStats stats_;
};

}  // namespace skyshade::runtime
