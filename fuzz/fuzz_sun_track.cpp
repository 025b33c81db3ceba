// Sun-track CSV (the sky camera's sightings of the sun, for the heading).
#include "fuzz_support.hpp"
#include "skyshade/calib/sun_track.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  skyshade::fuzz::expect_only_skyshade_errors(
      [&] { skyshade::calib::parse_sun_track(skyshade::fuzz::text_of(data, size), "fuzz-track.csv"); });
  return 0;
}
