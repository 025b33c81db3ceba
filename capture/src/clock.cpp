#include "skyshade/capture/clock.hpp"

#include <ctime>

namespace skyshade::capture {
namespace {
std::int64_t read_ns(clockid_t clock) {
  timespec ts{};
  clock_gettime(clock, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}
}  // namespace

std::int64_t monotonic_now_ns() { return read_ns(CLOCK_MONOTONIC); }
std::int64_t wall_now_ns() { return read_ns(CLOCK_REALTIME); }

}  // namespace skyshade::capture
