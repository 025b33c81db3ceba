#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/testing/recombine_probe.hpp"

#include <cpuid.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <sstream>
#include <type_traits>
#include <utility>

#include <immintrin.h>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "skyshade/base/parallel.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/ray_caster.hpp"

namespace skyshade::runtime {

// ---- Sky input -----------------------------------------------------------------------------

void SkyFrame::validate() const {
  for (std::size_t i = 0; i < S_rgb.size(); ++i)
    for (const double s : S_rgb[i])
      if (!(std::isfinite(s) && s >= 0 && s <= 1e30))
        throw InvalidArgument("sky S_rgb[" + std::to_string(i) + "] = " + format_value(s) +
                              " (must be finite, >= 0 and <= 1e30)");
  if (sun_visible) {
    if (!sun_dir_enu.allFinite() || std::abs(sun_dir_enu.norm() - 1) > 1e-6)
      throw InvalidArgument("sun.dir_enu must be a unit vector, |d| = " + format_value(sun_dir_enu.norm()));
    if (!(std::isfinite(sun_illuminance_lux) && sun_illuminance_lux >= 0 && sun_illuminance_lux <= 1e30))
      throw InvalidArgument("sun.illuminance = " + format_value(sun_illuminance_lux) + " (must be finite, >= 0)");
  }
}

SkyFrame SkyFrame::of(const luminance::Sky& sky) {
  SkyFrame f;
  f.dome_spec = sky.dome_spec;
  f.S_rgb.reserve(sky.cells());
  for (const Eigen::Vector3d& s : sky.S_rgb) f.S_rgb.push_back({s.x(), s.y(), s.z()});
  f.sun_visible = sky.sun.visible;
  if (f.sun_visible) {
    f.sun_dir_enu = sky.sun.dir_enu;
    f.sun_illuminance_lux = sky.sun.illuminance_lux;
  }
  f.validate();
  return f;
}

SkyFrame parse_sky(const std::string& text, const std::string& name) {
  return SkyFrame::of(luminance::parse_sky_json(text, name));
}

SkyFrame read_sky(const std::string& path) { return SkyFrame::of(luminance::read_sky_json(path)); }

bool kernel_supported(RecombineKernel k) {
  // AVX2 + FMA + F16C for the avx2 kernels (fp16 converts with F16C); AVX-512F on top for avx512.
  // F16C from CPUID leaf 1 (ECX bit 29): clang 14's __builtin_cpu_supports does not know "f16c".
  static const bool f16c = [] {
    unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
    return __get_cpuid(1, &eax, &ebx, &ecx, &edx) && (ecx & bit_F16C) != 0;
  }();
  static const bool avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && f16c;
  static const bool avx512 = avx2 && __builtin_cpu_supports("avx512f");
  switch (k) {
    case RecombineKernel::automatic:
    case RecombineKernel::scalar: return true;
    case RecombineKernel::avx2: return avx2;
    case RecombineKernel::avx512: return avx512;
  }
  return false;
}

std::string to_string(RecombineKernel k) {
  switch (k) {
    case RecombineKernel::automatic: return "automatic";
    case RecombineKernel::scalar: return "scalar";
    case RecombineKernel::avx2: return "avx2";
    case RecombineKernel::avx512: return "avx512";
  }
  return "?";
}

std::string to_string(RecombineProbe p) {
  switch (p) {
    case RecombineProbe::full: return "full";
    case RecombineProbe::loads_only_sums: return "loads_only_sums";
    case RecombineProbe::no_loads: return "no_loads";
    case RecombineProbe::loads_only: return "loads_only";
    case RecombineProbe::bookkeeping_only: return "bookkeeping_only";
  }
  return "?";
}

RecombineKernel parse_recombine_kernel(const std::string& name) {
  for (const RecombineKernel k : {RecombineKernel::automatic, RecombineKernel::scalar, RecombineKernel::avx2, RecombineKernel::avx512})
    if (name == to_string(k)) return k;
  throw InvalidArgument("unknown kernel '" + name + "' (automatic, scalar, avx2, avx512)");
}

void RecombineOptions::validate() const {
  if (!(negligible_relative >= 0 && negligible_relative < 1))
    throw InvalidArgument("negligible_relative must be in [0, 1), got " + format_value(negligible_relative));
  if (!(unchanged_relative >= 0 && unchanged_relative < 1))
    throw InvalidArgument("unchanged_relative must be in [0, 1), got " + format_value(unchanged_relative));
  if (threads < 0 || threads > 1024) throw InvalidArgument("threads must be in [0, 1024]");
  if (sun_edge_samples < 1 || sun_edge_samples > 1024)
    throw InvalidArgument("sun_edge_samples must be in [1, 1024], got " + std::to_string(sun_edge_samples));
  if (!(sun_reuse_texels >= 0 && sun_reuse_texels <= 10))
    throw InvalidArgument("sun_reuse_texels must be in [0, 10], got " + format_value(sun_reuse_texels));
  if (!(sun_band_max_texels >= 0 && sun_band_max_texels <= 64))
    throw InvalidArgument("sun_band_max_texels must be in [0, 64], got " + format_value(sun_band_max_texels));
  if (!kernel_supported(kernel))
    throw InvalidArgument("kernel " + to_string(kernel) +
                          " was asked for but this CPU lacks it (AVX2 + FMA + F16C; AVX-512F for avx512): use automatic or scalar");
}

std::uint16_t to_unorm16(float alpha) {
  const float a = alpha > 0.f ? (alpha < 1.f ? alpha : 1.f) : 0.f;  // also maps a NaN to 0
  // cvtss2si rounds by MXCSR (nearest even), as _mm512_cvtps_epi32 and nearbyint do.
  return static_cast<std::uint16_t>(_mm_cvtss_si32(_mm_set_ss(a * PlaneImage::kUnorm)));
}

std::vector<float> PlaneImage::alpha_float() const {
  std::vector<float> out(alpha_unorm16.size());
  for (std::size_t k = 0; k < out.size(); ++k) out[k] = value(k);
  return out;
}

// ---- Kernels -------------------------------------------------------------------------------

namespace {

const float* half_table() {
  static const std::vector<float> table = [] {
    std::vector<float> t(65536);
    for (std::size_t k = 0; k < t.size(); ++k) t[k] = half_to_float(static_cast<std::uint16_t>(k));
    return t;
  }();
  return table.data();
}

// The portable ("scalar") kernels, for CPUs without AVX2 + FMA: acc_c[t] += k_c * value[t]
// over one strip of a tile, the strip length a compile-time constant so that GCC vectorises
// them for the baseline ISA. Four entries at once: one read-modify-write of the accumulators per four inputs, so the
// loads and stores of the accumulators stop bounding the loop.
template <typename Q, std::size_t S>
void accumulate4(const std::uint8_t* const* raw, const float* k, float* __restrict a0, float* __restrict a1,
                 float* __restrict a2) {
  const Q* __restrict q0 = reinterpret_cast<const Q*>(raw[0]);
  const Q* __restrict q1 = reinterpret_cast<const Q*>(raw[1]);
  const Q* __restrict q2 = reinterpret_cast<const Q*>(raw[2]);
  const Q* __restrict q3 = reinterpret_cast<const Q*>(raw[3]);
  for (std::size_t t = 0; t < S; ++t) {
    const float v0 = static_cast<float>(q0[t]), v1 = static_cast<float>(q1[t]), v2 = static_cast<float>(q2[t]),
                v3 = static_cast<float>(q3[t]);
    a0[t] += (k[0] * v0 + k[3] * v1) + (k[6] * v2 + k[9] * v3);
    a1[t] += (k[1] * v0 + k[4] * v1) + (k[7] * v2 + k[10] * v3);
    a2[t] += (k[2] * v0 + k[5] * v1) + (k[8] * v2 + k[11] * v3);
  }
}

template <typename Q, std::size_t S>
void accumulate(const std::uint8_t* raw, const float* k, float* __restrict a0, float* __restrict a1,
                float* __restrict a2) {
  const Q* q = reinterpret_cast<const Q*>(raw);
  const float k0 = k[0], k1 = k[1], k2 = k[2];
  for (std::size_t t = 0; t < S; ++t) {
    const float v = static_cast<float>(q[t]);
    a0[t] += k0 * v;
    a1[t] += k1 * v;
    a2[t] += k2 * v;
  }
}
template <std::size_t S>
void accumulate_fp16(const std::uint8_t* raw, const float* k, float* __restrict a0, float* __restrict a1,
                     float* __restrict a2) {
  const float* table = half_table();
  const std::uint16_t* q = reinterpret_cast<const std::uint16_t*>(raw);
  for (std::size_t t = 0; t < S; ++t) {
    const float v = table[q[t]];
    a0[t] += k[0] * v;
    a1[t] += k[1] * v;
    a2[t] += k[2] * v;
  }
}

template <std::size_t S>
void accumulate_any(Quantisation q, const std::uint8_t* raw, const float* k, float* a0, float* a1, float* a2) {
  switch (q) {
    case Quantisation::u8: accumulate<std::uint8_t, S>(raw, k, a0, a1, a2); break;
    case Quantisation::u16: accumulate<std::uint16_t, S>(raw, k, a0, a1, a2); break;
    case Quantisation::fp16: accumulate_fp16<S>(raw, k, a0, a1, a2); break;
    case Quantisation::f32: accumulate<float, S>(raw, k, a0, a1, a2); break;
  }
}

// AVX2 + FMA (+ F16C for fp16): 32 texels in 12 accumulators at a time over every entry of
// the strip, so each stored value is loaded once and each accumulator is written once per
// strip, not once per entry; the scalar kernels above stay the fallback for other CPUs.
template <typename Q>
__attribute__((target("avx2,fma,f16c"))) inline __m256 load8(const Q* p) {
  if constexpr (std::is_same_v<Q, std::uint8_t>) {
    return _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p))));
  } else if constexpr (std::is_same_v<Q, std::uint16_t>) {
    return _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p))));
  } else {
    return _mm256_loadu_ps(p);
  }
}
__attribute__((target("avx2,fma,f16c"))) inline __m256 load8_half(const std::uint16_t* p) {
  return _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p)));
}

// acc[c * S + t] = sum_m k_m[c] * value_m[t] over `count` entries, 32 texels at a time in 12
// accumulators: entry(t0, m) gives entry m's chunk of texels [64 (t0 / 64), + 64) and its three
// weights; `ahead` bytes on from each chunk are prefetched while it sums.
template <typename Q, bool kHalf, std::size_t S, typename Entry>
__attribute__((target("avx2,fma,f16c"))) inline void stream_chunks_avx2(std::size_t count, float* acc,
                                                                       std::size_t ahead, Entry&& entry) {
  static_assert(S % 64 == 0);
  for (std::size_t t0 = 0; t0 < S; t0 += 32) {
    __m256 a0[4], a1[4], a2[4];
    for (int b = 0; b < 4; ++b) a0[b] = a1[b] = a2[b] = _mm256_setzero_ps();
    for (std::size_t m = 0; m < count; ++m) {
      const auto [bytes, km] = entry(t0, m);
      const Q* q = reinterpret_cast<const Q*>(bytes + (t0 % 64) * sizeof(Q));
      // Dozens of entries are read side by side, more streams than the hardware prefetcher
      // follows: ask for a line ahead (the next strip's, for u8 tiles) while this one sums.
      _mm_prefetch(reinterpret_cast<const char*>(q) + ahead, _MM_HINT_T0);
      const __m256 k0 = _mm256_broadcast_ss(km), k1 = _mm256_broadcast_ss(km + 1), k2 = _mm256_broadcast_ss(km + 2);
      for (int b = 0; b < 4; ++b) {
        __m256 v;
        if constexpr (kHalf)
          v = load8_half(reinterpret_cast<const std::uint16_t*>(q) + 8 * b);
        else
          v = load8<Q>(q + 8 * b);
        a0[b] = _mm256_fmadd_ps(k0, v, a0[b]);
        a1[b] = _mm256_fmadd_ps(k1, v, a1[b]);
        a2[b] = _mm256_fmadd_ps(k2, v, a2[b]);
      }
    }
    for (int b = 0; b < 4; ++b) {
      float* p0 = acc + t0 + 8 * static_cast<std::size_t>(b);
      _mm256_storeu_ps(p0, a0[b]);
      _mm256_storeu_ps(p0 + S, a1[b]);
      _mm256_storeu_ps(p0 + 2 * S, a2[b]);
    }
  }
}

