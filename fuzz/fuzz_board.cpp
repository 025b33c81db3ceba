// Board definitions: skyshade's JSON (first byte even) and Kalibr's target YAML (odd).
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/calib/board.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  if (size == 0) return 0;
  const std::string_view text = fuzz::text_of(data + 1, size - 1);
  fuzz::expect_only_skyshade_errors([&] {
    const calib::BoardDefinition b = data[0] % 2 == 0
                                         ? calib::board_from_json(std::string(text), "fuzz-board.json")
                                         : calib::import_kalibr_target(fuzz::write_scratch("target.yaml", text));
    calib::board_to_json(b);  // what loads must also finalize and write
  });
  return 0;
}
