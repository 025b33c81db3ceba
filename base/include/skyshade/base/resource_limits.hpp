#pragma once
// The process's resource limits (docs/CONVENTIONS.md "Limits"): defaults a real site never
// reaches, so that a hostile or careless input is refused with LimitExceeded (skyshade/error.hpp)
// before it costs gigabytes or hours, never a std::bad_alloc or a swap storm. Process-wide, like
// OpenCV's OPENCV_IO_MAX_IMAGE_PIXELS or a ulimit: the command line's --max-* options set them
// once, before any work starts; a library caller may do the same. Readers take their defaults
// from here, so options structs that carry their own cap (DetectOptions::max_image_pixels,
// GltfOptions::max_triangles) start from these values.
#include <cstdint>
#include <string>

namespace skyshade {

struct ResourceLimits {
  // 0: each format's own cap (a board file 1 MB, a camera model 256 MB, an OBJ 4 GB, ...);
  // otherwise the cap of every file read.
  std::uint64_t max_file_bytes = 0;
  std::uint64_t max_image_pixels = 100'000'000;       // one decoded image (a 10k x 10k frame)
  std::uint64_t max_triangles = std::uint64_t{1} << 24;  // a model or proxy, after reading
  // A bake's shadow planes' texels x the dome's cells: its worst-case memory is 4 bytes per
  // texel-cell and layer (a 4096 x 4096 plane under geodesic:8 is 1.1e10).
  std::uint64_t max_texel_cells = std::uint64_t{1} << 34;
  std::uint64_t max_knots = 2500;          // a splined model's Nx x Ny in a calibration
  std::uint64_t max_frames = 100'000'000;  // frames in one recording (a month at 30 fps)

  // Each must be >= 1 (max_file_bytes: 0 or >= 1); throws InvalidArgument naming the field.
  void validate() const;
};

const ResourceLimits& resource_limits();
// Validates, then replaces the limits. Call before starting threads that read files.
void set_resource_limits(const ResourceLimits& limits);

// The cap for one format: the process's max_file_bytes if set, else the format's own.
std::uint64_t file_size_cap(std::uint64_t format_default_bytes);

}  // namespace skyshade
