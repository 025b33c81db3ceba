// probe_overlap: how much register-only work this machine hides under a memory stream, the
// question behind the recombination's bandwidth goal (docs/BENCHMARKS.md, "Can the work hide
// under the stream?"). Two threads each read their half of a 66.6 MB buffer (the u8 frame's
// streamed bytes) in chunks of 9344 bytes (the mean streamed run of one strip), with W rounds
// of 8 independent 16-lane FMAs between chunks (a stand-in for a strip's alpha pass):
//   read          the chunks alone, each line prefetching the one 8 KB on (as the kernel)
//   compute       the work alone
//   both          read a chunk, then its work
//   both, next    read a chunk with no prefetch, then its work, which prefetches the whole next
//                 chunk, a line every few rounds
//   spread        the work spread evenly through the reads of its chunk
//   +NT out, +out "both" that also writes 1792 bytes per chunk (the frame's 12.6 MB of alpha
//                 images per 66.6 MB read), non-temporal or plain stores
// overlap = (read + compute - both) / min(read, compute): 1 hides all of the smaller, 0 none.
// Medians in ms of 12 passes per mode and W, each pass timed by both threads from a common
// start (the slower counts).
//   probe_overlap [W ...]   (default: 20 40 100 400)
#include <immintrin.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <thread>
#include <vector>

#include "bench_common.hpp"

namespace {

// GCC 12's avx512fintrin.h seeds _mm512_reduce_add_ps with _mm512_undefined_*, which
// -Wuninitialized reports inside the header (a false positive, as in runtime/src/recombine.cpp).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"

constexpr std::size_t kBytes = 66600000 & ~std::size_t(63), kChunk = 9344, kAhead = 8192;

enum class Mode { read, compute, both, both_next, spread, both_writes, both_stores };
constexpr std::size_t kOutPerChunk = 1792;  // 12.6 MB of alpha images per 66.6 MB read: 28 lines per chunk
constexpr std::size_t kOutBytes = (kBytes / kChunk + 2) * kOutPerChunk;

struct Work {
  __m512 a[8];
};

__attribute__((target("avx512f"))) inline void rounds(Work& w, int n, __m512 m, __m512 x) {
  for (int r = 0; r < n; ++r)
    for (auto& v : w.a) v = _mm512_fmadd_ps(v, m, x);
}

// One thread's half: returns a value that depends on every load and FMA (kept by the caller).
__attribute__((target("avx512f"))) float run_half(const unsigned char* p, std::size_t n, Mode mode, int W, unsigned char* out) {
  Work w;
  for (int i = 0; i < 8; ++i) w.a[i] = _mm512_set1_ps(1.f + static_cast<float>(i));
  const __m512 m = _mm512_set1_ps(0.999f), x = _mm512_set1_ps(1e-3f);
  __m512i acc = _mm512_setzero_si512();
  for (std::size_t c = 0; c < n; c += kChunk) {
    const std::size_t e = std::min(n, c + kChunk), lines = (e - c) / 64;
    if (mode == Mode::spread) {
      const int per = static_cast<int>((static_cast<std::size_t>(W) + lines - 1) / lines);
      int done = 0;
      for (std::size_t i = c; i + 64 <= e; i += 64) {
        _mm_prefetch(reinterpret_cast<const char*>(p + i) + kAhead, _MM_HINT_T0);
        acc = _mm512_xor_si512(acc, _mm512_loadu_si512(p + i));
        const int now = std::min(per, W - done);
        rounds(w, now, m, x);
        done += now;
      }
      continue;
    }
    if (mode != Mode::compute)
      for (std::size_t i = c; i + 64 <= e; i += 64) {
        if (mode != Mode::both_next) _mm_prefetch(reinterpret_cast<const char*>(p + i) + kAhead, _MM_HINT_T0);
        acc = _mm512_xor_si512(acc, _mm512_loadu_si512(p + i));
      }
    if (mode == Mode::read) continue;
    if (mode == Mode::both_next) {  // the next chunk, a line every few rounds
      const std::uintptr_t from = reinterpret_cast<std::uintptr_t>(p) + e, to = from + kChunk;
      std::uintptr_t a = from;
      const int step = std::max(1, W / static_cast<int>(std::max<std::uintptr_t>(1, (to - from) / 64)));
      for (int r = 0; r < W; r += step) {
        rounds(w, std::min(step, W - r), m, x);
        if (a < to) _mm_prefetch(reinterpret_cast<const char*>(a), _MM_HINT_T0), a += 64;
      }
      for (; a < to; a += 64) _mm_prefetch(reinterpret_cast<const char*>(a), _MM_HINT_T0);
    } else {
      rounds(w, W, m, x);
    }
    if (mode == Mode::both_writes || mode == Mode::both_stores) {
      for (std::size_t o = 0; o < kOutPerChunk; o += 64, out += 64) {
        const __m512 v = w.a[(o / 64) % 8];
        if (mode == Mode::both_writes)
          _mm512_stream_ps(reinterpret_cast<float*>(out), v);
        else
          _mm512_store_ps(reinterpret_cast<float*>(out), v);
      }
    }
  }
  _mm_sfence();
  __m512 s = _mm512_castsi512_ps(acc);
  for (const auto& v : w.a) s = _mm512_add_ps(s, v);
  return _mm512_reduce_add_ps(s);
}

#pragma GCC diagnostic pop

double pass_ms(const unsigned char* buf, unsigned char* out, Mode mode, int W) {
  std::atomic<bool> go{false};
  std::atomic<int> ready{0};
  double ms[2] = {0, 0};
  float keep[2] = {0, 0};
  const auto half = [&](int t) {
    ready.fetch_add(1);
    while (!go.load(std::memory_order_acquire)) {
    }
    const auto t0 = std::chrono::steady_clock::now();
    keep[t] = run_half(buf + static_cast<std::size_t>(t) * (kBytes / 2), kBytes / 2, mode, W, out + static_cast<std::size_t>(t) * kOutBytes / 2);
    ms[t] = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  };
  std::thread helper(half, 1);
  while (ready.load() < 1) {
  }
  go.store(true, std::memory_order_release);
  half(0);
  helper.join();
  skyshade::bench::keep(keep);
  return std::max(ms[0], ms[1]);
}

}  // namespace