// The entries at data[m], weights k[3m..3m+2]. Entry m's texels [64g, 64g + 64) start at
// data[m] + g * chunk_stride bytes: 64 * sizeof(Q) where an entry's strip is contiguous, larger
// in the packed layout (see PackedStrips).
template <typename Q, bool kHalf, std::size_t S>
__attribute__((target("avx2,fma,f16c"))) void stream_avx2(const std::uint8_t* const* data, const float* k,
                                                         std::size_t count, float* acc, std::size_t chunk_stride,
                                                         std::size_t ahead) {
  stream_chunks_avx2<Q, kHalf, S>(count, acc, ahead, [&](std::size_t t0, std::size_t m) {
    return std::pair<const std::uint8_t*, const float*>(data[m] + (t0 / 64) * chunk_stride, k + 3 * m);
  });
}

// The packed layout's planned run (as stream_planned_avx512 below).
template <typename Q, bool kHalf, std::size_t S>
__attribute__((target("avx2,fma,f16c"))) void stream_planned_avx2(const std::uint8_t* region, std::size_t chunk,
                                                                 const std::uint32_t* member, const float* k,
                                                                 std::size_t count, float* acc) {
  const std::size_t chunk_stride = count * chunk;
  stream_chunks_avx2<Q, kHalf, S>(count, acc, 8192, [&](std::size_t t0, std::size_t m) {
    return std::pair<const std::uint8_t*, const float*>(region + (t0 / 64) * chunk_stride + m * chunk,
                                                        k + 3 * static_cast<std::size_t>(member[m]));
  });
}

// The same with AVX-512 (half the instructions). GCC 12's avx512fintrin.h seeds masked
// conversions with _mm512_undefined_*, which -Wuninitialized reports inside the header (a false
// positive): silenced for these kernels only.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#if !defined(__clang__)  // GCC's own warning; clang does not know it
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
// The sums of `count` entries over S texels, 64 at a time in 12 accumulators of 16 lanes:
// entry(t0, m) gives entry m's chunk of texels [t0, t0 + 64) and its three weights. `ahead`
// bytes on from each chunk are prefetched while it sums.
template <typename Q, bool kHalf, std::size_t S, typename Entry>
__attribute__((target("avx512f,avx2,fma,f16c"))) inline void stream_chunks_avx512(std::size_t count, float* acc,
                                                                                std::size_t ahead, Entry&& entry) {
  static_assert(S % 64 == 0);
  for (std::size_t t0 = 0; t0 < S; t0 += 64) {
    __m512 a0[4], a1[4], a2[4];
    for (int b = 0; b < 4; ++b) a0[b] = a1[b] = a2[b] = _mm512_setzero_ps();
    for (std::size_t m = 0; m < count; ++m) {
      const auto [bytes, km] = entry(t0, m);
      const Q* q = reinterpret_cast<const Q*>(bytes);
      _mm_prefetch(reinterpret_cast<const char*>(q) + ahead, _MM_HINT_T0);
      if constexpr (sizeof(Q) > 1) _mm_prefetch(reinterpret_cast<const char*>(q) + ahead + 64, _MM_HINT_T0);
      const __m512 k0 = _mm512_set1_ps(km[0]), k1 = _mm512_set1_ps(km[1]), k2 = _mm512_set1_ps(km[2]);
      for (int b = 0; b < 4; ++b) {
        __m512 v;
        if constexpr (kHalf)
          v = _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(reinterpret_cast<const std::uint16_t*>(q) + 16 * b)));
        else if constexpr (std::is_same_v<Q, std::uint8_t>)
          v = _mm512_cvtepi32_ps(_mm512_cvtepu8_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(q + 16 * b))));
        else if constexpr (std::is_same_v<Q, std::uint16_t>)
          v = _mm512_cvtepi32_ps(_mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(q + 16 * b))));
        else
          v = _mm512_loadu_ps(q + 16 * b);
        a0[b] = _mm512_fmadd_ps(k0, v, a0[b]);
        a1[b] = _mm512_fmadd_ps(k1, v, a1[b]);
        a2[b] = _mm512_fmadd_ps(k2, v, a2[b]);
      }
    }
    for (int b = 0; b < 4; ++b) {
      float* p0 = acc + t0 + 16 * static_cast<std::size_t>(b);
      _mm512_storeu_ps(p0, a0[b]);
      _mm512_storeu_ps(p0 + S, a1[b]);
      _mm512_storeu_ps(p0 + 2 * S, a2[b]);
    }
  }
}

// The entries at data[m], weights k[3m..3m+2] (as stream_avx2).
template <typename Q, bool kHalf, std::size_t S>
__attribute__((target("avx512f,avx2,fma,f16c"))) void stream_avx512(const std::uint8_t* const* data, const float* k,
                                                                   std::size_t count, float* acc,
                                                                   std::size_t chunk_stride, std::size_t ahead) {
  stream_chunks_avx512<Q, kHalf, S>(count, acc, ahead, [&](std::size_t t0, std::size_t m) {
    return std::pair<const std::uint8_t*, const float*>(data[m] + (t0 / 64) * chunk_stride, k + 3 * m);
  });
}

// The packed layout's planned run: entry m's chunk g at region + (g * count + m) * chunk, its
// weights at k[3 * member[m]] (the tile's entries in tile order, pre-signed for the layer): no
// per-strip pointer and weight lists to build.
template <typename Q, bool kHalf, std::size_t S>
__attribute__((target("avx512f,avx2,fma,f16c"))) void stream_planned_avx512(const std::uint8_t* region, std::size_t chunk,
                                                                           const std::uint32_t* member, const float* k,
                                                                           std::size_t count, float* acc) {
  const std::size_t chunk_stride = count * chunk;
  stream_chunks_avx512<Q, kHalf, S>(count, acc, 8192, [&](std::size_t t0, std::size_t m) {
    return std::pair<const std::uint8_t*, const float*>(region + (t0 / 64) * chunk_stride + m * chunk,
                                                        k + 3 * static_cast<std::size_t>(member[m]));
  });
}

#pragma GCC diagnostic pop

template <std::size_t S>
void stream_planned_simd(RecombineKernel kernel, Quantisation q, const std::uint8_t* region, std::size_t chunk,
                         const std::uint32_t* member, const float* k, std::size_t count, float* acc) {
  const bool wide = kernel == RecombineKernel::avx512;
#define SKYSHADE_PLANNED(Q, HALF)                                                        \
  wide ? stream_planned_avx512<Q, HALF, S>(region, chunk, member, k, count, acc)        \
       : stream_planned_avx2<Q, HALF, S>(region, chunk, member, k, count, acc)
  switch (q) {
    case Quantisation::u8: SKYSHADE_PLANNED(std::uint8_t, false); break;
    case Quantisation::u16: SKYSHADE_PLANNED(std::uint16_t, false); break;
    case Quantisation::fp16: SKYSHADE_PLANNED(std::uint16_t, true); break;
    case Quantisation::f32: SKYSHADE_PLANNED(float, false); break;
  }
#undef SKYSHADE_PLANNED
}

// The streamed sums of one strip, on the SIMD kernel asked for (avx2 or avx512).
// chunk_stride 0: each entry's strip is contiguous (64 * bytes per value between chunks).
template <std::size_t S>
void stream_simd(RecombineKernel kernel, Quantisation q, const std::uint8_t* const* data, const float* k,
                 std::size_t count, float* acc, std::size_t chunk_stride) {
  const bool wide = kernel == RecombineKernel::avx512;
  const std::size_t bpv = bytes_per_value(q);
  // Contiguous strips: prefetch the same texels of the entry's next strip (S * bpv on, as the
  // tile's strips follow each other); packed: one forward run, prefetched 8 KB ahead (measured
  // on bench_recombine --profile, 2 threads: 1-2 KB 4.3-4.5 ms, 4 KB 4.0, 8 KB 3.9, 16 KB 4.0).
  const std::size_t ahead = chunk_stride == 0 ? 256 : std::max<std::size_t>(chunk_stride, 8192);
  if (chunk_stride == 0) chunk_stride = 64 * bpv;
#define SKYSHADE_STREAM(Q, HALF)                                                   \
  wide ? stream_avx512<Q, HALF, S>(data, k, count, acc, chunk_stride, ahead)      \
       : stream_avx2<Q, HALF, S>(data, k, count, acc, chunk_stride, ahead)
  switch (q) {
    case Quantisation::u8: SKYSHADE_STREAM(std::uint8_t, false); break;
    case Quantisation::u16: SKYSHADE_STREAM(std::uint16_t, false); break;
    case Quantisation::fp16: SKYSHADE_STREAM(std::uint16_t, true); break;
    case Quantisation::f32: SKYSHADE_STREAM(float, false); break;
  }
#undef SKYSHADE_STREAM
}

// alpha of one strip from its planar sums, one channel:
//   alpha = (num + num_c + sun * shadow) / (den + den_c + sun * lit), clamped to [0, 1],
// 0 where the denominator is below floor_den (or NaN). num, den, lit and shadow may be null:
// then they are 0 (num, shadow, den) or lit_c (lit) over the whole strip.
struct StripTerms {
  const float* num = nullptr;
  const float* den = nullptr;
  const float* lit = nullptr;
  const float* shadow = nullptr;
  float num_c = 0, den_c = 0, lit_c = 0, sun = 0, floor_den = 0;
};

void alpha_strip_scalar(const StripTerms& t, float* out, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) {
    const float lit = t.lit ? t.lit[i] : t.lit_c;
    const float nn = (t.num ? t.num[i] : 0.f) + t.num_c + t.sun * (t.shadow ? t.shadow[i] : 0.f);
    const float dd = (t.den ? t.den[i] : 0.f) + t.den_c + t.sun * lit;
    const float a = dd > t.floor_den ? nn / dd : 0.f;
    out[i] = a > 0.f ? (a < 1.f ? a : 1.f) : 0.f;  // also maps a NaN to 0
  }
}

__attribute__((target("avx2,fma"))) void alpha_strip_avx2(const StripTerms& t, float* out, std::size_t n) {
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.f), sun = _mm256_set1_ps(t.sun),
               num_c = _mm256_set1_ps(t.num_c), den_c = _mm256_set1_ps(t.den_c), lit_c = _mm256_set1_ps(t.lit_c),
               floor_den = _mm256_set1_ps(t.floor_den);
  std::size_t i = 0;
  if (!t.den && !t.lit) {
    // One denominator for the whole strip (no proxy streamed, no sun mask here: the common
    // case): one division, not one per texel.
    const float dd = t.den_c + t.sun * t.lit_c;
    const __m256 inv = _mm256_set1_ps(dd > t.floor_den ? 1.f / dd : 0.f);  // false for NaN: alpha 0
    for (; i + 8 <= n; i += 8) {
      const __m256 shadow = t.shadow ? _mm256_loadu_ps(t.shadow + i) : zero;
      const __m256 nn = _mm256_fmadd_ps(sun, shadow, t.num ? _mm256_add_ps(_mm256_loadu_ps(t.num + i), num_c) : num_c);
      _mm256_storeu_ps(out + i, _mm256_min_ps(_mm256_max_ps(_mm256_mul_ps(nn, inv), zero), one));
    }
  }
  for (; i + 8 <= n; i += 8) {
    const __m256 lit = t.lit ? _mm256_loadu_ps(t.lit + i) : lit_c;
    const __m256 shadow = t.shadow ? _mm256_loadu_ps(t.shadow + i) : zero;
    const __m256 nn = _mm256_fmadd_ps(sun, shadow, t.num ? _mm256_add_ps(_mm256_loadu_ps(t.num + i), num_c) : num_c);
    const __m256 dd = _mm256_fmadd_ps(sun, lit, t.den ? _mm256_add_ps(_mm256_loadu_ps(t.den + i), den_c) : den_c);
    const __m256 ok = _mm256_cmp_ps(dd, floor_den, _CMP_GT_OQ);  // false for NaN
    const __m256 a = _mm256_div_ps(nn, _mm256_blendv_ps(one, dd, ok));
    // max(a, 0) returns its second operand for a NaN: NaN -> 0.
    _mm256_storeu_ps(out + i, _mm256_and_ps(ok, _mm256_min_ps(_mm256_max_ps(a, zero), one)));
  }
  if (i < n) {
    StripTerms rest = t;
    for (const float** p : {&rest.num, &rest.den, &rest.lit, &rest.shadow})
      if (*p) *p += i;
    alpha_strip_scalar(rest, out + i, n - i);
  }
}

