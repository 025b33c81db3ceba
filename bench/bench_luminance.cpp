// Luminance: S_i, the sun and horizontal illuminance from simulated brackets with exact truth
// (all 15 CIE skies, sun elevations 5..85 deg, sun ~1e5 brighter than the sky), skyshade against
// the naive method in the same run:
//   naive = OpenCV 4.6 MergeDebevec on 8-bit frames, every pixel unprojected each frame, each
//           pixel binned whole into the cell of its centre, no sun handling;
//   skyshade = own merge, precomputed split table, the sun as its own light.
// Then the speed of the per-frame work against the memory floor, and time vs error over
// stride and dome size.
//   bench_luminance [--quick] [--json] [--model FILE] [--stride N] [--no-naive] [--speed-only] [--blocks-only]
//                   [--noise SPEC]   the sensor of the accuracy and speed parts (default realistic)
//   bench_luminance --floor [--quick] [--runs N] [--noise SPEC ...]   the photon-floor study only:
//       per case and noise level, the S_i error expected from the electrons per cell (photon
//       floor) beside the measured error and time of strides 1 (every pixel, exact), 2, 4 (auto
//       for this camera), footprint means at 2 and 4 (BracketMeasureOptions::block_sums) and the
//       naive centre binning, median and range over N noise seeds.
//       Noise levels default to none, realistic, low-light (sim::SensorNoise::from_spec).
//   bench_luminance --bayer-blocks [--quick] [--runs N] [--noise SPEC ...]   raw RGGB brackets on the
//       same skies: every superpixel (exact) against block means at strides 2 (auto) and 4,
//       centred (the default) and uncentred, median and range over N noise seeds; noise levels
//       default to none, realistic.
#include <Eigen/Geometry>
#include <sys/resource.h>
#include <chrono>
#include <functional>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/photo.hpp>

#include "bench_common.hpp"
#include "skyshade/base/parallel.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/sim/sky_simulator.hpp"

using namespace skyshade;
using namespace skyshade::luminance;
using namespace skyshade::sim;
using Eigen::Vector3d;

namespace {

constexpr double kDeg = M_PI / 180;

// The read floor of 16-bit data: a plain sum in 16 lanes, compiled for AVX2 where present (as
// the block-means pass): 4x faster than the same loop at the x86-64 baseline.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
[[gnu::always_inline]] inline std::uint32_t sum_u16_impl(const std::uint16_t* d, std::size_t n) {
  std::uint32_t lane[16] = {};
  std::size_t i = 0;
  for (; i + 16 <= n; i += 16)
    for (std::size_t k = 0; k < 16; ++k) lane[k] += d[i + k];
  std::uint32_t s = 0;
  for (const auto v : lane) s += v;
  for (; i < n; ++i) s += d[i];
  return s;
}
std::uint32_t sum_u16_base(const std::uint16_t* d, std::size_t n) { return sum_u16_impl(d, n); }
__attribute__((target("avx2"))) std::uint32_t sum_u16_avx2(const std::uint16_t* d, std::size_t n) {
  return sum_u16_impl(d, n);
}
#pragma GCC diagnostic pop
std::uint32_t sum_u16(const std::uint16_t* d, std::size_t n) {
  static const bool avx2 = __builtin_cpu_supports("avx2");
  return avx2 ? sum_u16_avx2(d, n) : sum_u16_base(d, n);
}

struct Errors {
  double S_rms = 0, S_worst = 0, behind_sun = 0, sun_dir_deg = NAN, sun_E = NAN, horizontal = 0;
};

Errors compare(const SkyTruth& truth, const Dome& dome, const std::vector<double>& S, double horizontal_lux,
               const SunEstimate* sun, bool skip_sun_cell = false) {
  Errors e;
  int n = 0;
  const int behind = dome.cell_of(truth.sun_dir_enu);
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const double rel = S[i] / truth.S[i] - 1;
    if (static_cast<int>(i) == behind) e.behind_sun = std::abs(rel);
    const bool near_sun = std::acos(std::clamp(dome.cell(i).dir_enu.dot(truth.sun_dir_enu), -1.0, 1.0)) <
                          dome.cell(i).radius_rad + 1 * kDeg;
    if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg) || (skip_sun_cell && near_sun)) continue;
    e.S_rms += rel * rel, e.S_worst = std::max(e.S_worst, std::abs(rel)), ++n;
  }
  e.S_rms = std::sqrt(e.S_rms / n);
  e.horizontal = std::abs(horizontal_lux / truth.horizontal_illuminance_lux - 1);
  if (sun && sun->visible) {
    e.sun_dir_deg = std::acos(std::clamp(sun->dir_enu.dot(truth.sun_dir_enu), -1.0, 1.0)) / kDeg;
    e.sun_E = std::abs(sun->illuminance_lux / truth.sun_illuminance_lux - 1);
  }
  return e;
}

// The naive geometry: every pixel unprojected each frame, solid angle from neighbouring rays,
// each pixel binned whole into the cell of its centre, no sun handling.
struct Naive {
  std::vector<double> S;
  double horizontal = 0, merge_ms = 0, reduce_ms = 0;
};
void naive_reduce(const SimulatedCamera& camera, const Dome& dome, const std::function<double(int, int)>& luminance_at,
                  Naive* out) {
  const auto t0 = std::chrono::steady_clock::now();
  const int W = camera.model.width_px(), H = camera.model.height_px();
  std::vector<double> q, v;
  for (int y = 0; y <= H; ++y)
    for (int x = 0; x <= W; ++x) q.insert(q.end(), {x - 0.5, y - 0.5});
  v.resize(q.size() / 2 * 3);
  std::vector<calib::PointStatus> st(q.size() / 2);
  camera.model.unproject(q.data(), st.size(), v.data(), st.data());
  auto ray = [&](int x, int y) {
    const std::size_t k = static_cast<std::size_t>(y) * (W + 1) + x;
    return Vector3d(camera.R_enu_cam * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2]));
  };
  out->S.assign(dome.size(), 0);
  out->horizontal = 0;
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const Vector3d a = ray(x, y), b = ray(x + 1, y), c = ray(x + 1, y + 1), d = ray(x, y + 1);
      if (!(a.allFinite() && b.allFinite() && c.allFinite() && d.allFinite())) continue;
      const Vector3d centre = (a + b + c + d).normalized();
      const int cell = dome.cell_of(centre);
      if (cell < 0) continue;
      const double sr = 0.5 * ((b - a).cross(d - a).norm() + (b - c).cross(d - c).norm());
      const double Y = luminance_at(x, y);
      out->S[cell] += Y * sr;
      out->horizontal += Y * sr * centre.z();
    }
  }
  out->reduce_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// OpenCV 4.6 MergeDebevec on the frames reduced to 8 bits, with the true (linear) response.
