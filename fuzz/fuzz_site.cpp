// Site files (the survey: origin, control points, tags, cameras).
#include "fuzz_support.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/calib/site_file.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  skyshade::fuzz::expect_only_skyshade_errors([&] {
    const auto site = skyshade::calib::parse_site_file(skyshade::fuzz::text_of(data, size), "fuzz-site.json",
                                                       skyshade::fuzz::scratch_dir());
    skyshade::calib::surveyed_corners(site);
  });
  return 0;
}
