// Sky JSON (luminance's S_i, the sun and SH9, read by the renderer).
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/luminance/sky.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  skyshade::fuzz::expect_only_skyshade_errors([&] {
    skyshade::luminance::parse_sky_json(std::string(skyshade::fuzz::text_of(data, size)), "fuzz-sky.json");
  });
  return 0;
}