cv::Mat opencv_merge(const std::vector<BracketFrame>& frames, const SimulatedCamera& camera, double* ms) {
  const auto t0 = std::chrono::steady_clock::now();
  const int W = frames[0].image.width, H = frames[0].image.height;
  const double max_dn = std::pow(2.0, camera.bit_depth) - 1;
  std::vector<cv::Mat> images;
  std::vector<float> times;
  for (const auto& f : frames) {
    cv::Mat m(H, W, CV_8UC3);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        for (int c = 0; c < 3; ++c)
          m.ptr<std::uint8_t>(y)[3 * x + 2 - c] =
              static_cast<std::uint8_t>(std::lround(f.image.pixel(x, y)[c] / max_dn * 255.0));
    images.push_back(m);
    times.push_back(static_cast<float>(f.exposure_s * f.gain));
  }
  cv::Mat response(256, 1, CV_32FC3), hdr;
  const double black = camera.radiometry.black_level_dn / max_dn * 255;
  for (int z = 0; z < 256; ++z)
    response.at<cv::Vec3f>(z) = cv::Vec3f::all(static_cast<float>(std::max(z - black, 0.5) / 255 * max_dn));
  cv::createMergeDebevec()->process(images, hdr, times, response);
  *ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return hdr;
}

// --- The photon floor -------------------------------------------------------------------------

// Each pixel once: the cell of its centre ray, its solid angle (from its corner rays) and the
// centre's height, unprojected exactly by mrcal (the naive binning's geometry, computed once).
struct PixelGeometry {
  int W = 0, H = 0;
  std::vector<int> cell;  // -1 = no cell / no valid ray
  std::vector<float> sr;
  std::vector<float> z;
};
PixelGeometry pixel_geometry(const SimulatedCamera& camera, const Dome& dome) {
  PixelGeometry g;
  g.W = camera.model.width_px(), g.H = camera.model.height_px();
  const int W = g.W, H = g.H;
  std::vector<double> q, v;
  q.reserve(static_cast<std::size_t>(W + 1) * (H + 1) * 2);
  for (int y = 0; y <= H; ++y)
    for (int x = 0; x <= W; ++x) q.insert(q.end(), {x - 0.5, y - 0.5});
  v.resize(q.size() / 2 * 3);
  std::vector<calib::PointStatus> st(q.size() / 2);
  camera.model.unproject(q.data(), st.size(), v.data(), st.data());
  auto ray = [&](int x, int y) {
    const std::size_t k = static_cast<std::size_t>(y) * (W + 1) + x;
    return Vector3d(camera.R_enu_cam * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2]));
  };
  const std::size_t n = static_cast<std::size_t>(W) * H;
  g.cell.assign(n, -1), g.sr.assign(n, 0), g.z.assign(n, 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const Vector3d a = ray(x, y), b = ray(x + 1, y), c = ray(x + 1, y + 1), d = ray(x, y + 1);
      if (!(a.allFinite() && b.allFinite() && c.allFinite() && d.allFinite())) continue;
      const Vector3d centre = (a + b + c + d).normalized();
      const std::size_t k = static_cast<std::size_t>(y) * W + x;
      g.cell[k] = dome.cell_of(centre);
      g.sr[k] = static_cast<float>(0.5 * ((b - a).cross(d - a).norm() + (b - c).cross(d - c).norm()));
      g.z[k] = static_cast<float>(centre.z());
    }
  return g;
}

// Centre binning on a merged radiance image with the precomputed geometry.
std::vector<double> bin_by_centre(const PixelGeometry& g, const ImageF& radiance, std::size_t cells) {
  std::vector<double> S(cells, 0);
  for (std::size_t k = 0; k < g.cell.size(); ++k)
    if (g.cell[k] >= 0) S[static_cast<std::size_t>(g.cell[k])] += luminance_of(&radiance.data[3 * k]) * double(g.sr[k]);
  return S;
}

// The variance (cd/m^2)^2 of the merge's luminance at a pixel of noise-free radiance L (RGB,
// camera = Rec. 709, no vignetting): per channel the merge's inverse-variance weights with its
// tapers, judged at the expected signal of each exposure, and the sensor's true variance
// (read + shot of signal and dark + rounding) in each; luminance = 0.2126 R + 0.7152 G + 0.0722 B.
// Returns -1 when some channel has no usable exposure (clipped or dark: not a noise question).
struct FloorModel {
  std::vector<double> a;       // per exposure: DN above black per cd/m^2
  std::vector<double> dark_e;  // per exposure: dark electrons
  double e_per_dn = 1, read_dn = 0, l_thr = 1, floor_x = 0, taper = 0.1;
  bool noisy = true;
};
FloorModel floor_model(const SimulatedCamera& camera, const std::vector<double>& exposures) {
  const RadiometricModel& rm = camera.radiometry;
  const MergeOptions mo;
  FloorModel f;
  for (double t : exposures) {
    f.a.push_back(t * camera.gain * rm.nd_transmittance / rm.scale);
    f.dark_e.push_back(camera.dark_current_e_per_s * t);
  }
  f.e_per_dn = rm.gain_e_per_dn / camera.gain;
  f.read_dn = rm.read_noise_dn;
  const double range = rm.saturation_dn - rm.black_level_dn;
  f.l_thr = rm.saturation_dn - mo.saturation_margin * range - rm.black_level_dn;
  f.floor_x = mo.noise_floor_sigma * std::sqrt(f.read_dn * f.read_dn + 1.0 / 12);
  f.taper = mo.taper_fraction;
  f.noisy = camera.shot_noise;
  return f;
}
double luminance_variance(const FloorModel& f, const float* L) {
  static constexpr double kY[3] = {0.2126, 0.7152, 0.0722};
  double var_Y = 0;
  for (int c = 0; c < 3; ++c) {
    double sw = 0, sw2v = 0;
    for (std::size_t k = 0; k < f.a.size(); ++k) {
      const double x = double(L[c]) * f.a[k];
      if (!(x < f.l_thr && x > f.floor_x)) continue;
      const double p = x / f.l_thr, pf = f.floor_x / f.l_thr;
      const double h = std::clamp(std::min((1 - p) / f.taper, (p - pf) / pf), 1e-3, 1.0);
      const double var_dn = f.noisy ? f.read_dn * f.read_dn + (x + f.dark_e[k] / f.e_per_dn) / f.e_per_dn + 1.0 / 12 : 1.0 / 12;
      const double var_L = var_dn / (f.a[k] * f.a[k]);
      // The merge's weight uses its own model (read + shot of the signal + rounding, no dark).
      const double model_var = (f.read_dn * f.read_dn + x / f.e_per_dn + 1.0 / 12) / (f.a[k] * f.a[k]);
      const double w = h / model_var;
      sw += w, sw2v += w * w * var_L;
    }
    if (!(sw > 0)) return -1;
    var_Y += kY[c] * kY[c] * sw2v / (sw * sw);
  }
  return var_Y;
}

