// Radiometry JSON (the sky camera's response, levels, scale).
#include "fuzz_support.hpp"
#include "skyshade/luminance/radiometry.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  fuzz::expect_only_skyshade_errors([&] {
    const auto m = luminance::RadiometricModel::load(fuzz::write_scratch("radiometry.json", fuzz::text_of(data, size)));
    m.validate();
  });
  return 0;
}
