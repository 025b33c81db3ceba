#pragma once
// Shared helpers for the benchmarks: best-of-N timing and a table printer. Benchmarks print
// ratios beside absolute times (machines are noisy); none of this is in a pass/fail test.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

namespace skyshade::bench {

// Best wall time of `repeats` runs of fn, in seconds.
inline double best_time_s(const std::function<void()>& fn, int repeats = 5) {
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    const auto t1 = std::chrono::steady_clock::now();
    best = std::min(best, std::chrono::duration<double>(t1 - t0).count());
  }
  return best;
}

// Keeps the optimiser from discarding a result.
template <typename T>
inline void keep(const T& value) {
  asm volatile("" : : "g"(&value) : "memory");
}

// The quartiles of a sample (the values at 1/4, 1/2 and 3/4 of it sorted; zeros when empty).
struct Quartiles {
  double q1 = 0, median = 0, q3 = 0;
};
inline Quartiles quartiles(std::vector<double> v) {
  if (v.empty()) return {};
  std::sort(v.begin(), v.end());
  return {v[v.size() / 4], v[v.size() / 2], v[3 * v.size() / 4]};
}

// The word after `name` on the command line, or null when it is absent.
inline const char* option(int argc, char** argv, const char* name) {
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == name) return argv[i + 1];
  return nullptr;
}

inline bool has_flag(int argc, char** argv, const char* flag) {
  for (int i = 1; i < argc; ++i)
    if (std::string(argv[i]) == flag) return true;
  return false;
}

}  // namespace skyshade::bench