// Per cell: the sigma (cd/m^2 sr) of S_i from noise, for point sampling at `stride` (one pixel
// per stride x stride block, weight stride^2 x its solid angle; stride 1 = every pixel): the sum
// over the cell's pixels of (weight)^2 var(Y). Clipped and dark pixels add nothing.
std::vector<double> cell_sigma(const PixelGeometry& g, const ImageF& radiance, const FloorModel& f, int stride,
                               std::size_t cells) {
  std::vector<double> var(cells, 0);
  const double s2 = double(stride) * stride;
  for (int y = 0; y < g.H; y += stride)
    for (int x = 0; x < g.W; x += stride) {
      const std::size_t k = static_cast<std::size_t>(y) * g.W + x;
      if (g.cell[k] < 0) continue;
      const double v = luminance_variance(f, &radiance.data[3 * k]);
      if (v > 0) var[static_cast<std::size_t>(g.cell[k])] += s2 * s2 * double(g.sr[k]) * double(g.sr[k]) * v;
    }
  for (double& v : var) v = std::sqrt(v);
  return var;
}

// The floor over the compared cells (above 5 deg, none within 1 deg of the sun: the sun's own
// pixels are not sky noise): the RMS of the relative sigmas, and the median of the worst |error|
// (q with prod_i P(|N(0, s_i)| < q) = 1/2).
struct Floor {
  double rms = 0, worst = 0;
};
Floor floor_of(const std::vector<double>& sigma, const SkyTruth& truth, const Dome& dome) {
  const bool skip_near_sun = true;
  std::vector<double> rel;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const bool near_sun = std::acos(std::clamp(dome.cell(i).dir_enu.dot(truth.sun_dir_enu), -1.0, 1.0)) <
                          dome.cell(i).radius_rad + 1 * kDeg;
    if (dome.cell(i).dir_enu.z() < std::sin(5 * kDeg) || (skip_near_sun && near_sun)) continue;
    rel.push_back(sigma[i] / truth.S[i]);
  }
  Floor fl;
  for (double r : rel) fl.rms += r * r;
  fl.rms = std::sqrt(fl.rms / double(rel.size()));
  double lo = 0, hi = 10 * (rel.empty() ? 1.0 : *std::max_element(rel.begin(), rel.end()));
  for (int it = 0; it < 60; ++it) {
    const double q = 0.5 * (lo + hi);
    double log_p = 0;
    for (double r : rel) log_p += r > 0 ? std::log(std::max(1e-300, std::erf(q / (r * std::sqrt(2.0))))) : 0;
    (log_p < std::log(0.5) ? lo : hi) = q;
  }
  fl.worst = 0.5 * (lo + hi);
  return fl;
}

