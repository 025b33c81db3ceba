#pragma once
// The basis store (docs/RUNTIME.md, "Basis store"): a versioned binary file of sections, each
// with an FNV-1a-64 checksum, memory-mapped on load. Per plane: C_ij per cell (8-byte
// doubles), a directory of the non-empty (tile, layer, cell) entries with a per-tile scale,
// and the quantised tiles (u8, u16 or fp16; f32 for reference), 64-byte aligned.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::runtime {

enum class Quantisation : std::uint8_t { u8 = 1, u16 = 2, fp16 = 3, f32 = 4 };
Quantisation parse_quantisation(const std::string& name);  // "u8", "u16", "fp16", "f32"; InvalidArgument
std::string to_string(Quantisation q);
std::size_t bytes_per_value(Quantisation q);
// Largest |stored - baked| for a value in [0, 1] in a tile whose largest value is 1:
// u8 1/510, u16 1/131070 (rounding to the per-tile scale), fp16 2^-12 (half an ulp below 1),
// f32 2^-25. With a smaller tile maximum m, u8/u16 errors scale by m. alpha, a weighted mean of
// such values, inherits the bound (docs/RUNTIME.md).
double max_quantisation_error(Quantisation q);

inline constexpr std::uint32_t kBasisFormatVersion = 1;

// One directory entry (24 bytes, little-endian, as stored).
struct TileEntry {
  std::uint32_t cell;
  std::uint32_t tile;     // ty * tiles_x + tx
  std::uint8_t layer;     // 0 model, 1 proxy
  std::uint8_t reserved[3];
  float scale;            // stored value q decodes as q * scale (u8: scale = tile max / 255)
  std::uint64_t offset;   // bytes from the start of this plane's tile data
};
static_assert(sizeof(TileEntry) == 24);

struct PlaneView {
  ShadowPlane plane;
  int tiles_x = 0, tiles_y = 0;
  std::span<const double> cos_weight;     // C_ij, one per cell
  std::span<const TileEntry> entries;     // sorted by (tile, layer, cell)
  std::vector<std::uint32_t> tile_begin;  // tiles_x * tiles_y + 1 offsets into entries
  const std::uint8_t* data = nullptr;     // tile data
  bool has_proxy_layer = false;
};

// Serialises a bake. Throws IoError (write), InvalidArgument (a value outside [0, 1]).
std::vector<std::uint8_t> serialise_basis(const Basis& basis, Quantisation q);
void write_basis(const std::string& path, const Basis& basis, Quantisation q);

class BasisStore {
 public:
  // Memory-maps the file and checks it: ParseError names the file and what is wrong
  // (magic, version, size, a section's checksum or bounds); IoError if it cannot be read.
  static BasisStore open(const std::string& path);
  // The same checks over bytes in memory (they are moved in and owned).
  static BasisStore from_bytes(std::vector<std::uint8_t> bytes, const std::string& name = "<memory>");

  BasisStore(BasisStore&&) noexcept;
  BasisStore& operator=(BasisStore&&) noexcept;
  ~BasisStore();

  const std::string& dome_spec() const;
  std::size_t cells() const;
  int tile_size() const;
  int samples_per_cell() const;
  Quantisation quantisation() const;
  double max_error() const { return max_quantisation_error(quantisation()); }
  std::size_t planes() const;
  const PlaneView& plane(std::size_t j) const;
  const Mesh& model_enu() const;
  const Mesh& proxy_enu() const;
  std::size_t size_bytes() const;
  const std::string& meta_json() const;  // the META section as written
  // Value of texel t (row-major within the tile) of an entry, decoded to float.
  float value(const PlaneView& p, const TileEntry& e, std::size_t t) const;

  struct Impl;

 private:
  explicit BasisStore(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// IEEE binary16 <-> float (round to nearest even); no F16C needed.
std::uint16_t float_to_half(float f);
float half_to_float(std::uint16_t h);

}  // namespace skyshade::runtime
