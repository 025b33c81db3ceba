// Recombination: the paper's formula as written (dense fp32 basis images, every cell, every
// texel) against the compact store (non-empty 64x64 tiles, u8 / u16 / fp16, negligible cells
// skipped), on a procedural pagoda with 8 planes of 512 x 512 texels at geodesic:8.
// Errors are against an fp64 sum over the unquantised bake; bandwidth against memcpy.
// Also: bake rays/s with Embree packets vs one rtcOccluded1 per ray.
//   bench_recombine [--samples N] [--threads N] [--json]
//   bench_recombine --decompose N [--json]: where the default frame's time goes (N rounds of blocks)
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

#include <immintrin.h>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "bench_common.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/testing/recombine_probe.hpp"

using namespace skyshade;
using namespace skyshade::runtime;

namespace {

Scene reference_scene() {
  Scene s;
  s.model = procedural_pagoda();
  s.model_source = "procedural:pagoda";
  const double texel = 0.0625, side = 512 * texel;  // 32 m
  // Four ground quadrants around the pagoda...
  for (int k = 0; k < 4; ++k) {
    ShadowPlane p;
    p.name = "ground" + std::to_string(k);
    p.origin_enu = {(k & 1) ? 0.0 : -side, (k & 2) ? 0.0 : -side, 0};
    p.size_m = {side, side};
    p.texel_m = texel;
    s.planes.push_back(p);
  }
  // ...and four facades of real buildings 14 m away, facing it.
  const Eigen::Vector3d up(0, 0, 1);
  for (int k = 0; k < 4; ++k) {
    const double a = k * M_PI / 2;
    const Eigen::Vector3d out(std::cos(a), std::sin(a), 0);  // from the pagoda to the facade
    const Eigen::Vector3d u = up.cross(out).normalized() * -1;  // so that u x v = -out
    ShadowPlane p;
    p.name = "facade" + std::to_string(k);
    p.u_axis = u;
    p.v_axis = up;
    p.origin_enu = 14 * out - 0.5 * side * u;
    p.size_m = {side, side};
    p.texel_m = texel;
    s.planes.push_back(p);
  }
  return s;
}

// A clear-ish sky: brightening toward the horizon and around the sun (arbitrary units).
Eigen::Vector3d radiance(const Eigen::Vector3d& d, const Eigen::Vector3d& sun) {
  const double chi = std::acos(std::clamp(d.dot(sun), -1.0, 1.0));
  const double f = (1 + 10 * std::exp(-3 * chi) + 0.45 * std::pow(d.dot(sun), 2)) * (1 - std::exp(-0.32 / std::max(0.05, d.z())));
  return f * Eigen::Vector3d(0.55, 0.75, 1.0) * 3000;
}

SkyFrame make_sky(const luminance::Dome& dome, const Eigen::Vector3d& sun) {
  SkyFrame f;
  f.dome_spec = dome.spec();
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const CellSampler s(dome.cell(i));
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (int a = 0; a < 8; ++a)
      for (int b = 0; b < 8; ++b) sum += radiance(s.sample((a + 0.5) / 8, (b + 0.5) / 8), sun);
    sum *= dome.cell(i).solid_angle_sr / 64;
    f.S_rgb.push_back({sum.x(), sum.y(), sum.z()});
  }
  f.sun_visible = true;
  f.sun_dir_enu = sun;
  f.sun_illuminance_lux = 80000;
  return f;
}

// The paper's per-cell image sum; same SIMD treatment as the compact kernels (AVX2 clone).
__attribute__((target_clones("avx2", "default"))) void dense_sum(const float* __restrict b, std::size_t texels, float k0,
                                                               float k1, float k2, float* __restrict a0,
                                                               float* __restrict a1, float* __restrict a2) {
  for (std::size_t t = 0; t < texels; ++t) {
    a0[t] += k0 * b[t];
    a1[t] += k1 * b[t];
    a2[t] += k2 * b[t];
  }
}

struct Row {
  std::string name;
  double ms = 0, max_err = 0, rms_err = 0, bytes = 0;
  int threads = 1;
  double build_ms = 0;  // the Recombiner's construction (strip classes; the packed copy)
};

