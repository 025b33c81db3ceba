// Shading: irradiance on the model's normals from one sky, by the paper's six lights (naive:
// the irradiance along each axis; non-negative least squares), SH9 (sun folded in), and the sun
// as its own light + SH9 of the rest, against a brute-force integral of a CIE sky (590k
// directions) plus the sun's exact term. Two skies: clear (CIE 12, sun at 40 deg elevation,
// 80 klx) and overcast (CIE 1, no sun). Normals: 4000 over the sphere, and the pagoda's faces.
// Inputs are what luminance gives runtime: exact S_i per cell of geodesic:8 (sky_truth) and
// the SH9 projection of the sky (here by the same quadrature: luminance's ideal).
//   bench_shading [--json]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <numbers>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "bench_common.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/shading.hpp"

using namespace skyshade;
using namespace skyshade::runtime;
using namespace skyshade::sim;

namespace {
constexpr double kPi = std::numbers::pi;

struct Case {
  std::string name;
  sim::SkyScene scene;
};

struct Truth {
  SkyLighting light;
  std::vector<Eigen::Vector3d> dirs;
  std::vector<double> L_w;  // radiance (G) times solid angle per quadrature direction
};

Truth integrate(const sim::SkyScene& scene, const luminance::Dome& dome) {
  const sim::SkyEvaluator sky(scene);
  const int nt = 384, np = 1536;
  Truth t;
  const double dt = 0.5 * kPi / nt, dp = 2 * kPi / np;
  for (int i = 0; i < nt; ++i) {
    const double th = (i + 0.5) * dt, band = (std::cos(i * dt) - std::cos((i + 1) * dt)) * dp;
    for (int k = 0; k < np; ++k) {
      const double p = (k + 0.5) * dp;
      const Eigen::Vector3d d(std::sin(th) * std::sin(p), std::sin(th) * std::cos(p), std::cos(th));
      const double lw = sky.sky_radiance(d).y() * band;  // the sky without its disc
      t.dirs.push_back(d);
      t.L_w.push_back(lw);
      const auto y = sh9_basis(d);
      for (std::size_t c = 0; c < 9; ++c) t.light.sh9_sky[c] += Eigen::Vector3d::Constant(lw * y[c]);
    }
  }
  const sim::SkyTruth st = sim::sky_truth(scene, dome);
  for (std::size_t i = 0; i < dome.size(); ++i) {
    t.light.cell_dir_enu.push_back(dome.cell(i).dir_enu);
    t.light.cell_S_rgb.push_back(Eigen::Vector3d::Constant(st.S[i]));
  }
  t.light.sun_visible = st.sun_visible;
  t.light.sun_dir_enu = scene.sun_dir_enu;
  t.light.sun_rgb_lux = Eigen::Vector3d::Constant(st.sun_illuminance_lux);
  return t;
}

double truth_at(const Truth& t, const Eigen::Vector3d& n) {
  double e = 0;
  for (std::size_t s = 0; s < t.dirs.size(); ++s) e += t.L_w[s] * std::max(0.0, n.dot(t.dirs[s]));
  if (t.light.sun_visible) e += std::max(0.0, n.dot(t.light.sun_dir_enu)) * t.light.sun_rgb_lux.y();
  return e;
}

}  // namespace

