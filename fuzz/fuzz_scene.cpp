// Scene files (model placement, shadow planes, proxies); the model beside them is a fixed box.
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/runtime/scene.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  static const bool box_written = [] {
    fuzz::write_scratch("wall.obj",
                        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
                        "f 1 2 3\nf 1 3 4\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 4 3 7\nf 4 7 8\n");
    return true;
  }();
  (void)box_written;
  fuzz::expect_only_skyshade_errors(
      [&] { runtime::read_scene(fuzz::write_scratch("scene.json", fuzz::text_of(data, size))); });
  return 0;
}