// The memory floor of a frame's traffic: `bytes` of src read once (SSE2 loads summed in four
// independent lanes, so the loads and not a chain of adds bound it) and, spread evenly through
// the reads as the kernel spreads them, `out_bytes` written to dst with non-temporal stores; on
// `threads` threads, each on its own slice. One loop for both, so that the two floors differ by
// the writes alone. The calling thread reads slice 0 itself and spins for the others, as the
// Recombiner's caller does: a third thread waiting in join() on 2 vCPUs took a core from a
// reader at the start and a wake-up at the end (measured in one process, 8 rounds: single
// passes ~10 % slower in the median, up to 44 %; best of 5 ~15 % slower).
// Each line read also prefetches the one prefetch_ahead bytes on: the hardware prefetcher alone
// leaves this machine's reads 0-30 % slower (2 threads, same 66.6 MB: 1.05-1.15 ms plain against
// 0.85-1.10 with 16 KB ahead; in a probe 2-4 KB gained less, 32 KB as 16), and the floor is the
// fastest read we can make, not the easiest (before 2026-12-14 it had no prefetch). 0: none.
// Best of `passes`, in ms.
constexpr std::size_t kFloorPrefetchBytes = 16384;
double traffic_floor_ms(const std::uint8_t* src, std::size_t bytes, std::uint8_t* dst, std::size_t out_bytes,
                        int threads, int passes = 5, std::size_t prefetch_ahead = kFloorPrefetchBytes) {
  const std::size_t nth = static_cast<std::size_t>(threads);
  const std::size_t lines = bytes / 64 / nth, out_lines = out_bytes / 64 / nth;
  std::vector<std::uint64_t> sums(nth, 0);
  const auto slice = [&](std::size_t t) {
    const auto* in = reinterpret_cast<const __m128i*>(src + t * lines * 64);
    auto* out = reinterpret_cast<__m128i*>(dst + t * out_lines * 64);
    __m128i a[4] = {_mm_setzero_si128(), _mm_setzero_si128(), _mm_setzero_si128(), _mm_setzero_si128()};
    std::size_t o = 0;
    for (std::size_t l = 0; l < lines; ++l) {
      if (prefetch_ahead) _mm_prefetch(reinterpret_cast<const char*>(in + 4 * l) + prefetch_ahead, _MM_HINT_T0);
      for (int q = 0; q < 4; ++q) a[q] = _mm_add_epi64(a[q], _mm_loadu_si128(in + 4 * l + static_cast<std::size_t>(q)));
      if (o < out_lines && l * out_lines >= o * lines) {  // one output line per lines / out_lines read
        for (int q = 0; q < 4; ++q) _mm_stream_si128(out + 4 * o + static_cast<std::size_t>(q), a[q]);
        ++o;
      }
    }
    for (; o < out_lines; ++o)
      for (int q = 0; q < 4; ++q) _mm_stream_si128(out + 4 * o + static_cast<std::size_t>(q), a[q]);
    _mm_sfence();
    const __m128i s = _mm_add_epi64(_mm_add_epi64(a[0], a[1]), _mm_add_epi64(a[2], a[3]));
    sums[t] = static_cast<std::uint64_t>(_mm_cvtsi128_si64(s));
  };
  double best = 1e300;
  for (int pass = 0; pass < passes; ++pass) {
    std::atomic<std::size_t> ready{0}, done{0};
    std::atomic<bool> go{false};
    std::vector<std::thread> helpers;
    for (std::size_t t = 1; t < nth; ++t)
      helpers.emplace_back([&, t] {
        ready.fetch_add(1);
        while (!go.load(std::memory_order_acquire)) {
        }
        slice(t);
        done.fetch_add(1, std::memory_order_release);
      });
    while (ready.load() + 1 < nth) {
    }
    const auto t0 = std::chrono::steady_clock::now();
    go.store(true, std::memory_order_release);
    slice(0);
    while (done.load(std::memory_order_acquire) + 1 < nth) {
    }
    best = std::min(best, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    for (auto& h : helpers) h.join();
    bench::keep(sums);
  }
  return best;
}

void errors(const std::vector<std::vector<double>>& ref, const std::vector<PlaneImage>& ims, Row& r) {
  double sq = 0, mx = 0;
  std::size_t n = 0;
  for (std::size_t j = 0; j < ref.size(); ++j)
    for (std::size_t k = 0; k < ref[j].size(); ++k) {
      const double e = double(ims[j].value(k)) - ref[j][k];
      sq += e * e;
      mx = std::max(mx, std::abs(e));
      ++n;
    }
  r.max_err = mx;
  r.rms_err = std::sqrt(sq / double(n));
}


// ---- What every mode shares: the options, the scene, its bake and two skies -----------------

struct Setup {
  bool json_out = false;
  int samples = 4, threads = 1;
  luminance::Dome dome = luminance::Dome::geodesic(8);
  Scene scene;
  // The frame's alpha images (8 x 512 x 512 texels x 3 unorm16 values, 12.6 MB, which every
  // variant writes): the write part of the floors.
  std::size_t out_bytes = 0;
  BakeStats packets, single;  // one ground quadrant on one thread: Embree packets, single rays
  Basis basis;
  SkyFrame sky, sky2;  // sky2: the same light, scaled: alpha is unchanged but the reuse skip is defeated
};

Setup prepare(int argc, char** argv) {
  Setup s;
  s.json_out = bench::has_flag(argc, argv, "--json");
  s.samples = bench::int_option(argc, argv, "--samples", 4);
  const int hw = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  s.threads = bench::int_option(argc, argv, "--threads", hw);
  s.scene = reference_scene();
  s.out_bytes = s.scene.planes.size() * 512 * 512 * 3 * sizeof(std::uint16_t);
  std::fprintf(stderr, "pagoda %zu triangles, %zu planes of 512x512, %s (%zu cells), %d samples/cell, %d threads\n",
               s.scene.model.triangles.size(), s.scene.planes.size(), s.dome.spec().c_str(), s.dome.size(), s.samples,
               s.threads);

  // Bake rays/s: packets vs single rays on one ground quadrant.
  Scene one = s.scene;
  one.planes = {s.scene.planes[0]};
  BakeOptions bo;
  bo.samples_per_cell = s.samples;
  bo.tile_size = bench::int_option(argc, argv, "--tile", bo.tile_size);
  bo.threads = 1;
  s.packets = bake(one, s.dome, bo).stats;
  bo.packets = false;
  s.single = bake(one, s.dome, bo).stats;

  bo.packets = true;
  bo.threads = s.threads;
  bo.progress = [](double f) { std::fprintf(stderr, "\rbake %5.1f %%%s", 100 * f, f >= 1 ? "\n" : ""); };
  s.basis = bake(s.scene, s.dome, bo);

  const Eigen::Vector3d sun = Eigen::Vector3d(std::sin(2.4) * std::cos(0.7), std::cos(2.4) * std::cos(0.7), std::sin(0.7)).normalized();
  s.sky = make_sky(s.dome, sun);
  s.sky2 = s.sky;
  for (auto& v3 : s.sky2.S_rgb)
    for (auto& v : v3) v *= 1.000001;
  return s;
}

// ---- --dump-tiles, --profile, --decompose ---------------------------------------------------

// --dump-tiles FILE: the baked tiles, unquantised, for bench/lowrank_tiles.py (u32 tile
// size, then per entry: u32 plane, tile, cell, layer; f32 cos weight; f32
// values[tile_size^2]).
int dump_tiles(const Basis& basis, const char* dump) {
  FILE* fp = std::fopen(dump, "wb");
  if (!fp) {
    std::fprintf(stderr, "bench_recombine: cannot write %s\n", dump);
    return 1;
  }
  const std::uint32_t tile_size = static_cast<std::uint32_t>(basis.tile_size);
  bool ok = std::fwrite(&tile_size, sizeof tile_size, 1, fp) == 1;
  for (std::size_t j = 0; j < basis.planes.size(); ++j)
    for (const BakedTile& t : basis.planes[j].tiles) {
      const std::uint32_t head[4] = {static_cast<std::uint32_t>(j), t.tile, t.cell, t.layer};
      const float w = static_cast<float>(basis.planes[j].cos_weight[t.cell]);
      ok = ok && std::fwrite(head, sizeof head, 1, fp) == 1 && std::fwrite(&w, sizeof w, 1, fp) == 1 &&
           std::fwrite(t.values.data(), sizeof(float), t.values.size(), fp) == t.values.size();
    }
  if (std::fclose(fp) != 0 || !ok) {
    std::fprintf(stderr, "bench_recombine: writing %s failed\n", dump);
    return 1;
  }
  std::fprintf(stderr, "tiles written to %s (tile size %d)\n", dump, basis.tile_size);
  return 0;
}

// --profile N: only the u8 store, N frames on 1 and on all threads (for perf; no table);
// --automatic-only: only the automatic kernel on all threads; --packed-only: only the packed layout.
int profile_frames(const Setup& s, int profile, bool automatic_only, bool packed_only) {
  const BasisStore store = BasisStore::from_bytes(serialise_basis(s.basis, Quantisation::u8));
  for (const auto& [th, kernel] : std::vector<std::pair<int, RecombineKernel>>{
           {1, RecombineKernel::scalar}, {1, RecombineKernel::avx2}, {1, RecombineKernel::avx512},
           {s.threads, RecombineKernel::avx2}, {s.threads, RecombineKernel::automatic}})
    for (const bool packed : {false, true}) {
      if (automatic_only && kernel != RecombineKernel::automatic) continue;
      if (packed_only && !packed) continue;
      if (!kernel_supported(kernel) || (packed && kernel == RecombineKernel::scalar)) continue;
      RecombineOptions o;
      o.sun = false;
      o.threads = th;
      o.kernel = kernel;
      o.packed_layout = packed;
      Recombiner rec(store, o);
      std::vector<double> ms, sum_ms, before_ms;
      for (int k = 0; k < profile; ++k) {
        const auto t0 = std::chrono::steady_clock::now();
        rec.run((k & 1) ? s.sky2 : s.sky);
        ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
        sum_ms.push_back(rec.stats().ms_sum);
        before_ms.push_back(rec.stats().ms_total - rec.stats().ms_sum);
      }
      std::printf("  sum pass median %.2f ms (before it %.3f ms), %llu tiles planned, %llu empty\n",
                  bench::quartiles(sum_ms).median, bench::quartiles(before_ms).median,
                  static_cast<unsigned long long>(rec.stats().tiles_planned),
                  static_cast<unsigned long long>(rec.stats().tiles_empty));
      std::printf("u8, %s, %s, %d thread(s): min %.2f ms, median %.2f ms over %d frames; %.1f MB streamed\n",
                  rec.stats().kernel.c_str(), rec.stats().packed_layout ? "packed" : "contiguous", th,
                  *std::min_element(ms.begin(), ms.end()), bench::quartiles(ms).median, profile, double(rec.stats().bytes_read) / 1e6);
    }
  return 0;
}

// --decompose N: where the default frame's time goes. N rounds; in each, a block of frames of
// the default (u8, automatic kernel, packed, all threads), then a block of each RecombineProbe
// (parts of the work left out), then blocks of read-floor, read+write-floor and write-floor
// passes, and of the read floor without its software prefetch (the floor before 2026-12-14).
// Blocks, not single frames in turn: interleaved, each probe found its tile directories and
// plans evicted by the others' traffic and waited on them (the per-tile work alone took
// 2.3 ms so, 0.18 ms back to back), while the full frame hides those misses behind its stream. Medians over all rounds, in ms, of each block's frames after two unrecorded.
constexpr RecombineProbe kProbes[] = {RecombineProbe::full, RecombineProbe::loads_only_sums, RecombineProbe::no_loads,
                                      RecombineProbe::loads_only, RecombineProbe::bookkeeping_only};
constexpr std::size_t kParts = std::size(kProbes), kFloors = 4;
constexpr int kBlock = 10, kUnrecorded = 2;

struct Decomposition {
  std::string kernel;  // the default's
  std::size_t read_bytes = 0;
  std::vector<double> med;  // per probe, then per floor: read, read + write, write alone, read without prefetch
};

Decomposition decompose(const Setup& s, int rounds) {
  const BasisStore store = BasisStore::from_bytes(serialise_basis(s.basis, Quantisation::u8));
  std::vector<std::unique_ptr<Recombiner>> recs;
  for (const RecombineProbe p : kProbes) {
    RecombineOptions o;
    o.sun = false;
    o.threads = s.threads;
    recs.push_back(std::make_unique<Recombiner>(store, o));
    set_recombine_probe(*recs.back(), p);
    recs.back()->run(s.sky2);
  }
  Decomposition d;
  d.read_bytes = recs[0]->stats().bytes_read & ~std::size_t(63);
  std::vector<std::uint8_t> src(512u << 20, 1), dst(512u << 20);
  std::vector<std::vector<double>> ms(kParts + kFloors);
  for (int round = 0; round < rounds; ++round) {
    std::fprintf(stderr, "\rdecompose: round %d of %d", round + 1, rounds);
    for (std::size_t p = 0; p < kParts + kFloors; ++p)
      for (int f = 0; f < kBlock; ++f) {
        double t_ms;
        if (p < kParts) {
          const auto t0 = std::chrono::steady_clock::now();
          recs[p]->run((f & 1) ? s.sky2 : s.sky);
          t_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        } else {
          // floors in turn: read, read + write, write alone, read without prefetch
          const std::size_t floor = p - kParts;
          t_ms = traffic_floor_ms(src.data(), floor == 2 ? 0 : d.read_bytes, dst.data(),
                                  floor == 1 || floor == 2 ? s.out_bytes : 0, s.threads, 1,
                                  floor == 3 ? 0 : kFloorPrefetchBytes);
        }
        if (f >= kUnrecorded) ms[p].push_back(t_ms);
      }
  }
  for (const auto& v : ms) d.med.push_back(bench::quartiles(v).median);
  d.kernel = recs[0]->stats().kernel;
  return d;
}

void print_decomposition(const Setup& s, const Decomposition& d, int rounds) {
  const std::vector<double>& med = d.med;
  const double full = med[0], no_sums = med[1], no_loads = med[2], loads_only = med[3], books = med[4];
  if (s.json_out) {
    nlohmann::ordered_json j;
    j["threads"] = s.threads;
    j["rounds"] = rounds;
    j["bytes_read"] = d.read_bytes;
    j["bytes_written"] = s.out_bytes;
    nlohmann::ordered_json m;
    for (std::size_t p = 0; p < kParts; ++p) m[to_string(kProbes[p])] = med[p];
    m["read_floor"] = med[kParts];
    m["read_write_floor"] = med[kParts + 1];
    m["write_floor"] = med[kParts + 2];
    m["read_floor_no_prefetch"] = med[kParts + 3];
    j["median_ms"] = m;
    std::printf("%s\n", j.dump(2).c_str());
    return;
  }
  std::printf("where the default frame's time goes (u8, %s, packed, %d threads; %d rounds of %d-frame blocks, medians in ms):\n",
              d.kernel.c_str(), s.threads, rounds, kBlock - kUnrecorded);
  std::printf("  full frame                                          %6.2f\n", full);
  std::printf("  loads only in the sums (no multiply-adds)           %6.2f   the arithmetic beyond them: %5.2f\n",
              no_sums, full - no_sums);
  std::printf("  no loads (constants, alpha, image writes)           %6.2f   the loads beyond them:      %5.2f\n",
              no_loads, full - no_loads);
  std::printf("  loads only (no alpha, no image writes)              %6.2f   alpha and writes beyond:    %5.2f\n",
              loads_only, no_sums - loads_only);
  std::printf("  neither (per-tile and per-strip work)               %6.2f\n", books);
  std::printf("  floors: read %.1f MB %.2f, read + write (%.1f MB written) %.2f, write alone %.2f\n", double(d.read_bytes) / 1e6,
              med[kParts], double(s.out_bytes) / 1e6, med[kParts + 1], med[kParts + 2]);
  std::printf("  (the read floor without its software prefetch, as before 2026-12-14: %.2f)\n", med[kParts + 3]);
  std::printf("  so: loads alone over the read floor %.2f; alpha and writes alone %.2f (the write floor %.2f)\n",
              loads_only - books - med[kParts], no_loads - books, med[kParts + 2]);
}

// ---- The table: the paper's formula, the compact store's variants, the floors ---------------

// fp64 reference without the sun (the sun term is the same ray cast in every variant).
std::vector<std::vector<double>> reference_alpha(const Basis& basis, const luminance::Dome& dome, const SkyFrame& sky) {
  std::vector<std::vector<double>> ref(basis.planes.size());
  for (std::size_t j = 0; j < basis.planes.size(); ++j) {
    const BakedPlane& bp = basis.planes[j];
    const int C = bp.plane.columns(), R = bp.plane.rows(), T = basis.tile_size;
    std::vector<double> num(static_cast<std::size_t>(C * R) * 3, 0.0);
    double den[3] = {0, 0, 0};
    for (std::size_t i = 0; i < dome.size(); ++i)
      for (int c = 0; c < 3; ++c) den[c] += sky.S_rgb[i][static_cast<std::size_t>(c)] * bp.cos_weight[i];
    for (const BakedTile& t : bp.tiles) {
      const int tx = static_cast<int>(t.tile) % bp.tiles_x, ty = static_cast<int>(t.tile) / bp.tiles_x;
      for (int r = 0; r < T && ty * T + r < R; ++r)
        for (int c = 0; c < T && tx * T + c < C; ++c) {
          const double v = double(t.values[static_cast<std::size_t>(r * T + c)]) * bp.cos_weight[t.cell];
          const std::size_t g = static_cast<std::size_t>((ty * T + r) * C + tx * T + c) * 3;
          for (int ch = 0; ch < 3; ++ch) num[g + static_cast<std::size_t>(ch)] += sky.S_rgb[t.cell][static_cast<std::size_t>(ch)] * v;
        }
    }
    for (std::size_t k = 0; k < num.size(); ++k) num[k] = den[k % 3] > 0 ? std::clamp(num[k] / den[k % 3], 0.0, 1.0) : 0;
    ref[j] = std::move(num);
  }
  return ref;
}

// The paper's formula as written: dense fp32 Ibasis_ij = C_ij f_ij for every cell and texel,
// Isum_j = sum_i S_i Ibasis_ij, one plane's images at a time (8 planes would need 2.9 GB).
Row dense_row(const Setup& s, const std::vector<std::vector<double>>& ref) {
  const Basis& basis = s.basis;
  const luminance::Dome& dome = s.dome;
  const SkyFrame& sky = s.sky;
  Row r{"dense fp32, every cell (paper)"};
  std::vector<PlaneImage> ims(basis.planes.size());
  for (std::size_t j = 0; j < basis.planes.size(); ++j) {
    const BakedPlane& bp = basis.planes[j];
    const int C = bp.plane.columns(), R = bp.plane.rows(), T = basis.tile_size;
    const std::size_t texels = static_cast<std::size_t>(C * R);
    std::vector<float> dense(dome.size() * texels, 0.f);
    for (const BakedTile& t : bp.tiles) {
      const int tx = static_cast<int>(t.tile) % bp.tiles_x, ty = static_cast<int>(t.tile) / bp.tiles_x;
      for (int rr = 0; rr < T && ty * T + rr < R; ++rr)
        for (int c = 0; c < T && tx * T + c < C; ++c)
          dense[t.cell * texels + static_cast<std::size_t>((ty * T + rr) * C + tx * T + c)] =
              static_cast<float>(double(t.values[static_cast<std::size_t>(rr * T + c)]) * bp.cos_weight[t.cell]);
    }
    std::vector<float> acc(3 * texels);
    double den[3] = {0, 0, 0};
    for (std::size_t i = 0; i < dome.size(); ++i)
      for (int c = 0; c < 3; ++c) den[c] += sky.S_rgb[i][static_cast<std::size_t>(c)] * bp.cos_weight[i];
    const double sec = bench::best_time_s([&] {
      std::fill(acc.begin(), acc.end(), 0.f);
      float* a0 = acc.data();
      float* a1 = a0 + texels;
      float* a2 = a1 + texels;
      for (std::size_t i = 0; i < dome.size(); ++i) {
        const float k0 = static_cast<float>(sky.S_rgb[i][0]), k1 = static_cast<float>(sky.S_rgb[i][1]),
                    k2 = static_cast<float>(sky.S_rgb[i][2]);
        dense_sum(dense.data() + i * texels, texels, k0, k1, k2, a0, a1, a2);
      }
      bench::keep(acc);
    }, 3);
    r.ms += 1e3 * sec;
    r.bytes += double(dense.size() * sizeof(float));
    ims[j].columns = C;
    ims[j].rows = R;
    ims[j].alpha_unorm16.resize(3 * texels);  // the same output format as the Recombiner's
    for (std::size_t t = 0; t < texels; ++t)
      for (int c = 0; c < 3; ++c)
        ims[j].alpha_unorm16[3 * t + static_cast<std::size_t>(c)] =
            to_unorm16(den[c] > 0 ? static_cast<float>(double(acc[static_cast<std::size_t>(c) * texels + t]) / den[c]) : 0.f);
  }
  errors(ref, ims, r);
  return r;
}

// The compact store: tiles, skips, quantisation; one thread, then all.
struct Case {
  Quantisation q;
  int threads;
  RecombineKernel kernel;
  bool packed = true;
};

std::vector<Case> compact_cases(int threads) {
  std::vector<Case> cases = {{Quantisation::u8, 1, RecombineKernel::scalar}};
  for (const RecombineKernel k : {RecombineKernel::avx2, RecombineKernel::avx512})
    if (kernel_supported(k)) {
      cases.push_back({Quantisation::u8, 1, k, false});
      cases.push_back({Quantisation::u8, 1, k, true});
    }
  for (const Quantisation q : {Quantisation::u16, Quantisation::fp16, Quantisation::f32})
    cases.push_back({q, 1, RecombineKernel::automatic});
  cases.push_back({Quantisation::u8, threads, RecombineKernel::automatic, false});
  // The kernel of a CPU without AVX-512 (most laptops), on all threads.
  if (kernel_supported(RecombineKernel::avx512) && kernel_supported(RecombineKernel::avx2))
    cases.push_back({Quantisation::u8, threads, RecombineKernel::avx2, true});
  cases.push_back({Quantisation::u8, threads, RecombineKernel::automatic, true});
  for (const Quantisation q : {Quantisation::u16, Quantisation::fp16})
    cases.push_back({q, threads, RecombineKernel::automatic, true});
  return cases;
}

// Of the u8 scalar one-thread run: the store's size, its skips, and the sun's cost when cast.
struct U8Figures {
  std::size_t store_bytes = 0;
  RecombineStats stats;
  double sun_ms = 0;
  std::uint64_t sun_rays = 0, sun_edge_texels = 0;
};

Row compact_row(const Setup& s, const std::vector<std::vector<double>>& ref, const Case& c, U8Figures& u8) {
  const auto& [q, th, kernel, packed] = c;
  const BasisStore store = BasisStore::from_bytes(serialise_basis(s.basis, q));
  RecombineOptions o;
  o.sun = false;
  o.threads = th;
  o.kernel = kernel;
  o.packed_layout = packed;
  const auto t_build = std::chrono::steady_clock::now();
  Recombiner rec(store, o);
  const double build_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_build).count();
  rec.run(s.sky2);  // warm-up; the timed runs alternate sky, sky2 so that none is skipped as unchanged
  const std::string layout = rec.stats().kernel == "scalar" ? "" : rec.stats().packed_layout ? ", packed" : ", contiguous";
  Row r{"tiles " + to_string(q) + ", " + rec.stats().kernel + layout + ", " + std::to_string(th) + " thread" + (th > 1 ? "s" : "")};
  r.threads = th;
  r.build_ms = build_ms;
  int flip = 0;
  r.ms = 1e3 * bench::best_time_s([&] { rec.run((flip++ & 1) ? s.sky2 : s.sky); }, 5);
  const RecombineStats stats = rec.stats();  // before the next run, which reuses the result
  r.bytes = double(stats.bytes_read);
  errors(ref, rec.run(s.sky), r);
  if (q == Quantisation::u8 && th == 1 && kernel == RecombineKernel::scalar) {
    u8.store_bytes = store.size_bytes();
    u8.stats = stats;
    RecombineOptions os = o;
    os.sun = true;
    Recombiner with_sun(store, os);
    with_sun.run(s.sky);
    u8.sun_ms = with_sun.stats().ms_sun;
    u8.sun_rays = with_sun.stats().sun_rays;
    u8.sun_edge_texels = with_sun.stats().sun_edge_texels;
  }
  return r;
}