struct RunStats {  // median and range over the noise seeds
  std::vector<double> rms, worst, ms;
};
std::string med_range(std::vector<double> v, double scale, int digits) {
  std::sort(v.begin(), v.end());
  char buf[96];
  std::snprintf(buf, sizeof buf, "%.*f (%.*f..%.*f)", digits, scale * v[v.size() / 2], digits, scale * v.front(), digits,
                scale * v.back());
  return buf;
}
double median_of(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// The scene of every accuracy case: CIE type, the sun at azimuth 135 deg and this elevation.
SkyScene bench_scene(int type, double elevation_deg) {
  SkyScene scene;
  scene.cie_type = type;
  scene.sun_dir_enu = calib::enu_from_azimuth_elevation(135, elevation_deg);
  scene.sun_illuminance_lux = 80000;
  scene.zenith_luminance_cd_m2 = 8000;
  scene.sky_rgb = Vector3d(0.8, 0.95, 1.25);
  return scene;
}

// The studies' noise levels (each --noise SPEC, else the defaults) and noise seeds (--runs, 3).
std::vector<std::string> noise_specs(int argc, char** argv, std::vector<std::string> defaults) {
  std::vector<std::string> specs;
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--noise") specs.push_back(argv[i + 1]);
  return specs.empty() ? defaults : specs;
}
int runs_option(int argc, char** argv) {
  const char* runs_arg = bench::option(argc, argv, "--runs");
  return runs_arg ? std::max(1, std::atoi(runs_arg)) : 3;
}

// The study: per case, per noise level, strides 1 (every pixel), 2, 4 and the centre binning.
int photon_floor_study(int argc, char** argv, SimulatedCamera camera, const std::vector<double>& exposures,
                       const Dome& dome, bool quick, bool json) {
  const std::vector<std::string> specs = noise_specs(argc, argv, {"none", "realistic", "low-light"});
  const int runs = runs_option(argc, argv);
  const int auto_stride = auto_stride_px(camera.model);
  // Methods: point samples at strides 1 (every pixel, exact) and 4 (the auto stride), footprint
  // means (point samples that average their footprint, BracketMeasureOptions::block_sums) at 4,
  // block means (Sampling::Blocks, the default) at 2 and 4; then the naive centre binning.
  enum Kind { kPoints, kFootprint, kBlocks };
  struct Method {
    int stride;
    Kind kind;
    std::size_t table;
  };
  const std::vector<Method> methods = {{1, kPoints, 0}, {4, kPoints, 1}, {4, kFootprint, 1}, {2, kBlocks, 2}, {4, kBlocks, 3}};
  std::vector<SkyTable> tables;
  for (const auto& [s, sampling] : {std::pair{1, Sampling::Points}, {4, Sampling::Points}, {2, Sampling::Blocks}, {4, Sampling::Blocks}}) {
    SkyTableOptions o;
    o.stride_px = s;
    o.sampling = sampling;
    tables.push_back(SkyTable::build(camera.model, camera.R_enu_cam, dome, o));
  }
  auto method_name = [&](const Method& m) {
    const char* kind = m.kind == kPoints ? (m.stride == 1 ? "exact " : "points ") : m.kind == kFootprint ? "footpr " : "blocks ";
    return std::string(kind) + std::to_string(m.stride) + (m.stride == auto_stride && m.kind == kBlocks ? "*" : "");
  };
  const PixelGeometry geom = pixel_geometry(camera, dome);
  const std::vector<int> types = quick ? std::vector<int>{1, 12} : std::vector<int>{1, 7, 12, 15};
  const std::vector<double> elevations = quick ? std::vector<double>{30} : std::vector<double>{5, 45};
  if (!json) {
    std::printf("photon floor: %s, %s, auto stride = %d, %d noise seeds per case, 1 thread; S_i over cells above 5 deg\n"
                "floor = the S_i error the electrons per cell allow (rms; worst = median of the max over cells);\n"
                "cells within 1 deg of the sun left out of every column (the sun's pixels are not sky noise)\n",
                camera.model.lensmodel_name().c_str(), dome.spec().c_str(), auto_stride, runs);
    std::printf("%4s %3s %-16s %-9s | %8s %8s | %-26s %-26s | %-24s | %9s\n", "CIE", "el", "noise", "method", "floor",
                "fl worst", "S rms % (range)", "S worst % (range)", "ms (range)", "rms/floor");
  }
  // Summary: per noise level and method, the worst rms/floor and rms/(every-pixel rms).
  std::vector<std::vector<double>> worst_ratio(specs.size(), std::vector<double>(methods.size() + 1, 0)),
      worst_vs_exact(specs.size(), std::vector<double>(methods.size() + 1, 0));
  for (int type : types) {
    for (double elevation : elevations) {
      const SkyScene scene = bench_scene(type, elevation);
      const SkyTruth truth = sky_truth(scene, dome);
      const ImageF radiance = render_radiance(scene, camera);
      for (std::size_t n = 0; n < specs.size(); ++n) {
        SimulatedCamera cam = camera;
        apply_sensor_noise(cam, SensorNoise::from_spec(specs[n]));
        const FloorModel fm = floor_model(cam, exposures);
        // Methods 0..2: the strides; 3: centre binning on the merge (sun's cells left out).
        std::vector<RunStats> st(methods.size() + 1);
        for (int r = 0; r < runs; ++r) {
          cam.seed = 1000 + static_cast<std::uint64_t>(r);
          const std::vector<BracketFrame> frames = expose_bracket(radiance, cam, exposures);
          for (std::size_t m = 0; m < methods.size(); ++m) {
            BracketMeasureOptions bo;
            bo.block_sums = methods[m].kind == kFootprint;
            const auto t0 = std::chrono::steady_clock::now();
            const SkyMeasurement meas = measure_sky_bracket(tables[methods[m].table], frames, cam.radiometry, bo);
            st[m].ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
            const Errors e = compare(truth, dome, meas.S, meas.horizontal_illuminance_lux, &meas.sun, true);
            st[m].rms.push_back(e.S_rms), st[m].worst.push_back(e.S_worst);
          }
          const auto t0 = std::chrono::steady_clock::now();
          const MergeResult merged = merge_bracket(frames, cam.radiometry);
          const std::vector<double> S = bin_by_centre(geom, merged.radiance, dome.size());
          st.back().ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
          const Errors e = compare(truth, dome, S, truth.horizontal_illuminance_lux, nullptr, true);
          st.back().rms.push_back(e.S_rms), st.back().worst.push_back(e.S_worst);
        }
        const double exact_rms = median_of(st[0].rms);
        for (std::size_t m = 0; m <= methods.size(); ++m) {
          const bool binning = m == methods.size();
          const int stride = binning ? 1 : methods[m].stride;
          // Footprint and block means and the binning use every pixel: their floor is stride 1's.
          const bool every_pixel = binning || methods[m].kind != kPoints;
          const Floor fl = floor_of(cell_sigma(geom, radiance, fm, every_pixel ? 1 : stride, dome.size()), truth, dome);
          const double rms = median_of(st[m].rms);
          worst_ratio[n][m] = std::max(worst_ratio[n][m], rms / fl.rms);
          worst_vs_exact[n][m] = std::max(worst_vs_exact[n][m], rms / exact_rms);
          const std::string method = binning ? "binning" : method_name(methods[m]);
          if (json) {
            std::printf("{\"cie\":%d,\"elevation_deg\":%g,\"noise\":\"%s\",\"method\":\"%s\",\"floor_rms\":%.3e,"
                        "\"floor_worst\":%.3e,\"S_rms_median\":%.3e,\"S_worst_median\":%.3e,\"ms_median\":%.2f,"
                        "\"ms_min\":%.2f,\"ms_max\":%.2f,\"runs\":%d}\n",
                        type, elevation, cam.shot_noise ? specs[n].c_str() : "none", method.c_str(), fl.rms, fl.worst,
                        rms, median_of(st[m].worst), median_of(st[m].ms),
                        *std::min_element(st[m].ms.begin(), st[m].ms.end()),
                        *std::max_element(st[m].ms.begin(), st[m].ms.end()), runs);
          } else {
            std::printf("%4d %3.0f %-16s %-9s | %7.4f%% %7.4f%% | %-26s %-26s | %-24s | %9.2f\n", type, elevation,
                        specs[n].c_str(), method.c_str(), 100 * fl.rms, 100 * fl.worst,
                        med_range(st[m].rms, 100, 4).c_str(), med_range(st[m].worst, 100, 4).c_str(),
                        med_range(st[m].ms, 1, 1).c_str(), fl.rms > 0 ? rms / fl.rms : std::nan(""));
          }
          std::fflush(stdout);
        }
      }
    }
  }
  if (!json) {
    std::printf("\nworst over the cases, per noise level: S rms / floor, and S rms / the every-pixel (stride 1) rms\n");
    for (std::size_t n = 0; n < specs.size(); ++n) {
      std::printf("%-16s", specs[n].c_str());
      for (std::size_t m = 0; m <= methods.size(); ++m)
        std::printf(" | %s %5.2f %5.2f", m == methods.size() ? "binning" : method_name(methods[m]).c_str(),
                    worst_ratio[n][m], worst_vs_exact[n][m]);
      std::printf("\n");
    }
  }
  return 0;
}

// Raw Bayer brackets (RGGB, 12 bit) on the same skies: the every-superpixel path (R and B
// interpolated 9:3:3:1 to each quad's centre) against block means at strides 2 (the auto stride
// for this camera's superpixels) and 4, with and without moving the blocks' R and B means to
// the block centre (SkyTableOptions::centre_bayer_blocks), per noise level, in one run.
int bayer_block_study(int argc, char** argv, SimulatedCamera camera, const std::vector<double>& exposures,
                      const Dome& dome, bool quick, bool json) {
  const std::vector<std::string> specs = noise_specs(argc, argv, {"none", "realistic"});
  const int runs = runs_option(argc, argv);
  camera.bayer = true;
  struct Method {
    const char* name;
    int stride;
    Sampling sampling;
    bool centre;
  };
  const std::vector<Method> methods = {{"exact 1", 1, Sampling::Points, true},
                                       {"blocks 2", 2, Sampling::Blocks, true},
                                       {"uncentred 2", 2, Sampling::Blocks, false},
                                       {"blocks 4", 4, Sampling::Blocks, true},
                                       {"uncentred 4", 4, Sampling::Blocks, false}};
  std::vector<SkyTable> tables;
  for (const Method& m : methods) {
    SkyTableOptions o;
    o.cfa = Cfa::RGGB;
    o.stride_px = m.stride;
    o.sampling = m.sampling;
    o.centre_bayer_blocks = m.centre;
    tables.push_back(SkyTable::build(camera.model, camera.R_enu_cam, dome, o));
  }
  const std::vector<int> types = quick ? std::vector<int>{1, 12} : std::vector<int>{1, 7, 12, 15};
  const std::vector<double> elevations = quick ? std::vector<double>{30} : std::vector<double>{5, 45};
  if (!json) {
    std::printf("Bayer blocks: %s, %s, raw RGGB 12-bit, auto stride = %d superpixels, %d noise seeds per case, "
                "1 thread; S_i over cells above 5 deg, none within 1 deg of the sun\n",
                camera.model.lensmodel_name().c_str(), dome.spec().c_str(), auto_stride_px(camera.model, Cfa::RGGB), runs);
    std::printf("%4s %3s %-10s %-11s | %-26s %-26s | %-22s | %8s\n", "CIE", "el", "noise", "method", "S rms % (range)",
                "S worst % (range)", "ms (range)", "rms/exact");
  }
  std::vector<std::vector<double>> worst_vs_exact(specs.size(), std::vector<double>(methods.size(), 0));
  for (int type : types)
    for (double elevation : elevations) {
      const SkyScene scene = bench_scene(type, elevation);
      const SkyTruth truth = sky_truth(scene, dome);
      const ImageF radiance = render_radiance(scene, camera);
      for (std::size_t n = 0; n < specs.size(); ++n) {
        SimulatedCamera cam = camera;
        apply_sensor_noise(cam, SensorNoise::from_spec(specs[n]));
        std::vector<RunStats> st(methods.size());
        for (int r = 0; r < runs; ++r) {
          cam.seed = 1000 + static_cast<std::uint64_t>(r);
          const std::vector<BracketFrame> frames = expose_bracket(radiance, cam, exposures);
          for (std::size_t m = 0; m < methods.size(); ++m) {
            const auto t0 = std::chrono::steady_clock::now();
            const SkyMeasurement meas = measure_sky_bracket(tables[m], frames, cam.radiometry);
            st[m].ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
            const Errors e = compare(truth, dome, meas.S, meas.horizontal_illuminance_lux, &meas.sun, true);
            st[m].rms.push_back(e.S_rms), st[m].worst.push_back(e.S_worst);
          }
        }
        const double exact_rms = median_of(st[0].rms);
        for (std::size_t m = 0; m < methods.size(); ++m) {
          const double rms = median_of(st[m].rms);
          worst_vs_exact[n][m] = std::max(worst_vs_exact[n][m], rms / exact_rms);
          if (json) {
            std::printf("{\"bayer_blocks\":true,\"cie\":%d,\"elevation_deg\":%g,\"noise\":\"%s\",\"method\":\"%s\","
                        "\"S_rms_median\":%.3e,\"S_worst_median\":%.3e,\"ms_median\":%.2f,\"runs\":%d}\n",
                        type, elevation, specs[n].c_str(), methods[m].name, rms, median_of(st[m].worst),
                        median_of(st[m].ms), runs);
          } else {
            std::printf("%4d %3.0f %-10s %-11s | %-26s %-26s | %-22s | %8.2f\n", type, elevation, specs[n].c_str(),
                        methods[m].name, med_range(st[m].rms, 100, 4).c_str(), med_range(st[m].worst, 100, 4).c_str(),
                        med_range(st[m].ms, 1, 1).c_str(), rms / exact_rms);
          }
          std::fflush(stdout);
        }
      }
    }
  if (!json) {
    std::printf("\nworst over the cases, per noise level: S rms / the every-superpixel (exact 1) rms\n");
    for (std::size_t n = 0; n < specs.size(); ++n) {
      std::printf("%-10s", specs[n].c_str());
      for (std::size_t m = 1; m < methods.size(); ++m) std::printf(" | %s %5.2f", methods[m].name, worst_vs_exact[n][m]);
      std::printf("\n");
    }
  }
  return 0;
}

// ---- The accuracy cases ----------------------------------------------------------------------

// The sky camera of every part: the model, 12 bits, the sensor of --noise (default realistic:
// 10 000 e- full well, 5 e- read, 20 e-/s dark).
SimulatedCamera make_camera(const std::string& model_path, const char* noise_spec) {
  SimulatedCamera camera{calib::CameraModel::load(model_path)};
  camera.bit_depth = 12;
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  apply_sensor_noise(camera, SensorNoise::from_spec(noise_spec ? noise_spec : "realistic"));
  // DN = radiance * t / scale. The disc centre (~1.4e9 cd/m^2) stays below 4095 DN at 2 us and
  // a dim sky (1e3 cd/m^2) reaches 300 DN at 0.32 s: 5 exposures, x20 apart, span 1.6e5.
  camera.radiometry.scale = 1;
  camera.seed = 7;
  return camera;
}

// The worst of our errors over the cases, the naive method's worst S rms, and both methods'
// summed times over the cases where both ran.
struct Accuracy {
  Errors worst_ours;
  double worst_naive_rms = 0, sum_ours_ms = 0, sum_naive_ms = 0;
  int cases = 0;
  void add(const Errors& e) {
    ++cases;
    worst_ours.S_rms = std::max(worst_ours.S_rms, e.S_rms);
    worst_ours.S_worst = std::max(worst_ours.S_worst, e.S_worst);
    worst_ours.behind_sun = std::max(worst_ours.behind_sun, e.behind_sun);
    worst_ours.sun_dir_deg = std::isnan(worst_ours.sun_dir_deg) ? e.sun_dir_deg : std::max(worst_ours.sun_dir_deg, e.sun_dir_deg);
    worst_ours.sun_E = std::isnan(worst_ours.sun_E) ? e.sun_E : std::max(worst_ours.sun_E, e.sun_E);
    worst_ours.horizontal = std::max(worst_ours.horizontal, e.horizontal);
  }
};

void print_accuracy_header(const SimulatedCamera& camera, const Dome& dome, int stride_px, const char* noise_spec) {
  std::printf("accuracy: %s, %s, stride %d px, 12-bit, 5 exposures 2 us..0.32 s, noise %s, cells above 5 deg\n",
              camera.model.lensmodel_name().c_str(), dome.spec().c_str(), stride_px,
              noise_spec ? noise_spec : "realistic");
  std::printf("ours: own merge + split table + sun as its own light; naive: OpenCV MergeDebevec (8-bit) + per-frame\n"
              "unprojection + centre binning + no sun handling; binning: centre binning alone on our merge (cells within 1 deg of the sun left out)\n");
  std::printf("%4s %5s | %9s %9s %9s %9s %9s %8s %8s | %9s %9s %9s %8s %8s | %8s %8s\n", "CIE", "el", "S rms",
              "S worst", "behind", "sun deg", "sun E", "horiz", "ms", "naive rms", "worst", "behind", "horiz", "ms",
              "bin rms", "worst");
}

// One case (CIE type, sun elevation): ours, and with run_naive the naive method and the centre
// binning alone; one row of the table (or one JSON line).
void accuracy_case(const SimulatedCamera& camera, const std::vector<double>& exposures, const Dome& dome,
                   const SkyTable& table, int type, double elevation, bool run_naive, bool json, Accuracy& acc) {
  const SkyScene scene = bench_scene(type, elevation);
  const SkyTruth truth = sky_truth(scene, dome);
  const std::vector<BracketFrame> frames = render_bracket(scene, camera, exposures);
  // Ours: the per-frame path skyshade luminance runs (fused merge + reduce, one thread).
  auto t0 = std::chrono::steady_clock::now();
  const SkyMeasurement m = measure_sky_bracket(table, frames, camera.radiometry);
  const double ours_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const MergeResult merged = merge_bracket(frames, camera.radiometry);  // for the binning column
  const Errors e = compare(truth, dome, m.S, m.horizontal_illuminance_lux, &m.sun);
  Naive naive, binning;
  Errors en, eb;
  if (run_naive) {
    const cv::Mat hdr = opencv_merge(frames, camera, &naive.merge_ms);
    const double scale = camera.radiometry.scale;
    naive_reduce(camera, dome, [&](int x, int y) {
      const cv::Vec3f L = hdr.at<cv::Vec3f>(y, x);  // BGR
      return scale * (0.2126 * double(L[2]) + 0.7152 * double(L[1]) + 0.0722 * double(L[0]));
    }, &naive);
    en = compare(truth, dome, naive.S, naive.horizontal, nullptr);
    // Centre binning alone, on skyshade's merge with the sun's pixels left in: isolates the geometry.
    naive_reduce(camera, dome, [&](int x, int y) { return luminance_of(merged.radiance.pixel(x, y)); }, &binning);
    eb = compare(truth, dome, binning.S, binning.horizontal, nullptr, true);
  }
  if (run_naive) acc.sum_ours_ms += ours_ms, acc.sum_naive_ms += naive.merge_ms + naive.reduce_ms;
  acc.add(e);
  if (run_naive) acc.worst_naive_rms = std::max(acc.worst_naive_rms, en.S_rms);
  if (json) {
    std::printf("{\"cie\":%d,\"elevation_deg\":%g,\"S_rms\":%.3e,\"S_worst\":%.3e,\"behind_sun\":%.3e,"
                "\"sun_dir_deg\":%.4f,\"sun_E\":%.4f,\"sun_clipped\":%s,\"horizontal\":%.3e,\"naive_S_rms\":%.3e,"
                "\"naive_S_worst\":%.3e,\"naive_behind_sun\":%.3e,\"naive_horizontal\":%.3e,\"binning_S_rms\":%.3e,"
                "\"binning_S_worst\":%.3e,\"ms\":%.1f,\"naive_ms\":%.1f}\n",
                type, elevation, e.S_rms, e.S_worst, e.behind_sun, e.sun_dir_deg, e.sun_E,
                m.sun.clipped ? "true" : "false", e.horizontal, en.S_rms, en.S_worst, en.behind_sun, en.horizontal,
                eb.S_rms, eb.S_worst, ours_ms, naive.merge_ms + naive.reduce_ms);
  } else {
    std::printf("%4d %5.0f | %8.3f%% %8.3f%% %8.3f%% %9.4f %8.2f%%%s %7.3f%% %8.0f |", type, elevation,
                100 * e.S_rms, 100 * e.S_worst, 100 * e.behind_sun, e.sun_dir_deg, 100 * e.sun_E,
                m.sun.estimated ? "*" : " ", 100 * e.horizontal, ours_ms);
    if (run_naive) {
      std::printf(" %8.1f%% %8.1f%% %8.0f%% %7.2f%% %8.0f | %7.3f%% %7.3f%%\n", 100 * en.S_rms, 100 * en.S_worst,
                  100 * en.behind_sun, 100 * en.horizontal, naive.merge_ms + naive.reduce_ms, 100 * eb.S_rms,
                  100 * eb.S_worst);
    } else {
      std::printf("\n");
    }
  }
  std::fflush(stdout);
}

void print_accuracy_summary(const Accuracy& acc) {
  const Errors& w = acc.worst_ours;
  std::printf("worst over %d cases: S rms %.3f%%, S worst %.3f%%, behind sun %.3f%%, sun %.4f deg, sun E %.2f%%, "
              "horizontal %.3f%%",
              acc.cases, 100 * w.S_rms, 100 * w.S_worst, 100 * w.behind_sun, w.sun_dir_deg, 100 * w.sun_E, 100 * w.horizontal);
  if (acc.sum_naive_ms > 0)
    std::printf("; naive S rms up to %.2f%%; time ours/naive %.3f", 100 * acc.worst_naive_rms, acc.sum_ours_ms / acc.sum_naive_ms);
  std::printf("\n");
}

// ---- Speed -----------------------------------------------------------------------------------

// The times (ms) of `runs` calls of fn after one warm-up.
struct Timer {
  int runs = 5;
  std::vector<double> operator()(const std::function<void()>& fn) const {
    fn();
    std::vector<double> ms;
    for (int r = 0; r < runs; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      fn();
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    return ms;
  }
};

// The read floor of a merged float frame: a plain sum in eight independent lanes.
std::vector<double> frame_read_ms(const Timer& timed, const ImageF& radiance) {
  float sink = 0;
  std::vector<double> ms = timed([&] {
    float lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    const std::vector<float>& data = radiance.data;
    std::size_t i = 0;
    for (; i + 8 <= data.size(); i += 8)
      for (std::size_t k = 0; k < 8; ++k) lane[k] += data[i + k];
    for (; i < data.size(); ++i) lane[0] += data[i];
    for (const float v : lane) sink += v;
  });
  bench::keep(sink);
  return ms;
}

// A 16-bit bracket read once on `threads` threads (each its share of every frame).
std::vector<double> bracket_read_ms(const Timer& timed, const std::vector<BracketFrame>& fr, int threads) {
  float sink = 0;
  std::vector<double> ms = timed([&] {
    std::vector<std::uint32_t> part(static_cast<std::size_t>(threads), 0);
    parallel_for(static_cast<std::size_t>(threads), threads, [&](std::size_t t) {
      for (const auto& f : fr) {
        const std::size_t n = f.image.data.size(), i0 = n * t / threads, i1 = n * (t + 1) / threads;
        part[t] += sum_u16(f.image.data.data() + i0, i1 - i0);
      }
    });
    for (const auto v : part) sink += static_cast<float>(v);
  });
  bench::keep(sink);
  return ms;
}

// The speed parts' bracket (the default scene, the sun at 40 deg), merged once, and its read floors.
struct SpeedSetup {
  const SimulatedCamera& camera;
  const std::vector<double>& exposures;
  Timer timed;
  SkyScene scene;
  std::vector<BracketFrame> frames;
  MergeResult merged;
  std::vector<double> frame_read, rgb_read[2];
};

struct TableRow {
  int stride;
  Sampling sampling;
  bool centre_bayer = true;  // Bayer blocks: R and B moved to the block centre (SkyTableOptions)
};
std::string table_name(const TableRow& row) {
  return std::string(row.stride == 1 ? "exact" : row.centre_bayer ? to_string(row.sampling) : "uncentr") + " " +
         std::to_string(row.stride);
}

// Stage times (BracketWorkspace::timings), median over the timed calls.
struct Stages {
  std::vector<double> gather, merge, reduce;
  void add(const BracketTimings& t) { gather.push_back(t.gather_s), merge.push_back(t.merge_s), reduce.push_back(t.reduce_s); }
  std::string text() const {
    char b[64];
    std::snprintf(b, sizeof b, "%.1f/%.1f/%.1f", median_of(gather) * 1e3, median_of(merge) * 1e3, median_of(reduce) * 1e3);
    return b;
  }
};

void print_speed_header(const SpeedSetup& s, double merge_s) {
  const double mb = 1e-6 * 2.0 * static_cast<double>(s.frames.size() * s.frames[0].image.data.size());
  std::printf("\nspeed (%d runs, median (range) ms): the %dx%d float frame read once %s; the RGB bracket (%.0f MB) read "
              "once %s (1 thread), %s (2 threads); merge_bracket of the whole bracket %.1f ms\n",
              s.timed.runs, s.merged.radiance.width, s.merged.radiance.height, med_range(s.frame_read, 1, 2).c_str(), mb,
              med_range(s.rgb_read[0], 1, 2).c_str(), med_range(s.rgb_read[1], 1, 2).c_str(), merge_s * 1e3);
  std::printf("%-11s %-7s %2s | %-20s %6s | %-22s %6s | %-20s | %8s %8s\n", "dome", "table", "th", "reduce merged ms",
              "x read", "bracket ms", "x read", "gather/merge/reduce", "S rms", "S worst");
}

// The every-pixel path the old way (fresh buffers each call, no workspace) and the two-stage
// path (merge the whole frame, then reduce): the 456 vs 191 ms of issue 25.
void print_exact_paths(const SpeedSetup& s, const SkyTable& tb) {
  const auto& frames = s.frames;
  const RadiometricModel& rm = s.camera.radiometry;
  const std::vector<double> fresh = s.timed([&] { bench::keep(measure_sky_bracket(tb, frames, rm).S[0]); });
  MergeResult reuse;
  const std::vector<double> two_stage = s.timed([&] {
    merge_bracket(frames, rm, MergeOptions{}, reuse);
    bench::keep(measure_sky(tb, reuse.radiance, &reuse.clipped).S[0]);
  });
  const std::vector<double> two_fresh = s.timed([&] {
    const MergeResult m = merge_bracket(frames, rm);
    bench::keep(measure_sky(tb, m.radiance, &m.clipped).S[0]);
  });
  // Minor page faults per call (getrusage): the cost of fresh buffers, counted, not timed.
  auto faults = [&](const std::function<void()>& fn) {
    rusage a{}, b{};
    getrusage(RUSAGE_SELF, &a);
    fn();
    getrusage(RUSAGE_SELF, &b);
    return b.ru_minflt - a.ru_minflt;
  };
  BracketWorkspace ws;
  const long f_fresh = faults([&] { bench::keep(measure_sky_bracket(tb, frames, rm).S[0]); });
  faults([&] { bench::keep(measure_sky_bracket(tb, frames, rm, {}, &ws).S[0]); });
  const long f_ws = faults([&] { bench::keep(measure_sky_bracket(tb, frames, rm, {}, &ws).S[0]); });
  const long f_two_fresh = faults([&] {
    const MergeResult m = merge_bracket(frames, rm);
    bench::keep(measure_sky(tb, m.radiance, &m.clipped).S[0]);
  });
  const long f_two = faults([&] {
    merge_bracket(frames, rm, MergeOptions{}, reuse);
    bench::keep(measure_sky(tb, reuse.radiance, &reuse.clipped).S[0]);
  });
  std::printf("  exact 1, 1 thread: fused without a workspace %s ms (%ld minor faults per call; with one %ld); "
              "two-stage (merge whole frame + reduce) %s ms reusing its MergeResult (%ld faults), %s ms fresh (%ld)\n",
              med_range(fresh, 1, 1).c_str(), f_fresh, f_ws, med_range(two_stage, 1, 1).c_str(), f_two,
              med_range(two_fresh, 1, 1).c_str(), f_two_fresh);
}

// One table on dome d: the reduction of the merged frame, then the fused bracket path on 1 and 2
// threads, against their read floors; with exact_paths, the every-pixel alternatives after it.
void speed_rows(const SpeedSetup& s, const Dome& d, const SkyTruth& t, const TableRow& row, bool json, bool exact_paths) {
  SkyTableOptions options;
  options.stride_px = row.stride;
  options.sampling = row.sampling;
  const SkyTable tb = SkyTable::build(s.camera.model, s.camera.R_enu_cam, d, options);
  const std::string name = table_name(row);
  SkyMeasurement reduced;
  const std::vector<double> reduce_ms = s.timed([&] { reduced = measure_sky(tb, s.merged.radiance, &s.merged.clipped); });
  for (int threads : {1, 2}) {
    SkyMeasurement fused;
    BracketMeasureOptions bo;
    bo.threads = threads;
    BracketWorkspace ws;
    Stages stages;
    const std::vector<double> bracket_ms = s.timed([&] {
      fused = measure_sky_bracket(tb, s.frames, s.camera.radiometry, bo, &ws);
      stages.add(ws.timings);
    });
    const Errors e = compare(t, d, fused.S, fused.horizontal_illuminance_lux, &fused.sun);
    if (json) {
      std::printf("{\"dome\":\"%s\",\"table\":\"%s\",\"threads\":%d,\"reduce_ms\":%.2f,\"frame_read_ms\":%.2f,"
                  "\"bracket_ms\":%.2f,\"bracket_read_ms\":%.2f,\"gather_ms\":%.2f,\"merge_ms\":%.2f,"
                  "\"reduce_stage_ms\":%.2f,\"S_rms\":%.3e,\"S_worst\":%.3e}\n",
                  d.spec().c_str(), name.c_str(), threads, median_of(reduce_ms), median_of(s.frame_read),
                  median_of(bracket_ms), median_of(s.rgb_read[threads - 1]), median_of(stages.gather) * 1e3,
                  median_of(stages.merge) * 1e3, median_of(stages.reduce) * 1e3, e.S_rms, e.S_worst);
    } else {
      std::printf("%-11s %-7s %2d | %-20s %6.2f | %-22s %6.2f | %-20s | %7.3f%% %7.3f%%\n", d.spec().c_str(),
                  name.c_str(), threads, threads == 1 ? med_range(reduce_ms, 1, 2).c_str() : "",
                  median_of(reduce_ms) / median_of(s.frame_read), med_range(bracket_ms, 1, 1).c_str(),
                  median_of(bracket_ms) / median_of(s.rgb_read[threads - 1]), stages.text().c_str(), 100 * e.S_rms,
                  100 * e.S_worst);
    }
    std::fflush(stdout);
  }
  if (exact_paths) print_exact_paths(s, tb);
}

// Raw Bayer brackets (one channel per pixel) on 2x2 superpixels: a third of the bytes. The
// floor here is reading the raw bracket once.
void bayer_table(const SpeedSetup& s, const Dome& dome, const SkyTruth& truth, bool blocks_only, bool json) {
  SimulatedCamera bayer_camera = s.camera;
  bayer_camera.bayer = true;
  const std::vector<BracketFrame> raw = render_bracket(s.scene, bayer_camera, s.exposures);
  const std::vector<double> raw_read[2] = {bracket_read_ms(s.timed, raw, 1), bracket_read_ms(s.timed, raw, 2)};
  if (!json) {
    std::printf("\nBayer RGGB: the raw 5-exposure bracket (%.1f MB) read once %s ms (1 thread), %s ms (2 threads)\n",
                5.0 * static_cast<double>(raw[0].image.data.size()) * 2 / 1e6, med_range(raw_read[0], 1, 2).c_str(),
                med_range(raw_read[1], 1, 2).c_str());
    std::printf("%-11s %-7s %2s | %-22s %6s | %-20s | %8s %8s %9s %8s\n", "dome", "table", "th", "bracket ms", "x read",
                "gather/merge/reduce", "S rms", "S worst", "sun deg", "sun E");
  }
  // The last row: blocks without moving R and B to the block centres (what centring costs and saves).
  for (const TableRow& row : blocks_only ? std::vector<TableRow>{{2, Sampling::Blocks}}
                                         : std::vector<TableRow>{{1, Sampling::Points},
                                                                 {2, Sampling::Points},
                                                                 {2, Sampling::Blocks},
                                                                 {2, Sampling::Blocks, false}}) {
    SkyTableOptions options;
    options.cfa = Cfa::RGGB;
    options.stride_px = row.stride;
    options.sampling = row.sampling;
    options.centre_bayer_blocks = row.centre_bayer;
    const SkyTable tb = SkyTable::build(s.camera.model, s.camera.R_enu_cam, dome, options);
    const std::string name = table_name(row);
    for (int threads : {1, 2}) {
      BracketMeasureOptions bo;
      bo.threads = threads;
      BracketWorkspace ws;
      SkyMeasurement m;
      Stages stages;
      const std::vector<double> ms = s.timed([&] {
        m = measure_sky_bracket(tb, raw, s.camera.radiometry, bo, &ws);
        stages.add(ws.timings);
      });
      const Errors e = compare(truth, dome, m.S, m.horizontal_illuminance_lux, &m.sun);
      if (json) {
        std::printf("{\"bayer\":true,\"dome\":\"%s\",\"table\":\"%s\",\"threads\":%d,\"bracket_ms\":%.2f,\"read_ms\":%.2f,"
                    "\"S_rms\":%.3e,\"S_worst\":%.3e,\"sun_dir_deg\":%.4f,\"sun_E\":%.4f}\n",
                    dome.spec().c_str(), name.c_str(), threads, median_of(ms), median_of(raw_read[threads - 1]), e.S_rms,
                    e.S_worst, e.sun_dir_deg, e.sun_E);
      } else {
        std::printf("%-11s %-7s %2d | %-22s %6.2f | %-20s | %7.3f%% %7.3f%% %9.4f %7.2f%%\n", dome.spec().c_str(),
                    name.c_str(), threads, med_range(ms, 1, 1).c_str(), median_of(ms) / median_of(raw_read[threads - 1]),
                    stages.text().c_str(), 100 * e.S_rms, 100 * e.S_worst, e.sun_dir_deg, 100 * e.sun_E);
      }
      std::fflush(stdout);
    }
  }
}

// Speed, against the read floor of the same bytes in the same run: the merged float frame
// (for the reduction of a merged frame) and the 16-bit bracket (RGB, or the raw mosaic), read
// once by a plain sum in eight independent lanes on the same threads. Median and range over
// --speed-runs N (default 5) after one warm-up; the bracket paths reuse a BracketWorkspace, as
// a stream of brackets does. --all-domes: also geodesic:2, 4, 12, 16; --blocks-only: the block
// tables alone (the default path; a quick re-measurement).
void speed_part(int argc, char** argv, const SimulatedCamera& camera, const std::vector<double>& exposures,
                const Dome& dome, bool json) {
  const char* speed_runs_arg = bench::option(argc, argv, "--speed-runs");
  SpeedSetup s{camera, exposures, Timer{speed_runs_arg ? std::max(1, std::atoi(speed_runs_arg)) : 5}, {}, {}, {}, {}, {}};
  s.scene.sun_dir_enu = calib::enu_from_azimuth_elevation(135, 40);
  s.frames = render_bracket(s.scene, camera, exposures);
  s.merged = merge_bracket(s.frames, camera.radiometry);
  s.frame_read = frame_read_ms(s.timed, s.merged.radiance);
  s.rgb_read[0] = bracket_read_ms(s.timed, s.frames, 1);
  s.rgb_read[1] = bracket_read_ms(s.timed, s.frames, 2);
  const double merge_s = bench::best_time_s([&] { bench::keep(merge_bracket(s.frames, camera.radiometry)); }, 3);
  if (!json) print_speed_header(s, merge_s);
  const SkyTruth truth = sky_truth(s.scene, dome);
  const bool blocks_only = bench::has_flag(argc, argv, "--blocks-only");
  const std::vector<TableRow> rows = blocks_only ? std::vector<TableRow>{{2, Sampling::Blocks}, {4, Sampling::Blocks}}
                                                 : std::vector<TableRow>{{1, Sampling::Points}, {2, Sampling::Points},
                                                                         {4, Sampling::Points}, {2, Sampling::Blocks},
                                                                         {4, Sampling::Blocks}};
  const bool all_domes = bench::has_flag(argc, argv, "--all-domes");
  for (int F : all_domes ? std::vector<int>{2, 4, 8, 12, 16} : std::vector<int>{8}) {
    const Dome d = Dome::geodesic(F);
    const SkyTruth t = F == 8 ? truth : sky_truth(s.scene, d);
    for (const TableRow& row : rows) speed_rows(s, d, t, row, json, row.stride == 1 && F == 8 && !json);
  }
  bayer_table(s, dome, truth, blocks_only, json);
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = bench::has_flag(argc, argv, "--quick"), json = bench::has_flag(argc, argv, "--json");
  const bool speed_only = bench::has_flag(argc, argv, "--speed-only");  // skip the accuracy cases
  const bool no_naive = bench::has_flag(argc, argv, "--no-naive");      // skip the OpenCV baseline columns
  std::string model_path = "fixtures/camera-models/fisheye200-splined.cameramodel";
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--model") model_path = argv[i + 1];
  const char* noise_spec = bench::option(argc, argv, "--noise");
  const SimulatedCamera camera = make_camera(model_path, noise_spec);
  const std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2, 0.32};
  const Dome dome = Dome::geodesic(8);
  if (bench::has_flag(argc, argv, "--floor")) return photon_floor_study(argc, argv, camera, exposures, dome, quick, json);
  if (bench::has_flag(argc, argv, "--bayer-blocks")) return bayer_block_study(argc, argv, camera, exposures, dome, quick, json);
  // --stride N: the accuracy cases on a table that samples one pixel per N x N block (the
  // speed table below shows what each stride costs and saves).
  SkyTableOptions accuracy_options;
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--stride") accuracy_options.stride_px = std::stoi(argv[i + 1]);
  const SkyTable table = SkyTable::build(camera.model, camera.R_enu_cam, dome, accuracy_options);
  std::fprintf(stderr, "sky table: %zu samples (%zu split) in %.2f s\n", table.stats().samples,
               table.stats().boundary_samples, table.stats().build_s);

  std::vector<int> types = quick ? std::vector<int>{1, 7, 12, 15} : std::vector<int>{1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};
  if (speed_only) types.clear();
  const std::vector<double> elevations = quick ? std::vector<double>{5, 30, 60, 85} : std::vector<double>{5, 15, 30, 45, 60, 85};
  if (!json) print_accuracy_header(camera, dome, accuracy_options.stride_px, noise_spec);
  Accuracy acc;
  for (int type : types)
    for (double elevation : elevations) {
      // Naive on a subset (it unprojects 4 M pixels per frame): types 1, 7, 12, 15.
      const bool run_naive = !no_naive && (type == 1 || type == 7 || type == 12 || type == 15);
      accuracy_case(camera, exposures, dome, table, type, elevation, run_naive, json, acc);
    }
  if (!json && acc.cases > 0) print_accuracy_summary(acc);
  speed_part(argc, argv, camera, exposures, dome, json);
  return 0;
}
