// Wavefront OBJ models.
#include "fuzz_support.hpp"
#include "skyshade/runtime/mesh.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  skyshade::fuzz::expect_only_skyshade_errors(
      [&] { skyshade::runtime::parse_obj(skyshade::fuzz::text_of(data, size), "fuzz.obj"); });
  return 0;
}