// memcpy bandwidth (one thread), and the read floor: the u8 run's streamed bytes read once
// (traffic_floor_ms) on 1 and on all threads, from a buffer 8x the last-level cache; the read +
// write floor: the same reads, and the alpha images (out_bytes) written once with non-temporal
// stores.
struct Floors {
  double memcpy_gbs = 0;
  std::size_t floor_bytes = 0;
  double read_floor_ms[2] = {0, 0}, rw_floor_ms[2] = {0, 0};  // 1 thread, all threads
};

Floors measure_floors(std::vector<std::uint8_t>& src, std::vector<std::uint8_t>& dst, std::size_t u8_bytes_read,
                      std::size_t out_bytes, int threads) {
  Floors f;
  const double memcpy_s = bench::best_time_s([&] { std::memcpy(dst.data(), src.data(), src.size()); bench::keep(dst); }, 3);
  f.memcpy_gbs = double(src.size()) / memcpy_s / 1e9;
  f.floor_bytes = std::min<std::size_t>(src.size(), u8_bytes_read) & ~std::size_t(63);
  for (const int k : {0, 1})
    for (const bool write : {false, true})
      (write ? f.rw_floor_ms : f.read_floor_ms)[k] =
          traffic_floor_ms(src.data(), f.floor_bytes, dst.data(), write ? out_bytes : 0, k == 0 ? 1 : threads);
  return f;
}

