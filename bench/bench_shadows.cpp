// Shadows against a ray-traced truth (issue #6): alpha per texel of a ground plane and a facade
// around the procedural pagoda, by skyshade's bake + recombination (stratified directions over
// each dome cell, the sun ray-cast at its true direction) and by the paper's method (one
// direction per cell, the light's, from the texel centre: stacked hard copies; the sun folded
// into the S of its cell), against a truth computed without the dome:
//   alpha_true = 1 - (int L V cos dw + E_sun cos V_sun) / (int L cos dw + E_sun cos)
// per texel, averaged over the texel's area: the sky integral over >= 10^4 stratified
// cosine-weighted directions per texel (each from its own stratified point in the texel), V by
// ray casting against the model, V_sun the fraction of the limb-darkened sun disc (radius
// 0.2665 deg) that is visible, >= 256 rays per texel. Skies: CIE 12 (clear) with an 80 klx sun,
// CIE 1 (overcast, no sun), from the project's sky simulator; S_i per cell is that sky's exact
// cell integral (sim::sky_truth, the luminance module's ideal output). Below the horizon
// the radiance is 0 (the dome has no lower half; a facade sees a black ground in both).
// Scene: the pagoda (22.6 m tall), the ground north-west of it (32 x 24 m) and the south face of
// a building 14 m north (32 x 12 m), both at 0.125 m texels (256x192 + 256x96; --quick: 0.25 m
// and fewer variants); the sun at azimuth 137.5, elevation 40 deg, so its shadow falls on both.
// Reports per variant: bake s, per-frame recombination ms, alpha RMS / max against the truth,
// and the sun edge's position (texels) along rows and columns that cross it. The basis is
// stored as u8 (the CLI's default). Results: docs/BENCHMARKS.md.
// Note: skyshade's samples_per_cell = 1 is not the paper's method: each texel draws its one
// direction from 64 random sets per cell (noise); the paper's stacked copies are built here.
//   bench_shadows [--quick] [--directions N (10000)] [--sun-rays N (256)] [--texel M]
//                 [--threads N (1)] [--out DIR (PNG per plane)] [--json]
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <iostream>
#include <memory>
#include <numbers>
#include <numeric>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "bench_common.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/recombine.hpp"

using namespace skyshade;
using namespace skyshade::runtime;
using namespace skyshade::sim;
using Eigen::Vector3d;
using Eigen::Vector3f;

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kSunRadiusDeg = 0.2665;
constexpr double kSunLux = 80000;
constexpr int kChannel = 1;  // G: the channel of the edge measurement and the images

