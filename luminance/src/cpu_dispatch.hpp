#pragma once
// The run-time choice of the AVX2 kernels, in one place: the CPU has AVX2 and
// SKYSHADE_DISABLE_AVX2 is unset, empty or "0" (tests set it to run the SSE2 path, like
// OPENCV_CPU_DISABLE). Read at each call, so a test can switch it between calls.
#include <cstdlib>
#include <string_view>

namespace skyshade::luminance::detail {

inline bool avx2_enabled() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  const char* off = std::getenv("SKYSHADE_DISABLE_AVX2");
  return __builtin_cpu_supports("avx2") && !(off && *off && std::string_view(off) != "0");
#else
  return false;
#endif
}

}  // namespace skyshade::luminance::detail