// The bandwidth goal, paired: one read-floor pass, one read+write-floor pass, then one frame of
// the default (u8, automatic kernel, packed, all threads), round after round, so that all see
// the same load on the host. Apart, best of 5 each, they were taken up to a minute apart, and
// this VM's speed drifts by +-30 % over minutes: the table's "of floor" moved 0.48-0.75
// between runs. The frame must write its alpha images too, so read floor / read+write floor
// is the most of the read floor that any frame can reach.
constexpr int kPairedRounds = 31;
struct PairedRound {
  double floor_ms, rw_ms, frame_ms;
};
// The same rounds for the 16-bit stores, each against the floor for its own bytes (twice the
// u8 run's): how near the floor the kernel is when the reads, not the per-texel work, dominate.
struct PairedVariant {
  Quantisation q;
  std::unique_ptr<BasisStore> store;
  std::unique_ptr<Recombiner> rec;
  std::size_t bytes = 0;
  std::vector<PairedRound> rounds;
};
struct Paired {
  std::vector<PairedRound> rounds;  // the u8 default's
  std::vector<PairedVariant> wide;
};

Paired paired_rounds(const Setup& s, std::vector<std::uint8_t>& src, std::vector<std::uint8_t>& dst, std::size_t floor_bytes) {
  Paired out;
  for (const Quantisation q : {Quantisation::u16, Quantisation::fp16}) {
    PairedVariant v{q, std::make_unique<BasisStore>(BasisStore::from_bytes(serialise_basis(s.basis, q))), nullptr, 0, {}};
    RecombineOptions o;
    o.sun = false;
    o.threads = s.threads;
    v.rec = std::make_unique<Recombiner>(*v.store, o);
    v.rec->run(s.sky2);
    v.bytes = std::min<std::size_t>(src.size(), v.rec->stats().bytes_read) & ~std::size_t(63);
    out.wide.push_back(std::move(v));
  }
  const BasisStore store = BasisStore::from_bytes(serialise_basis(s.basis, Quantisation::u8));
  RecombineOptions o;
  o.sun = false;
  o.threads = s.threads;
  Recombiner rec(store, o);
  rec.run(s.sky2);
  const auto paired = [&](Recombiner& r, std::size_t bytes, int round) {
    const double floor_ms = traffic_floor_ms(src.data(), bytes, dst.data(), 0, s.threads, 1);
    const double rw_ms = traffic_floor_ms(src.data(), bytes, dst.data(), s.out_bytes, s.threads, 1);
    const auto t0 = std::chrono::steady_clock::now();
    r.run((round & 1) ? s.sky2 : s.sky);
    return PairedRound{floor_ms, rw_ms, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count()};
  };
  for (int round = 0; round < kPairedRounds; ++round) {
    out.rounds.push_back(paired(rec, floor_bytes, round));
    for (PairedVariant& v : out.wide) v.rounds.push_back(paired(*v.rec, v.bytes, round));
  }
  return out;
}

