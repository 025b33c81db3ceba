#pragma once
// Where the tests find their data; set per test target in tests/CMakeLists.txt.
#include <string>

namespace skyshade::test {
inline std::string fixtures_dir() { return SKYSHADE_FIXTURES_DIR; }
inline std::string external_dir() { return SKYSHADE_EXTERNAL_DIR; }
}  // namespace skyshade::test