int main(int argc, char** argv) {
  const bool json_out = bench::has_flag(argc, argv, "--json");
  const luminance::Dome dome = luminance::Dome::geodesic(8);
  std::vector<Case> cases(2);
  cases[0].name = "clear (CIE 12) + sun";
  cases[0].scene.cie_type = 12;
  cases[0].scene.sun_dir_enu = Eigen::Vector3d(0, -std::cos(40 * kPi / 180), std::sin(40 * kPi / 180));
  cases[1].name = "overcast (CIE 1)";
  cases[1].scene.cie_type = 1;
  cases[1].scene.sun_visible = false;
  cases[1].scene.zenith_luminance_cd_m2 = 8000;

  // Normals: the sphere, and the pagoda's face normals (the model's own).
  const std::vector<Eigen::Vector3d> sphere = fibonacci_sphere(4000);
  const Mesh pagoda = procedural_pagoda();
  std::vector<Eigen::Vector3d> faces;
  for (const auto& tr : pagoda.triangles) {
    const Eigen::Vector3d a = pagoda.vertices[tr[0]].cast<double>(), b = pagoda.vertices[tr[1]].cast<double>(),
                          c = pagoda.vertices[tr[2]].cast<double>();
    const Eigen::Vector3d n = (b - a).cross(c - a);
    if (n.norm() > 0) faces.push_back(n.normalized());
  }
  const ShadingMethod methods[] = {ShadingMethod::kSixLightsNaive, ShadingMethod::kSixLightsLsq, ShadingMethod::kSH9,
                                   ShadingMethod::kSunSH9};
  nlohmann::ordered_json out = nlohmann::ordered_json::array();
  std::printf("normals: %zu over the sphere, %zu pagoda faces; truth: %d-direction quadrature + the sun's exact term\n",
              sphere.size(), faces.size(), 384 * 1536);
  for (const Case& cs : cases) {
    const Truth t = integrate(cs.scene, dome);
    std::vector<double> truth_sphere, truth_faces;
    for (const auto& n : sphere) truth_sphere.push_back(truth_at(t, n));
    for (const auto& n : faces) truth_faces.push_back(truth_at(t, n));
    std::printf("\n%s: sun %.0f lux, sky horizontal %.0f lux\n", cs.name.c_str(), t.light.sun_rgb_lux.y(),
                t.light.cells_irradiance({0, 0, 1}, false).y());
    std::printf("  %-10s %11s %11s %11s %11s %10s %12s\n", "method", "sphere RMS%", "sphere max%", "faces RMS%",
                "faces max%", "fit ms", "ns/normal");
    for (const ShadingMethod m : methods) {
      ShadingOptions o;
      o.method = m;
      const Shader shader(t.light, o);
      const auto err = [&](const std::vector<Eigen::Vector3d>& ns, const std::vector<double>& tr, double* mx) {
        double s2 = 0, mean = 0, worst = 0;
        for (std::size_t k = 0; k < ns.size(); ++k) {
          const double d = shader.irradiance(ns[k]).y() - tr[k];
          s2 += d * d;
          worst = std::max(worst, std::abs(d));
          mean += tr[k];
        }
        mean /= static_cast<double>(ns.size());
        *mx = 100 * worst / mean;
        return 100 * std::sqrt(s2 / static_cast<double>(ns.size())) / mean;
      };
      double mx_s = 0, mx_f = 0;
      const double rms_s = err(sphere, truth_sphere, &mx_s), rms_f = err(faces, truth_faces, &mx_f);
      double fit_ms = 0;
      fit_ms = 1e3 * bench::best_time_s([&] { bench::keep(Shader(t.light, o)); }, 3);
      Eigen::Vector3d acc = Eigen::Vector3d::Zero();
      const double eval_s = bench::best_time_s([&] {
        for (const auto& n : sphere) acc += shader.irradiance(n);
      });
      bench::keep(acc);
      const double ns_per = 1e9 * eval_s / static_cast<double>(sphere.size());
      std::printf("  %-10s %11.2f %11.2f %11.2f %11.2f %10.3f %12.1f\n", std::string(to_string(m)).c_str(), rms_s, mx_s,
                  rms_f, mx_f, fit_ms, ns_per);
      out.push_back({{"sky", cs.name}, {"method", to_string(m)}, {"sphere_rms_percent", rms_s},
                     {"sphere_max_percent", mx_s}, {"faces_rms_percent", rms_f}, {"faces_max_percent", mx_f},
                     {"fit_ms", fit_ms}, {"ns_per_normal", ns_per}});
    }
    // The whole model with the sun's self-shadowing (ray casts), as render runs it.
    const RayCaster rc(pagoda);
    const Shader shader(t.light);
    ShadedMesh sm;
    const double ms = 1e3 * bench::best_time_s([&] { sm = shade_mesh(pagoda, shader, &rc); }, 3);
    std::printf("  shade_mesh pagoda (%zu triangles, sun+sh9, self-shadowed): %.2f ms, %zu sun rays, %zu shadowed\n",
                pagoda.triangles.size(), ms, sm.stats.sun_rays, sm.stats.sun_shadowed);
    out.push_back({{"sky", cs.name}, {"shade_mesh_ms", ms}, {"triangles", pagoda.triangles.size()},
                   {"sun_rays", sm.stats.sun_rays}, {"sun_shadowed", sm.stats.sun_shadowed}});
  }
  if (json_out) std::cout << out.dump() << "\n";
  return 0;
}