bench::Quartiles over(const std::vector<PairedRound>& rs, double (*of)(const PairedRound&)) {
  std::vector<double> v;
  for (const PairedRound& r : rs) v.push_back(of(r));
  return bench::quartiles(std::move(v));
}
double of_read_floor(const PairedRound& r) { return r.floor_ms / r.frame_ms; }
double of_rw_floor(const PairedRound& r) { return r.rw_ms / r.frame_ms; }
double read_over_rw(const PairedRound& r) { return r.floor_ms / r.rw_ms; }
double floor_ms_of(const PairedRound& r) { return r.floor_ms; }
double rw_ms_of(const PairedRound& r) { return r.rw_ms; }
double frame_ms_of(const PairedRound& r) { return r.frame_ms; }

nlohmann::ordered_json quartiles_json(const bench::Quartiles& q) {
  return nlohmann::ordered_json{{"median", q.median}, {"q1", q.q1}, {"q3", q.q3}};
}

void print_json_report(const Setup& s, const std::vector<Row>& rows, const U8Figures& u8, const Floors& fl, const Paired& pr) {
  const BakeStats& bs = s.basis.stats;
  const bench::Quartiles of_read = over(pr.rounds, of_read_floor);
  const double dense_ms = rows[0].ms;
  nlohmann::ordered_json j;
  j["scene"] = {{"triangles", s.scene.model.triangles.size()}, {"planes", s.scene.planes.size()}, {"texels", 512 * 512},
                {"dome", s.dome.spec()}, {"cells", s.dome.size()}, {"samples_per_cell", s.samples}};
  j["bake"] = {{"seconds", bs.seconds}, {"rays", bs.rays}, {"rays_per_s", bs.rays_per_s}, {"threads", bs.threads},
               {"pairs", bs.pairs}, {"pairs_below_horizon", bs.pairs_below_horizon}, {"pairs_culled", bs.pairs_culled},
               {"pairs_traced_empty", bs.pairs_traced_empty}, {"tiles_stored", bs.tiles_stored},
               {"rays_per_cpu_s", bs.rays_per_cpu_s},
               {"one_plane_rays_per_cpu_s_packets", s.packets.rays_per_cpu_s}, {"one_plane_rays_per_cpu_s_single", s.single.rays_per_cpu_s}};
  j["store_bytes_u8"] = u8.store_bytes;
  j["memcpy_gb_per_s"] = fl.memcpy_gbs;
  j["read_floor_ms"] = {{"bytes", fl.floor_bytes}, {"one_thread", fl.read_floor_ms[0]}, {"all_threads", fl.read_floor_ms[1]}};
  j["read_write_floor_ms"] = {{"bytes_read", fl.floor_bytes}, {"bytes_written", s.out_bytes},
                              {"one_thread", fl.rw_floor_ms[0]}, {"all_threads", fl.rw_floor_ms[1]}};
  j["paired_of_read_floor"] = {{"threads", s.threads}, {"rounds", kPairedRounds}, {"median", of_read.median},
                               {"q1", of_read.q1}, {"q3", of_read.q3}};
  j["paired_of_read_write_floor"] = quartiles_json(over(pr.rounds, of_rw_floor));
  j["paired_medians_ms"] = {{"read_floor", over(pr.rounds, floor_ms_of).median}, {"read_write_floor", over(pr.rounds, rw_ms_of).median},
                            {"frame", over(pr.rounds, frame_ms_of).median}};
  j["paired_read_over_read_write_floor"] = quartiles_json(over(pr.rounds, read_over_rw));
  for (const PairedVariant& v : pr.wide)
    j["paired_" + to_string(v.q)] = {
        {"bytes_read", v.bytes},
        {"of_read_floor", quartiles_json(over(v.rounds, of_read_floor))},
        {"of_read_write_floor", quartiles_json(over(v.rounds, of_rw_floor))},
        {"medians_ms", {{"read_floor", over(v.rounds, floor_ms_of).median},
                        {"read_write_floor", over(v.rounds, rw_ms_of).median},
                        {"frame", over(v.rounds, frame_ms_of).median}}}};
  j["sun"] = {{"ms", u8.sun_ms}, {"rays", u8.sun_rays}, {"edge_texels", u8.sun_edge_texels}};
  j["skips_u8"] = {{"cells_used", u8.stats.cells_used}, {"cells_skipped_negligible", u8.stats.cells_skipped_negligible},
                   {"cells_below_horizon", u8.stats.cells_below_horizon}, {"entries_used", u8.stats.entries_used},
                   {"tiles_empty", u8.stats.tiles_empty}, {"strips_streamed", u8.stats.strips_streamed},
                   {"strips_constant", u8.stats.strips_constant}, {"strips_zero", u8.stats.strips_zero}};
  for (const Row& r : rows)
    j["variants"].push_back({{"name", r.name}, {"ms", r.ms}, {"threads", r.threads}, {"build_ms", r.build_ms}, {"max_err", r.max_err}, {"rms_err", r.rms_err},
                             {"bytes", r.bytes}, {"gb_per_s", r.bytes / (r.ms * 1e-3) / 1e9}, {"speedup", dense_ms / r.ms}});
  std::cout << j.dump(1) << "\n";
}