// out[3t + c] = unorm16(planar[c * stride + t]) for t < n: planar alpha (in [0, 1]) into the
// image's RGB triplets, rounded as to_unorm16 (nearbyint: nearest even, as cvtss2si).
__attribute__((target_clones("arch=x86-64-v3", "default"))) void interleave3(const float* __restrict planar,
                                                                          std::size_t stride,
                                                                          std::uint16_t* __restrict out, std::size_t n) {
  const float* __restrict p0 = planar;
  const float* __restrict p1 = planar + stride;
  const float* __restrict p2 = planar + 2 * stride;
  const auto q = [](float a) { return static_cast<std::uint16_t>(static_cast<int>(std::nearbyint(a * PlaneImage::kUnorm))); };
  for (std::size_t t = 0; t < n; ++t) {
    out[3 * t] = q(p0[t]);
    out[3 * t + 1] = q(p1[t]);
    out[3 * t + 2] = q(p2[t]);
  }
}

// n values from tmp to out, whole cache lines of out with non-temporal stores (two of 32 bytes
// each), the partial lines at either end with ordinary ones: the frame's alpha images (tens of
// MB, far beyond the caches) are then not read for ownership first (measured: the image writes
// were ~40 % of a frame with ordinary stores). The caller must _mm_sfence() before another
// thread may read what was written. Serves the AVX2 and the AVX-512 kernels.
__attribute__((target("avx2"))) inline void copy_stream(const std::uint16_t* tmp, std::uint16_t* out, std::size_t n) {
  const auto* from = reinterpret_cast<const std::uint8_t*>(tmp);
  auto* to = reinterpret_cast<std::uint8_t*>(out);
  const std::size_t bytes = n * sizeof(std::uint16_t);
  std::size_t i = std::min(bytes, (64 - reinterpret_cast<std::uintptr_t>(to) % 64) % 64);
  std::memcpy(to, from, i);
  for (; i + 64 <= bytes; i += 64) {
    _mm256_stream_si256(reinterpret_cast<__m256i*>(to + i), _mm256_loadu_si256(reinterpret_cast<const __m256i*>(from + i)));
    _mm256_stream_si256(reinterpret_cast<__m256i*>(to + i + 32),
                        _mm256_loadu_si256(reinterpret_cast<const __m256i*>(from + i + 32)));
  }
  std::memcpy(to + i, from + i, bytes - i);
}

// interleave3 for the AVX2 kernel: into a buffer in L1, then out with copy_stream.
__attribute__((target("avx2,fma"))) void interleave3_stream_avx2(const float* __restrict planar, std::size_t stride,
                                                               std::uint16_t* __restrict out, std::size_t n) {
  if (n > 256) {
    interleave3(planar, stride, out, n);
    return;
  }
  alignas(64) std::uint16_t tmp[3 * 256];
  interleave3(planar, stride, tmp, n);
  copy_stream(tmp, out, 3 * n);
}

// (GCC 12's -Wmaybe-uninitialized false positive inside avx512fintrin.h, as for stream_avx512.)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#if !defined(__clang__)  // GCC's own warning; clang does not know it
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
// 16 alpha values in [0, 1] to unorm16 in int32 lanes, rounded as to_unorm16.
__attribute__((target("avx512f,avx2,fma"))) inline __m512i unorm16_lanes(__m512 alpha) {
  return _mm512_cvtps_epi32(_mm512_mul_ps(alpha, _mm512_set1_ps(PlaneImage::kUnorm)));
}

// out[3t + c] for the 16 texels of r, g, b (unorm16 in int32 lanes): two permutes per 16
// outputs (r with g, then b), then narrowed to 16 bits. kStream: written with non-temporal
// stores (out then 32-byte aligned; the caller must _mm_sfence() as for copy_stream).
template <bool kStream = false>
__attribute__((target("avx512f,avx2,fma"))) inline void interleave16_avx512(__m512i r, __m512i g, __m512i b,
                                                                          std::uint16_t* out) {
  alignas(64) static constexpr std::int32_t idx_rg[3][16] = {
      {0, 16, 0, 1, 17, 1, 2, 18, 2, 3, 19, 3, 4, 20, 4, 5},
      {21, 5, 6, 22, 6, 7, 23, 7, 8, 24, 8, 9, 25, 9, 10, 26},
      {10, 11, 27, 11, 12, 28, 12, 13, 29, 13, 14, 30, 14, 15, 31, 15}};
  alignas(64) static constexpr std::int32_t idx_b[3][16] = {
      {0, 1, 16, 3, 4, 17, 6, 7, 18, 9, 10, 19, 12, 13, 20, 15},
      {0, 21, 2, 3, 22, 5, 6, 23, 8, 9, 24, 11, 12, 25, 14, 15},
      {26, 1, 2, 27, 4, 5, 28, 7, 8, 29, 10, 11, 30, 13, 14, 31}};
  for (int j = 0; j < 3; ++j) {
    const __m512i rg = _mm512_permutex2var_epi32(r, _mm512_load_si512(idx_rg[j]), g);
    const __m256i rgb = _mm512_cvtepi32_epi16(_mm512_permutex2var_epi32(rg, _mm512_load_si512(idx_b[j]), b));
    if constexpr (kStream)
      _mm256_stream_si256(reinterpret_cast<__m256i*>(out + 16 * j), rgb);
    else
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + 16 * j), rgb);
  }
}

// interleave3 for the AVX-512 kernel: interleaved and rounded in registers, then out with
// copy_stream (the caller must _mm_sfence() as there).
__attribute__((target("avx512f,avx2,fma"))) void interleave3_stream_avx512(const float* __restrict planar,
                                                                         std::size_t stride,
                                                                         std::uint16_t* __restrict out, std::size_t n) {
  if (n > 256) {
    interleave3(planar, stride, out, n);
    return;
  }
  alignas(64) std::uint16_t tmp[3 * 256];
  std::size_t t = 0;
  for (; t + 16 <= n; t += 16)
    interleave16_avx512(unorm16_lanes(_mm512_loadu_ps(planar + t)), unorm16_lanes(_mm512_loadu_ps(planar + stride + t)),
                        unorm16_lanes(_mm512_loadu_ps(planar + 2 * stride + t)), tmp + 3 * t);
  for (; t < n; ++t)
    for (std::size_t c = 0; c < 3; ++c) tmp[3 * t + c] = to_unorm16(planar[c * stride + t]);
  copy_stream(tmp, out, 3 * n);
}

// Fused alpha and interleave for the common strip (AVX-512, no sun mask on the tile, one
// denominator per channel: no proxy streamed): per 16 texels the three channels' alpha, the
// same operations as alpha_strip_avx2's one-division branch (so bit-identical results), then
// interleaved in registers and streamed out row by row. num: planar [3][S] sums or null (0).
// The strip is `rows` rows of T texels; cw of each row are inside the plane.
__attribute__((target("avx512f,avx2,fma"))) void alpha_rows_stream_avx512(
    const float* num, std::size_t S, const float num_c[3], const float inv[3], const float sun[3], std::size_t T,
    int rows, std::size_t cw, std::uint16_t* out, std::size_t out_row_values) {
  alignas(64) std::uint16_t tmp[3 * 256];
  const __m512 zero = _mm512_setzero_ps(), one = _mm512_set1_ps(1.f);
  const __m512 sun_v[3] = {_mm512_set1_ps(sun[0]), _mm512_set1_ps(sun[1]), _mm512_set1_ps(sun[2])};
  const __m512 nc[3] = {_mm512_set1_ps(num_c[0]), _mm512_set1_ps(num_c[1]), _mm512_set1_ps(num_c[2])};
  const __m512 iv[3] = {_mm512_set1_ps(inv[0]), _mm512_set1_ps(inv[1]), _mm512_set1_ps(inv[2])};
  // Rows of whole cache lines (32 texels are 3 lines; the images are CacheLineAllocator-aligned)
  // are written from the registers; others through tmp and copy_stream.
  const bool direct = reinterpret_cast<std::uintptr_t>(out) % 64 == 0 && out_row_values * sizeof(std::uint16_t) % 64 == 0 &&
                      cw % 32 == 0;
  for (int r = 0; r < rows; ++r) {
    const std::size_t base = static_cast<std::size_t>(r) * T;
    std::uint16_t* row = out + static_cast<std::size_t>(r) * out_row_values;
    for (std::size_t t = 0; t < cw; t += 16) {
      __m512i a[3];
      for (std::size_t c = 0; c < 3; ++c) {
        const __m512 sum = num ? _mm512_add_ps(_mm512_loadu_ps(num + c * S + base + t), nc[c]) : nc[c];
        const __m512 nn = _mm512_fmadd_ps(sun_v[c], zero, sum);  // as alpha_strip_avx2 (a NaN sun stays NaN -> 0)
        a[c] = unorm16_lanes(_mm512_min_ps(_mm512_max_ps(_mm512_mul_ps(nn, iv[c]), zero), one));
      }
      if (direct)
        interleave16_avx512<true>(a[0], a[1], a[2], row + 3 * t);
      else
        interleave16_avx512(a[0], a[1], a[2], tmp + 3 * t);
    }
    if (!direct) copy_stream(tmp, row, 3 * cw);
  }
}
#pragma GCC diagnostic pop

// What one strip (S texels) of a stored entry holds, found once when the Recombiner is built:
// all zero (skip it), one constant value (add k * value once, not S times), or anything else
// (stream it through the multiply-adds). Inside a shadow's core every sample is blocked and
// outside it none is, so most strips of a stored tile are constant; only penumbrae stream.
constexpr float kGeneralStrip = -1.f;

struct UsedEntry {
  const std::uint8_t* data;
  const float* strip_value;  // strip s at [s * stride]: kGeneralStrip, or the decoded constant (0: zero)
  const std::uint64_t* packed_offset;  // null, or strip s's first chunk in the packed copy at [s * stride]
  float k[3];
  std::uint8_t layer;
};

// The packed layout: every streamed strip of a plane's entries copied once, when the Recombiner
// is built, in the order the SIMD sums read it. Per (tile, strip, layer): chunk 0 (64 texels) of
// each streamed entry, then chunk 1 of each, ... so a strip's sums are one forward run through
// memory instead of one stream per entry (dozens side by side, more than the hardware
// prefetcher follows: the load-bound part of the contiguous layout, docs/BENCHMARKS.md).
// Also the plan of every (tile, strip, layer), so that a tile whose cells are all used this
// frame (the common case) needs no per-entry classification per strip: only its constant
// strips are visited (zero strips not at all) and the streamed ones are one contiguous run.
struct PackedStrips {
  std::vector<std::uint8_t> bytes;     // 64 bytes of slack to align `base` to a cache line
  const std::uint8_t* base = nullptr;
  std::vector<std::uint64_t> offset;   // as the strip values: [b * strips + s * (e - b) + k - b]
  struct Constant {
    std::uint32_t local;  // the entry's index within its tile
    float value;          // its strip's one value (decoded, before the entry's scale)
  };
  struct Plan {
    std::uint64_t region = 0;  // the streamed run's first byte, from base
    std::uint32_t streamed = 0, member_begin = 0, constant_begin = 0, constant_end = 0, zero = 0;
  };
  std::vector<Plan> plan;              // [(tile * strips + s) * 2 + layer]
  std::vector<std::uint32_t> member;   // the streamed entries' local indices, run order
  std::vector<Constant> constants;
};

