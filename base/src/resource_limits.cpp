#include "skyshade/base/resource_limits.hpp"

#include "skyshade/error.hpp"

namespace skyshade {
namespace {
ResourceLimits& current() {
  static ResourceLimits limits;
  return limits;
}
}  // namespace

void ResourceLimits::validate() const {
  const auto positive = [](std::uint64_t v, const char* name) {
    if (v == 0) throw InvalidArgument(std::string("resource limit ") + name + " must be at least 1, got 0");
  };
  positive(max_image_pixels, "max_image_pixels");
  positive(max_triangles, "max_triangles");
  positive(max_texel_cells, "max_texel_cells");
  positive(max_knots, "max_knots");
  positive(max_frames, "max_frames");
}

const ResourceLimits& resource_limits() { return current(); }

void set_resource_limits(const ResourceLimits& limits) {
  limits.validate();
  current() = limits;
}

std::uint64_t file_size_cap(std::uint64_t format_default_bytes) {
  const std::uint64_t set = current().max_file_bytes;
  return set ? set : format_default_bytes;
}

}  // namespace skyshade
