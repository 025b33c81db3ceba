// glTF 2.0 models through tinygltf and skyshade's checks: .gltf (first byte even) or .glb (odd).
// The buffers a .gltf names resolve in the scratch folder, where the fixture building's lies.
#include <fstream>
#include <iterator>
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/runtime/gltf_mesh.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  if (size == 0) return 0;
  // The fixture building's buffer, so that its .gltf seed (URI rewritten to model.bin) loads.
  static const bool bin_written = [] {
    std::ifstream in(SKYSHADE_FIXTURES_DIR "/gltf-building/house.bin", std::ios::binary);
    const std::string bin((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    fuzz::write_scratch("model.bin", bin);
    return true;
  }();
  (void)bin_written;
  const std::string path = fuzz::write_scratch(data[0] % 2 == 0 ? "model.gltf" : "model.glb",
                                               fuzz::text_of(data + 1, size - 1));
  runtime::GltfOptions o;
  o.max_triangles = 1u << 20;  // within the fuzzer's memory limit, not a site's
  o.max_texture_pixels = 1u << 20;
  fuzz::expect_only_skyshade_errors([&] { runtime::read_gltf(path, o); });
  return 0;
}
