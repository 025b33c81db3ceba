// HDR merge: skyshade's noise-aware, outlier-robust merge against a naive hat-weighted merge and
// OpenCV 4.6's MergeDebevec / MergeRobertson (8-bit only, given the true response), on a
// synthetic sky with known radiance: a gradient over 4 decades plus a sun 1e5 brighter than the
// brightest sky, clipped in every exposure. 5 exposures 4x apart, shot + read noise; 16-bit
// linear, 8-bit linear and 8-bit sRGB response. Reports time (single thread), bias per decade of
// radiance, RMS and max relative error over the sky, and what each method returns for the sun.
//
// usage: bench_hdr [--size N] [--repeats R] [--json]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include <time.h>

#include <opencv2/core.hpp>
#include <opencv2/photo.hpp>

#include "bench_common.hpp"
#include "skyshade/luminance/radiometry.hpp"

using namespace skyshade;
using luminance::BracketFrame;
using luminance::ImageF;

namespace {

constexpr int kExposures = 5;
constexpr int kBands = 4;              // decades of sky radiance
constexpr double kSkyMin = 0.01, kSkyMax = 100;
constexpr double kSun = 1e5 * kSkyMax;  // radiance of the sun disc

double srgb_to_linear(double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); }
double linear_to_srgb(double l) { return l <= 0.0031308 ? 12.92 * l : 1.055 * std::pow(l, 1 / 2.4) - 0.055; }

// Best CPU time of this thread over `repeats` runs: on a shared machine wall time mostly measures
// the neighbours; single-threaded work is compared by what it used.
double best_cpu_s(const std::function<void()>& fn, int repeats) {
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    timespec a{}, b{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
    fn();
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
    best = std::min(best, static_cast<double>(b.tv_sec - a.tv_sec) + 1e-9 * static_cast<double>(b.tv_nsec - a.tv_nsec));
  }
  return best;
}

struct Scene {
  int W, H;
  ImageF truth;                  // RGB radiance
  std::vector<std::uint8_t> sun;  // per pixel
  Scene(int size) : W(size), H(size), truth(size, size, 3), sun(static_cast<std::size_t>(size) * static_cast<std::size_t>(size)) {
    const double cx = 0.5 * W, cy = 0.25 * H, r = std::max(4.0, W / 64.0);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const bool s = std::hypot(x - cx, y - cy) < r;
        sun[static_cast<std::size_t>(y * W + x)] = s;
        const double e = s ? kSun : kSkyMin * std::pow(kSkyMax / kSkyMin, (x + 0.5) / W);
        const double tint[3] = {0.8, 1.0, 1.25};  // a bluish sky
        for (int c = 0; c < 3; ++c) truth.pixel(x, y)[c] = static_cast<float>(e * (s ? 1.0 : tint[c]));
      }
  }
  int band(int x) const { return std::min(kBands - 1, static_cast<int>(kBands * (x + 0.5) / W)); }
};

struct Config {
  const char* name;
  int bits;
  bool srgb;
};

struct Camera {
  double full_scale;  // DN
  double read_noise;  // in linear DN units
  double e_per_dn;
  std::vector<double> exposures;
  luminance::RadiometricModel model;  // the truth, as the merge is told
  std::vector<double> linear_of_dn;   // truth per DN (8-bit), for the naive merge and OpenCV
};

Camera make_camera(const Config& cfg) {
  Camera cam;
  cam.full_scale = cfg.bits == 16 ? 65535 : 255;
  cam.read_noise = cfg.bits == 16 ? 3 : 0.3;
  cam.e_per_dn = cfg.bits == 16 ? 1 : 16;  // 8-bit: a deeper sensor behind an 8-bit output
  // The brightest sky at 80 % of full scale in the shortest exposure.
  const double t0 = 0.8 * cam.full_scale / (kSkyMax * 1.25);
  for (int k = 0; k < kExposures; ++k) cam.exposures.push_back(t0 * std::pow(4.0, k));
  cam.model.saturation_dn = cam.full_scale;
  cam.model.read_noise_dn = cam.read_noise;
  cam.model.gain_e_per_dn = cam.e_per_dn;
  if (cfg.srgb)
    for (int i = 0; i <= 255; ++i) cam.model.inverse_response.push_back(255 * srgb_to_linear(i / 255.0));
  for (int i = 0; i <= static_cast<int>(cam.full_scale); ++i) cam.linear_of_dn.push_back(cam.model.linear_of(i));
  return cam;
}

