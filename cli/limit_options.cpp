#include "limit_options.hpp"

#include <cstdint>
#include <vector>

namespace skyshade::cli {
namespace {

struct LimitOption {
  const char* option;        // without "--"
  const char* limit;         // the ResourceLimits field, as LimitExceeded names it
  std::uint64_t ResourceLimits::*field;
  std::uint64_t min, max;    // of the option's value
  std::uint64_t unit;        // bytes per unit of the option's value
};

// Upper bounds: what each counter can hold without overflowing a product downstream
// (tinygltf's 32-bit indices for triangles), not what a site needs.
const std::vector<LimitOption>& limit_options() {
  static const std::vector<LimitOption> options = {
      {"max-file-mb", "max_file_bytes", &ResourceLimits::max_file_bytes, 1, std::uint64_t{1} << 24, std::uint64_t{1} << 20},
      {"max-image-pixels", "max_image_pixels", &ResourceLimits::max_image_pixels, 64, 1'000'000'000'000, 1},
      {"max-triangles", "max_triangles", &ResourceLimits::max_triangles, 1, 0xFFFFFFFFull / 3, 1},
      {"max-texel-cells", "max_texel_cells", &ResourceLimits::max_texel_cells, 1, std::uint64_t{1} << 50, 1},
      {"max-knots", "max_knots", &ResourceLimits::max_knots, 16, 1'000'000, 1},
      {"max-frames", "max_frames", &ResourceLimits::max_frames, 1, std::uint64_t{1} << 40, 1},
  };
  return options;
}

}  // namespace

const char* const kLimitOptionsHelp =
    "Resource limits (every command; defaults a real site never reaches; an input beyond one is\n"
    "refused naming the limit and its option):\n"
    "  --max-file-mb N       every file read (default: each format's own cap, 1 MB for a board\n"
    "                        file to 4 GB for an OBJ)\n"
    "  --max-image-pixels N  one decoded image (100000000)\n"
    "  --max-triangles N     a model or proxy (16777216)\n"
    "  --max-texel-cells N   a bake's plane texels x dome cells (17179869184)\n"
    "  --max-knots N         a splined model's Nx x Ny in a calibration (2500)\n"
    "  --max-frames N        frames in one recording (100000000)\n";

ResourceLimits take_limit_options(Argv& argv) {
  ResourceLimits limits = resource_limits();
  Argv rest;
  for (std::size_t i = 0; i < argv.size(); ++i) {
    const LimitOption* match = nullptr;
    std::string text;
    bool has_text = false;
    for (const auto& o : limit_options()) {
      const std::string name = std::string("--") + o.option;
      if (argv[i] == name) {
        match = &o;
        if (i + 1 < argv.size()) text = argv[++i], has_text = true;
      } else if (argv[i].rfind(name + "=", 0) == 0) {
        match = &o;
        text = argv[i].substr(name.size() + 1), has_text = true;
      }
      if (match) break;
    }
    if (!match) {
      rest.push_back(argv[i]);
      continue;
    }
    const std::string what = std::string("--") + match->option;
    if (!has_text) throw UsageError(what + " needs a value");
    const auto value = static_cast<std::uint64_t>(parse_integer(
        text, what, static_cast<std::int64_t>(match->min), static_cast<std::int64_t>(match->max)));
    limits.*(match->field) = value * match->unit;
  }
  argv = std::move(rest);
  return limits;
}

std::string limit_option(const std::string& limit) {
  for (const auto& o : limit_options())
    if (limit == o.limit) return std::string("--") + o.option;
  return "";
}

}  // namespace skyshade::cli
