// Dome: direction -> cell lookup through the candidate grid against the naive nearest-light scan,
// time per lookup and mismatches; build time; partition error (sum of solid angles - 2 pi).
#include <cmath>
#include <cstdio>
#include <random>

#include "bench_common.hpp"
#include "skyshade/luminance/dome.hpp"

using namespace skyshade;

int main(int argc, char** argv) {
  const bool json = bench::has_flag(argc, argv, "--json");
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> dirs(200000);
  for (auto& d : dirs) {
    const double z = u(rng), a = 2 * M_PI * u(rng), r = std::sqrt(1 - z * z);
    d = {r * std::cos(a), r * std::sin(a), z};
  }
  if (!json) {
    std::printf("dome lookup: %zu uniform directions on the upper hemisphere\n", dirs.size());
    std::printf("%-12s %6s %10s %12s %12s %9s %11s %14s\n", "dome", "cells", "build ms", "grid ns", "naive ns",
                "speedup", "mismatches", "|sum - 2pi| sr");
  }
  for (int F : {2, 4, 8, 12, 16, 24, 32}) {
    double build_s = 0;
    luminance::Dome dome = luminance::Dome::geodesic(1);
    build_s = bench::best_time_s([&] { dome = luminance::Dome::geodesic(F); }, F > 16 ? 1 : 3);
    std::size_t mismatches = 0;
    for (const auto& d : dirs) mismatches += dome.cell_of(d) != dome.cell_of_brute_force(d);
    long sink = 0;
    const double grid_s = bench::best_time_s([&] {
      for (const auto& d : dirs) sink += dome.cell_of(d);
    });
    const std::size_t naive_n = F > 16 ? dirs.size() / 10 : dirs.size();
    const double naive_s = bench::best_time_s([&] {
      for (std::size_t i = 0; i < naive_n; ++i) sink += dome.cell_of_brute_force(dirs[i]);
    }, 2);
    bench::keep(sink);
    double total = 0;
    for (const auto& c : dome.cells()) total += c.solid_angle_sr;
    const double grid_ns = grid_s / static_cast<double>(dirs.size()) * 1e9, naive_ns = naive_s / static_cast<double>(naive_n) * 1e9;
    if (json) {
      std::printf("{\"dome\":\"%s\",\"cells\":%zu,\"build_ms\":%.2f,\"grid_ns\":%.1f,\"naive_ns\":%.1f,"
                  "\"speedup\":%.1f,\"mismatches\":%zu,\"partition_error_sr\":%.2e}\n",
                  dome.spec().c_str(), dome.size(), build_s * 1e3, grid_ns, naive_ns, naive_ns / grid_ns,
                  mismatches, std::abs(total - 2 * M_PI));
    } else {
      std::printf("%-12s %6zu %10.2f %12.1f %12.1f %8.1fx %11zu %14.2e\n", dome.spec().c_str(), dome.size(),
                  build_s * 1e3, grid_ns, naive_ns, naive_ns / grid_ns, mismatches, std::abs(total - 2 * M_PI));
    }
  }
  return 0;
}