std::vector<BracketFrame> render(const Scene& s, const Config& cfg, const Camera& cam, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal;
  std::vector<BracketFrame> frames;
  for (double t : cam.exposures) {
    BracketFrame f;
    f.image = luminance::Image16(s.W, s.H, 3);
    f.exposure_s = t;
    for (std::size_t i = 0; i < s.truth.data.size(); ++i) {
      const double mean = static_cast<double>(s.truth.data[i]) * t;  // linear DN
      double v = mean + std::sqrt(cam.read_noise * cam.read_noise + std::min(mean, 1e7) / cam.e_per_dn) *
                            static_cast<double>(normal(rng));
      v = std::clamp(v, 0.0, cam.full_scale);
      if (cfg.srgb) v = 255 * linear_to_srgb(v / 255);
      f.image.data[i] = static_cast<std::uint16_t>(std::lround(std::clamp(v, 0.0, cam.full_scale)));
    }
    frames.push_back(std::move(f));
  }
  return frames;
}

// The usual textbook merge: triangle weights of DN (zero at 0 and full scale), no noise model,
// no outlier test; all-zero weights fall back on the shortest exposure.
void naive_merge(const std::vector<BracketFrame>& frames, const Camera& cam, ImageF& out) {
  out = ImageF(frames[0].image.width, frames[0].image.height, 3);
  const double half = cam.full_scale / 2;
  for (std::size_t i = 0; i < out.data.size(); ++i) {
    double sw = 0, swe = 0;
    for (const auto& f : frames) {
      const double z = f.image.data[i];
      const double w = 1 - std::abs(z - half) / half;
      sw += w;
      swe += w * cam.linear_of_dn[f.image.data[i]] / f.exposure_s;
    }
    out.data[i] = static_cast<float>(sw > 0 ? swe / sw : cam.linear_of_dn[frames[0].image.data[i]] / frames[0].exposure_s);
  }
}

struct Errors {
  double bias[kBands] = {};
  double rms = 0, max = 0, sun = 0;
};

Errors errors(const Scene& s, const ImageF& est) {
  Errors e;
  double n[kBands] = {}, sum2 = 0, n_all = 0, sun_sum = 0, sun_n = 0;
  for (int y = 0; y < s.H; ++y)
    for (int x = 0; x < s.W; ++x) {
      const std::size_t p = static_cast<std::size_t>(y * s.W + x);
      for (int c = 0; c < 3; ++c) {
        const double t = static_cast<double>(s.truth.pixel(x, y)[c]), v = static_cast<double>(est.pixel(x, y)[c]);
        if (s.sun[p]) {
          sun_sum += v, ++sun_n;
          continue;
        }
        const double r = std::isfinite(v) ? v / t - 1 : 1e9;
        e.bias[s.band(x)] += r, ++n[s.band(x)];
        sum2 += r * r, ++n_all;
        e.max = std::max(e.max, std::abs(r));
      }
    }
  for (int b = 0; b < kBands; ++b) e.bias[b] /= std::max(1.0, n[b]);
  e.rms = std::sqrt(sum2 / std::max(1.0, n_all));
  e.sun = sun_sum / std::max(1.0, sun_n);
  return e;
}

std::vector<cv::Mat> to_opencv_8bit(const std::vector<BracketFrame>& frames) {
  std::vector<cv::Mat> out;
  for (const auto& f : frames) {
    cv::Mat m(f.image.height, f.image.width, CV_8UC3);
    for (int y = 0; y < f.image.height; ++y) {
      const std::uint16_t* src = f.image.pixel(0, y);
      std::uint8_t* dst = m.ptr<std::uint8_t>(y);
      for (int x = 0; x < f.image.width; ++x)
        for (int c = 0; c < 3; ++c) dst[3 * x + c] = static_cast<std::uint8_t>(src[3 * x + 2 - c]);  // RGB -> BGR
    }
    out.push_back(m);
  }
  return out;
}

ImageF from_opencv(const cv::Mat& bgr) {
  ImageF out(bgr.cols, bgr.rows, 3);
  for (int y = 0; y < bgr.rows; ++y) {
    const float* src = bgr.ptr<float>(y);
    float* dst = out.pixel(0, y);
    for (int x = 0; x < bgr.cols; ++x)
      for (int c = 0; c < 3; ++c) dst[3 * x + c] = src[3 * x + 2 - c];
  }
  return out;
}

struct Row {
  std::string config, method;
  double time_s;
  Errors e;
  std::size_t flagged_clipped = 0;
};

}  // namespace