struct StripTally {
  std::uint64_t general = 0, constant = 0, zero = 0;
};

// One tile, strip by strip: the sums for S texels at a time over all of the tile's entries.
// emit(s0, num, den, num_c, den_c) turns them into alpha: num and den are planar [3][S] sums
// of the streamed strips, or null where no strip streamed (then 0); num_c and den_c are the
// per-channel constants (constant strips, and den0).
template <std::size_t S, typename Emit>
void sum_tile(Quantisation q, std::size_t bpv, std::size_t T2, const std::vector<UsedEntry>& entries,
              std::size_t stride, const float den0[3], bool proxy, RecombineKernel kernel, StripTally& tally,
              const PackedStrips* packed, const PackedStrips::Plan* packed_plan, Emit&& emit) {
  alignas(64) float acc[6][S];
  // Per strip, the streamed entries of each layer: their data and k (negated for the proxy,
  // whose share leaves the denominator: that light never arrived).
  thread_local std::vector<const std::uint8_t*> ptr[2];
  thread_local std::vector<float> k[2];
  for (int layer = 0; layer < 2; ++layer) {
    ptr[layer].resize(entries.size());
    k[layer].resize(3 * entries.size());
  }
  const std::uint8_t** ptrs[2] = {ptr[0].data(), ptr[1].data()};  // not thread_local lookups in the loop
  float* ks[2] = {k[0].data(), k[1].data()};
  std::uint64_t zero = 0, constant_strips = 0;
  for (std::size_t s0 = 0, strip = 0; s0 < T2; s0 += S, ++strip) {
    float constant[2][3] = {{0, 0, 0}, {0, 0, 0}};
    std::size_t n[2] = {0, 0};
    for (const UsedEntry& e : entries) {
      const int layer = e.layer == 0 ? 0 : 1;
      if (layer == 1 && !proxy) continue;
      const float v = e.strip_value[strip * stride];
      if (v == 0.f) {
        ++zero;
      } else if (v > 0.f) {
        ++constant_strips;
        for (int c = 0; c < 3; ++c) constant[layer][c] += e.k[c] * v;
      } else {
        const float sign = layer == 0 ? 1.f : -1.f;
        const std::size_t m = n[layer]++;
        ptrs[layer][m] = packed ? packed->base + e.packed_offset[strip * stride] : e.data + s0 * bpv;
        for (std::size_t c = 0; c < 3; ++c) ks[layer][3 * m + c] = sign * e.k[c];
      }
    }
    tally.general += n[0] + n[1];
    const float num_c[3] = {constant[0][0], constant[0][1], constant[0][2]};
    const float den_c[3] = {den0[0] - constant[1][0], den0[1] - constant[1][1], den0[2] - constant[1][2]};
    for (int layer = 0; layer < 2; ++layer) {
      if (n[layer] == 0) continue;
      float* to = &acc[3 * layer][0];
      if constexpr (S % 64 == 0) {
        if (kernel != RecombineKernel::scalar) {
          stream_simd<S>(kernel, q, ptrs[layer], ks[layer], n[layer], to,
                         packed ? packed_plan[2 * strip + static_cast<std::size_t>(layer)].streamed * 64 * bpv : 0);
          continue;
        }
      }
      std::fill_n(to, 3 * S, 0.f);
      std::size_t first = 0;
      if (q == Quantisation::u8 || q == Quantisation::u16) {  // groups of four entries
        for (; first + 4 <= n[layer]; first += 4) {
          if (q == Quantisation::u8)
            accumulate4<std::uint8_t, S>(ptrs[layer] + first, ks[layer] + 3 * first, to, to + S, to + 2 * S);
          else
            accumulate4<std::uint16_t, S>(ptrs[layer] + first, ks[layer] + 3 * first, to, to + S, to + 2 * S);
        }
      }
      for (std::size_t m = first; m < n[layer]; ++m)
        accumulate_any<S>(q, ptrs[layer][m], ks[layer] + 3 * m, to, to + S, to + 2 * S);
    }
    emit(s0, n[0] ? &acc[0][0] : nullptr, n[1] ? &acc[3][0] : nullptr, num_c, den_c);
  }
  tally.zero += zero;
  tally.constant += constant_strips;
}

// RecombineProbe's stand-in for a streamed run's sums: its bytes read once, 64 at a time, into
// two independent xors (so that the loads, not a chain, bound it), left in sink[0..7].
__attribute__((target("avx2"))) void read_run_once(const std::uint8_t* run, std::size_t bytes, float* sink) {
  __m256i a = _mm256_setzero_si256(), b = a;
  for (std::size_t i = 0; i + 64 <= bytes; i += 64) {
    a = _mm256_xor_si256(a, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(run + i)));
    b = _mm256_xor_si256(b, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(run + i + 32)));
  }
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(sink), _mm256_xor_si256(a, b));
}

// sum_tile for a tile of the packed layout whose entries are all used: k_local holds the
// `entries` entries' weights (3 per entry, in tile order), emit as for sum_tile.
template <std::size_t S, typename Emit>
void sum_tile_planned(Quantisation q, std::size_t bpv, std::size_t strips, const PackedStrips& pk, std::size_t tile,
                      const float* k_local, std::size_t entries, const float den0[3], RecombineKernel kernel,
                      RecombineProbe probe, StripTally& tally, Emit&& emit) {
  alignas(64) float acc[6][S];
  const std::size_t chunk = 64 * bpv;
  const bool load_runs = probe != RecombineProbe::no_loads && probe != RecombineProbe::bookkeeping_only;
  const bool sums = probe == RecombineProbe::full;
  const bool alpha = probe != RecombineProbe::loads_only && probe != RecombineProbe::bookkeeping_only;
  if (!sums) std::fill_n(&acc[0][0], 6 * S, 0.f);  // the probes' alpha pass reads defined sums
  alignas(32) float sink[8] = {};
  // The weights are read through the plan's member list; the proxy layer's negated once.
  thread_local std::vector<float> k_negated;
  bool negated_ready = false;
  for (std::size_t strip = 0; strip < strips; ++strip) {
    float constant[2][3] = {{0, 0, 0}, {0, 0, 0}};
    bool streamed[2] = {false, false};
    for (std::size_t layer = 0; layer < 2; ++layer) {
      const PackedStrips::Plan& plan = pk.plan[(tile * strips + strip) * 2 + layer];
      for (std::uint32_t i = plan.constant_begin; i < plan.constant_end; ++i) {
        const PackedStrips::Constant& c = pk.constants[i];
        for (std::size_t ch = 0; ch < 3; ++ch) constant[layer][ch] += k_local[3 * std::size_t(c.local) + ch] * c.value;
      }
      tally.constant += plan.constant_end - plan.constant_begin;
      tally.zero += plan.zero;
      const std::size_t n = plan.streamed;
      if (n == 0) continue;
      tally.general += n;
      streamed[layer] = true;
      if (!sums) {
        if (load_runs) read_run_once(pk.base + plan.region, n * S * bpv, sink);
        __asm__ volatile("" : : "r"(sink) : "memory");
        continue;
      }
      const float* kk = k_local;
      if (layer == 1) {  // the proxy's share leaves the denominator
        if (!negated_ready) {
          k_negated.resize(3 * entries);
          for (std::size_t i = 0; i < k_negated.size(); ++i) k_negated[i] = -k_local[i];
          negated_ready = true;
        }
        kk = k_negated.data();
      }
      stream_planned_simd<S>(kernel, q, pk.base + plan.region, chunk, pk.member.data() + plan.member_begin, kk, n,
                             &acc[3 * layer][0]);
    }
    const float num_c[3] = {constant[0][0], constant[0][1], constant[0][2]};
    const float den_c[3] = {den0[0] - constant[1][0], den0[1] - constant[1][1], den0[2] - constant[1][2]};
    if (!alpha) {  // (the constants kept live)
      sink[0] += num_c[0] + num_c[1] + num_c[2] + den_c[0] + den_c[1] + den_c[2];
      __asm__ volatile("" : : "r"(sink) : "memory");
      continue;
    }
    emit(strip * S, streamed[0] ? &acc[0][0] : nullptr, streamed[1] ? &acc[3][0] : nullptr, num_c, den_c);
  }
}

// Strip length for a tile of T x T texels: 256 (4 rows of a 64-texel tile) when it divides.
std::size_t strip_length(std::size_t T2) { return T2 % 256 == 0 ? 256 : 16; }

float raw_value(Quantisation q, const std::uint8_t* p) {
  switch (q) {
    case Quantisation::u8: return static_cast<float>(*p);
    case Quantisation::u16: {
      std::uint16_t v;
      std::memcpy(&v, p, 2);
      return static_cast<float>(v);
    }
    case Quantisation::fp16: {
      std::uint16_t v;
      std::memcpy(&v, p, 2);
      return half_to_float(v);
    }
    case Quantisation::f32: {
      float v;
      std::memcpy(&v, p, 4);
      return v;
    }
  }
  return 0.f;
}

// Classifies every strip of every stored entry of a plane (see kGeneralStrip). Layout: a tile's
// entries [b, e) own [b * strips, e * strips), strip s of entry k at b * strips + s * (e - b) + k - b,
// so that one strip of a tile reads one contiguous run.
std::vector<float> classify_strips(const BasisStore& store, const PlaneView& pv) {
  const std::size_t T2 = static_cast<std::size_t>(store.tile_size()) * static_cast<std::size_t>(store.tile_size());
  const std::size_t S = strip_length(T2), strips = T2 / S, bpv = bytes_per_value(store.quantisation());
  std::vector<float> out(pv.entries.size() * strips);
  for (std::size_t t = 0; t + 1 < pv.tile_begin.size(); ++t) {
    const std::size_t b = pv.tile_begin[t], e = pv.tile_begin[t + 1];
    for (std::size_t k = b; k < e; ++k) {
      const TileEntry& en = pv.entries[k];
      for (std::size_t s = 0; s < strips; ++s) {
        const std::uint8_t* p = pv.data + en.offset + s * S * bpv;
        // All S values equal iff the strip equals itself shifted by one value.
        const bool constant = std::memcmp(p, p + bpv, (S - 1) * bpv) == 0;
        const float v = raw_value(store.quantisation(), p);  // k carries the entry's scale
        out[b * strips + s * (e - b) + (k - b)] = constant && std::isfinite(v) && v >= 0.f ? v : kGeneralStrip;
      }
    }
  }
  return out;
}

// The kernel the sums run on: the one asked for, or the widest this CPU has; the SIMD kernels
// need 256-texel strips (tiles whose size is a multiple of 16).
RecombineKernel resolve_kernel(RecombineKernel asked, std::size_t strip) {
  RecombineKernel kernel = asked;
  if (kernel == RecombineKernel::automatic)
    kernel = kernel_supported(RecombineKernel::avx512) ? RecombineKernel::avx512
             : kernel_supported(RecombineKernel::avx2)   ? RecombineKernel::avx2
                                                         : RecombineKernel::scalar;
  return strip == 256 ? kernel : RecombineKernel::scalar;
}

