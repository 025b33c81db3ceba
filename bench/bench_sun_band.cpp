// The sun's shadow along a moving sun (issue 24): the band recast (only the texels near the last
// mask's edges) against casting the whole mask every time, side by side in one run, on the
// pagoda over four 32 m ground quadrants at 6.25 cm texels (the bench_recombine site's ground).
// Per sun step: the sun pass's time per frame (median and range), its rays, and how far the
// band's alpha is from the full cast's (unorm16 steps; 0 = identical).
//   bench_sun_band [--frames N (30)] [--threads N (all)] [--json]
#include <algorithm>
#include <array>
#include <cstdlib>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "bench_common.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/recombine.hpp"

namespace {

using namespace skyshade;
using namespace skyshade::runtime;

Scene ground_scene() {
  Scene s;
  s.model = procedural_pagoda();
  s.model_source = "procedural:pagoda";
  const double texel = 0.0625, side = 512 * texel;
  for (int k = 0; k < 4; ++k) {
    ShadowPlane p;
    p.name = "ground" + std::to_string(k);
    p.origin_enu = {(k & 1) ? 0.0 : -side, (k & 2) ? 0.0 : -side, 0};
    p.size_m = {side, side};
    p.texel_m = texel;
    s.planes.push_back(p);
  }
  return s;
}

SkyFrame sky_with_sun(const luminance::Dome& dome, const Eigen::Vector3d& sun) {
  SkyFrame f;
  f.dome_spec = dome.spec();
  f.S_rgb.assign(dome.size(), {1.0, 1.0, 1.0});
  f.sun_visible = true;
  f.sun_dir_enu = sun;
  f.sun_illuminance_lux = 80000;
  return f;
}

// The sun at azimuth az (from north, clockwise) and elevation el, degrees.
Eigen::Vector3d sun_at(double az_deg, double el_deg) {
  const double az = az_deg * M_PI / 180, el = el_deg * M_PI / 180;
  return {std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), std::sin(el)};
}

struct Run {
  std::vector<double> ms;
  std::uint64_t rays = 0, band_planes = 0, band_texels = 0, cast_planes = 0;
};

struct StepResult {
  double step_deg = 0;
  Run band, full;
  int max_diff = 0;             // unorm16 steps, over every frame and plane
  std::uint64_t texels_differ = 0;
};

StepResult run_step(const BasisStore& store, const luminance::Dome& dome, double step_deg, int frames, int threads) {
  StepResult r;
  r.step_deg = step_deg;
  RecombineOptions band_options, full_options;
  band_options.threads = full_options.threads = threads;
  full_options.sun_band_max_texels = 0;
  Recombiner band(store, band_options), full(store, full_options);
  for (int k = 0; k <= frames; ++k) {
    // Afternoon: the sun going west and down (its true path's shape; the step sets the clock).
    const SkyFrame sky = sky_with_sun(dome, sun_at(200 + k * step_deg, 45 - 0.6 * k * step_deg));
    const auto a = band.run(sky);
    const auto b = full.run(sky);
    for (std::size_t j = 0; j < a.size(); ++j)
      for (std::size_t t = 0; t < a[j].alpha_unorm16.size(); ++t) {
        const int d = std::abs(int(a[j].alpha_unorm16[t]) - int(b[j].alpha_unorm16[t]));
        r.max_diff = std::max(r.max_diff, d);
        r.texels_differ += d != 0;
      }
    if (k == 0) continue;  // the first frame casts everything in both
    for (auto [rec, run] : {std::pair<Recombiner*, Run*>{&band, &r.band}, {&full, &r.full}}) {
      const RecombineStats& s = rec->stats();
      run->ms.push_back(s.ms_sun);
      run->rays += s.sun_rays;
      run->band_planes += s.sun_masks_band;
      run->band_texels += s.sun_band_texels;
    }
  }
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  const bool json_out = bench::has_flag(argc, argv, "--json");
  const char* frames_arg = bench::option(argc, argv, "--frames");
  const char* threads_arg = bench::option(argc, argv, "--threads");
  const int frames = frames_arg ? std::atoi(frames_arg) : 30;
  const int threads = threads_arg ? std::atoi(threads_arg) : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const luminance::Dome dome = luminance::Dome::geodesic(2);  // the sky's cells do not enter the sun pass
  const Scene scene = ground_scene();
  BakeOptions bo;
  bo.samples_per_cell = 1;
  bo.threads = threads;
  bo.progress = [](double f) { std::fprintf(stderr, "\rbake %5.1f %%%s", 100 * f, f >= 1 ? "\n" : ""); };
  const BasisStore store = BasisStore::from_bytes(serialise_basis(bake(scene, dome, bo), Quantisation::u8));

  // Per frame: 2 s between brackets at the sun's true 0.25 deg/min is 0.008 deg; the rest are
  // clocks sped up (replay tests), up to a jump a held sky makes.
  std::vector<StepResult> results;
  for (const double step : {0.008, 0.05, 0.2, 1.0, 3.0}) {
    std::fprintf(stderr, "sun step %.3f deg: %d frames\n", step, frames);
    results.push_back(run_step(store, dome, step, frames, threads));
  }
  const auto spread = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return std::array<double, 3>{v.front(), v[v.size() / 2], v.back()};
  };
  if (json_out) {
    nlohmann::ordered_json j = nlohmann::ordered_json::array();
    for (const auto& r : results) {
      const auto b = spread(r.band.ms), f = spread(r.full.ms);
      j.push_back({{"step_deg", r.step_deg},
                   {"band_ms", {{"min", b[0]}, {"median", b[1]}, {"max", b[2]}}},
                   {"full_ms", {{"min", f[0]}, {"median", f[1]}, {"max", f[2]}}},
                   {"band_rays", r.band.rays}, {"full_rays", r.full.rays}, {"band_planes", r.band.band_planes},
                   {"max_diff_unorm16", r.max_diff}, {"texels_differ", r.texels_differ}});
    }
    std::printf("%s\n", j.dump(1).c_str());
    return 0;
  }
  std::printf("sun pass per frame, pagoda over 4 x 512^2 texels, %d frames a step, %d threads\n", frames, threads);
  std::printf("%-9s %-26s %-26s %-8s %-11s %-12s %s\n", "step deg", "full ms median [min-max]", "band ms median [min-max]",
              "ratio", "rays ratio", "band planes", "alpha diff (unorm16 steps, texels)");
  for (const auto& r : results) {
    const auto b = spread(r.band.ms), f = spread(r.full.ms);
    std::printf("%-9.3f %6.2f [%6.2f-%6.2f]       %6.2f [%6.2f-%6.2f]       %-8.2f %-11.2f %-12llu max %d, %llu\n", r.step_deg,
                f[1], f[0], f[2], b[1], b[0], b[2], b[1] / std::max(1e-9, f[1]),
                double(r.band.rays) / std::max(1.0, double(r.full.rays)),
                static_cast<unsigned long long>(r.band.band_planes), r.max_diff,
                static_cast<unsigned long long>(r.texels_differ));
  }
  return 0;
}