int main(int argc, char** argv) {
  const bool json = bench::has_flag(argc, argv, "--json");
  int size = 2048, repeats = 3;
  for (int i = 1; i + 1 < argc; ++i) {
    if (std::string(argv[i]) == "--size") size = std::max(16, std::atoi(argv[i + 1]));
    if (std::string(argv[i]) == "--repeats") repeats = std::max(1, std::atoi(argv[i + 1]));
  }
  cv::setNumThreads(1);  // every method single-threaded
  const Scene scene(size);
  const Config configs[] = {{"16-bit linear", 16, false}, {"8-bit linear", 8, false}, {"8-bit sRGB", 8, true}};
  std::vector<Row> rows;
  for (const Config& cfg : configs) {
    const Camera cam = make_camera(cfg);
    const std::vector<BracketFrame> frames = render(scene, cfg, cam, 17);

    // Cold: a fresh result (allocation and page faults of the output included); warm: the result's
    // buffers reused, as for a stream of brackets.
    luminance::MergeResult merged;
    const double t_cold = best_cpu_s([&] { merged = luminance::merge_bracket(frames, cam.model); }, 1);
    const double t_ours = best_cpu_s([&] { luminance::merge_bracket(frames, cam.model, {}, merged); }, repeats);
    rows.push_back({cfg.name, "skyshade", t_ours, errors(scene, merged.radiance), merged.clipped_pixels});
    rows.push_back({cfg.name, "skyshade cold", t_cold, errors(scene, merged.radiance), merged.clipped_pixels});

    ImageF naive;
    const double t_naive = best_cpu_s([&] { naive_merge(frames, cam, naive); }, 1);
    rows.push_back({cfg.name, "naive hat", t_naive, errors(scene, naive)});

    if (cfg.bits == 8) {
      // OpenCV is given the true response (linear value per DN). It takes logs of it, so DN 0
      // gets the mean linear value of its quantisation bin instead of 0.
      const std::vector<cv::Mat> images = to_opencv_8bit(frames);
      std::vector<float> times;
      for (double t : cam.exposures) times.push_back(static_cast<float>(t));
      cv::Mat response(256, 1, CV_32FC3);
      for (int i = 0; i < 256; ++i) {
        const double v = i == 0 ? cam.model.linear_of(0.25) : cam.linear_of_dn[static_cast<std::size_t>(i)];
        response.at<cv::Vec3f>(i) = cv::Vec3f(static_cast<float>(v), static_cast<float>(v), static_cast<float>(v));
      }
      cv::Mat out;
      const cv::Ptr<cv::MergeDebevec> debevec = cv::createMergeDebevec();
      const double t_deb = best_cpu_s([&] { debevec->process(images, out, times, response); }, repeats);
      rows.push_back({cfg.name, "cv Debevec", t_deb, errors(scene, from_opencv(out))});
      const cv::Ptr<cv::MergeRobertson> robertson = cv::createMergeRobertson();
      const double t_rob = best_cpu_s([&] { robertson->process(images, out, times, response); }, repeats);
      rows.push_back({cfg.name, "cv Robertson", t_rob, errors(scene, from_opencv(out))});
    }
  }

  std::size_t sun_pixels = 0;
  for (const auto s : scene.sun) sun_pixels += s;
  if (!json) {
    std::printf("HDR merge, %dx%d RGB x %d exposures 4x apart, single thread (best thread CPU time); sky %.2g..%.2g (%d decades), "
                "sun %.3g (%zu px, clipped everywhere)\n",
                size, size, kExposures, kSkyMin, kSkyMax, kBands, kSun, sun_pixels);
    std::printf("%-14s %-13s %9s %7s", "data", "method", "cpu ms", "x ours");
    for (int b = 0; b < kBands; ++b) std::printf("  bias d%d %%", b);
    std::printf(" %8s %8s %12s %9s\n", "rms %", "max %", "sun value", "sun/truth");
  }
  double ours_time = 0;
  for (const Row& r : rows) {
    if (r.method == "skyshade") ours_time = r.time_s;
    if (json) {
      std::printf("{\"data\":\"%s\",\"method\":\"%s\",\"size\":%d,\"cpu_ms\":%.2f,\"time_ratio\":%.3f,\"bias\":[", r.config.c_str(),
                  r.method.c_str(), size, r.time_s * 1e3, r.time_s / ours_time);
      for (int b = 0; b < kBands; ++b) std::printf("%s%.6f", b ? "," : "", r.e.bias[b]);
      std::printf("],\"rms\":%.6f,\"max\":%.6f,\"sun\":%.6g,\"sun_truth\":%.6g,\"clipped_pixels\":%zu}\n", r.e.rms, r.e.max, r.e.sun,
                  kSun, r.flagged_clipped);
    } else {
      std::printf("%-14s %-13s %9.1f %6.2fx", r.config.c_str(), r.method.c_str(), r.time_s * 1e3, r.time_s / ours_time);
      for (int b = 0; b < kBands; ++b) std::printf(" %+10.3f", 100 * r.e.bias[b]);
      std::printf(" %8.2f %8.1f %12.4g %9.2e\n", 100 * r.e.rms, 100 * r.e.max, r.e.sun, r.e.sun / kSun);
    }
  }
  if (!json)
    std::printf("bias dN: mean relative error over the sky's N-th decade (d0 darkest); skyshade flags the sun as clipped "
                "(a lower bound: the shortest exposure's saturation).\n");
  return 0;
}