double double_arg(int argc, char** argv, const char* name, double fallback) {
  const char* v = bench::option(argc, argv, name);
  return v ? std::stod(v) : fallback;
}
std::string str_arg(int argc, char** argv, const char* name) {
  const char* v = bench::option(argc, argv, name);
  return v ? v : std::string();
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Counter-based random numbers (one stream per texel), independent of the library's.
struct Rand {
  std::uint64_t s;
  Rand(std::uint64_t seed, std::uint64_t a, std::uint64_t b) : s(mix(mix(seed ^ mix(a)) ^ b)) {}
  static std::uint64_t mix(std::uint64_t x) {
    x += 0x9E3779B97F4A7C15ull;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
  }
  std::uint64_t next() { return mix(s++); }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  void shuffle(std::vector<std::uint32_t>& v) {
    for (std::size_t k = v.size(); k > 1; --k) std::swap(v[k - 1], v[next() % k]);
  }
};

// Shirley-Chiu concentric map [0,1)^2 -> unit disc (area-preserving, so strata stay strata).
Eigen::Vector2d concentric(double u1, double u2) {
  const double a = 2 * u1 - 1, b = 2 * u2 - 1;
  if (a == 0 && b == 0) return {0, 0};
  double r, phi;
  if (std::abs(a) > std::abs(b)) {
    r = a;
    phi = kPi / 4 * (b / a);
  } else {
    r = b;
    phi = kPi / 2 - kPi / 4 * (a / b);
  }
  return {r * std::cos(phi), r * std::sin(phi)};
}

void parallel_rows(int n, int threads, const std::function<void(int)>& fn) {
  std::atomic<int> next{0};
  const auto work = [&] {
    set_flush_denormals();
    for (int r; (r = next.fetch_add(1)) < n;) fn(r);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
}

// ---- Scene and skies ------------------------------------------------------------------------

Scene make_scene(double texel) {
  Scene s;
  s.model = procedural_pagoda();  // 22.6 m tall, roofs 15.6 m wide, centred at the origin
  s.model_source = "procedural:pagoda";
  // The ground north-west of the pagoda, where its sun shadow falls, up to the facade...
  ShadowPlane g;
  g.name = "ground";
  g.origin_enu = {-26, -10, 0};
  g.size_m = {32, 24};
  g.texel_m = texel;
  s.planes.push_back(g);
  // ...and the south-facing facade of a real building 14 m north of the pagoda's centre.
  ShadowPlane f;
  f.name = "facade";
  f.origin_enu = {-26, 14, 0};
  f.u_axis = {1, 0, 0};
  f.v_axis = {0, 0, 1};  // normal u x v = (0, -1, 0): facing the pagoda
  f.size_m = {32, 12};
  f.texel_m = texel;
  s.planes.push_back(f);
  return s;
}

struct Sky {
  std::string name;
  sim::SkyScene scene;
  bool sun = false;
};

std::vector<Sky> make_skies(const Vector3d& sun) {
  std::vector<Sky> skies(2);
  skies[0].name = "clear";
  skies[0].scene.cie_type = 12;
  skies[0].scene.sun_dir_enu = sun;
  skies[0].scene.zenith_luminance_cd_m2 = 5000;
  skies[0].scene.sky_rgb = {0.6, 0.8, 1.0};
  skies[0].scene.sun_illuminance_lux = kSunLux;
  skies[0].scene.sun_radius_deg = kSunRadiusDeg;
  skies[0].sun = true;
  skies[1].name = "overcast";
  skies[1].scene.cie_type = 1;
  skies[1].scene.sun_dir_enu = sun;
  skies[1].scene.sun_visible = false;
  skies[1].scene.zenith_luminance_cd_m2 = 8000;
  return skies;
}

// The luminance module's ideal output for a sky on a dome: exact S per cell, the sun apart.
SkyFrame make_frame(const luminance::Dome& dome, const Sky& sky, bool fold_sun, int threads) {
  sim::SkyTruthOptions o;
  o.threads = threads;
  const sim::SkyTruth t = sim::sky_truth(sky.scene, dome, o);
  SkyFrame f;
  f.dome_spec = dome.spec();
  for (const auto& s : t.S_rgb) f.S_rgb.push_back({s.x(), s.y(), s.z()});
  if (sky.sun) {
    if (fold_sun) {  // the paper: the sun is one more contribution to the cell that holds it
      const int c = dome.cell_of(sky.scene.sun_dir_enu);
      for (auto& v : f.S_rgb[static_cast<std::size_t>(c)]) v += kSunLux;
    } else {
      f.sun_visible = true;
      f.sun_dir_enu = sky.scene.sun_dir_enu.normalized();
      f.sun_illuminance_lux = kSunLux;
    }
  }
  return f;
}

// ---- Truth --------------------------------------------------------------------------------

struct Box {
  Vector3f lo, hi;
  bool hit(const Vector3f& o, const Vector3f& d) const {  // slab test, t >= 0
    float t0 = 0, t1 = 1e30f;
    for (int a = 0; a < 3; ++a) {
      if (std::abs(d[a]) < 1e-12f) {
        if (o[a] < lo[a] || o[a] > hi[a]) return false;
        continue;
      }
      float ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
      if (t0 > t1) return false;
    }
    return true;
  }
};

struct PlaneTruth {
  int C = 0, R = 0;
  bool fold = false;                    // vertical plane: cosine lobe folded onto z >= 0
  std::vector<std::array<double, 3>> blocked[2];  // per sky: int L (1 - V) cos over the sky, per texel
  std::array<double, 3> total[2]{};     // per sky: int L cos, unblocked
  std::vector<double> sun_box, sun_centre;  // blocked fraction of the disc: texel-averaged / from the centre
  double sun_cos = 0;                   // max(0, n.s)
  std::vector<std::array<double, 3>> check[2];  // the same sky integrals with another seed, every 8th row and 2nd column
  std::uint64_t rays_traced = 0, rays_total = 0;
  // alpha of the truth (sky k, texel t, channel c); centre_sun: the sun from the texel centre
  double alpha(int k, std::size_t t, int c, bool centre_sun = false) const {
    const double e = k == 0 ? kSunLux * sun_cos : 0;
    const double sb = k == 0 ? (centre_sun ? sun_centre[t] : sun_box[t]) : 0;
    const double den = total[k][static_cast<std::size_t>(c)] + e;
    return den > 0 ? (blocked[k][t][static_cast<std::size_t>(c)] + e * sb) / den : 0;
  }
};

// Tangent frame of a plane for the cosine lobe: (t1, t2, n); t2 = up for vertical planes.
void plane_frame(const ShadowPlane& p, Vector3d& t1, Vector3d& t2, Vector3d& n, bool& fold) {
  n = p.normal();
  t1 = p.u_axis;
  t2 = p.v_axis;
  if (std::abs(n.z() - 1) < 1e-12) {
    fold = false;
  } else if (std::abs(n.z()) < 1e-12 && std::abs(t2.z() - 1) < 1e-12) {
    fold = true;  // reflecting the lower half of the lobe onto the upper keeps n.d: density 2 cos / pi
  } else {
    throw std::runtime_error("the truth handles ground planes and vertical planes with v = up only");
  }
}

Vector3d lobe_dir(double u1, double u2, const Vector3d& t1, const Vector3d& t2, const Vector3d& n, bool fold) {
  const Eigen::Vector2d p = concentric(u1, u2);
  const double z = std::sqrt(std::max(0.0, 1 - p.squaredNorm()));
  return (p.x() * t1 + (fold ? std::abs(p.y()) : p.y()) * t2 + z * n).normalized();
}

PlaneTruth compute_truth(const ShadowPlane& pl, const RayCaster& rc, const Box& box,
                         const std::vector<sim::SkyEvaluator>& ev, const Vector3d& sun, int grid, int sun_grid,
                         int threads, std::uint64_t plane_index) {
  const std::uint64_t seed0 = 10 * plane_index;  // streams: seed0 + 1 sky, + 2 its check, + 3 sun
  PlaneTruth t;
  t.C = pl.columns();
  t.R = pl.rows();
  Vector3d t1, t2, n;
  plane_frame(pl, t1, t2, n, t.fold);
  const std::size_t texels = static_cast<std::size_t>(t.C) * static_cast<std::size_t>(t.R);
  for (int k = 0; k < 2; ++k) {
    t.blocked[k].assign(texels, {0, 0, 0});
    t.check[k].assign(texels, {0, 0, 0});
  }
  t.sun_box.assign(texels, 0.0);
  t.sun_centre.assign(texels, 0.0);
  t.sun_cos = std::max(0.0, n.dot(sun));
  const double fold_f = t.fold ? 2 : 1;

  // Unblocked totals: midpoint rule on a 1024^2 grid of the same lobe map.
  {
    constexpr int G = 1024;
    std::array<double, 3> tot[2]{};
    for (int a = 0; a < G; ++a)
      for (int b = 0; b < G; ++b) {
        const Vector3d d = lobe_dir((a + 0.5) / G, (b + 0.5) / G, t1, t2, n, t.fold);
        if (d.z() <= 0) continue;
        for (int k = 0; k < 2; ++k) {
          const Vector3d L = ev[static_cast<std::size_t>(k)].sky_radiance(d);
          for (int c = 0; c < 3; ++c) tot[k][static_cast<std::size_t>(c)] += L[c];
        }
      }
    for (int k = 0; k < 2; ++k)
      for (int c = 0; c < 3; ++c)
        t.total[k][static_cast<std::size_t>(c)] = tot[k][static_cast<std::size_t>(c)] * kPi / (fold_f * G * G);
  }

  const Vector3d du = pl.texel_m * pl.u_axis, dv = pl.texel_m * pl.v_axis;
  const Vector3d lifted = pl.origin_enu + rc.ray_offset_m() * n;
  // Sun disc: tangent axes and the disc's radius in the tangent plane.
  const Vector3d e1 = sun.unitOrthogonal(), e2 = sun.cross(e1);
  const double tan_r = std::tan(kSunRadiusDeg * kPi / 180) * (1 - 1e-9);
  const int N = grid * grid, Ns = sun_grid * sun_grid;
  std::atomic<std::uint64_t> traced{0}, total{0};

  parallel_rows(t.R, threads, [&](int r) {
    std::vector<float> ox, oy, oz, dx, dy, dz;
    std::vector<std::uint8_t> hit;
    std::vector<std::uint32_t> perm(static_cast<std::size_t>(std::max(N, Ns)));
    std::uint64_t my_traced = 0, my_total = 0;
    const auto push = [&](const Vector3d& o, const Vector3d& d) {
      const Vector3f of = o.cast<float>(), df = d.cast<float>();
      if (!box.hit(of, df)) return false;
      ox.push_back(of.x()), oy.push_back(of.y()), oz.push_back(of.z());
      dx.push_back(df.x()), dy.push_back(df.y()), dz.push_back(df.z());
      return true;
    };
    const auto trace = [&] {
      hit.assign(ox.size(), 0);
      rc.occluded_batch(ox.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, hit.data());
      my_traced += ox.size();
    };
    const auto clear = [&] {
      for (auto* v : {&ox, &oy, &oz, &dx, &dy, &dz}) v->clear();
    };
    // One sky estimate of texel (c, r) with a seed, into out0 (clear) and out1 (overcast).
    const auto sky_pass = [&](int c, std::uint64_t seed, std::array<double, 3>* out0, std::array<double, 3>* out1) {
      Rand rng(seed, static_cast<std::uint64_t>(r), static_cast<std::uint64_t>(c));
      perm.resize(static_cast<std::size_t>(N));
      std::iota(perm.begin(), perm.end(), 0u);
      rng.shuffle(perm);
      clear();
      for (int s = 0; s < N; ++s) {
        const int a = s / grid, b = s % grid;
        const Vector3d d = lobe_dir((a + rng.uniform()) / grid, (b + rng.uniform()) / grid, t1, t2, n, t.fold);
        const double px = (static_cast<int>(perm[static_cast<std::size_t>(s)]) % grid + rng.uniform()) / grid;
        const double py = (static_cast<int>(perm[static_cast<std::size_t>(s)]) / grid + rng.uniform()) / grid;
        if (d.z() <= 0) continue;
        push(lifted + (c + px) * du + (r + py) * dv, d);
      }
      my_total += static_cast<std::uint64_t>(N);
      trace();
      std::array<double, 3> acc[2]{};
      for (std::size_t q = 0; q < hit.size(); ++q) {
        if (!hit[q]) continue;
        const Vector3d d = Vector3f(dx[q], dy[q], dz[q]).cast<double>().normalized();
        for (int k = 0; k < 2; ++k) {
          const Vector3d L = ev[static_cast<std::size_t>(k)].sky_radiance(d);
          for (int ch = 0; ch < 3; ++ch) acc[k][static_cast<std::size_t>(ch)] += L[ch];
        }
      }
      for (int ch = 0; ch < 3; ++ch) {
        (*out0)[static_cast<std::size_t>(ch)] = acc[0][static_cast<std::size_t>(ch)] * kPi / (fold_f * N);
        (*out1)[static_cast<std::size_t>(ch)] = acc[1][static_cast<std::size_t>(ch)] * kPi / (fold_f * N);
      }
    };
    for (int c = 0; c < t.C; ++c) {
      const std::size_t g = static_cast<std::size_t>(r) * static_cast<std::size_t>(t.C) + static_cast<std::size_t>(c);
      sky_pass(c, seed0 + 1, &t.blocked[0][g], &t.blocked[1][g]);
      if (r % 8 == 3 && c % 2 == 0) sky_pass(c, seed0 + 2, &t.check[0][g], &t.check[1][g]);
      if (t.sun_cos <= 0) continue;
      // The sun: Ns stratified disc directions, weighted by the disc's limb-darkened radiance,
      // once each from its own stratified point in the texel and once from the centre.
      Rand rng(seed0 + 3, static_cast<std::uint64_t>(r), static_cast<std::uint64_t>(c));
      perm.resize(static_cast<std::size_t>(Ns));
      std::iota(perm.begin(), perm.end(), 0u);
      rng.shuffle(perm);
      std::vector<Vector3d> dirs;
      std::vector<double> w;
      double wsum = 0;
      for (int s = 0; s < Ns; ++s) {
        const Eigen::Vector2d p = concentric((s / sun_grid + rng.uniform()) / sun_grid, (s % sun_grid + rng.uniform()) / sun_grid);
        const Vector3d d = (sun + tan_r * (p.x() * e1 + p.y() * e2)).normalized();
        dirs.push_back(d);
        w.push_back(ev[0].sun_radiance(d).y());
        wsum += w.back();
      }
      double blocked_box = 0, blocked_centre = 0;
      for (int pass = 0; pass < 2; ++pass) {
        clear();
        std::vector<int> idx;
        for (int s = 0; s < Ns; ++s) {
          Vector3d o = lifted + (c + 0.5) * du + (r + 0.5) * dv;
          if (pass == 0) {
            const int q = static_cast<int>(perm[static_cast<std::size_t>(s)]);
            o = lifted + (c + (q % sun_grid + rng.uniform()) / sun_grid) * du + (r + (q / sun_grid + rng.uniform()) / sun_grid) * dv;
          }
          if (push(o, dirs[static_cast<std::size_t>(s)])) idx.push_back(s);
        }
        my_total += static_cast<std::uint64_t>(Ns);
        if (idx.empty()) continue;
        trace();
        double b = 0;
        for (std::size_t q = 0; q < idx.size(); ++q)
          if (hit[q]) b += w[static_cast<std::size_t>(idx[q])];
        (pass == 0 ? blocked_box : blocked_centre) = wsum > 0 ? b / wsum : 0;
      }
      t.sun_box[g] = blocked_box;
      t.sun_centre[g] = blocked_centre;
    }
    traced.fetch_add(my_traced);
    total.fetch_add(my_total);
  });
  t.rays_traced = traced.load();
  t.rays_total = total.load();
  return t;
}

// ---- The paper's basis: one direction per cell (the light's), from each texel centre --------

Basis paper_basis(const Scene& scene, const luminance::Dome& dome, int tile_size) {
  const auto t0 = std::chrono::steady_clock::now();
  Basis b;
  b.dome_spec = dome.spec();
  b.cells = dome.size();
  b.tile_size = tile_size;
  b.samples_per_cell = 1;
  b.model_enu = scene.model_enu();
  const RayCaster rc(b.model_enu);
  const double off = rc.ray_offset_m();
  const int T = tile_size;
  for (const ShadowPlane& pl : scene.planes) {
    BakedPlane bp;
    bp.plane = pl;
    bp.tiles_x = (pl.columns() + T - 1) / T;
    bp.tiles_y = (pl.rows() + T - 1) / T;
    const Vector3d n = pl.normal();
    for (std::size_t i = 0; i < dome.size(); ++i) bp.cos_weight.push_back(CellSampler::exact_mean_cosine(dome.cell(i), n));
    std::vector<float> ox, oy, oz, dx, dy, dz;
    std::vector<std::uint8_t> hit;
    for (int ty = 0; ty < bp.tiles_y; ++ty)
      for (int tx = 0; tx < bp.tiles_x; ++tx)
        for (std::size_t i = 0; i < dome.size(); ++i) {  // tile-major, cells ascending: the store's order
          const Vector3d d = dome.cell(i).dir_enu.normalized();
          if (bp.cos_weight[i] <= 0 || n.dot(d) <= 0) continue;
          for (auto* v : {&ox, &oy, &oz, &dx, &dy, &dz}) v->clear();
          const int c0 = tx * T, r0 = ty * T, c1 = std::min(c0 + T, pl.columns()), r1 = std::min(r0 + T, pl.rows());
          for (int r = r0; r < r1; ++r)
            for (int c = c0; c < c1; ++c) {
              const Vector3f o = (pl.texel_centre_enu(c, r) + off * n).cast<float>();
              ox.push_back(o.x()), oy.push_back(o.y()), oz.push_back(o.z());
              dx.push_back(static_cast<float>(d.x())), dy.push_back(static_cast<float>(d.y())), dz.push_back(static_cast<float>(d.z()));
            }
          hit.assign(ox.size(), 0);
          rc.occluded_batch(ox.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, hit.data());
          b.stats.rays += ox.size();
          if (std::find(hit.begin(), hit.end(), std::uint8_t{1}) == hit.end()) continue;
          BakedTile bt;
          bt.cell = static_cast<std::uint32_t>(i);
          bt.tile = static_cast<std::uint32_t>(ty * bp.tiles_x + tx);
          bt.values.assign(static_cast<std::size_t>(T * T), 0.f);
          std::size_t q = 0;
          for (int r = r0; r < r1; ++r)
            for (int c = c0; c < c1; ++c) bt.values[static_cast<std::size_t>((r - r0) * T + (c - c0))] = hit[q++] ? 1.f : 0.f;
          bp.tiles.push_back(std::move(bt));
          ++b.stats.tiles_stored;
        }
    b.planes.push_back(std::move(bp));
  }
  b.stats.seconds = seconds_since(t0);
  b.stats.threads = 1;
  return b;
}

// ---- Errors and the sun edge --------------------------------------------------------------

struct Probe {  // a line of texels crossing the truth's sun edge
  std::size_t plane;
  bool along_rows;
  int line, k;        // the truth's sun fraction crosses 1/2 between texels k and k+1 of the line
  double level;       // midpoint of the truth's alpha (G) 2 texels before and 2 after (k-2, k+3)
  double pos_true;    // texel coordinate (centres at k + 0.5) where the truth crosses `level`
};

struct Line {  // accessor for one row or column of a C x R image
  int C, R;
  bool rows;
  int line;
  int size() const { return rows ? C : R; }
  std::size_t at(int k) const {
    return rows ? static_cast<std::size_t>(line) * static_cast<std::size_t>(C) + static_cast<std::size_t>(k)
                : static_cast<std::size_t>(k) * static_cast<std::size_t>(C) + static_cast<std::size_t>(line);
  }
};

// Crossings of `level` by the linear interpolation of v between texel centres of a line,
// searched from texel a to b; returns the one nearest to `near`, NaN if none.
double nearest_crossing(const std::function<double(int)>& v, int a, int b, double level, double near) {
  double best = std::numeric_limits<double>::quiet_NaN();
  for (int k = a; k < b; ++k) {
    const double v0 = v(k) - level, v1 = v(k + 1) - level;
    if (v0 == 0 && v1 == 0) continue;
    if ((v0 <= 0 && v1 > 0) || (v0 >= 0 && v1 < 0) || (v0 < 0 && v1 >= 0) || (v0 > 0 && v1 <= 0)) {
      const double x = k + 0.5 + v0 / (v0 - v1);
      if (std::isnan(best) || std::abs(x - near) < std::abs(best - near)) best = x;
    }
  }
  return best;
}

std::vector<Probe> find_probes(const std::vector<PlaneTruth>& truth) {
  std::vector<Probe> out;
  for (std::size_t j = 0; j < truth.size(); ++j) {
    const PlaneTruth& t = truth[j];
    if (t.sun_cos <= 0) continue;
    for (int rows = 1; rows >= 0; --rows) {
      const int lines = rows ? t.R : t.C;
      for (int line = 1; line + 1 < lines; ++line) {
        const Line L{t.C, t.R, rows != 0, line};
        const Line Lm{t.C, t.R, rows != 0, line - 1}, Lp{t.C, t.R, rows != 0, line + 1};
        for (int k = 2; k + 3 < L.size(); ++k) {
          const double b0 = t.sun_box[L.at(k)], b1 = t.sun_box[L.at(k + 1)];
          if (!((b0 - 0.5) * (b1 - 0.5) < 0)) continue;
          const double before = t.sun_box[L.at(k - 2)], after = t.sun_box[L.at(k + 3)];
          const bool rising = b1 > b0;
          // A clean edge: fully lit and fully shadowed 2 texels either side...
          if (rising ? !(before <= 1e-3 && after >= 1 - 1e-3) : !(before >= 1 - 1e-3 && after <= 1e-3)) continue;
          // ...and crossing the line at no more than 45 deg from its normal.
          const double g_along = b1 - b0;
          const double g_across = 0.25 * ((t.sun_box[Lp.at(k)] + t.sun_box[Lp.at(k + 1)]) - (t.sun_box[Lm.at(k)] + t.sun_box[Lm.at(k + 1)]));
          if (std::abs(g_across) > std::abs(g_along)) continue;
          Probe p{j, rows != 0, line, k, 0, 0};
          p.level = 0.5 * (t.alpha(0, L.at(k - 2), kChannel) + t.alpha(0, L.at(k + 3), kChannel));
          p.pos_true = nearest_crossing([&](int q) { return t.alpha(0, L.at(q), kChannel); }, k - 2, k + 3, p.level, k + 1.0);
          if (std::isnan(p.pos_true)) continue;
          out.push_back(p);
        }
      }
    }
  }
  return out;
}

struct Errors {
  double rms_all = 0, max = 0, rms_edge = 0, rms_off_edge = 0, rms_centre_sun = 0, truth_mean = 0;
  std::size_t texels = 0, edge_texels = 0;
  std::vector<double> rms_plane;
  // sun edge
  std::size_t probes = 0, found = 0;
  double edge_mean = std::numeric_limits<double>::quiet_NaN(), edge_max = std::numeric_limits<double>::quiet_NaN(),
         edge_p95 = std::numeric_limits<double>::quiet_NaN(), edge_bias = std::numeric_limits<double>::quiet_NaN();
};

Errors measure(const std::vector<PlaneTruth>& truth, const std::vector<PlaneImage>& ims, int k,
               const std::vector<Probe>& probes) {
  Errors e;
  double s_all = 0, s_edge = 0, s_off = 0, s_centre = 0, mean = 0;
  std::size_t n_all = 0, n_edge = 0, n_off = 0;
  for (std::size_t j = 0; j < truth.size(); ++j) {
    const PlaneTruth& t = truth[j];
    double s_plane = 0;
    std::size_t n_plane = 0;
    for (std::size_t g = 0; g < t.sun_box.size(); ++g) {
      const bool edge = k == 0 && t.sun_cos > 0 && t.sun_box[g] > 1e-3 && t.sun_box[g] < 1 - 1e-3;
      double sq = 0, sq_c = 0;
      for (int c = 0; c < 3; ++c) {
        const double a = t.alpha(k, g, c), v = double(ims[j].value(3 * g + static_cast<std::size_t>(c)));
        const double d = v - a, dc = v - t.alpha(k, g, c, true);
        sq += d * d;
        sq_c += dc * dc;
        e.max = std::max(e.max, std::abs(d));
        mean += a;
      }
      s_all += sq;
      s_plane += sq;
      s_centre += sq_c;
      n_all += 3;
      n_plane += 3;
      if (!edge) s_off += sq, n_off += 3;
      else s_edge += sq, n_edge += 3, ++e.edge_texels;
    }
    e.rms_plane.push_back(std::sqrt(s_plane / double(std::max<std::size_t>(1, n_plane))));
  }
  e.texels = n_all / 3;
  e.rms_all = std::sqrt(s_all / double(std::max<std::size_t>(1, n_all)));
  e.rms_centre_sun = std::sqrt(s_centre / double(std::max<std::size_t>(1, n_all)));
  e.rms_edge = std::sqrt(s_edge / double(std::max<std::size_t>(1, n_edge)));
  e.rms_off_edge = std::sqrt(s_off / double(std::max<std::size_t>(1, n_off)));
  e.truth_mean = mean / double(std::max<std::size_t>(1, n_all));
  if (k != 0) return e;
  // Sun edge: each image's crossing of the truth's midpoint level nearest to the truth's crossing.
  constexpr int kWindow = 48;
  std::vector<double> err;
  double bias = 0;
  for (const Probe& p : probes) {
    const PlaneTruth& t = truth[p.plane];
    const Line L{t.C, t.R, p.along_rows, p.line};
    const auto v = [&](int q) { return double(ims[p.plane].value(3 * L.at(q) + kChannel)); };
    const double x = nearest_crossing(v, std::max(0, p.k - kWindow), std::min(L.size() - 1, p.k + kWindow), p.level, p.pos_true);
    ++e.probes;
    if (std::isnan(x)) continue;
    ++e.found;
    err.push_back(std::abs(x - p.pos_true));
    // Signed along the direction from lit to shadowed, so a shift of the whole edge shows.
    const bool rising = t.sun_box[L.at(p.k + 1)] > t.sun_box[L.at(p.k)];
    bias += rising ? x - p.pos_true : p.pos_true - x;
  }
  if (!err.empty()) {
    e.edge_mean = std::accumulate(err.begin(), err.end(), 0.0) / double(err.size());
    e.edge_bias = bias / double(err.size());
    std::sort(err.begin(), err.end());
    e.edge_max = err.back();
    e.edge_p95 = err[std::min(err.size() - 1, static_cast<std::size_t>(0.95 * double(err.size())))];
  }
  return e;
}

// ---- Variants ------------------------------------------------------------------------------

struct Variant {
  std::string name, label;  // label: short, for the images
  bool paper = false;  // one direction per cell (the light's), texel centres; else skyshade's bake
  int F = 8, samples = 16;
  bool exact_sun = true;  // false: the sun folded into the S of its cell
  int sun_edge_samples = RecombineOptions{}.sun_edge_samples;  // 1: one ray per texel centre (hard edge)
};

struct Result {
  Variant v;
  double bake_s = 0;
  std::uint64_t bake_rays = 0;
  std::size_t store_bytes = 0;
  double frame_ms[2] = {0, 0}, sun_ms[2] = {0, 0};
  std::uint64_t sun_rays[2] = {0, 0};  // per frame
  Errors err[2];
  std::vector<PlaneImage> images[2];
};

// What-if (bench-side, not the library): the sun's blocked fraction per texel from g^2 rays, each
// from its own stratified point in the texel toward its own stratified point of the (uniform)
// disc, instead of the recombiner's one ray from the texel centre to the disc's centre.
std::vector<std::vector<double>> soft_sun(const Scene& scene, const RayCaster& rc, const Box& box, const Vector3d& sun,
                                          int g, int threads, std::uint64_t& rays) {
  std::vector<std::vector<double>> out;
  std::atomic<std::uint64_t> traced{0};
  const Vector3d e1 = sun.unitOrthogonal(), e2 = sun.cross(e1);
  const double tan_r = std::tan(kSunRadiusDeg * kPi / 180) * (1 - 1e-9);
  for (std::size_t j = 0; j < scene.planes.size(); ++j) {
    const ShadowPlane& pl = scene.planes[j];
    const int C = pl.columns(), R = pl.rows();
    std::vector<double> sb(static_cast<std::size_t>(C) * static_cast<std::size_t>(R), 0.0);
    const Vector3d n = pl.normal();
    if (n.dot(sun) > 0) {
      const Vector3d du = pl.texel_m * pl.u_axis, dv = pl.texel_m * pl.v_axis, lifted = pl.origin_enu + rc.ray_offset_m() * n;
      parallel_rows(R, threads, [&](int r) {
        std::vector<float> ox, oy, oz, dx, dy, dz;
        std::vector<std::uint8_t> hit;
        std::vector<std::uint32_t> perm(static_cast<std::size_t>(g * g)), owner;
        for (auto* v : {&ox, &oy, &oz, &dx, &dy, &dz}) v->clear();
        for (int c = 0; c < C; ++c) {
          Rand rng(101 + j, static_cast<std::uint64_t>(r), static_cast<std::uint64_t>(c));
          std::iota(perm.begin(), perm.end(), 0u);
          rng.shuffle(perm);
          for (int q = 0; q < g * g; ++q) {
            const Eigen::Vector2d p = concentric((q / g + rng.uniform()) / g, (q % g + rng.uniform()) / g);
            const Vector3f d = (sun + tan_r * (p.x() * e1 + p.y() * e2)).normalized().cast<float>();
            const int m = static_cast<int>(perm[static_cast<std::size_t>(q)]);
            const Vector3f o = (lifted + (c + (m % g + rng.uniform()) / g) * du + (r + (m / g + rng.uniform()) / g) * dv).cast<float>();
            if (!box.hit(o, d)) continue;
            ox.push_back(o.x()), oy.push_back(o.y()), oz.push_back(o.z());
            dx.push_back(d.x()), dy.push_back(d.y()), dz.push_back(d.z());
            owner.push_back(static_cast<std::uint32_t>(c));
          }
        }
        hit.assign(ox.size(), 0);
        rc.occluded_batch(ox.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, hit.data());
        traced.fetch_add(ox.size());
        for (std::size_t q = 0; q < hit.size(); ++q)
          if (hit[q]) sb[static_cast<std::size_t>(r) * static_cast<std::size_t>(C) + owner[q]] += 1.0 / (g * g);
      });
    }
    out.push_back(std::move(sb));
  }
  rays = traced.load();
  return out;
}

// ---- Images --------------------------------------------------------------------------------

// Panels of plane j, G channel, north / up at the top: lit = white (255 (1 - alpha)), then per
// variant the error as 128 + 10 x 255 x (alpha - truth) (darker: too much shadow).
void write_montage(const std::string& path, const std::vector<PlaneTruth>& truth, std::size_t j,
                   const std::vector<const Result*>& cols, const std::vector<Sky>& skies) {
  const PlaneTruth& t = truth[j];
  const int gap = 4, label = 16, C = t.C, R = t.R;
  const int ncol = 1 + 2 * static_cast<int>(cols.size());
  cv::Mat img(static_cast<int>(skies.size()) * (R + label + gap) - gap, ncol * (C + gap) - gap, CV_8UC1, cv::Scalar(255));
  for (int k = 0; k < static_cast<int>(skies.size()); ++k) {
    const int y0 = k * (R + label + gap);
    const auto panel = [&](int col, const std::string& name, const std::function<int(std::size_t)>& value) {
      const int x0 = col * (C + gap);
      cv::putText(img, name, cv::Point(x0 + 2, y0 + label - 4), cv::FONT_HERSHEY_PLAIN, 0.8, cv::Scalar(0), 1, cv::LINE_AA);
      for (int r = 0; r < R; ++r)
        for (int c = 0; c < C; ++c)
          img.at<std::uint8_t>(y0 + label + (R - 1 - r), x0 + c) = static_cast<std::uint8_t>(
              std::clamp(value(static_cast<std::size_t>(r) * static_cast<std::size_t>(C) + static_cast<std::size_t>(c)), 0, 255));
    };
    const std::string sk = skies[static_cast<std::size_t>(k)].name;
    panel(0, sk + ": truth", [&](std::size_t g) { return static_cast<int>(std::lround(255 * (1 - t.alpha(k, g, kChannel)))); });
    for (std::size_t m = 0; m < cols.size(); ++m) {
      const PlaneImage& im = cols[m]->images[k][j];
      const std::string& nm = cols[m]->v.label;
      panel(1 + static_cast<int>(m), nm, [&](std::size_t g) {
        return static_cast<int>(std::lround(255 * (1 - double(im.value(3 * g + kChannel)))));
      });
      panel(1 + static_cast<int>(cols.size() + m), nm + " err x10", [&](std::size_t g) {
        return static_cast<int>(std::lround(128 - 2550 * (double(im.value(3 * g + kChannel)) - t.alpha(k, g, kChannel))));
      });
    }
  }
  if (!cv::imwrite(path, img, {cv::IMWRITE_PNG_COMPRESSION, 9})) throw std::runtime_error("cannot write " + path);
}


// ---- The run, step by step -----------------------------------------------------------------

struct Options {
  bool quick = false, json_out = false;
  int threads = 1;
  double texel = 0.125;
  int grid = 100, sun_grid = 16;  // the truth's strata per side: sky directions, sun-disc rays
  std::string out_dir;
};

Options parse_options(int argc, char** argv) {
  Options o;
  o.quick = bench::has_flag(argc, argv, "--quick");
  o.json_out = bench::has_flag(argc, argv, "--json");
  o.threads = std::max(1, bench::int_option(argc, argv, "--threads", 1));
  o.texel = double_arg(argc, argv, "--texel", o.quick ? 0.25 : 0.125);
  o.grid = static_cast<int>(std::ceil(std::sqrt(double(std::max(1, bench::int_option(argc, argv, "--directions", 10000)))) - 1e-9));
  o.sun_grid = static_cast<int>(std::ceil(std::sqrt(double(std::max(1, bench::int_option(argc, argv, "--sun-rays", 256)))) - 1e-9));
  o.out_dir = str_arg(argc, argv, "--out");
  return o;
}

constexpr double kSunAz = 137.5 * kPi / 180, kSunEl = 40 * kPi / 180;

// What every step reads: the options, the scene, its skies and the ray caster on its model.
struct Setup {
  const Options& opt;
  std::FILE* log;
  const Vector3d& sun;
  const Scene& scene;
  const std::vector<Sky>& skies;
  const Mesh& model;
  const RayCaster& rc;
  const Box& box;
};

struct TruthRun {
  std::vector<PlaneTruth> planes;
  double seconds = 0;
  std::uint64_t traced = 0, total = 0;
  double noise[2] = {0, 0};        // per sky: the truth's own noise (RMS of alpha, two seeds / sqrt 2)
  double horiz_check[2] = {0, 0};  // per sky: ground's unblocked sky / the simulator's horizontal illuminance - 1
  std::vector<Probe> probes;
};

// The truth's own noise for sky k: a second, independent estimate of the sky part on every 8th
// row, every 2nd column.
double truth_noise(const std::vector<PlaneTruth>& truth, int k) {
  double s2 = 0;
  std::size_t n = 0;
  for (const auto& t : truth)
    for (int r = 3; r < t.R; r += 8)
      for (int c = 0; c < t.C; c += 2) {
        const std::size_t g = static_cast<std::size_t>(r) * static_cast<std::size_t>(t.C) + static_cast<std::size_t>(c);
        for (std::size_t ch = 0; ch < 3; ++ch) {
          const double den = t.total[k][ch] + (k == 0 ? kSunLux * t.sun_cos : 0);
          const double d = (t.check[k][g][ch] - t.blocked[k][g][ch]) / den;
          s2 += d * d;
          ++n;
        }
      }
  return std::sqrt(s2 / double(std::max<std::size_t>(1, n)) / 2);
}

// Cross-check of the truth's quadrature: the ground's unblocked sky irradiance (luminance) against
// the simulator's own horizontal illuminance (adaptive quadrature over the dome's cells).
double horizontal_check(const Sky& sky, const PlaneTruth& ground, int k, int threads) {
  sim::SkyTruthOptions so;
  so.threads = threads;
  const double ref = sim::sky_truth(sky.scene, luminance::Dome::geodesic(4), so).horizontal_illuminance_sky_lux;
  const auto& tt = ground.total[k];
  return (0.2126 * tt[0] + 0.7152 * tt[1] + 0.0722 * tt[2]) / ref - 1;
}

TruthRun run_truth(const Setup& s) {
  const Options& opt = s.opt;
  std::fprintf(s.log, "scene: pagoda %zu triangles; ", s.model.triangles.size());
  for (const auto& p : s.scene.planes) std::fprintf(s.log, "%s %dx%d ", p.name.c_str(), p.columns(), p.rows());
  std::fprintf(s.log, "texels of %.3f m; sun az %.1f el %.1f deg, %.0f lux, radius %.4f deg; %d threads\n", opt.texel,
               kSunAz * 180 / kPi, kSunEl * 180 / kPi, kSunLux, kSunRadiusDeg, opt.threads);
  std::fprintf(s.log, "truth: %d sky directions (%d^2 stratified, cosine-weighted) and %d sun-disc rays per texel...\n",
               opt.grid * opt.grid, opt.grid, opt.sun_grid * opt.sun_grid);
  std::fflush(s.log);
  std::vector<sim::SkyEvaluator> ev;
  for (const Sky& sky : s.skies) ev.emplace_back(sky.scene);
  TruthRun t;
  const auto t_truth = std::chrono::steady_clock::now();
  for (std::size_t j = 0; j < s.scene.planes.size(); ++j)
    t.planes.push_back(compute_truth(s.scene.planes[j], s.rc, s.box, ev, s.sun, opt.grid, opt.sun_grid, opt.threads, j));
  t.seconds = seconds_since(t_truth);
  for (const auto& p : t.planes) t.traced += p.rays_traced, t.total += p.rays_total;
  for (int k = 0; k < 2; ++k) t.noise[k] = truth_noise(t.planes, k);
  t.probes = find_probes(t.planes);
  std::fprintf(s.log, "truth: %.1f s, %.3g rays traced of %.3g (the rest miss the model's box); own noise (RMS of alpha, "
               "two seeds / sqrt 2): clear %.2e, overcast %.2e; %zu sun-edge probes\n",
               t.seconds, double(t.traced), double(t.total), t.noise[0], t.noise[1], t.probes.size());
  for (int k = 0; k < 2; ++k)
    t.horiz_check[k] = horizontal_check(s.skies[static_cast<std::size_t>(k)], t.planes[0], k, opt.threads);
  for (std::size_t j = 0; j < t.planes.size(); ++j)
    std::fprintf(s.log, "  %s: sky irradiance clear %.0f / overcast %.0f lux (G), sun %.0f lux (cos %.3f)\n",
                 s.scene.planes[j].name.c_str(), t.planes[j].total[0][1], t.planes[j].total[1][1],
                 kSunLux * t.planes[j].sun_cos, t.planes[j].sun_cos);
  std::fprintf(s.log, "  ground's unblocked sky vs the simulator's horizontal illuminance: clear %+.1e, overcast %+.1e (relative)\n",
               t.horiz_check[0], t.horiz_check[1]);
  std::fflush(s.log);
  return t;
}

std::vector<Variant> make_variants(bool quick) {
  std::vector<Variant> variants;
  const auto add = [&](std::string name, std::string label, bool paper, int F, int n, bool exact, bool in_quick,
                       int edge_samples = RecombineOptions{}.sun_edge_samples) {
    if (quick && !in_quick) return;
    variants.push_back({std::move(name), std::move(label), paper, F, n, exact, edge_samples});
  };
  add("skyshade geodesic:4, 16 samples", "skyshade F4", false, 4, 16, true, false);
  add("skyshade geodesic:8, 4 samples", "skyshade F8 N4", false, 8, 4, true, true);
  add("skyshade geodesic:8, 16 samples (default)", "skyshade", false, 8, 16, true, true);
  add("skyshade default, hard sun edge (1 ray)", "skyshade, hard sun edge", false, 8, 16, true, true, 1);
  add("skyshade geodesic:8, 16 samples, sun in cell", "skyshade, sun in cell", false, 8, 16, false, true);
  add("skyshade geodesic:12, 16 samples", "skyshade F12", false, 12, 16, true, false);
  add("skyshade geodesic:8, samples_per_cell 1", "skyshade N1", false, 8, 1, true, true);
  add("paper geodesic:8, 1 dir/cell, sun in cell", "paper", true, 8, 1, false, true);
  add("paper geodesic:8, 1 dir/cell, exact sun", "paper F8, exact sun", true, 8, 1, true, true);
  add("paper geodesic:16, 1 dir/cell, sun in cell", "paper F16", true, 16, 1, false, false);
  add("paper geodesic:16, 1 dir/cell, exact sun", "paper F16, exact sun", true, 16, 1, true, false);
  return variants;
}

// The last bake, kept while the next variant shares its basis (same method, dome and samples).
struct BakeCache {
  std::string key;
  std::unique_ptr<BasisStore> store;
  double bake_s = 0;
  std::uint64_t rays = 0;
};

const BasisStore& baked(BakeCache& cache, const Setup& s, const Variant& v, const luminance::Dome& dome) {
  const std::string key = std::to_string(v.paper) + "/" + std::to_string(v.F) + "/" + std::to_string(v.samples);
  if (key == cache.key) return *cache.store;
  std::fprintf(s.log, "bake: %s...\n", v.name.c_str());
  std::fflush(s.log);
  Basis basis;
  if (v.paper) {
    basis = paper_basis(s.scene, dome, 64);
  } else {
    BakeOptions bo;
    bo.samples_per_cell = v.samples;
    bo.threads = s.opt.threads;
    basis = bake(s.scene, dome, bo);
  }
  cache.bake_s = basis.stats.seconds;
  cache.rays = basis.stats.rays;
  cache.store.reset();
  cache.store = std::make_unique<BasisStore>(BasisStore::from_bytes(serialise_basis(basis, Quantisation::u8)));
  cache.key = key;
  return *cache.store;
}

// The same light, scaled: alpha is unchanged but the recombiner's reuse skip is defeated.
SkyFrame nudged(const SkyFrame& f, bool sun_too) {
  SkyFrame f2 = f;
  for (auto& sv : f2.S_rgb)
    for (auto& x : sv) x *= 1.000001;
  if (sun_too) f2.sun_illuminance_lux *= 1.000001;
  return f2;
}

// One variant under both skies: the best frame time of 5 (alternating frames, so none is skipped
// as unchanged), then the errors of a frame against the truth.
void time_and_measure(Recombiner& rec, const Setup& s, const TruthRun& truth, const luminance::Dome& dome, Result& res) {
  for (int k = 0; k < 2; ++k) {
    const SkyFrame f = make_frame(dome, s.skies[static_cast<std::size_t>(k)], !res.v.exact_sun, s.opt.threads);
    const SkyFrame f2 = nudged(f, true);
    int flip = 0;
    double sun_ms = 1e300;
    res.frame_ms[k] = 1e3 * bench::best_time_s([&] {
      rec.run((flip++ & 1) ? f2 : f);
      sun_ms = std::min(sun_ms, rec.stats().ms_sun);
    }, 5);
    res.sun_ms[k] = sun_ms;
    res.sun_rays[k] = rec.stats().sun_rays;
    res.images[k] = rec.run(f2);
    res.images[k] = rec.run(f);
    res.err[k] = measure(truth.planes, res.images[k], k, truth.probes);
  }
}

// What-if on the default's basis (bench-side, not the library): the same sky sums, the sun's
// shadow from n rays per texel over the texel and the disc instead of one from the centre.
void add_soft_sun(const Setup& s, const TruthRun& truth, const BasisStore& store, const luminance::Dome& dome,
                  RecombineOptions os, const Result& def, std::vector<std::unique_ptr<Result>>& results) {
  os.sun = false;
  Recombiner rec_sky(store, os);
  const SkyFrame f = make_frame(dome, s.skies[0], false, s.opt.threads);
  const SkyFrame f2 = nudged(f, false);
  int flip = 0;
  const double sky_ms = 1e3 * bench::best_time_s([&] { rec_sky.run((flip++ & 1) ? f2 : f); }, 5);
  rec_sky.run(f2);
  const std::vector<PlaneImage> sky_only = rec_sky.run(f);
  for (const int g : {2, 4}) {
    auto w = std::make_unique<Result>();
    w->v = {"what-if: default + sun " + std::to_string(g * g) + " rays/texel", "soft sun", false, 8, 16, true};
    w->bake_s = def.bake_s;
    w->bake_rays = def.bake_rays;
    w->store_bytes = def.store_bytes;
    std::vector<std::vector<double>> sb;
    w->sun_ms[0] = 1e3 * bench::best_time_s([&] { sb = soft_sun(s.scene, s.rc, s.box, s.sun, g, s.opt.threads, w->sun_rays[0]); }, 1);
    w->frame_ms[0] = sky_ms + w->sun_ms[0];
    w->images[0] = sky_only;
    for (std::size_t j = 0; j < s.scene.planes.size(); ++j) {
      const PlaneView& pv = store.plane(j);
      const double e = kSunLux * std::max(0.0, pv.plane.normal().dot(s.sun));
      for (std::size_t c = 0; c < 3; ++c) {
        double den = 0;
        for (std::size_t i = 0; i < dome.size(); ++i)
          if (pv.cos_weight[i] > 0) den += f.S_rgb[i][c] * pv.cos_weight[i];
        for (std::size_t t = 0; t < sb[j].size(); ++t) {
          std::uint16_t& a = w->images[0][j].alpha_unorm16[3 * t + c];
          a = to_unorm16(static_cast<float>((double(w->images[0][j].value(3 * t + c)) * den + e * sb[j][t]) / (den + e)));
        }
      }
    }
    w->err[0] = measure(truth.planes, w->images[0], 0, truth.probes);
    w->frame_ms[1] = def.frame_ms[1];  // no sun in the overcast sky: the default's result
    w->sun_ms[1] = def.sun_ms[1];
    w->sun_rays[1] = def.sun_rays[1];
    w->images[1] = def.images[1];
    w->err[1] = def.err[1];
    results.push_back(std::move(w));
  }
}

std::vector<std::unique_ptr<Result>> run_variants(const Setup& s, const TruthRun& truth) {
  std::vector<std::unique_ptr<Result>> results;
  BakeCache cache;
  for (const Variant& v : make_variants(s.opt.quick)) {
    auto res = std::make_unique<Result>();
    res->v = v;
    const luminance::Dome dome = luminance::Dome::geodesic(v.F);
    const BasisStore& store = baked(cache, s, v, dome);
    res->bake_s = cache.bake_s;
    res->bake_rays = cache.rays;
    res->store_bytes = store.size_bytes();
    RecombineOptions o;
    o.sun = v.exact_sun;
    o.threads = s.opt.threads;
    o.sun_edge_samples = v.sun_edge_samples;
    o.sun_reuse_texels = 0;  // every timed frame casts the sun's mask (live, it is kept while the sun stands still)
    Recombiner rec(store, o);
    time_and_measure(rec, s, truth, dome, *res);
    results.push_back(std::move(res));
    if (v.label == "skyshade") add_soft_sun(s, truth, store, dome, o, *results.back(), results);
  }
  return results;
}

void print_tables(const Setup& s, const TruthRun& truth, const std::vector<std::unique_ptr<Result>>& results) {
  const auto pct = [](double x) { return 100 * x; };
  for (int k = 0; k < 2; ++k) {
    const bool clear = k == 0;
    std::printf("\n== %s sky (%s): alpha error in %% (absolute, alpha in [0, 1])%s\n", s.skies[static_cast<std::size_t>(k)].name.c_str(),
                clear ? "CIE 12 + sun" : "CIE 1, no sun", clear ? "; sun edge in texels along rows/columns" : "");
    std::printf("%-44s %5s %7s %8s %6s | %6s %6s %6s", "variant", "cells", "bake s", "frame ms", "sun ms", "RMS",
                s.scene.planes[0].name.c_str(), s.scene.planes[1].name.c_str());
    if (clear) std::printf(" %8s %8s %7s", "off-edge", "on-edge", "ctr-sun");
    std::printf(" %6s", "max");
    if (clear) std::printf(" | %5s %5s %5s %6s %9s", "edge", "p95", "max", "bias", "found");
    std::printf("\n");
    for (const auto& r : results) {
      const Errors& e = r->err[k];
      std::printf("%-44s %5zu %7.2f %8.2f %6.2f | %6.3f %6.3f %6.3f", r->v.name.c_str(), luminance::Dome::geodesic(r->v.F).size(),
                  r->bake_s, r->frame_ms[k], r->sun_ms[k], pct(e.rms_all), pct(e.rms_plane[0]), pct(e.rms_plane[1]));
      if (clear) std::printf(" %8.3f %8.2f %7.3f", pct(e.rms_off_edge), pct(e.rms_edge), pct(e.rms_centre_sun));
      std::printf(" %6.2f", pct(e.max));
      if (clear) std::printf(" | %5.2f %5.2f %5.2f %+6.2f %4zu/%-4zu", e.edge_mean, e.edge_p95, e.edge_max, e.edge_bias, e.found, e.probes);
      std::printf("\n");
    }
  }
  const Errors& e0 = results[0]->err[0];
  std::printf("\nRMS over all %zu texels x 3 channels (and per plane); off-edge / on-edge: without / only the %zu texels "
              "inside the truth's sun penumbra or edge (0 < V_sun < 1 over the texel); ctr-sun: against the truth with "
              "the sun seen from each texel centre (its penumbra kept); edge: |crossing - truth's| of the truth's mid "
              "level, nearest within +-48 texels, on %zu rows/columns crossing a clean sun edge; bias > 0: shadow too "
              "small. Times on %d thread(s); frame = sky sums + sun.\n",
              e0.texels, e0.edge_texels, truth.probes.size(), s.opt.threads);
  for (const auto& r : results)
    if (r->v.label == "skyshade" || r->v.label == "soft sun")
      std::printf("sun rays per frame, %s: %llu%s\n", r->v.name.c_str(), static_cast<unsigned long long>(r->sun_rays[0]),
                  r->v.label == "soft sun" ? " (the bench's own loop, not optimised like the recombiner's)" : " (the recombiner's)");
}

void print_json(const Setup& s, const TruthRun& truth, const std::vector<std::unique_ptr<Result>>& results,
                std::chrono::steady_clock::time_point t_start) {
  nlohmann::ordered_json j;
  j["scene"] = {{"model", "procedural:pagoda"}, {"triangles", s.model.triangles.size()}, {"texel_m", s.opt.texel}, {"threads", s.opt.threads}};
  for (std::size_t p = 0; p < s.scene.planes.size(); ++p)
    j["scene"]["planes"].push_back({{"name", s.scene.planes[p].name}, {"columns", truth.planes[p].C}, {"rows", truth.planes[p].R},
                                    {"sky_irradiance_clear_g", truth.planes[p].total[0][1]}, {"sky_irradiance_overcast_g", truth.planes[p].total[1][1]},
                                    {"sun_cos", truth.planes[p].sun_cos}});
  j["sun"] = {{"azimuth_deg", kSunAz * 180 / kPi}, {"elevation_deg", kSunEl * 180 / kPi}, {"illuminance_lux", kSunLux},
              {"radius_deg", kSunRadiusDeg}};
  j["truth"] = {{"directions_per_texel", s.opt.grid * s.opt.grid}, {"sun_rays_per_texel", s.opt.sun_grid * s.opt.sun_grid}, {"seconds", truth.seconds},
                {"rays_traced", truth.traced}, {"rays_total", truth.total}, {"noise_rms_clear", truth.noise[0]},
                {"noise_rms_overcast", truth.noise[1]}, {"sun_edge_probes", truth.probes.size()},
                {"horizontal_vs_simulator_clear", truth.horiz_check[0]}, {"horizontal_vs_simulator_overcast", truth.horiz_check[1]}};
  for (const auto& r : results) {
    nlohmann::ordered_json v = {{"name", r->v.name}, {"method", r->v.paper ? "paper" : "skyshade"}, {"dome", "geodesic:" + std::to_string(r->v.F)},
                                {"samples_per_cell", r->v.samples}, {"exact_sun", r->v.exact_sun}, {"sun_edge_samples", r->v.sun_edge_samples}, {"bake_s", r->bake_s},
                                {"bake_rays", r->bake_rays}, {"store_bytes_u8", r->store_bytes}};
    for (int k = 0; k < 2; ++k) {
      const Errors& e = r->err[k];
      nlohmann::ordered_json sk = {{"frame_ms", r->frame_ms[k]}, {"sun_ms", r->sun_ms[k]}, {"sun_rays", r->sun_rays[k]}, {"rms", e.rms_all}, {"max", e.max},
                                   {"rms_off_sun_edge", e.rms_off_edge}, {"rms_on_sun_edge", e.rms_edge},
                                   {"rms_vs_centre_sun_truth", e.rms_centre_sun}, {"rms_per_plane", e.rms_plane}};
      if (k == 0)
        sk["sun_edge"] = {{"probes", e.probes}, {"found", e.found}, {"mean_texels", e.edge_mean}, {"p95_texels", e.edge_p95},
                          {"max_texels", e.edge_max}, {"bias_texels", e.edge_bias}};
      v[s.skies[static_cast<std::size_t>(k)].name] = sk;
    }
    j["variants"].push_back(v);
  }
  j["seconds_total"] = seconds_since(t_start);
  std::cout << j.dump(1) << "\n";
}

// A montage per plane (truth, then the default's and the paper's alpha and error) under --out.
void write_images(const Setup& s, const TruthRun& truth, const std::vector<std::unique_ptr<Result>>& results) {
  std::filesystem::create_directories(s.opt.out_dir);
  std::vector<const Result*> cols;
  for (const auto& r : results)
    if (r->v.label == "skyshade" || r->v.label == "paper") cols.push_back(r.get());
  for (std::size_t p = 0; p < truth.planes.size(); ++p) {
    const std::string path = s.opt.out_dir + "/shadows_" + s.scene.planes[p].name + ".png";
    write_montage(path, truth.planes, p, cols, s.skies);
    std::fprintf(s.log, "wrote %s\n", path.c_str());
  }
}

}  // namespace

int main(int argc, char** argv) {
  const auto t_start = std::chrono::steady_clock::now();
  const Options opt = parse_options(argc, argv);
  const Vector3d sun(std::sin(kSunAz) * std::cos(kSunEl), std::cos(kSunAz) * std::cos(kSunEl), std::sin(kSunEl));
  Scene scene = make_scene(opt.texel);
  scene.validate();
  const std::vector<Sky> skies = make_skies(sun);
  const Mesh model = scene.model_enu();
  const RayCaster rc(model);
  Eigen::Vector3d lo, hi;
  model.bounds(lo, hi);
  const Box box{(lo - Vector3d::Constant(0.01)).cast<float>(), (hi + Vector3d::Constant(0.01)).cast<float>()};
  const Setup s{opt, opt.json_out ? stderr : stdout, sun, scene, skies, model, rc, box};

  const TruthRun truth = run_truth(s);
  const std::vector<std::unique_ptr<Result>> results = run_variants(s, truth);
  if (!opt.json_out) print_tables(s, truth, results);
  else print_json(s, truth, results, t_start);
  if (!opt.out_dir.empty()) write_images(s, truth, results);
  std::fprintf(s.log, "total %.1f s\n", seconds_since(t_start));
  return 0;
}