// The packed copy of a plane's streamed strips (see PackedStrips), from its strip classes.
PackedStrips pack_strips(const BasisStore& store, const PlaneView& pv, const std::vector<float>& strip_value) {
  const std::size_t T2 = static_cast<std::size_t>(store.tile_size()) * static_cast<std::size_t>(store.tile_size());
  const std::size_t S = strip_length(T2), strips = T2 / S, bpv = bytes_per_value(store.quantisation());
  const std::size_t chunk = 64 * bpv, chunks = S / 64;
  PackedStrips out;
  const std::size_t tiles = pv.tile_begin.size() - 1;
  std::size_t total = 0;
  for (float v : strip_value) total += v == kGeneralStrip ? S * bpv : 0;
  out.bytes.resize(total + 64);
  out.base = out.bytes.data() + (64 - reinterpret_cast<std::uintptr_t>(out.bytes.data()) % 64) % 64;
  out.offset.assign(strip_value.size(), 0);
  out.plan.assign(tiles * strips * 2, {});
  std::uint8_t* to = const_cast<std::uint8_t*>(out.base);
  std::size_t at = 0;
  std::vector<std::size_t> streamed;
  for (std::size_t t = 0; t < tiles; ++t) {
    const std::size_t b = pv.tile_begin[t], e = pv.tile_begin[t + 1];
    for (std::size_t s = 0; s < strips; ++s)
      for (std::uint8_t layer = 0; layer < 2; ++layer) {
        streamed.clear();
        PackedStrips::Plan& plan = out.plan[(t * strips + s) * 2 + layer];
        plan.constant_begin = static_cast<std::uint32_t>(out.constants.size());
        for (std::size_t k = b; k < e; ++k) {
          const std::size_t idx = b * strips + s * (e - b) + (k - b);
          if ((pv.entries[k].layer == 0) != (layer == 0)) continue;
          if (strip_value[idx] == kGeneralStrip)
            streamed.push_back(k);
          else if (strip_value[idx] > 0.f)
            out.constants.push_back({static_cast<std::uint32_t>(k - b), strip_value[idx]});
          else
            ++plan.zero;
        }
        const std::size_t n = streamed.size();
        plan.constant_end = static_cast<std::uint32_t>(out.constants.size());
        plan.region = at;
        plan.streamed = static_cast<std::uint32_t>(n);
        plan.member_begin = static_cast<std::uint32_t>(out.member.size());
        for (const std::size_t k : streamed) out.member.push_back(static_cast<std::uint32_t>(k - b));
        for (std::size_t m = 0; m < n; ++m) {
          const std::size_t k = streamed[m];
          out.offset[b * strips + s * (e - b) + (k - b)] = at + m * chunk;
          const std::uint8_t* from = pv.data + pv.entries[k].offset + s * S * bpv;
          for (std::size_t g = 0; g < chunks; ++g) std::memcpy(to + at + (g * n + m) * chunk, from + g * chunk, chunk);
        }
        at += n * S * bpv;
      }
  }
  return out;
}

// Texel-space bounds of the sun shadow of the model's box [bmin, bmax] on a plane: the box's
// part in front of the plane, projected along the sun; and reach_m, the farthest the box lies
// from the plane along the sun's ray. Returns false when nothing can land on the plane.
bool sun_shadow_bounds(const Eigen::Vector3d& bmin, const Eigen::Vector3d& bmax, const ShadowPlane& p,
                       const Eigen::Vector3d& s, Eigen::Vector2d& lo, Eigen::Vector2d& hi, double& reach_m) {
  reach_m = 0;
  if (!(bmin.array() <= bmax.array()).all()) return false;  // an empty model
  const Eigen::Vector3d n = p.normal();
  const double ns = n.dot(s);
  if (ns <= 0) return false;
  std::vector<Eigen::Vector3d> pts;
  Eigen::Vector3d corner[8];
  double h[8];
  for (int k = 0; k < 8; ++k) {
    corner[k] = {(k & 1) ? bmax.x() : bmin.x(), (k & 2) ? bmax.y() : bmin.y(), (k & 4) ? bmax.z() : bmin.z()};
    h[k] = n.dot(corner[k] - p.origin_enu);
    if (h[k] >= 0) pts.push_back(corner[k]);
  }
  for (int a = 0; a < 8; ++a)
    for (int bit = 1; bit < 8; bit <<= 1) {
      const int b = a | bit;
      if (b == a) continue;
      if ((h[a] < 0) != (h[b] < 0)) pts.push_back(corner[a] + (corner[b] - corner[a]) * (h[a] / (h[a] - h[b])));
    }
  if (pts.empty()) return false;
  lo.setConstant(1e300);
  hi.setConstant(-1e300);
  for (const auto& q : pts) {
    const double hq = std::max(0.0, n.dot(q - p.origin_enu));
    const Eigen::Vector2d t = p.texel_coordinates(q - s * (hq / ns));
    lo = lo.cwiseMin(t);
    hi = hi.cwiseMax(t);
  }
  lo -= Eigen::Vector2d::Ones();  // one texel of slack for float rounding in the rays
  hi += Eigen::Vector2d::Ones();
  for (const double hk : h) reach_m = std::max(reach_m, hk / ns);
  return true;
}

// The texels [c0, c1) x [r0, r1) of tile `tile` of a plane (the last row and column of tiles
// may overhang the plane).
struct TileRect {
  int c0, r0, c1, r1;
};
TileRect tile_rect(const PlaneView& pv, std::size_t tile, int T) {
  const int tx = static_cast<int>(tile) % pv.tiles_x, ty = static_cast<int>(tile) / pv.tiles_x;
  return {tx * T, ty * T, std::min((tx + 1) * T, pv.plane.columns()), std::min((ty + 1) * T, pv.plane.rows())};
}

struct PlaneFrame {
  bool visible = true;
  std::vector<std::array<float, 3>> k;  // per cell, normalised S_ic C_ij (0 = skipped)
  std::vector<std::uint8_t> use;        // per cell
  float den[3] = {0, 0, 0};             // normalised sum over all cells (skipped ones too)
  float sun[3] = {0, 0, 0};             // normalised E_c * cos
  bool sun_on = false, sun_box = false, proxy_sun = false;
  Eigen::Vector2d box_lo = Eigen::Vector2d::Zero(), box_hi = Eigen::Vector2d::Zero();
  double reach_m = 0;                 // farthest a caster lies from the plane along the sun's ray
  bool sun_cast = false;              // the mask is ray-cast this frame (else reused or none)
  int band_radius = 0;                // > 0: cast only within this many texels of the last mask's edges
  const struct SunMask* mask = nullptr;  // the sun's mask for this frame, null: none needed
};

// The sun's share per texel: lit = fraction of the texel-and-disc rays the proxy leaves
// through, shadow = fraction the model then blocks. One ray per texel centre first; where a
// texel's coarse result differs from a neighbour's (a shadow edge), sun_edge_samples rays spread
// over the texel and over the sun's disc replace it, so edges carry the penumbra's partial share.
struct SunMask {
  bool valid = false;
  Eigen::Vector3d dir = Eigen::Vector3d::Zero();
  bool box = false, proxy = false;
  std::vector<float> lit, shadow;
  std::vector<std::uint8_t> code;      // coarse pass: bit 0 the model, bit 1 the proxy
  std::vector<std::uint8_t> resample;  // near a coarse edge: resampled over texel and disc
  std::vector<std::uint8_t> band;      // a band recast's texels (near the last cast's coarse edges)
};

constexpr double kSunRadiusRad = 0.2666 * M_PI / 180;  // mean apparent radius (FACTS)


// One tile of one visible plane: the unit of work of the parallel passes.
struct TileItem {
  std::size_t plane, tile;
};

// The texel (c, r) is where the sun's mask is cast: the proxy's whole plane, or the model's
// shadow box.
inline bool in_sun_box(const PlaneFrame& f, int c, int r) {
  return f.proxy_sun || (f.sun_box && c + 0.5 >= f.box_lo.x() && c + 0.5 <= f.box_hi.x() && r + 0.5 >= f.box_lo.y() &&
                         r + 0.5 <= f.box_hi.y());
}

// Casts rays from origins o toward directions d; counts, per group of `per` rays, those the
// proxy lets through (lit) and those the model then blocks (shadow).
struct RayBatch {
  std::vector<float> ox, oy, oz, dx, dy, dz;
  std::vector<std::uint8_t> model_hit, proxy_hit;
  void clear() {
    for (auto* v : {&ox, &oy, &oz, &dx, &dy, &dz}) v->clear();
  }
  void add(const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    ox.push_back(static_cast<float>(o.x())), oy.push_back(static_cast<float>(o.y())), oz.push_back(static_cast<float>(o.z()));
    dx.push_back(static_cast<float>(d.x())), dy.push_back(static_cast<float>(d.y())), dz.push_back(static_cast<float>(d.z()));
  }
  std::size_t cast(const RayCaster& model, const RayCaster& proxy, bool with_proxy) {
    const std::size_t n = ox.size();
    model_hit.assign(n, 0);
    proxy_hit.assign(n, 0);
    if (n == 0) return 0;
    model.occluded_batch(n, ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, model_hit.data());
    if (with_proxy) proxy.occluded_batch(n, ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, proxy_hit.data());
    return n * (with_proxy ? 2 : 1);
  }
};

// The edge resampling's pattern: per sample an offset over the texel (texels) and one over the
// sun's disc (radians, in the plane across the sun's direction).
struct EdgePattern {
  std::vector<Eigen::Vector2d> texel_offset, disc;
};
EdgePattern edge_pattern(int edge_samples) {
  EdgePattern p;
  p.texel_offset.resize(static_cast<std::size_t>(edge_samples));
  p.disc.resize(p.texel_offset.size());
  for (int i = 0; i < edge_samples; ++i) {
    // R2 low-discrepancy points over the texel; a Vogel spiral over the disc, paired by a
    // coprime stride so that position and direction do not correlate.
    const double fi = i;
    p.texel_offset[static_cast<std::size_t>(i)] = {std::fmod(0.5 + fi * 0.7548776662, 1.0) - 0.5, std::fmod(0.5 + fi * 0.5698402910, 1.0) - 0.5};
    const int k = (i * 7 + 3) % edge_samples;
    const double rho = kSunRadiusRad * std::sqrt((k + 0.5) / edge_samples), phi = k * 2.399963229728653;
    p.disc[static_cast<std::size_t>(i)] = {rho * std::cos(phi), rho * std::sin(phi)};
  }
  return p;
}

// Pass 2's per-frame constants and its counters (summed over the workers).
struct SumPass {
  int T = 0;
  std::size_t T2 = 0, bpv = 0, strip = 0, strips_per_tile = 0;
  RecombineKernel kernel = RecombineKernel::scalar;
  bool simd = false, avx512 = false, packed = false;
  RecombineProbe probe = RecombineProbe::full;
  std::atomic<std::uint64_t> used{0}, skipped{0}, empty{0}, bytes{0}, strips_general{0}, strips_constant{0},
      strips_zero{0}, planned{0}, empty_kept{0};
};

// The next item's directory entries (the stream evicts them between frames) are fetched
// while this tile streams: this thread most likely takes that item next (WorkerPool).
inline void prefetch_entries(const BasisStore& store, const std::vector<TileItem>& items, std::size_t item) {
  if (item + 1 >= items.size()) return;
  const PlaneView& next_pv = store.plane(items[item + 1].plane);
  const std::size_t next_tile = items[item + 1].tile;
  const auto* from = reinterpret_cast<const char*>(next_pv.entries.data() + next_pv.tile_begin[next_tile]);
  const auto* to = reinterpret_cast<const char*>(next_pv.entries.data() + next_pv.tile_begin[next_tile + 1]);
  for (const char* p = from; p < to; p += 64) _mm_prefetch(p, _MM_HINT_T0);
}

}  // namespace