void print_bake_and_store(const Setup& s, const U8Figures& u8, double memcpy_gbs) {
  const BakeStats& bs = s.basis.stats;
  std::printf("bake: %.1f s, %.3g rays, %.2f M rays/s on %d threads (%.2f M per CPU-second, ray generation included)\n"
              "      one plane, one thread, per CPU-second: packets of 16 %.2f M rays/s, rtcOccluded1 %.2f M rays/s (x%.2f)\n",
              bs.seconds, double(bs.rays), bs.rays_per_s / 1e6, bs.threads, bs.rays_per_cpu_s / 1e6,
              s.packets.rays_per_cpu_s / 1e6, s.single.rays_per_cpu_s / 1e6,
              s.packets.rays_per_cpu_s / std::max(1.0, s.single.rays_per_cpu_s));
  std::printf("      (cell, tile) pairs %llu: below horizon %llu, culled %llu, traced empty %llu, stored %llu\n",
              static_cast<unsigned long long>(bs.pairs), static_cast<unsigned long long>(bs.pairs_below_horizon),
              static_cast<unsigned long long>(bs.pairs_culled), static_cast<unsigned long long>(bs.pairs_traced_empty),
              static_cast<unsigned long long>(bs.tiles_stored));
  const RecombineStats& st = u8.stats;
  std::printf("store u8 %.1f MB; memcpy %.1f GB/s; sun shadow %.2f ms when cast (%llu rays, %llu edge texels resampled); u8 skips: %llu cells used, %llu "
              "negligible, %llu below horizon, %llu empty tiles\n"
              "      strips of 256 texels: %llu streamed, %llu constant (added once), %llu zero (skipped)\n\n",
              double(u8.store_bytes) / 1e6, memcpy_gbs, u8.sun_ms, static_cast<unsigned long long>(u8.sun_rays),
              static_cast<unsigned long long>(u8.sun_edge_texels),
              static_cast<unsigned long long>(st.cells_used), static_cast<unsigned long long>(st.cells_skipped_negligible),
              static_cast<unsigned long long>(st.cells_below_horizon), static_cast<unsigned long long>(st.tiles_empty),
              static_cast<unsigned long long>(st.strips_streamed), static_cast<unsigned long long>(st.strips_constant),
              static_cast<unsigned long long>(st.strips_zero));
}

