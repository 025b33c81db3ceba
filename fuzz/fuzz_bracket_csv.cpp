// Bracket CSV (exposure list); its images are one fixed 8x8 PNG beside it, or whatever it names.
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/luminance/image.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  static const bool image_written = [] {
    luminance::Image16 im;
    im.width = im.height = 8;
    im.channels = 1;
    im.data.assign(64, 1000);
    luminance::write_png16(fuzz::scratch_dir() + "/a.png", im);
    return true;
  }();
  (void)image_written;
  fuzz::expect_only_skyshade_errors(
      [&] { luminance::read_bracket_csv(fuzz::write_scratch("bracket.csv", fuzz::text_of(data, size))); });
  return 0;
}
