// corners.vnl (mrcal's corner cache) in each of the three column readings.
#include "fuzz_support.hpp"
#include "skyshade/calib/corners_vnl.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade::calib;
  if (size == 0) return 0;
  CornersVnlReadOptions o;
  o.column = static_cast<VnlColumn>(data[0] % 3);  // kAuto, kLevel, kWeight
  if (data[0] & 4) o.imager_width_px = 640, o.imager_height_px = 480;
  if (data[0] & 8) o.points_per_view = 4;
  skyshade::fuzz::expect_only_skyshade_errors(
      [&] { parse_corners_vnl(skyshade::fuzz::text_of(data + 1, size - 1), o, "fuzz.vnl"); });
  return 0;
}