struct Recombiner::Impl {
  const BasisStore* store;
  RayCaster model, proxy;
  std::vector<PlaneImage> images;
  std::vector<PlaneFrame> frames;
  bool have_previous = false;
  SkyFrame previous;
  std::vector<std::vector<float>> strip_values;  // per plane, per entry and strip
  std::vector<PackedStrips> packed;              // per plane, when the packed layout is used
  std::unique_ptr<WorkerPool> pool;              // kept from frame to frame
  RecombineProbe probe = RecombineProbe::full;   // set_recombine_probe: benchmarks only
  std::vector<SunMask> sun_masks;                // per plane, kept for reuse
  std::vector<std::vector<std::uint8_t>> tile_zero;  // per plane and tile: its alpha is all 0 now
  Eigen::Vector3d model_min, model_max;          // the model's box (empty model: min > max)
  Impl(const BasisStore& s) : store(&s), model(s.model_enu()), proxy(s.proxy_enu()) {
    s.model_enu().bounds(model_min, model_max);
    for (std::size_t j = 0; j < s.planes(); ++j) {
      strip_values.push_back(classify_strips(s, s.plane(j)));
      tile_zero.emplace_back(s.plane(j).tile_begin.size() - 1, std::uint8_t{1});  // the images start at 0
    }
  }

  // run()'s per-frame phases, in order; each called once per frame (the tile ones once per tile).
  void weigh_plane(std::size_t j, const SkyFrame& sky, const RecombineOptions& o, bool sun_on, RecombineStats& st);
  std::vector<TileItem> tile_items() const;
  void sun_pass(const SkyFrame& sky, const RecombineOptions& o, const std::vector<TileItem>& items, RecombineStats& st);
  bool plan_sun_masks(const SkyFrame& sky, const RecombineOptions& o, RecombineStats& st);
  void cast_coarse(const SkyFrame& sky, const std::vector<TileItem>& items, double ray_offset,
                   std::atomic<std::uint64_t>& sun_rays);
  void mark_band(std::atomic<std::uint64_t>& band_texels);
  void mark_edges(const SkyFrame& sky);
  void resample_edges(const SkyFrame& sky, const std::vector<TileItem>& items, int edge_samples, double ray_offset,
                      std::atomic<std::uint64_t>& sun_rays, std::atomic<std::uint64_t>& sun_edges);
  void sum_pass(const RecombineOptions& o, const std::vector<TileItem>& items, RecombineStats& st);
  void sum_tile_item(SumPass& p, const std::vector<TileItem>& items, std::size_t item);
  void build_entry_lists(std::size_t j, const PlaneFrame& f, std::uint32_t b, std::uint32_t e, bool planned_tile,
                         const SumPass& p, std::vector<float>& k_local, std::vector<UsedEntry>& list) const;
};

Recombiner::Recombiner(const BasisStore& store, RecombineOptions options)
    : impl_(std::make_unique<Impl>(store)), options_(std::move(options)) {
  options_.validate();
  if (!options_.plane_visible.empty() && options_.plane_visible.size() != store.planes())
    throw InvalidArgument("plane_visible has " + std::to_string(options_.plane_visible.size()) + " flags for " +
                          std::to_string(store.planes()) + " planes");
  for (std::size_t j = 0; j < store.planes(); ++j) {
    PlaneImage im;
    im.columns = store.plane(j).plane.columns();
    im.rows = store.plane(j).plane.rows();
    im.alpha_unorm16.assign(static_cast<std::size_t>(im.columns) * static_cast<std::size_t>(im.rows) * 3, 0);
    impl_->images.push_back(std::move(im));
  }
  impl_->frames.resize(store.planes());
  impl_->sun_masks.resize(store.planes());
  impl_->pool = std::make_unique<WorkerPool>(resolve_threads(options_.threads));
  const std::size_t T2 = static_cast<std::size_t>(store.tile_size()) * static_cast<std::size_t>(store.tile_size());
  const bool pack = options_.packed_layout && resolve_kernel(options_.kernel, strip_length(T2)) != RecombineKernel::scalar;
  if (pack)
    for (std::size_t j = 0; j < store.planes(); ++j)
      impl_->packed.push_back(pack_strips(store, store.plane(j), impl_->strip_values[j]));
}
Recombiner::~Recombiner() = default;

// The one way in to a Recombiner's state from outside the class (its friend): for the probe.
struct RecombinerAccess {
  static void set_probe(Recombiner& recombiner, RecombineProbe probe) {
    if (probe != RecombineProbe::full && recombiner.impl_->packed.empty())
      throw InvalidArgument("probe " + to_string(probe) +
                            " acts on the SIMD kernels' packed layout, which this recombiner does not use "
                            "(packed_layout off, the scalar kernel, a CPU without AVX2, or tiles that are not a "
                            "multiple of 16)");
    recombiner.impl_->probe = probe;
  }
};

void set_recombine_probe(Recombiner& recombiner, RecombineProbe probe) { RecombinerAccess::set_probe(recombiner, probe); }
Recombiner::Recombiner(Recombiner&&) noexcept = default;

void Recombiner::set_plane_visible(std::vector<bool> visible) {
  if (!visible.empty() && visible.size() != impl_->store->planes())
    throw InvalidArgument("plane_visible needs one flag per plane");
  options_.plane_visible = std::move(visible);
  impl_->have_previous = false;
}

namespace {
bool same_sky(const SkyFrame& a, const SkyFrame& b, double rel) {
  if (a.dome_spec != b.dome_spec || a.S_rgb.size() != b.S_rgb.size() || a.sun_visible != b.sun_visible) return false;
  double mx = 0;
  for (const auto& s : b.S_rgb) mx = std::max({mx, s[0], s[1], s[2]});
  if (b.sun_visible) mx = std::max(mx, b.sun_illuminance_lux);
  const double tol = rel * mx;
  for (std::size_t i = 0; i < a.S_rgb.size(); ++i)
    for (int c = 0; c < 3; ++c)
      if (std::abs(a.S_rgb[i][static_cast<std::size_t>(c)] - b.S_rgb[i][static_cast<std::size_t>(c)]) > tol) return false;
  if (a.sun_visible) {
    if (std::abs(a.sun_illuminance_lux - b.sun_illuminance_lux) > tol) return false;
    if ((a.sun_dir_enu - b.sun_dir_enu).norm() > rel) return false;
  }
  return true;
}
}  // namespace

// Per plane: weights, normalised by the largest so that S of any size stays in float range.
void Recombiner::Impl::weigh_plane(std::size_t j, const SkyFrame& sky, const RecombineOptions& o, bool sun_on,
                                   RecombineStats& st) {
  const PlaneView& pv = store->plane(j);
  PlaneFrame& f = frames[j];
  f = PlaneFrame{};
  f.visible = o.plane_visible.empty() || o.plane_visible[j];
  if (!f.visible) {
    ++st.planes_skipped_view;
    return;
  }
  const Eigen::Vector3d n = pv.plane.normal();
  std::vector<std::array<double, 3>> w(store->cells());
  double total_lum = 0, norm = 0;
  for (std::size_t i = 0; i < store->cells(); ++i) {
    for (int c = 0; c < 3; ++c) {
      w[i][static_cast<std::size_t>(c)] = sky.S_rgb[i][static_cast<std::size_t>(c)] * pv.cos_weight[i];
      norm = std::max(norm, w[i][static_cast<std::size_t>(c)]);
    }
    total_lum += std::max({w[i][0], w[i][1], w[i][2]});
  }
  const double cos_sun = sun_on ? std::max(0.0, n.dot(sky.sun_dir_enu)) : 0.0;
  const double e_sun = sky.sun_illuminance_lux * cos_sun;
  norm = std::max(norm, e_sun);
  f.k.assign(store->cells(), {0.f, 0.f, 0.f});
  f.use.assign(store->cells(), 0);
  double skipped = 0;
  double den[3] = {0, 0, 0};
  for (std::size_t i = 0; i < store->cells(); ++i) {
    if (pv.cos_weight[i] <= 0) {
      ++st.cells_below_horizon;
      continue;
    }
    for (int c = 0; c < 3; ++c) den[c] += norm > 0 ? w[i][static_cast<std::size_t>(c)] / norm : 0;
    const double lum = std::max({w[i][0], w[i][1], w[i][2]});
    if (norm <= 0 || lum <= o.negligible_relative * total_lum) {
      ++st.cells_skipped_negligible;
      skipped += lum;
      continue;
    }
    ++st.cells_used;
    f.use[i] = 1;
    for (int c = 0; c < 3; ++c) f.k[i][static_cast<std::size_t>(c)] = static_cast<float>(w[i][static_cast<std::size_t>(c)] / norm);
  }
  for (int c = 0; c < 3; ++c) f.den[c] = static_cast<float>(den[c]);
  const double all = total_lum + e_sun;
  st.skipped_weight_fraction = std::max(st.skipped_weight_fraction, all > 0 ? skipped / all : 0.0);
  if (e_sun > 0 && norm > 0) {
    f.sun_on = true;
    for (int c = 0; c < 3; ++c) f.sun[c] = static_cast<float>(e_sun / norm);
    f.sun_box = sun_shadow_bounds(model_min, model_max, pv.plane, sky.sun_dir_enu, f.box_lo, f.box_hi, f.reach_m);
    f.proxy_sun = !proxy.empty();
  }
}

std::vector<TileItem> Recombiner::Impl::tile_items() const {
  std::vector<TileItem> items;
  for (std::size_t j = 0; j < store->planes(); ++j)
    if (frames[j].visible)
      for (std::size_t t = 0; t + 1 < store->plane(j).tile_begin.size(); ++t) items.push_back({j, t});
  return items;
}

// How far the penumbra reaches, in texels: a caster reach_m up the ray spreads the disc's
// radius over reach_m * radius / cos.
int sun_edge_radius(const PlaneFrame& f, const ShadowPlane& pl, const SkyFrame& sky) {
  const double ns = std::max(1e-9, pl.normal().dot(sky.sun_dir_enu));
  const double reach_m = f.proxy_sun ? std::max(f.reach_m, 50.0) : f.reach_m;  // a proxy's extent: 50 m assumed
  return std::clamp(static_cast<int>(std::ceil(reach_m * kSunRadiusRad / (ns * pl.texel_m))) + 1, 1, 16);
}

// Sets `target` (one plane, 0/1) to every texel within `rad` (a square) of a texel whose coarse
// code differs from its right or lower neighbour's; with `border`, also every texel within
// `rad` of the plane's border. Separable (a row pass, then a sliding column count): O(texels)
// whatever the radius, where marking a square around each edge texel cost (2 rad + 1)^2 each.
std::uint64_t dilate_code_edges(const std::vector<std::uint8_t>& code, int C, int R, int rad, bool border,
                                std::vector<std::uint8_t>& target) {
  const std::size_t W = static_cast<std::size_t>(C);
  std::vector<std::uint8_t> rows(code.size(), 0);  // the row pass: within rad of an edge along the row
  for (int r = 0; r < R; ++r) {
    const std::uint8_t* c0 = code.data() + static_cast<std::size_t>(r) * W;
    const std::uint8_t* below = r + 1 < R ? c0 + W : nullptr;
    std::uint8_t* out = rows.data() + static_cast<std::size_t>(r) * W;
    int last_edge = -1 - rad;  // forward: the nearest edge at or left of c
    for (int c = 0; c < C; ++c) {
      if ((c + 1 < C && c0[c + 1] != c0[c]) || (below && below[c] != c0[c])) last_edge = c;
      if (c - last_edge <= rad) out[c] = 1;
    }
    int next_edge = C + rad;  // backward: the nearest edge right of c
    for (int c = C - 1; c >= 0; --c) {
      if ((c + 1 < C && c0[c + 1] != c0[c]) || (below && below[c] != c0[c])) next_edge = c;
      if (next_edge - c <= rad) out[c] = 1;
    }
  }
  target.assign(code.size(), 0);
  std::vector<int> count(W, 0);  // per column: marked rows in [r - rad, r + rad]
  const auto add_row = [&](int r, int sign) {
    if (r < 0 || r >= R) return;
    const std::uint8_t* row = rows.data() + static_cast<std::size_t>(r) * W;
    for (std::size_t c = 0; c < W; ++c) count[c] += sign * row[c];
  };
  for (int r = 0; r < std::min(rad, R); ++r) add_row(r, 1);
  std::uint64_t marked = 0;
  for (int r = 0; r < R; ++r) {
    add_row(r + rad, 1);
    add_row(r - rad - 1, -1);
    std::uint8_t* out = target.data() + static_cast<std::size_t>(r) * W;
    const bool border_row = border && (r < rad || r >= R - rad);
    for (int c = 0; c < C; ++c) {
      const bool on = count[static_cast<std::size_t>(c)] > 0 || border_row || (border && (c < rad || c >= C - rad));
      out[c] = on ? 1 : 0;
      marked += on;
    }
  }
  return marked;
}

