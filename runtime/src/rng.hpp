#pragma once
// Counter-based random numbers: one stream per (seed, a, b, c), so results do not depend on
// which thread draws them or in which order.
#include <cstdint>
#include <utility>
#include <vector>

namespace skyshade::runtime {

inline std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

class Rng {
 public:
  Rng(std::uint64_t seed, std::uint64_t a, std::uint64_t b, std::uint64_t c)
      : s_(splitmix64(splitmix64(splitmix64(seed ^ splitmix64(a)) ^ b) ^ c)) {}
  std::uint64_t next() { return splitmix64(s_++); }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }  // [0, 1)
  template <typename T>
  void shuffle(std::vector<T>& v) {
    for (std::size_t k = v.size(); k > 1; --k) std::swap(v[k - 1], v[next() % k]);
  }

 private:
  std::uint64_t s_;
};

}  // namespace skyshade::runtime