void print_floors_and_paired(const Setup& s, const Floors& fl, const Paired& pr) {
  std::printf("read floor: the u8 run's %.1f MB read once takes %.2f ms on 1 thread, %.2f ms on %d;\n"
              "  with the %.1f MB of alpha images written (non-temporal) as well: %.2f ms, %.2f ms\n\n",
              double(fl.floor_bytes) / 1e6, fl.read_floor_ms[0], fl.read_floor_ms[1], s.threads, double(s.out_bytes) / 1e6,
              fl.rw_floor_ms[0], fl.rw_floor_ms[1]);
  const bench::Quartiles of_read = over(pr.rounds, of_read_floor), of_rw = over(pr.rounds, of_rw_floor),
                         r_over_rw = over(pr.rounds, read_over_rw);
  std::printf("paired (a read-floor pass, a read+write-floor pass, then a frame of the default on %d threads, %d rounds):\n"
              "  of read floor median %.2f, quartiles %.2f-%.2f (the goal: >= 0.70)\n"
              "  of read+write floor median %.2f, quartiles %.2f-%.2f\n"
              "  read floor / read+write floor (the most of the read floor a frame that writes its images can reach)"
              " median %.2f, quartiles %.2f-%.2f\n"
              "  (medians: read floor %.2f ms, read+write floor %.2f ms, frame %.2f ms)\n",
              s.threads, kPairedRounds, of_read.median, of_read.q1, of_read.q3, of_rw.median, of_rw.q1, of_rw.q3,
              r_over_rw.median, r_over_rw.q1, r_over_rw.q3, over(pr.rounds, floor_ms_of).median,
              over(pr.rounds, rw_ms_of).median, over(pr.rounds, frame_ms_of).median);
  for (const PairedVariant& v : pr.wide) {
    const bench::Quartiles a = over(v.rounds, of_read_floor), b = over(v.rounds, of_rw_floor);
    std::printf("  the same rounds, %s store (%.1f MB read, against its own floor): of read floor median %.2f, quartiles %.2f-%.2f;"
                " of read+write floor %.2f (%.2f-%.2f); medians: read floor %.2f ms, frame %.2f ms\n",
                to_string(v.q).c_str(), double(v.bytes) / 1e6, a.median, a.q1, a.q3, b.median, b.q1, b.q3,
                over(v.rounds, floor_ms_of).median, over(v.rounds, frame_ms_of).median);
  }
  std::printf("\n");
}

