// A recording's session.json and a camera's index (data.csv), split at the first line "--8<--".
// Both readers run on it: the replay's index reader and `recording check`.
#include <filesystem>
#include <string>

#include "fuzz_support.hpp"
#include "skyshade/capture/recording.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  const std::string_view text = fuzz::text_of(data, size);
  const std::string_view cut = "\n--8<--\n";
  const std::size_t at = text.find(cut);
  const std::string_view session = text.substr(0, at);
  const std::string_view index = at == std::string_view::npos ? std::string_view() : text.substr(at + cut.size());
  static const std::string dir = [] {
    std::filesystem::create_directories(fuzz::scratch_dir() + "/rec/cam0/data");
    return fuzz::scratch_dir() + "/rec";
  }();
  fuzz::write_scratch("rec/session.json", session);
  fuzz::write_scratch("rec/cam0/data.csv", index);
  fuzz::expect_only_skyshade_errors([&] { capture::read_recording_index(dir); });
  fuzz::expect_only_skyshade_errors([&] { capture::check_recording(dir); });
  return 0;
}
