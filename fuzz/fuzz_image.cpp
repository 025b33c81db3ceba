// Images through the decoders detect and luminance use (OpenCV's, behind skyshade's header
// probe and pixel cap).
#include "fuzz_support.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/luminance/image.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  const std::string path = fuzz::write_scratch("image", fuzz::text_of(data, size));
  fuzz::expect_only_skyshade_errors([&] { calib::load_gray_image(path, 1u << 22); });
  fuzz::expect_only_skyshade_errors([&] { luminance::read_image16(path); });
  return 0;
}