// "of floor": the time to read these bytes once (the read floor, scaled to them, on as many
// threads) over the frame's time: 1 would be bound by the bytes alone. "of r+w": the same with
// the alpha images' writes in the floor (the read part scaled, the write part as measured).
void print_variants(const std::vector<Row>& rows, const Floors& fl) {
  const double dense_ms = rows[0].ms;
  std::printf("%-40s %10s %8s %10s %10s %9s %8s %8s %8s %8s %9s\n", "variant (8 planes, sky only)", "ms/frame", "speedup",
              "max err", "rms err", "MB read", "GB/s", "/memcpy", "of floor", "of r+w", "build ms");
  for (const Row& r : rows) {
    const double gbs = r.bytes / (r.ms * 1e-3) / 1e9;
    const int k = r.threads > 1 ? 1 : 0;
    const double scale = r.bytes / double(std::max<std::size_t>(1, fl.floor_bytes));
    const double floor_ms = fl.read_floor_ms[k] * scale;
    const double rw_ms = floor_ms + (fl.rw_floor_ms[k] - fl.read_floor_ms[k]);
    std::printf("%-40s %10.2f %8.1f %10.2e %10.2e %9.1f %8.2f %8.2f %8.2f %8.2f %9.1f\n", r.name.c_str(), r.ms, dense_ms / r.ms,
                r.max_err, r.rms_err, r.bytes / 1e6, gbs, gbs / fl.memcpy_gbs, floor_ms / r.ms, rw_ms / r.ms, r.build_ms);
  }
}

int table(const Setup& s) {
  const std::vector<std::vector<double>> ref = reference_alpha(s.basis, s.dome, s.sky);
  std::vector<Row> rows = {dense_row(s, ref)};
  U8Figures u8;
  for (const Case& c : compact_cases(s.threads)) rows.push_back(compact_row(s, ref, c, u8));
  std::vector<std::uint8_t> src(512u << 20, 1), dst(512u << 20);
  const Floors floors = measure_floors(src, dst, u8.stats.bytes_read, s.out_bytes, s.threads);
  const Paired paired = paired_rounds(s, src, dst, floors.floor_bytes);
  if (s.json_out) {
    print_json_report(s, rows, u8, floors, paired);
    return 0;
  }
  print_bake_and_store(s, u8, floors.memcpy_gbs);
  print_floors_and_paired(s, floors, paired);
  print_variants(rows, floors);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const Setup s = prepare(argc, argv);
  if (const char* dump = bench::option(argc, argv, "--dump-tiles")) return dump_tiles(s.basis, dump);
  if (const int profile = bench::int_option(argc, argv, "--profile", 0); profile > 0)
    return profile_frames(s, profile, bench::has_flag(argc, argv, "--automatic-only"), bench::has_flag(argc, argv, "--packed-only"));
  if (const int rounds = bench::int_option(argc, argv, "--decompose", 0); rounds > 0) {
    print_decomposition(s, decompose(s, rounds), rounds);
    return 0;
  }
  return table(s);
}
