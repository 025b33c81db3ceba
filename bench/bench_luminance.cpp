// Luminance: S_i, the sun and horizontal illuminance from simulated brackets with exact truth
// (all 15 CIE skies, sun elevations 5..85 deg, sun ~1e5 brighter than the sky), skyshade against
// the naive method in the same run:
//   naive = OpenCV 4.6 MergeDebevec on 8-bit frames, every pixel unprojected each frame, each
//           pixel binned whole into the cell of its centre, no sun handling;
//   skyshade = own merge, precomputed split table, the sun as its own light.
// Then the speed of the per-frame work against the memory floor, and time vs error over
// stride and dome size.
//   bench_luminance [--quick] [--json] [--model FILE] [--stride N] [--no-naive] [--speed-only]
#include <Eigen/Geometry>
#include <chrono>
#include <functional>
#include <cmath>
#include <cstdio>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/photo.hpp>

#include "bench_common.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/sim/sky_simulator.hpp"

using namespace skyshade;
using namespace skyshade::luminance;
using namespace skyshade::sim;
using Eigen::Vector3d;

namespace {

constexpr double kDeg = M_PI / 180;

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

}  // namespace

int main(int argc, char** argv) {
  const bool quick = bench::has_flag(argc, argv, "--quick"), json = bench::has_flag(argc, argv, "--json");
  const bool speed_only = bench::has_flag(argc, argv, "--speed-only");  // skip the accuracy cases
  const bool no_naive = bench::has_flag(argc, argv, "--no-naive");      // skip the OpenCV baseline columns
  std::string model_path = "fixtures/camera-models/fisheye200-splined.cameramodel";
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--model") model_path = argv[i + 1];

  SimulatedCamera camera{calib::CameraModel::load(model_path)};
  camera.bit_depth = 12;
  camera.radiometry.black_level_dn = 64;
  camera.radiometry.saturation_dn = 4095;
  camera.radiometry.read_noise_dn = 2;
  camera.radiometry.gain_e_per_dn = 4;
  // DN = radiance * t / scale. The disc centre (~1.4e9 cd/m^2) stays below 4095 DN at 2 us and
  // a dim sky (1e3 cd/m^2) reaches 300 DN at 0.32 s: 5 exposures, x20 apart, span 1.6e5.
  camera.radiometry.scale = 1;
  camera.seed = 7;
  const std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2, 0.32};
  const Dome dome = Dome::geodesic(8);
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
  if (!json) {
    std::printf("accuracy: %s, %s, stride %d px, 12-bit, 5 exposures 2 us..0.32 s, noise on, cells above 5 deg\n",
                camera.model.lensmodel_name().c_str(), dome.spec().c_str(), accuracy_options.stride_px);
    std::printf("ours: own merge + split table + sun as its own light; naive: OpenCV MergeDebevec (8-bit) + per-frame\n"
                "unprojection + centre binning + no sun handling; binning: centre binning alone on our merge (cells within 1 deg of the sun left out)\n");
    std::printf("%4s %5s | %9s %9s %9s %9s %9s %8s %8s | %9s %9s %9s %8s %8s | %8s %8s\n", "CIE", "el", "S rms",
                "S worst", "behind", "sun deg", "sun E", "horiz", "ms", "naive rms", "worst", "behind", "horiz", "ms",
                "bin rms", "worst");
  }
  Errors worst_ours;
  double worst_naive_rms = 0, sum_ours_ms = 0, sum_naive_ms = 0;
  int cases = 0;
  for (int type : types) {
    for (double elevation : elevations) {
      SkyScene scene;
      scene.cie_type = type;
      scene.sun_dir_enu = calib::enu_from_azimuth_elevation(135, elevation);
      scene.sun_illuminance_lux = 80000;
      scene.zenith_luminance_cd_m2 = 8000;
      scene.sky_rgb = Vector3d(0.8, 0.95, 1.25);
      const SkyTruth truth = sky_truth(scene, dome);
      const std::vector<BracketFrame> frames = render_bracket(scene, camera, exposures);
      // Ours: the per-frame path skyshade luminance runs (fused merge + reduce, one thread).
      auto t0 = std::chrono::steady_clock::now();
      const SkyMeasurement m = measure_sky_bracket(table, frames, camera.radiometry);
      const double ours_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      const MergeResult merged = merge_bracket(frames, camera.radiometry);  // for the binning column
      const Errors e = compare(truth, dome, m.S, m.horizontal_illuminance_lux, &m.sun);
      // Naive on a subset (it unprojects 4 M pixels per frame): types 1, 7, 12, 15.
      const bool run_naive = !no_naive && (type == 1 || type == 7 || type == 12 || type == 15);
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
      if (run_naive) sum_ours_ms += ours_ms, sum_naive_ms += naive.merge_ms + naive.reduce_ms;
      ++cases;
      worst_ours.S_rms = std::max(worst_ours.S_rms, e.S_rms);
      worst_ours.S_worst = std::max(worst_ours.S_worst, e.S_worst);
      worst_ours.behind_sun = std::max(worst_ours.behind_sun, e.behind_sun);
      worst_ours.sun_dir_deg = std::isnan(worst_ours.sun_dir_deg) ? e.sun_dir_deg : std::max(worst_ours.sun_dir_deg, e.sun_dir_deg);
      worst_ours.sun_E = std::isnan(worst_ours.sun_E) ? e.sun_E : std::max(worst_ours.sun_E, e.sun_E);
      worst_ours.horizontal = std::max(worst_ours.horizontal, e.horizontal);
      if (run_naive) worst_naive_rms = std::max(worst_naive_rms, en.S_rms);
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
  }
  if (!json && cases > 0) {
    std::printf("worst over %d cases: S rms %.3f%%, S worst %.3f%%, behind sun %.3f%%, sun %.4f deg, sun E %.2f%%, "
                "horizontal %.3f%%",
                cases, 100 * worst_ours.S_rms, 100 * worst_ours.S_worst, 100 * worst_ours.behind_sun,
                worst_ours.sun_dir_deg, 100 * worst_ours.sun_E, 100 * worst_ours.horizontal);
    if (sum_naive_ms > 0)
      std::printf("; naive S rms up to %.2f%%; time ours/naive %.3f", 100 * worst_naive_rms, sum_ours_ms / sum_naive_ms);
    std::printf("\n");
  }

  // Speed: the per-frame reduction against reading the frame once (the memory floor).
  SkyScene scene;
  scene.sun_dir_enu = calib::enu_from_azimuth_elevation(135, 40);
  const std::vector<BracketFrame> frames = render_bracket(scene, camera, exposures);
  const MergeResult merged = merge_bracket(frames, camera.radiometry);
  float sink = 0;
  // Eight independent sums so that the read vectorises: the memory floor, not an add chain.
  const double read_s = bench::best_time_s([&] {
    float lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    const std::vector<float>& data = merged.radiance.data;
    std::size_t i = 0;
    for (; i + 8 <= data.size(); i += 8)
      for (std::size_t k = 0; k < 8; ++k) lane[k] += data[i + k];
    for (; i < data.size(); ++i) lane[0] += data[i];
    for (const float v : lane) sink += v;
  });
  bench::keep(sink);
  const double merge_s = bench::best_time_s([&] { bench::keep(merge_bracket(frames, camera.radiometry)); }, 3);
  if (!json) {
    std::printf("\nspeed: the %dx%d frame read once (memory floor) %.2f ms; merge_bracket of 5 exposures %.1f ms\n",
                merged.radiance.width, merged.radiance.height, read_s * 1e3, merge_s * 1e3);
    std::printf("%-12s %6s %7s | %12s %9s | %14s %10s | %9s %9s\n", "dome", "stride", "threads", "reduce ms",
                "x read", "bracket ms", "(2-stage)", "S rms", "S worst");
  }
  const SkyTruth truth = sky_truth(scene, dome);
  for (int F : {2, 4, 8, 12, 16}) {
    const Dome d = Dome::geodesic(F);
    const SkyTruth t = F == 8 ? truth : sky_truth(scene, d);
    for (int stride : {1, 2, 4}) {
      SkyTableOptions options;
      options.stride_px = stride;
      const SkyTable tb = SkyTable::build(camera.model, camera.R_enu_cam, d, options);
      for (int threads : {1, 2}) {
        if (threads == 2 && F != 8) continue;
        SkyMeasurement reduced, fused;
        const double reduce_s = bench::best_time_s([&] { reduced = measure_sky(tb, merged.radiance, &merged.clipped); });
        BracketMeasureOptions bo;
        bo.threads = threads;
        const double fused_s = bench::best_time_s([&] { fused = measure_sky_bracket(tb, frames, camera.radiometry, bo); });
        const Errors e = compare(t, d, fused.S, fused.horizontal_illuminance_lux, &fused.sun);
        if (json) {
          std::printf("{\"dome\":\"%s\",\"stride\":%d,\"threads\":%d,\"table_s\":%.2f,\"reduce_ms\":%.2f,\"read_ms\":%.2f,"
                      "\"bracket_ms\":%.2f,\"two_stage_ms\":%.2f,\"S_rms\":%.3e,\"S_worst\":%.3e}\n",
                      d.spec().c_str(), stride, threads, tb.stats().build_s, reduce_s * 1e3, read_s * 1e3, fused_s * 1e3,
                      (merge_s + reduce_s) * 1e3, e.S_rms, e.S_worst);
        } else {
          std::printf("%-12s %6d %7d | %12.2f %9.2f | %14.1f %10.1f | %8.3f%% %8.3f%%\n", d.spec().c_str(), stride, threads,
                      reduce_s * 1e3, reduce_s / read_s, fused_s * 1e3, (merge_s + reduce_s) * 1e3, 100 * e.S_rms,
                      100 * e.S_worst);
        }
        std::fflush(stdout);
      }
    }
  }

  // Raw Bayer brackets (one channel per pixel) on 2x2 superpixels: a third of the bytes. The
  // floor here is reading the raw bracket once.
  SimulatedCamera bayer_camera = camera;
  bayer_camera.bayer = true;
  const std::vector<BracketFrame> raw = render_bracket(scene, bayer_camera, exposures);
  const double raw_read_s = bench::best_time_s([&] {
    unsigned s = 0;
    for (const auto& f : raw)
      for (std::uint16_t v : f.image.data) s += v;
    bench::keep(static_cast<float>(s));
  });
  if (!json) {
    std::printf("\nBayer RGGB: the raw 5-exposure bracket read once %.2f ms (%.1f MB)\n", raw_read_s * 1e3,
                5.0 * static_cast<double>(raw[0].image.data.size()) * 2 / 1e6);
    std::printf("%-12s %6s %7s | %14s %9s | %9s %9s %9s %9s\n", "dome", "stride", "threads", "bracket ms", "x read",
                "S rms", "S worst", "sun deg", "sun E");
  }
  for (int stride : {1, 2}) {
    SkyTableOptions options;
    options.cfa = Cfa::RGGB;
    options.stride_px = stride;
    const SkyTable tb = SkyTable::build(camera.model, camera.R_enu_cam, dome, options);
    for (int threads : {1, 2}) {
      BracketMeasureOptions bo;
      bo.threads = threads;
      BracketWorkspace ws;
      SkyMeasurement m;
      const double s_bracket = bench::best_time_s([&] { m = measure_sky_bracket(tb, raw, camera.radiometry, bo, &ws); });
      const Errors e = compare(truth, dome, m.S, m.horizontal_illuminance_lux, &m.sun);
      if (json) {
        std::printf("{\"bayer\":true,\"dome\":\"%s\",\"stride\":%d,\"threads\":%d,\"bracket_ms\":%.2f,\"read_ms\":%.2f,"
                    "\"S_rms\":%.3e,\"S_worst\":%.3e,\"sun_dir_deg\":%.4f,\"sun_E\":%.4f}\n",
                    dome.spec().c_str(), stride, threads, s_bracket * 1e3, raw_read_s * 1e3, e.S_rms, e.S_worst,
                    e.sun_dir_deg, e.sun_E);
      } else {
        std::printf("%-12s %6d %7d | %14.1f %9.2f | %8.3f%% %8.3f%% %9.4f %8.2f%%\n", dome.spec().c_str(), stride, threads,
                    s_bracket * 1e3, s_bracket / raw_read_s, 100 * e.S_rms, 100 * e.S_worst, e.sun_dir_deg,
                    100 * e.sun_E);
      }
      std::fflush(stdout);
    }
  }
  return 0;
}