// Which planes' sun masks are cast this frame, which reused. True when any is cast (else the
// casting passes are not run at all).
bool Recombiner::Impl::plan_sun_masks(const SkyFrame& sky, const RecombineOptions& o, RecombineStats& st) {
  bool casting = false;
  for (auto& f : frames) f.band_radius = 0;
  for (std::size_t j = 0; j < store->planes(); ++j) {
    PlaneFrame& f = frames[j];
    SunMask& m = sun_masks[j];
    if (!f.sun_on || (!f.sun_box && !f.proxy_sun)) continue;
    const ShadowPlane& pl = store->plane(j).plane;
    const double ns = std::max(1e-9, pl.normal().dot(sky.sun_dir_enu));
    const double moved_rad = m.valid ? std::acos(std::clamp(m.dir.dot(sky.sun_dir_enu), -1.0, 1.0)) : 1e300;
    // A caster reach_m up the ray moves its shadow by about reach_m * angle / cos on the plane.
    const double reach_m = f.proxy_sun ? 1e300 : f.reach_m;
    const bool same_casters = m.valid && m.box == f.sun_box && m.proxy == f.proxy_sun;
    const double shift_texels = reach_m * moved_rad / (ns * pl.texel_m);
    if (o.sun_reuse_texels > 0 && same_casters && shift_texels <= o.sun_reuse_texels) {
      ++st.sun_masks_reused;
    } else if (o.sun_band_max_texels > 0 && same_casters && !f.proxy_sun && shift_texels <= o.sun_band_max_texels) {
      // Only a ray that crossed an edge of the caster changes its result, and the edges' shadows
      // moved by at most shift_texels: the last cast's coarse edges, widened by that and by the
      // penumbra's resampling (which the last and this cast both did around their edges).
      m.dir = sky.sun_dir_enu;
      f.band_radius = static_cast<int>(std::ceil(shift_texels)) + 2 + sun_edge_radius(f, pl, sky);
      f.sun_cast = true;
      casting = true;
      ++st.sun_masks_band;
    } else {
      const std::size_t texels = images[j].alpha_unorm16.size() / 3;
      m.valid = true;
      m.dir = sky.sun_dir_enu;
      m.box = f.sun_box;
      m.proxy = f.proxy_sun;
      m.lit.assign(texels, 1.f);
      m.shadow.assign(texels, 0.f);
      m.code.assign(texels, 0);
      f.sun_cast = true;
      casting = true;
    }
    f.mask = &m;
  }
  return casting;
}

// Coarse: one ray per texel centre.
void Recombiner::Impl::cast_coarse(const SkyFrame& sky, const std::vector<TileItem>& items, double ray_offset,
                                   std::atomic<std::uint64_t>& sun_rays) {
  const int T = store->tile_size();
  pool->run(items.size(), [&](std::size_t item) {
    set_flush_denormals();
    const auto [j, tile] = items[item];
    const PlaneFrame& f = frames[j];
    if (!f.sun_cast) return;
    SunMask& m = sun_masks[j];
    const PlaneView& pv = store->plane(j);
    const ShadowPlane& pl = pv.plane;
    const auto [c0, r0, c1, r1] = tile_rect(pv, tile, T);
    const Eigen::Vector3d lift = ray_offset * pl.normal();
    thread_local RayBatch batch;
    thread_local std::vector<std::size_t> texel;
    batch.clear();
    texel.clear();
    const bool band_only = f.band_radius > 0;
    for (int r = r0; r < r1; ++r)
      for (int c = c0; c < c1; ++c) {
        const std::size_t g = static_cast<std::size_t>(r) * static_cast<std::size_t>(pl.columns()) + static_cast<std::size_t>(c);
        if (band_only && !m.band[g]) continue;
        if (!in_sun_box(f, c, r)) {  // the box moved off it: what a full cast leaves there
          if (band_only) m.code[g] = 0, m.lit[g] = 1.f, m.shadow[g] = 0.f;
          continue;
        }
        batch.add(pl.texel_centre_enu(c, r) + lift, sky.sun_dir_enu);
        texel.push_back(g);
      }
    sun_rays.fetch_add(batch.cast(model, proxy, f.proxy_sun), std::memory_order_relaxed);
    for (std::size_t k = 0; k < texel.size(); ++k) {
      const bool proxy_hit = batch.proxy_hit[k] != 0, model_hit = batch.model_hit[k] != 0;
      m.code[texel[k]] = static_cast<std::uint8_t>((model_hit ? 1 : 0) | (proxy_hit ? 2 : 0));
      m.lit[texel[k]] = proxy_hit ? 0.f : 1.f;
      m.shadow[texel[k]] = model_hit && !proxy_hit ? 1.f : 0.f;
    }
  });
}

// Where the coarse code changes between neighbours, every texel within the widest penumbra (a
// caster reach_m up the ray spreads the disc's radius over reach_m * radius / cos) is marked.
void Recombiner::Impl::mark_edges(const SkyFrame& sky) {
  pool->run(store->planes(), [&](std::size_t j) {
    if (!frames[j].sun_cast) return;
    const ShadowPlane& pl = store->plane(j).plane;
    dilate_code_edges(sun_masks[j].code, pl.columns(), pl.rows(), sun_edge_radius(frames[j], pl, sky), false,
                      sun_masks[j].resample);
  });
}

// A band recast's texels: around the LAST cast's coarse edges (read before cast_coarse
// rewrites the codes of the band), as wide as PlaneFrame::band_radius.
void Recombiner::Impl::mark_band(std::atomic<std::uint64_t>& band_texels) {
  // The plane's border is an edge the codes cannot show: a shadow can move in across it from
  // beyond the plane (measured: 138 texels missed at 0.2 deg a step without it).
  pool->run(store->planes(), [&](std::size_t j) {
    if (frames[j].band_radius <= 0) return;
    const ShadowPlane& pl = store->plane(j).plane;
    band_texels.fetch_add(
        dilate_code_edges(sun_masks[j].code, pl.columns(), pl.rows(), frames[j].band_radius, true, sun_masks[j].band),
        std::memory_order_relaxed);
  });
}

// The marked texels resampled over their area and the sun's disc.
void Recombiner::Impl::resample_edges(const SkyFrame& sky, const std::vector<TileItem>& items, int edge_samples,
                                      double ray_offset, std::atomic<std::uint64_t>& sun_rays,
                                      std::atomic<std::uint64_t>& sun_edges) {
  const int T = store->tile_size();
  const EdgePattern pattern = edge_pattern(edge_samples);
  const std::vector<Eigen::Vector2d>& texel_offset = pattern.texel_offset;
  const std::vector<Eigen::Vector2d>& disc = pattern.disc;
  const Eigen::Vector3d e1 = sky.sun_dir_enu.unitOrthogonal(), e2 = sky.sun_dir_enu.cross(e1);
  pool->run(items.size(), [&](std::size_t item) {
    set_flush_denormals();
    const auto [j, tile] = items[item];
    const PlaneFrame& f = frames[j];
    if (!f.sun_cast) return;
    SunMask& m = sun_masks[j];
    const PlaneView& pv = store->plane(j);
    const ShadowPlane& pl = pv.plane;
    const int C = pl.columns();
    const auto [c0, r0, c1, r1] = tile_rect(pv, tile, T);
    const Eigen::Vector3d lift = ray_offset * pl.normal();
    thread_local RayBatch batch;
    thread_local std::vector<std::size_t> texel;
    batch.clear();
    texel.clear();
    for (int r = r0; r < r1; ++r)
      for (int c = c0; c < c1; ++c) {
        const std::size_t g = static_cast<std::size_t>(r) * static_cast<std::size_t>(C) + static_cast<std::size_t>(c);
        if (!m.resample[g]) continue;
        const Eigen::Vector3d centre = pl.texel_centre_enu(c, r) + lift;
        for (int i = 0; i < edge_samples; ++i) {
          const Eigen::Vector2d& t = texel_offset[static_cast<std::size_t>(i)];
          const Eigen::Vector2d& q = disc[static_cast<std::size_t>(i)];
          batch.add(centre + pl.texel_m * (t.x() * pl.u_axis + t.y() * pl.v_axis),
                    (sky.sun_dir_enu + q.x() * e1 + q.y() * e2).normalized());
        }
        texel.push_back(g);
      }
    sun_rays.fetch_add(batch.cast(model, proxy, f.proxy_sun), std::memory_order_relaxed);
    sun_edges.fetch_add(texel.size(), std::memory_order_relaxed);
    const std::size_t N = static_cast<std::size_t>(edge_samples);
    for (std::size_t k = 0; k < texel.size(); ++k) {
      std::size_t lit = 0, shadow = 0;
      for (std::size_t i = k * N; i < (k + 1) * N; ++i)
        if (!batch.proxy_hit[i]) {
          ++lit;
          if (batch.model_hit[i]) ++shadow;
        }
      m.lit[texel[k]] = static_cast<float>(lit) / static_cast<float>(N);
      m.shadow[texel[k]] = static_cast<float>(shadow) / static_cast<float>(N);
    }
  });
}

// Pass 1: the sun's shadow at its true direction (see SunMask), reused while the sun has
// moved its shadows by less than sun_reuse_texels.
void Recombiner::Impl::sun_pass(const SkyFrame& sky, const RecombineOptions& o, const std::vector<TileItem>& items,
                                RecombineStats& st) {
  using clock = std::chrono::steady_clock;
  const auto t_sun = clock::now();
  std::atomic<std::uint64_t> sun_rays{0}, sun_edges{0}, band_texels{0};
  const bool casting = plan_sun_masks(sky, o, st);
  const double ray_offset = std::max(model.ray_offset_m(), proxy.ray_offset_m());
  if (st.sun_masks_band > 0) mark_band(band_texels);
  if (casting) cast_coarse(sky, items, ray_offset, sun_rays);
  // Edges: marked near where the coarse result changes, then resampled over texel and disc.
  const int edge_samples = o.sun_edge_samples;
  if (casting && edge_samples > 1) {
    mark_edges(sky);
    resample_edges(sky, items, edge_samples, ray_offset, sun_rays, sun_edges);
  }
  st.sun_rays = sun_rays.load();
  st.sun_edge_texels = sun_edges.load();
  st.sun_band_texels = band_texels.load();
  st.ms_sun = std::chrono::duration<double, std::milli>(clock::now() - t_sun).count();
}

// A tile's weights for the sum: k_local (every cell used, planned on the packed layout: the
// entries' weights, 3 per entry) or list (the used entries, for the other tiles).
void Recombiner::Impl::build_entry_lists(std::size_t j, const PlaneFrame& f, std::uint32_t b, std::uint32_t e,
                                         bool planned_tile, const SumPass& p, std::vector<float>& k_local,
                                         std::vector<UsedEntry>& list) const {
  const PlaneView& pv = store->plane(j);
  if (planned_tile) {
    k_local.resize(3 * std::size_t(e - b));
    for (std::uint32_t k = b; k < e; ++k) {
      const TileEntry& en = pv.entries[k];
      for (std::size_t c = 0; c < 3; ++c) k_local[3 * std::size_t(k - b) + c] = f.k[en.cell][c] * en.scale;
    }
  }
  list.clear();
  const float* values = strip_values[j].data();
  if (!planned_tile)  // the other tiles sum from per-entry lists
    for (std::uint32_t k = b; k < e; ++k) {
      const TileEntry& en = pv.entries[k];
      if (!f.use[en.cell]) continue;
      const std::size_t first = std::size_t(b) * p.strips_per_tile + (k - b);
      list.push_back({pv.data + en.offset, values + first, p.packed ? packed[j].offset.data() + first : nullptr,
                      {f.k[en.cell][0] * en.scale, f.k[en.cell][1] * en.scale, f.k[en.cell][2] * en.scale},
                      en.layer});
    }
}

