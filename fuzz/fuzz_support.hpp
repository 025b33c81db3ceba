#pragma once
// Shared by the libFuzzer targets (docs/FUZZING.md). Each target hands the fuzzer's bytes to one
// reader. skyshade::Error is the expected answer to bad input; anything else escaping (another
// exception, a signal, a sanitizer report, a leak, a timeout or an out-of-memory) is a finding.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <string>
#include <string_view>

#include "skyshade/error.hpp"

namespace skyshade::fuzz {

inline std::string_view text_of(const std::uint8_t* data, std::size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

// A scratch folder of this process for the readers that take a path (one per process, so
// parallel fuzzing jobs do not share files).
inline const std::string& scratch_dir() {
  static const std::string dir = [] {
    std::string pattern = "/tmp/skyshade-fuzz-XXXXXX";
    if (!::mkdtemp(pattern.data())) std::abort();
    return pattern;
  }();
  return dir;
}

// Writes bytes to scratch_dir()/name and returns the path.
inline std::string write_scratch(const std::string& name, std::string_view bytes) {
  const std::string path = scratch_dir() + "/" + name;
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!f) std::abort();  // the harness itself failed, not the reader
  return path;
}

// Runs `read` and swallows skyshade's own errors, the documented answer to hostile input.
template <typename F>
void expect_only_skyshade_errors(F&& read) {
  try {
    read();
  } catch (const skyshade::Error&) {
  }
}

}  // namespace skyshade::fuzz
