#pragma once
// The clocks a frame carries (docs/CONVENTIONS.md): int64 nanoseconds.
//  - host monotonic: CLOCK_MONOTONIC, for ordering, rates and latency within one boot;
//  - wall: CLOCK_REALTIME since the Unix epoch (UTC), for the sun and for recordings.
#include <cstdint>

namespace skyshade::capture {

std::int64_t monotonic_now_ns();
std::int64_t wall_now_ns();

// Measures elapsed monotonic time, e.g. for per-stage timings.
class Stopwatch {
 public:
  Stopwatch() : start_ns_(monotonic_now_ns()) {}
  void restart() { start_ns_ = monotonic_now_ns(); }
  std::int64_t elapsed_ns() const { return monotonic_now_ns() - start_ns_; }
  double elapsed_s() const { return static_cast<double>(elapsed_ns()) * 1e-9; }

 private:
  std::int64_t start_ns_;
};

}  // namespace skyshade::capture
