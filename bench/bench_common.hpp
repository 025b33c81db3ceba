#pragma once
// Shared helpers for the benchmarks: best-of-N timing, clocks, quantiles, the command line and
// a child command's output. Benchmarks print ratios beside absolute times (machines are noisy);
// none of this is in a pass/fail test.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <stdexcept>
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

// Seconds on the steady clock (from an arbitrary origin: for differences).
inline double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// This process's CPU time so far (user + system), in seconds.
inline double cpu_s() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
         static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec) * 1e-6;
}

// The sample's value of rank round(q (n - 1)) (no interpolation); NaN when it is empty.
inline double nearest_rank_quantile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5))];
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

// The word after `name` on the command line, or `fallback` when it is absent.
inline std::string option_or(int argc, char** argv, const char* name, const std::string& fallback) {
  const char* v = option(argc, argv, name);
  return v ? v : fallback;
}

// The integer after `name` on the command line (std::stoi: throws on a bad one), or `fallback`.
inline int int_option(int argc, char** argv, const char* name, int fallback) {
  const char* v = option(argc, argv, name);
  return v ? std::stoi(v) : fallback;
}

inline bool has_flag(int argc, char** argv, const char* flag) {
  for (int i = 1; i < argc; ++i)
    if (std::string(argv[i]) == flag) return true;
  return false;
}

// The last line that `command` (run by the shell) writes to stdout, without its line break;
// throws when it cannot be started or exits non-zero. For a child that ends with a JSON line.
inline std::string last_line_of(const std::string& command) {
  std::string out;
  FILE* p = popen(command.c_str(), "r");
  if (!p) throw std::runtime_error("cannot run: " + command);
  char buf[4096];
  while (std::fgets(buf, sizeof buf, p)) out += buf;
  const int rc = pclose(p);
  if (rc != 0) throw std::runtime_error("failed (" + std::to_string(rc) + "): " + command);
  const auto end = out.find_last_not_of('\n');
  const auto start = out.rfind('\n', end);
  const std::size_t from = start == std::string::npos ? 0 : start + 1;
  return out.substr(from, end - from + 1);
}

}  // namespace skyshade::bench