// Pass 2 for one tile: the sums over its stored entries, then alpha into the plane's image.
void Recombiner::Impl::sum_tile_item(SumPass& p, const std::vector<TileItem>& items, std::size_t item) {
  const int T = p.T;
  const std::size_t T2 = p.T2, bpv = p.bpv, strip = p.strip, strips_per_tile = p.strips_per_tile;
  const RecombineKernel kernel = p.kernel;
  const bool simd = p.simd, avx512 = p.avx512, packed_layout = p.packed;
  const auto [j, tile] = items[item];
  const PlaneView& pv = store->plane(j);
  const PlaneFrame& f = frames[j];
  PlaneImage& im = images[j];
  // Named ints, not a structured binding: the lambdas below capture them (clang 14, which builds
  // the fuzz targets, does not capture structured bindings).
  const TileRect rect = tile_rect(pv, tile, T);
  const int c0 = rect.c0, r0 = rect.r0, c1 = rect.c1, r1 = rect.r1;
  const int cw = c1 - c0, rh = r1 - r0;
  const bool sun_here = f.mask != nullptr;
  std::uint64_t my_used = 0, my_skipped = 0;
  const std::uint32_t b = pv.tile_begin[tile], e = pv.tile_begin[tile + 1];
  prefetch_entries(*store, items, item);
  for (std::uint32_t k = b; k < e; ++k) (f.use[pv.entries[k].cell] ? my_used : my_skipped)++;
  std::uint8_t& zero_now = tile_zero[j][tile];
  if (my_used == 0 && !sun_here) {  // nothing the model removes here: alpha = 0
    p.empty.fetch_add(1, std::memory_order_relaxed);
    p.skipped.fetch_add(my_skipped, std::memory_order_relaxed);
    if (zero_now) {  // still 0 from an earlier frame: not written again
      p.empty_kept.fetch_add(1, std::memory_order_relaxed);
      return;
    }
    zero_now = 1;
    for (int r = 0; r < rh; ++r)
      std::fill_n(im.alpha_unorm16.begin() + static_cast<std::ptrdiff_t>((static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0)) * 3),
                  cw * 3, std::uint16_t{0});
    return;
  }
  zero_now = 0;
  // Every cell used, on the packed layout: the tile's plan needs only the entries' weights.
  const bool planned_tile = packed_layout && strip == 256 && my_skipped == 0;
  thread_local std::vector<float> k_local;
  thread_local std::vector<UsedEntry> list;
  build_entry_lists(j, f, b, e, planned_tile, p, k_local, list);
  const float floor_den = 1e-6f * (f.den[0] + f.den[1] + f.den[2] + f.sun[0] + f.sun[1] + f.sun[2]) / 3;
  const float lit_default = f.sun_on && !f.proxy_sun ? 1.f : 0.f;
  // alpha for one strip: planar and branch-free so that it vectorises, then interleaved into
  // the image row by row (the strip may overhang the plane's last tile).
  const auto emit = [&](std::size_t s0, const float* num, const float* den, const float* num_c, const float* den_c) {
    if (avx512 && !sun_here && !den && strip % static_cast<std::size_t>(T) == 0 && T % 16 == 0) {
      float inv[3];
      for (std::size_t ch = 0; ch < 3; ++ch) {
        const float dd = den_c[ch] + f.sun[ch] * lit_default;  // as alpha_strip_avx2's one-division branch
        inv[ch] = dd > floor_den ? 1.f / dd : 0.f;
      }
      const int row0 = static_cast<int>(s0 / static_cast<std::size_t>(T));
      const int rows = std::min(static_cast<int>(strip) / T, rh - row0);
      if (rows > 0)
        alpha_rows_stream_avx512(num, strip, num_c, inv, f.sun, static_cast<std::size_t>(T), rows,
                                 static_cast<std::size_t>(cw),
                                 im.alpha_unorm16.data() + 3 * (static_cast<std::size_t>(r0 + row0) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0)),
                                 3 * static_cast<std::size_t>(im.columns));
      return;
    }
    thread_local std::vector<float> lit, shadow, alpha;
    alpha.resize(3 * strip);
    if (sun_here) {
      lit.assign(strip, 0.f);
      shadow.assign(strip, 0.f);
      int r = static_cast<int>(s0 / static_cast<std::size_t>(T)), c = static_cast<int>(s0 % static_cast<std::size_t>(T));
      for (std::size_t i = 0; i < strip; ++i, ++c) {
        if (c == T) c = 0, ++r;
        if (r >= rh || c >= cw) continue;
        const std::size_t g = static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0 + c);
        lit[i] = f.mask->lit[g];
        shadow[i] = f.mask->shadow[g];
      }
    }
    for (std::size_t ch = 0; ch < 3; ++ch) {
      StripTerms terms;
      terms.num = num ? num + ch * strip : nullptr;
      terms.den = den ? den + ch * strip : nullptr;
      terms.lit = sun_here ? lit.data() : nullptr;
      terms.shadow = sun_here ? shadow.data() : nullptr;
      terms.num_c = num_c[ch];
      terms.den_c = den_c[ch];
      terms.lit_c = lit_default;
      terms.sun = f.sun[ch];
      terms.floor_den = floor_den;
      if (simd)
        alpha_strip_avx2(terms, alpha.data() + ch * strip, strip);
      else
        alpha_strip_scalar(terms, alpha.data() + ch * strip, strip);
    }
    if (strip % static_cast<std::size_t>(T) == 0) {  // whole rows: interleave row by row
      const int row0 = static_cast<int>(s0 / static_cast<std::size_t>(T)), rows = static_cast<int>(strip) / T;
      for (int r = row0; r < std::min(row0 + rows, rh); ++r) {
        const float* from = alpha.data() + static_cast<std::size_t>((r - row0) * T);
        std::uint16_t* to = im.alpha_unorm16.data() + 3 * (static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0));
        if (avx512)
          interleave3_stream_avx512(from, strip, to, static_cast<std::size_t>(cw));
        else if (simd)
          interleave3_stream_avx2(from, strip, to, static_cast<std::size_t>(cw));
        else
          interleave3(from, strip, to, static_cast<std::size_t>(cw));
      }
      return;
    }
    int r = static_cast<int>(s0 / static_cast<std::size_t>(T)), c = static_cast<int>(s0 % static_cast<std::size_t>(T));
    for (std::size_t i = 0; i < strip; ++i, ++c) {
      if (c == T) c = 0, ++r;
      if (r >= rh) break;
      if (c >= cw) continue;
      std::uint16_t* out = im.alpha_unorm16.data() +
                   3 * (static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0 + c));
      out[0] = to_unorm16(alpha[i]);
      out[1] = to_unorm16(alpha[strip + i]);
      out[2] = to_unorm16(alpha[2 * strip + i]);
    }
  };
  StripTally tally;
  const PackedStrips* pk = packed_layout ? &packed[j] : nullptr;
  const PackedStrips::Plan* pk_plan = packed_layout ? pk->plan.data() + std::size_t(tile) * strips_per_tile * 2 : nullptr;
  if (planned_tile) {
    sum_tile_planned<256>(store->quantisation(), bpv, strips_per_tile, *pk, tile, k_local.data(), e - b, f.den,
                          kernel, p.probe, tally, emit);
    p.planned.fetch_add(1, std::memory_order_relaxed);
  } else if (strip == 256)
    sum_tile<256>(store->quantisation(), bpv, T2, list, e - b, f.den, pv.has_proxy_layer, kernel, tally, pk, pk_plan, emit);
  else
    sum_tile<16>(store->quantisation(), bpv, T2, list, e - b, f.den, pv.has_proxy_layer, kernel, tally, nullptr, nullptr, emit);
  if (simd) _mm_sfence();  // the non-temporal image writes, before the pool's handover
  p.used.fetch_add(my_used, std::memory_order_relaxed);
  p.skipped.fetch_add(my_skipped, std::memory_order_relaxed);
  p.bytes.fetch_add(tally.general * strip * bpv, std::memory_order_relaxed);
  p.strips_general.fetch_add(tally.general, std::memory_order_relaxed);
  p.strips_constant.fetch_add(tally.constant, std::memory_order_relaxed);
  p.strips_zero.fetch_add(tally.zero, std::memory_order_relaxed);
}

// Pass 2: the sums over stored tiles, then alpha.
void Recombiner::Impl::sum_pass(const RecombineOptions& o, const std::vector<TileItem>& items, RecombineStats& st) {
  using clock = std::chrono::steady_clock;
  const auto t_sum = clock::now();
  SumPass p;
  p.T = store->tile_size();
  p.T2 = static_cast<std::size_t>(p.T) * static_cast<std::size_t>(p.T);
  p.bpv = bytes_per_value(store->quantisation());
  p.strip = strip_length(p.T2);
  p.strips_per_tile = p.T2 / p.strip;
  p.kernel = resolve_kernel(o.kernel, p.strip);
  // The AVX2 alpha pass serves both SIMD kernels; both write the alpha images with
  // non-temporal stores (see copy_stream), AVX-512 fused with alpha where it can.
  p.simd = p.kernel != RecombineKernel::scalar;
  p.avx512 = p.kernel == RecombineKernel::avx512;
  p.packed = !packed.empty();
  p.probe = probe;
  st.kernel = to_string(p.kernel);
  st.packed_layout = p.packed;
  pool->run(items.size(), [&](std::size_t item) { sum_tile_item(p, items, item); });
  st.strips_streamed = p.strips_general.load();
  st.strips_constant = p.strips_constant.load();
  st.strips_zero = p.strips_zero.load();
  st.entries_used = p.used.load();
  st.entries_skipped = p.skipped.load();
  st.tiles_empty = p.empty.load();
  st.tiles_empty_kept = p.empty_kept.load();
  st.bytes_read = p.bytes.load();
  st.tiles_planned = p.planned.load();
  st.ms_sum = std::chrono::duration<double, std::milli>(clock::now() - t_sum).count();
}

const std::vector<PlaneImage>& Recombiner::run(const SkyFrame& sky) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  const BasisStore& store = *impl_->store;
  sky.validate();
  if (sky.dome_spec != store.dome_spec() || sky.S_rgb.size() != store.cells())
    throw InvalidArgument("the sky is for dome " + sky.dome_spec + " (" + std::to_string(sky.S_rgb.size()) +
                          " cells) but the basis was baked for " + store.dome_spec() + " (" +
                          std::to_string(store.cells()) + " cells): re-bake or measure the sky on the basis's dome");
  const std::uint64_t reused_before = stats_.frames_reused;
  if (impl_->have_previous && same_sky(sky, impl_->previous, options_.unchanged_relative)) {
    stats_ = RecombineStats{};
    stats_.reused = true;
    stats_.frames_reused = reused_before + 1;
    stats_.ms_total = std::chrono::duration<double, std::milli>(clock::now() - t0).count();
    return impl_->images;
  }
  // The workers wake (tens of us here) while this thread does the serial part below.
  impl_->pool->prewake();
  stats_ = RecombineStats{};
  stats_.frames_reused = reused_before;
  const bool sun_on = options_.sun && sky.sun_visible && sky.sun_illuminance_lux > 0;
  for (std::size_t j = 0; j < store.planes(); ++j) impl_->weigh_plane(j, sky, options_, sun_on, stats_);
  const std::vector<TileItem> items = impl_->tile_items();
  impl_->sun_pass(sky, options_, items, stats_);
  impl_->sum_pass(options_, items, stats_);
  stats_.ms_total = std::chrono::duration<double, std::milli>(clock::now() - t0).count();
  impl_->previous = sky;
  impl_->have_previous = true;
  return impl_->images;
}

}  // namespace skyshade::runtime