int main(int argc, char** argv) {
  if (!__builtin_cpu_supports("avx512f")) {
    std::fprintf(stderr, "probe_overlap: this CPU has no AVX-512F\n");
    return 1;
  }
  std::vector<int> works;
  for (int i = 1; i < argc; ++i) {
    char* end = nullptr;
    const long v = std::strtol(argv[i], &end, 10);
    if (!end || *end || v < 1 || v > 100000) {
      std::fprintf(stderr, "probe_overlap: W must be an integer in [1, 100000], got '%s'\n", argv[i]);
      return 2;
    }
    works.push_back(static_cast<int>(v));
  }
  if (works.empty()) works = {20, 40, 100, 400};
  std::vector<unsigned char> buf(kBytes + 2 * kChunk + kAhead, 1);
  auto* out = static_cast<unsigned char*>(std::aligned_alloc(64, kOutBytes + 64));
  std::memset(out, 0, kOutBytes + 64);
  const Mode modes[] = {Mode::read, Mode::compute, Mode::both, Mode::both_next, Mode::spread, Mode::both_writes, Mode::both_stores};
  std::printf("2 threads, %.1f MB in chunks of %zu bytes; medians of 12 passes, ms\n", double(kBytes) / 1e6, kChunk);
  std::printf("%6s %8s %8s %8s %11s %8s   overlap: both  both,next  spread   %8s %8s\n", "W", "read", "compute", "both",
              "both,next", "spread", "+NT out", "+out");
  for (const int W : works) {
    double med[7];
    for (std::size_t k = 0; k < 7; ++k) {
      std::vector<double> v;
      for (int r = 0; r < 12; ++r) v.push_back(pass_ms(buf.data(), out, modes[k], W));
      med[k] = skyshade::bench::quartiles(v).median;
    }
    const auto overlap = [&](double t) { return (med[0] + med[1] - t) / std::min(med[0], med[1]); };
    std::printf("%6d %8.2f %8.2f %8.2f %11.2f %8.2f   %13.2f %10.2f %7.2f   %8.2f %8.2f\n", W, med[0], med[1], med[2], med[3], med[4],
                overlap(med[2]), overlap(med[3]), overlap(med[4]), med[5], med[6]);
  }
  std::free(out);
  return 0;
}
