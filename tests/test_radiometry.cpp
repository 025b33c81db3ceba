#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <random>
#include <string>

#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"

namespace skyshade::luminance {
namespace {

// Float output, a few roundings per sample: exact data comes back to this relative error.
constexpr double kExactTolerance = 1e-6;

using DnFunction = std::function<double(int x, int y, int c)>;

// A frame whose DN at (x, y, c) is dn(x, y, c), rounded and clipped to [0, 65535].
BracketFrame make_frame(int W, int H, int C, double exposure_s, const DnFunction& dn, double gain = 1) {
  BracketFrame f;
  f.image = Image16(W, H, C);
  f.exposure_s = exposure_s;
  f.gain = gain;
  f.path = "synthetic t=" + std::to_string(exposure_s);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x)
      for (int c = 0; c < C; ++c)
        f.image.pixel(x, y)[c] = static_cast<std::uint16_t>(std::clamp(std::round(dn(x, y, c)), 0.0, 65535.0));
  return f;
}

// A noiseless model: only quantisation is left in the weights.
RadiometricModel noiseless_model() {
  RadiometricModel m;
  m.read_noise_dn = 0;
  m.gain_e_per_dn = 1e12;
  return m;
}

std::string temp_path(const std::string& name) {
  return (std::filesystem::temp_directory_path() / ("skyshade_test_radiometry_" + name)).string();
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

double rel(double a, double b) { return std::abs(a - b) / std::abs(b); }

// ---------------------------------------------------------------------------------------------

TEST(Merge, RecoversLinearDataExactlyWithoutNoise) {
  // Radiances n / t0 with integer n: every exposure t0 4^k then reads exactly n 4^k DN (+ black).
  const int W = 97, H = 13, C = 3;  // odd width: the vector kernel's tail runs too
  const double t0 = 1e-3, black = 64;
  std::mt19937_64 rng(1);
  std::vector<double> n(static_cast<std::size_t>(W * H * C));
  for (auto& v : n) v = std::round(std::exp(std::uniform_real_distribution<double>(0, std::log(70000.0))(rng)));
  std::vector<BracketFrame> frames;
  for (int k = 0; k < 5; ++k) {
    const double gain = k == 3 ? 2 : 1;  // gain counts like exposure
    const double scale = std::pow(4.0, k) / gain;
    frames.push_back(make_frame(W, H, C, t0 * scale, [&](int x, int y, int c) {
      return black + n[static_cast<std::size_t>((y * W + x) * C + c)] * std::pow(4.0, k);
    }, gain));
  }
  std::swap(frames[0], frames[3]);  // order does not matter
  RadiometricModel m = noiseless_model();
  m.black_level_dn = black;
  m.scale = 3.5;
  const MergeResult r = merge_bracket(frames, m);
  const double thr = 65535 - 0.02 * (65535 - black);
  std::size_t clipped = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      bool any_clipped = false;
      for (int c = 0; c < C; ++c) {
        const double nv = n[static_cast<std::size_t>((y * W + x) * C + c)];
        const double got = static_cast<double>(r.radiance.pixel(x, y)[c]);
        if (nv + black < thr) {
          EXPECT_LT(rel(got, nv / t0 * m.scale), kExactTolerance) << x << "," << y << "," << c << " n=" << nv;
        } else {
          any_clipped = true;
          EXPECT_NEAR(got, (65535 - black) / t0 * m.scale, 1e-6 * got) << "lower bound from the shortest";
        }
      }
      const std::size_t p = static_cast<std::size_t>(y * W + x);
      EXPECT_EQ(r.clipped[p], any_clipped ? 1 : 0);
      EXPECT_EQ(r.dark[p], 0);
      clipped += any_clipped;
    }
  EXPECT_EQ(r.clipped_pixels, clipped);
  EXPECT_GT(clipped, 0u);
  EXPECT_EQ(r.outliers_rejected, 0u);
}

// A 16-bit sensor with shot and read noise over a scene spanning 5 decades.
struct NoisyScene {
  int W = 500, H = 40, C = 3;
  std::vector<double> exposures{1.0 / 256, 1.0 / 64, 1.0 / 16, 1.0 / 4, 1.0};
  RadiometricModel model;
  std::vector<BracketFrame> frames;
  double truth(int x, int c) const { return 100 * std::pow(10.0, 5.0 * (x + 0.5) / W) * (1 + 0.1 * c); }
  int band(int x) const { return 5 * x / W; }
  NoisyScene() {
    model.read_noise_dn = 3;
    model.gain_e_per_dn = 2;
    std::mt19937_64 rng(42);
    std::normal_distribution<double> normal;
    for (double t : exposures)
      frames.push_back(make_frame(W, H, C, t, [&](int x, int, int c) {
        const double mean = truth(x, c) * t;
        return mean + std::sqrt(mean / model.gain_e_per_dn + 9) * normal(rng);
      }));
  }
};

struct BandStats {
  double mean[5] = {}, rms[5] = {};
  std::size_t n[5] = {};
  bool complete[5] = {true, true, true, true, true};  // every pixel of the band unclipped, not dark
};

BandStats band_stats(const NoisyScene& s, const MergeResult& r) {
  BandStats b;
  for (int y = 0; y < s.H; ++y)
    for (int x = 0; x < s.W; ++x) {
      const int k = s.band(x);
      const std::size_t p = static_cast<std::size_t>(y * s.W + x);
      if (r.clipped[p] || r.dark[p]) {
        b.complete[k] = false;
        continue;
      }
      for (int c = 0; c < s.C; ++c) {
        const double e = static_cast<double>(r.radiance.pixel(x, y)[c]) / s.truth(x, c) - 1;
        b.mean[k] += e, b.rms[k] += e * e, ++b.n[k];
      }
    }
  for (int k = 0; k < 5; ++k)
    if (b.n[k]) b.mean[k] /= static_cast<double>(b.n[k]), b.rms[k] = std::sqrt(b.rms[k] / static_cast<double>(b.n[k]));
  return b;
}

TEST(Merge, NoisyMergeIsUnbiasedPerBandAndBeatsEverySingleExposure) {
  const NoisyScene s;
  const MergeResult r = merge_bracket(s.frames, s.model);
  const BandStats merged = band_stats(s, r);
  EXPECT_EQ(r.clipped_pixels, 0u);
  EXPECT_EQ(r.dark_pixels, 0u);
  // Consistent data: a 6-sigma test rejects almost nothing.
  EXPECT_LT(r.outliers_rejected, 50u);
  for (int k = 0; k < 5; ++k) {
    SCOPED_TRACE("band " + std::to_string(k));
    ASSERT_TRUE(merged.complete[k]);
    const double standard_error = merged.rms[k] / std::sqrt(static_cast<double>(merged.n[k]));
    // Statistical tolerance plus 0.05 % for the weights' dependence on the noisy consensus.
    EXPECT_LT(std::abs(merged.mean[k]), 4 * standard_error + 5e-4) << "rms " << merged.rms[k];
    double best_single = std::numeric_limits<double>::infinity();
    for (const auto& f : s.frames) {
      const BandStats single = band_stats(s, radiance_of_frame(f, s.model));
      if (single.complete[k]) best_single = std::min(best_single, single.rms[k]);
    }
    ASSERT_TRUE(std::isfinite(best_single));
    EXPECT_LT(merged.rms[k], 0.97 * best_single);
  }
}

// merge_bracket_rows: rows merged in parts into one result (as threads do) equal the whole merge,
// vignetting (evaluated at each row's own y) and counts included; a result of another size or
// rows outside the frames are refused.
TEST(Merge, RowsMergedInPartsEqualTheWholeMerge) {
  const int W = 37, H = 23;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<double> L(static_cast<std::size_t>(W) * H * 3);
  for (double& v : L) v = 0.05 * std::pow(1e7, u(rng));  // 0.05 .. 5e5 DN/s: dark, merged and clipped
  std::vector<BracketFrame> frames;
  for (double t : {0.1, 1.0, 10.0})
    frames.push_back(make_frame(W, H, 3, t, [&](int x, int y, int c) { return 64 + t * L[(static_cast<std::size_t>(y) * W + x) * 3 + c]; }));
  RadiometricModel m;
  m.black_level_dn = 64;
  m.saturation_dn = 4095;
  m.vignetting.centre_px = {18, 11};
  m.vignetting.radius_px = 20;
  m.vignetting.coefficients = {-0.3};
  const MergeResult whole = merge_bracket(frames, m);
  ASSERT_GT(whole.clipped_pixels, 0u);
  ASSERT_GT(whole.dark_pixels + whole.outliers_rejected, 0u);
  MergeResult parts;
  parts.radiance = ImageF(W, H, 3);
  parts.clipped.resize(static_cast<std::size_t>(W) * H);
  parts.dark.resize(static_cast<std::size_t>(W) * H);
  MergeCounts total;
  for (const auto& [y0, y1] : {std::pair{0, 7}, {7, 8}, {8, 23}}) {
    const MergeCounts c = merge_bracket_rows(frames, m, MergeOptions{}, y0, y1, parts);
    total.clipped_pixels += c.clipped_pixels, total.dark_pixels += c.dark_pixels, total.outliers_rejected += c.outliers_rejected;
  }
  EXPECT_EQ(parts.radiance.data, whole.radiance.data);
  EXPECT_EQ(parts.clipped, whole.clipped);
  EXPECT_EQ(parts.dark, whole.dark);
  EXPECT_EQ(total.clipped_pixels, whole.clipped_pixels);
  EXPECT_EQ(total.dark_pixels, whole.dark_pixels);
  EXPECT_EQ(total.outliers_rejected, whole.outliers_rejected);
  MergeResult wrong;
  wrong.radiance = ImageF(W, H - 1, 3);
  EXPECT_THROW(merge_bracket_rows(frames, m, MergeOptions{}, 0, 5, wrong), InvalidArgument);
  EXPECT_THROW(merge_bracket_rows(frames, m, MergeOptions{}, 20, 24, parts), InvalidArgument);
  EXPECT_THROW(merge_bracket_rows(frames, m, MergeOptions{}, 5, 4, parts), InvalidArgument);
}

TEST(Merge, SaturatedSamplesHaveZeroWeight) {
  // The long exposure reads within the saturation margin (or at 65535) though the truth would
  // have been higher; the result must be the short exposures' value exactly.
  const double n = 1000;  // DN in the shortest
  for (double long_dn : {65535.0, 64300.0, 64226.0}) {
    SCOPED_TRACE(long_dn);
    std::vector<BracketFrame> frames;
    for (int k = 0; k < 3; ++k)
      frames.push_back(make_frame(4, 1, 1, std::pow(8.0, k), [&](int, int, int) { return k < 2 ? n * std::pow(8.0, k) : long_dn; }));
    const MergeResult r = merge_bracket(frames, noiseless_model());
    for (int x = 0; x < 4; ++x) EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(x, 0)[0]), n), kExactTolerance);
    EXPECT_EQ(r.clipped_pixels, 0u);
    EXPECT_EQ(r.outliers_rejected, 0u) << "clipped in the longest exposure is ordinary saturation";
  }
}

TEST(Merge, AllClippedAndAllDarkAreFlaggedAndFinite) {
  const int W = 9;
  std::vector<BracketFrame> frames;
  for (int k = 0; k < 4; ++k)
    frames.push_back(make_frame(W, 1, 3, 1e-4 * std::pow(4.0, k), [&](int x, int, int c) {
      if (x < 3) return 65535.0;                          // a sun, clipped everywhere
      if (x < 6) return c == 0 ? 65535.0 : 1000.0 * std::pow(4.0, k) * (k < 3);  // red clipped; G, B clip in the longest
      return x == 8 ? 0.0 : (k == 3 ? 1.0 : 0.0);          // darker than the noise floor
    }));
  RadiometricModel m;
  m.black_level_dn = 0.5;  // DN 0 lies below black: negative estimates clamp at 0
  const MergeResult r = merge_bracket(frames, m);
  for (int x = 0; x < W; ++x) {
    const float* p = r.radiance.pixel(x, 0);
    for (int c = 0; c < 3; ++c) EXPECT_TRUE(std::isfinite(p[c])) << x;
    if (x < 3) {
      EXPECT_EQ(r.clipped[x], 1);
      for (int c = 0; c < 3; ++c) EXPECT_LT(rel(static_cast<double>(p[c]), (65535 - 0.5) / 1e-4), kExactTolerance) << "L(saturation) / t_shortest";
    } else if (x < 6) {
      EXPECT_EQ(r.clipped[x], 1) << "a channel clipped everywhere flags the pixel";
      EXPECT_NEAR(p[1], 1000 / 1e-4, 1e-4 * 1000 / 1e-4) << "(1000 - 0.5 black) / t from 3 exposures";
    } else {
      EXPECT_EQ(r.dark[x], 1);
      EXPECT_EQ(r.clipped[x], 0);
      EXPECT_GE(p[0], 0.0f);
      EXPECT_NEAR(p[0], x == 8 ? 0 : 0.5 / (1e-4 * 64), 1e-3) << "the longest exposure's estimate";
    }
  }
  EXPECT_EQ(r.clipped_pixels, 6u);
  EXPECT_EQ(r.dark_pixels, 3u);
}

TEST(Merge, ExtremeInputsGiveFiniteOutput) {
  std::mt19937_64 rng(3);
  std::uniform_int_distribution<int> any(0, 65535);
  std::vector<BracketFrame> frames;
  const double exposures[] = {1e-9, 3e-8, 1e-3, 0.1};  // ratio 1e8, the most allowed
  for (double t : exposures) frames.push_back(make_frame(33, 7, 3, t, [&](int, int, int) { return any(rng) % 3 == 0 ? 65535 : any(rng); }));
  for (double scale : {1e-30, 1.0, 1e30}) {
    for (double black : {0.0, 65534.0}) {
      RadiometricModel m;
      m.scale = scale;
      m.black_level_dn = black;
      m.read_noise_dn = 1e4;
      m.gain_e_per_dn = 1e-6;
      m.camera_to_rgb << 1e20, -1e20, 0, 0, 1, 0, -3, 0, 4;
      const MergeResult r = merge_bracket(frames, m);
      for (const float v : r.radiance.data) ASSERT_TRUE(std::isfinite(v)) << scale << " " << black;
    }
  }
  frames[0].exposure_s = 1e-10;
  EXPECT_THROW(merge_bracket(frames, RadiometricModel{}), InvalidArgument) << "ratio above 1e8";
}

TEST(Merge, RefusesBadBrackets) {
  const RadiometricModel m;
  auto frame = [](int W, int C, double t) { return make_frame(W, 2, C, t, [](int, int, int) { return 100.0; }); };
  EXPECT_THROW(merge_bracket({}, m), InvalidArgument);
  EXPECT_THROW(merge_bracket({frame(4, 3, 1), frame(5, 3, 2)}, m), InvalidArgument);
  EXPECT_THROW(merge_bracket({frame(4, 3, 1), frame(4, 1, 2)}, m), InvalidArgument);
  for (double t : {0.0, -1.0, std::nan(""), std::numeric_limits<double>::infinity()}) {
    EXPECT_THROW(merge_bracket({frame(4, 3, 1), frame(4, 3, t)}, m), InvalidArgument) << t;
    std::vector<BracketFrame> g{frame(4, 3, 1), frame(4, 3, 2)};
    g[1].gain = t;
    EXPECT_THROW(merge_bracket(g, m), InvalidArgument) << t;
  }
  BracketFrame broken = frame(4, 3, 1);
  broken.image.data.pop_back();
  EXPECT_THROW(merge_bracket({broken}, m), InvalidArgument);
  MergeOptions o;
  o.outlier_sigma = 0;
  EXPECT_THROW(merge_bracket({frame(4, 3, 1)}, m, o), InvalidArgument);
  RadiometricModel bad;
  bad.scale = -1;
  EXPECT_THROW(merge_bracket({frame(4, 3, 1)}, bad), InvalidArgument);
}

TEST(Merge, HotPixelsAreRejectedAsOutliers) {
  // Static scene, all exposures usable; one frame has stuck pixels.
  const int W = 8;
  const double n = 100;  // DN in the shortest of 5 exposures 4x apart: 100 .. 25600, all usable
  std::vector<BracketFrame> frames;
  for (int k = 0; k < 5; ++k)
    frames.push_back(make_frame(W, 1, 1, std::pow(4.0, k), [&](int x, int, int) {
      if (k == 1 && x == 2) return 65535.0;  // stuck at full scale in a short exposure
      if (k == 4 && x == 5) return 30000.0;  // stuck at a plausible value in the longest
      if (k == 0 && x == 6) return 7000.0;   // stuck high in the shortest
      return n * std::pow(4.0, k);
    }));
  const MergeResult r = merge_bracket(frames, noiseless_model());
  for (int x = 0; x < W; ++x) EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(x, 0)[0]), n), kExactTolerance) << x;
  EXPECT_EQ(r.outliers_rejected, 3u);
  EXPECT_EQ(r.clipped_pixels, 0u);
}

TEST(Merge, MovingCloudLosesTheVote) {
  // A cloud (3x brighter) covers a region in one exposure only; noisy data.
  const int W = 64, H = 32;
  RadiometricModel m;
  m.read_noise_dn = 2;
  m.gain_e_per_dn = 4;
  std::mt19937_64 rng(5);
  std::normal_distribution<double> normal;
  auto truth = [](int x, int) { return 20 + 0.5 * x; };  // unclipped in all 5, cloud included
  auto in_cloud = [](int x, int y) { return x >= 16 && x < 48 && y >= 8 && y < 24; };
  for (int cloudy : {1, 4}) {  // in a middle exposure, and in the longest (the default consensus)
    SCOPED_TRACE(cloudy);
    std::vector<BracketFrame> frames;
    for (int k = 0; k < 5; ++k)
      frames.push_back(make_frame(W, H, 1, std::pow(4.0, k), [&](int x, int y, int) {
        const double mean = truth(x, y) * std::pow(4.0, k) * (k == cloudy && in_cloud(x, y) ? 3 : 1);
        return mean + std::sqrt(mean / m.gain_e_per_dn + 4) * normal(rng);
      }));
    const MergeResult r = merge_bracket(frames, m);
    double worst = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) worst = std::max(worst, rel(static_cast<double>(r.radiance.pixel(x, y)[0]), truth(x, y)));
    // Merged noise is about 0.6 % here; a cloud sample let in would add tens of percent.
    EXPECT_LT(worst, 0.05) << "every pixel follows the majority";
    const std::size_t cloud_pixels = 32 * 16;
    EXPECT_GE(r.outliers_rejected, cloud_pixels);
    EXPECT_LE(r.outliers_rejected, cloud_pixels + 10);
  }
}

class VectorKernel : public testing::TestWithParam<bool> {
 protected:
  void SetUp() override {
    if (GetParam()) setenv("SKYSHADE_DISABLE_AVX2", "1", 1);
  }
  void TearDown() override { unsetenv("SKYSHADE_DISABLE_AVX2"); }
};
INSTANTIATE_TEST_SUITE_P(Lanes, VectorKernel, testing::Values(false, true),
                         [](const testing::TestParamInfo<bool>& i) { return i.param ? "FourLanes" : "Widest"; });

TEST_P(VectorKernel, MatchesScalarPath) {
  // 1x1 frames of 3 channels run the scalar code only; a 37-pixel row runs vector blocks.
  const int W = 37;
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(0, 1);
  RadiometricModel models[2];
  models[0].black_level_dn = 10;
  models[1].black_level_dn = 10;
  models[1].saturation_dn = 4095;
  for (int i = 0; i <= 64; ++i) models[1].inverse_response.push_back(std::pow(i / 64.0, 2.2) * 4085 + i);
  for (const RadiometricModel& m : models) {
    const double top = m.saturation_dn;
    std::vector<BracketFrame> frames;
    std::vector<double> base(W * 3);
    for (auto& b : base) b = std::exp(u(rng) * 9);
    for (int k = 0; k < 4; ++k)
      frames.push_back(make_frame(W, 1, 3, std::pow(3.0, k), [&](int x, int, int c) {
        const double v = m.black_level_dn + base[static_cast<std::size_t>(x * 3 + c)] * std::pow(3.0, k) / 30 * (1 + 0.05 * (u(rng) - 0.5));
        return u(rng) < 0.05 ? top * u(rng) : std::min(v, top);  // some wild samples -> median path
      }));
    const MergeResult all = merge_bracket(frames, m);
    std::size_t outliers = 0;
    for (int x = 0; x < W; ++x) {
      std::vector<BracketFrame> one;
      for (const auto& f : frames) one.push_back(make_frame(1, 1, 3, f.exposure_s, [&](int, int, int c) { return f.image.pixel(x, 0)[c]; }));
      const MergeResult r = merge_bracket(one, m);
      outliers += r.outliers_rejected;
      for (int c = 0; c < 3; ++c)
        EXPECT_NEAR(all.radiance.pixel(x, 0)[c], r.radiance.pixel(0, 0)[c], 1e-6 * std::abs(static_cast<double>(r.radiance.pixel(0, 0)[c]))) << x;
      EXPECT_EQ(all.clipped[x], r.clipped[0]);
      EXPECT_EQ(all.dark[x], r.dark[0]);
    }
    EXPECT_EQ(all.outliers_rejected, outliers);
  }
}

TEST(Merge, ModelChainAppliesVignettingNdMatrixAndScale) {
  RadiometricModel m = noiseless_model();
  m.vignetting.centre_px = {2, 1};
  m.vignetting.radius_px = 4;
  m.vignetting.coefficients = {-0.3, 0.05};
  m.nd_transmittance = 0.01;
  m.scale = 2;
  m.camera_to_rgb << 1.5, -0.25, -0.25, -0.1, 1.2, -0.1, 0, -0.5, 1.5;
  const double dn[3] = {1000, 2000, 3000};
  std::vector<BracketFrame> frames{make_frame(5, 3, 3, 0.5, [&](int, int, int c) { return dn[c]; })};
  const MergeResult r = merge_bracket(frames, m);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 5; ++x) {
      const double rr = std::hypot(x - 2.0, y - 1.0) / 4, v = 1 - 0.3 * rr * rr + 0.05 * std::pow(rr, 4);
      EXPECT_NEAR(m.vignetting.at(x, y), v, 1e-15);
      const Eigen::Vector3d expect = m.camera_to_rgb * Eigen::Vector3d(dn[0], dn[1], dn[2]) * (m.scale / (0.5 * v * 0.01));
      for (int c = 0; c < 3; ++c) EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(x, y)[c]), expect[c]), kExactTolerance);
    }
  const float* p = r.radiance.pixel(0, 0);
  EXPECT_NEAR(luminance_of(p), 0.2126 * static_cast<double>(p[0]) + 0.7152 * static_cast<double>(p[1]) + 0.0722 * static_cast<double>(p[2]), 1e-6 * luminance_of(p));
}

TEST(Merge, MonoFramesGiveGreyRgb) {
  RadiometricModel m = noiseless_model();
  m.camera_to_rgb << 2, 0, 0, 0, 3, 0, 0, 0, 4;  // a colour matrix means nothing to a mono sensor
  std::vector<BracketFrame> frames;
  for (int k = 0; k < 2; ++k) frames.push_back(make_frame(6, 2, 1, std::pow(2.0, k), [&](int x, int, int) { return (x + 1) * 100.0 * std::pow(2.0, k); }));
  const MergeResult r = merge_bracket(frames, m);
  ASSERT_EQ(r.radiance.channels, 3);
  for (int x = 0; x < 6; ++x)
    for (int c = 0; c < 3; ++c) EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(x, 1)[c]), (x + 1) * 100.0), kExactTolerance);
}

TEST(Merge, NonlinearResponseIsInverted) {
  // 12-bit camera with a gamma table of 4096 knots (plain indexing): noiseless merge recovers the
  // radiance to the quantisation of the steepest part of the curve.
  RadiometricModel m = noiseless_model();
  m.saturation_dn = 4095;
  for (int i = 0; i <= 4095; ++i) m.inverse_response.push_back(std::pow(i / 4095.0, 2.2) * 4095);
  std::vector<BracketFrame> frames;
  const double truth = 700;  // linear units per unit exposure
  for (int k = 0; k < 3; ++k)
    frames.push_back(make_frame(3, 1, 3, std::pow(2.0, k), [&](int, int, int) { return m.dn_of_linear(truth * std::pow(2.0, k)); }));
  const MergeResult r = merge_bracket(frames, m);
  for (int c = 0; c < 3; ++c) EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(1, 0)[c]), truth), 1e-3);
}

TEST(Merge, RadianceOfOneFrame) {
  RadiometricModel m;
  m.black_level_dn = 16;
  m.saturation_dn = 4095;
  m.scale = 10;
  const BracketFrame f = make_frame(3, 1, 3, 0.25, [](int x, int, int) { return x == 2 ? 4095.0 : 16 + 400.0 * (x + 1); });
  const MergeResult r = radiance_of_frame(f, m);
  EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(0, 0)[0]), 400 / 0.25 * 10), kExactTolerance);
  EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(1, 0)[2]), 800 / 0.25 * 10), kExactTolerance);
  EXPECT_EQ(r.clipped[2], 1);
  EXPECT_LT(rel(static_cast<double>(r.radiance.pixel(2, 0)[0]), (4095 - 16) / 0.25 * 10), kExactTolerance);
  EXPECT_EQ(r.clipped_pixels, 1u);
}

// ---------------------------------------------------------------------------------------------

TEST(Model, ForwardAndInverseResponseAgree) {
  RadiometricModel m;
  m.black_level_dn = 100;
  m.saturation_dn = 1123;  // range 1023
  for (int i = 0; i < 32; ++i) m.inverse_response.push_back(std::pow(i / 31.0, 1.8) * 2000 + i);
  m.validate();
  for (double x : {-5.0, 0.0, 0.3, 17.0, 500.0, 1023.0, 1100.0}) EXPECT_NEAR(m.dn_of_linear(m.linear_of(x)), x, 1e-9) << x;
  EXPECT_DOUBLE_EQ(m.linear_of(1023), m.inverse_response.back());
  EXPECT_DOUBLE_EQ(m.linear_of(1023.0 / 31 * 5), m.inverse_response[5]);
  RadiometricModel identity;
  EXPECT_EQ(identity.linear_of(123.5), 123.5);
}

TEST(Model, ValidateNamesTheBadField) {
  auto expect_bad = [](const std::function<void(RadiometricModel&)>& edit, const std::string& field) {
    RadiometricModel m;
    edit(m);
    try {
      m.validate();
      ADD_FAILURE() << field << " accepted";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  const double nan = std::nan("");
  expect_bad([](RadiometricModel& m) { m.saturation_dn = 10, m.black_level_dn = 20; }, "saturation_dn");
  expect_bad([&](RadiometricModel& m) { m.black_level_dn = nan; }, "black_level_dn");
  expect_bad([](RadiometricModel& m) { m.saturation_dn = 70000; }, "saturation_dn");
  expect_bad([](RadiometricModel& m) { m.scale = 0; }, "scale");
  expect_bad([](RadiometricModel& m) { m.scale = std::numeric_limits<double>::infinity(); }, "scale");
  expect_bad([](RadiometricModel& m) { m.nd_transmittance = 1.5; }, "nd_transmittance");
  expect_bad([](RadiometricModel& m) { m.nd_transmittance = 0; }, "nd_transmittance");
  expect_bad([](RadiometricModel& m) { m.inverse_response = {0, 1, 1, 2}; }, "inverse_response[2]");
  expect_bad([&](RadiometricModel& m) { m.inverse_response = {0, nan, 2}; }, "inverse_response[1]");
  expect_bad([](RadiometricModel& m) { m.inverse_response = {1}; }, "inverse_response");
  expect_bad([](RadiometricModel& m) { m.vignetting.radius_px = 0; }, "vignetting.radius_px");
  expect_bad([](RadiometricModel& m) { m.vignetting.coefficients = {-0.5}; }, "vignetting.coefficients");  // v(1.5) < 0
  expect_bad([](RadiometricModel& m) { m.vignetting.channel_coefficients = {std::vector<double>{-0.3}, {}, {}}; },
             "vignetting.channel_coefficients[1] size");  // all three or none
  expect_bad([](RadiometricModel& m) { m.vignetting.channel_coefficients = {std::vector<double>{-0.3}, {-0.3}, {-0.5}}; },
             "vignetting.channel_coefficients[2]");  // B's v(1.5) < 0
  expect_bad([&](RadiometricModel& m) { m.vignetting.channel_coefficients = {std::vector<double>{nan}, {-0.3}, {-0.3}}; },
             "vignetting.channel_coefficients[0][0]");
  expect_bad([&](RadiometricModel& m) { m.camera_to_rgb(1, 2) = nan; }, "camera_to_rgb[1][2]");
  expect_bad([](RadiometricModel& m) { m.read_noise_dn = -1; }, "read_noise_dn");
  expect_bad([](RadiometricModel& m) { m.gain_e_per_dn = 0; }, "gain_e_per_dn");
  RadiometricModel ok;
  ok.vignetting.coefficients = {-0.4};  // v(1.5) = 0.1
  EXPECT_NO_THROW(ok.validate());
}

TEST(Model, JsonRoundTripIsExact) {
  RadiometricModel m;
  m.black_level_dn = 0.1 + 0.2;
  m.saturation_dn = 4095.000000001;
  for (int i = 0; i < 100; ++i) m.inverse_response.push_back(std::pow(i / 99.0, 2.2) * 1e-3 + i * 1e-300);
  m.inverse_response[0] = 0;
  m.vignetting.centre_px = {1023.5 / 3, 767.25};
  m.vignetting.radius_px = 1000 / 7.0;
  m.vignetting.coefficients = {-0.1 / 3, 1e-17, -4.4e-05};
  m.vignetting.channel_coefficients = {std::vector<double>{-0.4 / 3, 1e-3}, {-0.1 / 3}, {-0.2 / 7, 3e-17, 1e-6}};
  m.camera_to_rgb << 1.0 / 3, 2, 3, 4, 5, 6, 7, 8, 9.000000000000002;
  m.scale = 6.02214076e-3;  // within what load() takes as plausible ([1e-15, 1e15])
  m.nd_transmittance = 1e-5 / 3;
  m.read_noise_dn = 2.5e-7;
  m.gain_e_per_dn = 0.7;
  m.cfa = "GBRG";
  const std::string path = temp_path("roundtrip.json");
  m.save(path);
  const RadiometricModel b = RadiometricModel::load(path);
  EXPECT_EQ(b.black_level_dn, m.black_level_dn);
  EXPECT_EQ(b.saturation_dn, m.saturation_dn);
  EXPECT_EQ(b.inverse_response, m.inverse_response);
  EXPECT_EQ(b.vignetting.centre_px, m.vignetting.centre_px);
  EXPECT_EQ(b.vignetting.radius_px, m.vignetting.radius_px);
  EXPECT_EQ(b.vignetting.coefficients, m.vignetting.coefficients);
  EXPECT_EQ(b.vignetting.channel_coefficients, m.vignetting.channel_coefficients);
  EXPECT_EQ(b.camera_to_rgb, m.camera_to_rgb);
  EXPECT_EQ(b.scale, m.scale);
  EXPECT_EQ(b.nd_transmittance, m.nd_transmittance);
  EXPECT_EQ(b.read_noise_dn, m.read_noise_dn);
  EXPECT_EQ(b.gain_e_per_dn, m.gain_e_per_dn);
  EXPECT_EQ(b.cfa, m.cfa);
  std::filesystem::remove(path);
}

TEST(Model, MinimalJsonTakesDefaults) {
  const std::string path = temp_path("minimal.json");
  write_text(path, R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095})");
  const RadiometricModel m = RadiometricModel::load(path);
  EXPECT_EQ(m.black_level_dn, 64);
  EXPECT_EQ(m.saturation_dn, 4095);
  EXPECT_TRUE(m.inverse_response.empty());
  EXPECT_EQ(m.scale, 1);
  EXPECT_EQ(m.camera_to_rgb, Eigen::Matrix3d::Identity());
  EXPECT_EQ(m.cfa, "none");
  std::filesystem::remove(path);
}

TEST(Model, BadJsonFilesAreRefusedNamingTheFile) {
  const std::string good = R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "scale": 2})";
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"garbled", "this is not json {"},
      {"truncated", good.substr(0, good.size() / 2)},
      {"empty", ""},
      {"nan", R"({"format_version": 1, "black_level_dn": NaN, "saturation_dn": 4095})"},
      {"overflow", R"({"format_version": 1, "black_level_dn": 1e999, "saturation_dn": 4095})"},
      {"version2", R"({"format_version": 2, "black_level_dn": 64, "saturation_dn": 4095})"},
      {"version_string", R"({"format_version": "1", "black_level_dn": 64, "saturation_dn": 4095})"},
      {"no_version", R"({"black_level_dn": 64, "saturation_dn": 4095})"},
      {"wrong_type", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "scale": "2"})"},
      {"not_object", "[1, 2, 3]"},
      {"missing_saturation", R"({"format_version": 1, "black_level_dn": 64})"},
      {"unknown_field", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "black_level": 3})"},
      {"bad_matrix", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "camera_to_rgb": [[1,0],[0,1]]})"},
      {"bad_centre", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "vignetting": {"centre_px": [1]}})"},
      {"two_channels", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "vignetting": {"channel_coefficients": [[-0.3], [-0.3]]}})"},
      {"channel_not_list", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "vignetting": {"channel_coefficients": [[-0.3], "x", [-0.3]]}})"},
      {"one_channel_empty", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "vignetting": {"channel_coefficients": [[-0.3], [], [-0.3]]}})"},
      {"invalid_value", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "nd_transmittance": 2})"},
      {"bad_cfa", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "cfa": "RGBG"})"},
      {"cfa_not_string", R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, "cfa": 3})"},
      {"not_increasing", R"({"format_version": 1, "black_level_dn": 0, "saturation_dn": 255, "inverse_response": [0, 2, 1]})"},
  };
  for (const auto& [name, text] : bad) {
    const std::string path = temp_path("bad_" + name + ".json");
    write_text(path, text);
    try {
      RadiometricModel::load(path);
      ADD_FAILURE() << name << " accepted";
    } catch (const ParseError& e) {
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << name << ": " << e.what();
    } catch (const std::exception& e) {
      ADD_FAILURE() << name << ": not a ParseError: " << e.what();
    }
    std::filesystem::remove(path);
  }
  EXPECT_THROW(RadiometricModel::load(temp_path("does_not_exist.json")), IoError);
  EXPECT_THROW(RadiometricModel::load(std::filesystem::temp_directory_path().string()), IoError);
  RadiometricModel invalid;
  invalid.scale = -1;
  EXPECT_THROW(invalid.save(temp_path("never.json")), InvalidArgument);
  EXPECT_THROW(RadiometricModel{}.save("/nonexistent-dir/x.json"), IoError);
}

// Issue 28: a scale of 1e308 was read, and gave S_rgb null and a NaN illuminance. A file's
// values must be finite, > 0 where a ratio, and within decades of any camera's.
TEST(Model, AbsurdFieldsInAFileAreRefusedNamingFileAndField) {
  const std::string head = R"({"format_version": 1, "black_level_dn": 64, "saturation_dn": 4095, )";
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"scale", R"("scale": 1e308)"},
      {"scale", R"("scale": 1e-300)"},
      {"nd_transmittance", R"("nd_transmittance": 1e-300)"},
      {"camera_to_rgb[1][1]", R"("camera_to_rgb": [[1,0,0],[0,1e20,0],[0,0,1]])"},
      {"camera_to_rgb", R"("camera_to_rgb": [[0,0,0],[0,0,0],[0,0,0]])"},
      {"inverse_response[1]", R"("inverse_response": [0, 1e300])"},
      {"vignetting.radius_px", R"("vignetting": {"radius_px": 1e300})"},
      {"vignetting.coefficients", R"("vignetting": {"radius_px": 100, "coefficients": [-0.4444443]})"},
      {"vignetting.channel_coefficients[0]", R"("vignetting": {"radius_px": 100, "channel_coefficients": [[-0.4444443], [-0.3], [-0.3]]})"},
      {"gain_e_per_dn", R"("gain_e_per_dn": 1e300)"},
      {"gain_e_per_dn", R"("gain_e_per_dn": 1e-300)"},
      {"read_noise_dn", R"("read_noise_dn": 1e300)"},
  };
  for (const auto& [field, text] : bad) {
    const std::string path = temp_path("absurd.json");
    write_text(path, head + text + "}");
    try {
      RadiometricModel::load(path);
      ADD_FAILURE() << text << " accepted";
    } catch (const ParseError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(path), std::string::npos) << what;
      EXPECT_NE(what.find(field), std::string::npos) << what;
    }
    std::filesystem::remove(path);
  }
  // The same values in memory stay valid: the merge keeps every intermediate finite (above).
  RadiometricModel m;
  m.scale = 1e30;
  EXPECT_NO_THROW(m.validate());
  // An ordinary model round-trips through the file.
  const std::string path = temp_path("plausible.json");
  write_text(path, head + R"("scale": 0.0025, "nd_transmittance": 1e-5, "gain_e_per_dn": 2.5})");
  EXPECT_NO_THROW(RadiometricModel::load(path));
  std::filesystem::remove(path);
}

TEST(Model, WritesExr) {
  ImageF img(4, 3, 3, 1.5f);
  img.pixel(1, 2)[0] = 1e5f;
  const std::string path = temp_path("radiance.exr");
  write_radiance_exr(path, img);
  EXPECT_GT(std::filesystem::file_size(path), 0u);
  std::filesystem::remove(path);
  EXPECT_THROW(write_radiance_exr(temp_path("radiance.png"), img), InvalidArgument);
  EXPECT_THROW(write_radiance_exr("/nonexistent-dir/x.exr", img), IoError);
}

// ---------------------------------------------------------------------------------------------
// Response recovery.

// Recovered tables against the truth, worst relative error over DN 8..250 (8-bit sRGB; below DN 8
// the toe's kink is smoothed and quantisation dominates) and 500..65000 (16-bit linear). Measured:
// 0.44 % and 0.12 %.
constexpr double kRecoveryTolerance8Bit = 0.015;
constexpr double kRecoveryToleranceLinear = 0.003;
constexpr double kRecoveryToleranceTenfold = 0.005;  // 12-bit linear 10x apart, DN 100..4050: 0.22 %

// sRGB's decoding curve: gamma 2.4 with a linear toe (about gamma 2.2 overall).
double srgb_to_linear(double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); }
double linear_to_srgb(double l) { return l <= 0.0031308 ? 12.92 * l : 1.055 * std::pow(l, 1 / 2.4) - 0.055; }

// 5 exposures 4x apart of a radiance gradient over 5 decades (x) through a response; small noise
// before quantisation (as a sensor's own noise dithers it).
std::vector<BracketFrame> response_bracket(double max_dn, const std::function<double(double)>& forward, double noise_dn,
                                           std::uint64_t seed, double ratio = 4) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal;
  const int W = 1000, H = 8;
  std::vector<BracketFrame> frames;
  for (int k = 0; k < 5; ++k) {
    const double t = std::pow(ratio, k - 4);
    frames.push_back(make_frame(W, H, 3, t, [&](int x, int, int c) {
      const double e = std::pow(10.0, -3.5 + 5.0 * x / W) * (1 + 0.2 * c);  // relative to saturation at t = 1
      return forward(std::min(e * t, 1.0)) * max_dn + noise_dn * normal(rng);
    }));
  }
  return frames;
}

// Largest relative error of the recovered table against the truth (both normalised to
// linear(mid) = mid) over the DN range [lo, hi].
double worst_relative_error(const std::vector<double>& table, double range, const std::function<double(double)>& truth,
                            double lo, double hi) {
  RadiometricModel m;
  m.saturation_dn = range;
  m.inverse_response = table;
  const double norm = (range / 2) / truth(0.5);
  double worst = 0;
  for (double z = lo; z <= hi; z += 0.25) worst = std::max(worst, rel(m.linear_of(z), truth(z / range) * norm));
  return worst;
}

TEST(Recover, GammaWithToeFrom8BitData) {
  const auto frames = response_bracket(255, linear_to_srgb, 0.5, 7);
  RecoverOptions o;
  o.saturation_dn = 255;
  RecoverReport rep;
  const std::vector<double> table = recover_inverse_response(frames, o, &rep);
  ASSERT_EQ(table.size(), 256u) << "one knot per DN";
  EXPECT_EQ(rep.knots, 256);
  EXPECT_EQ(table[0], 0);
  RadiometricModel m;
  m.saturation_dn = 255;
  m.inverse_response = table;
  EXPECT_DOUBLE_EQ(m.linear_of(127.5), 127.5) << "normalisation";
  EXPECT_GT(rep.samples_used, 2000u);
  EXPECT_LT(rep.rms_log_residual, 0.03);
  EXPECT_TRUE(rep.monotonic);
  EXPECT_LE(rep.dn_min_with_data, 2);
  EXPECT_GE(rep.dn_max_with_data, 253);
  const double worst = worst_relative_error(table, 255, srgb_to_linear, 8, 250);
  std::printf("[ recovery ] sRGB 8-bit: worst relative error %.4f over DN 8..250, rms log residual %.4f, %zu samples\n",
              worst, rep.rms_log_residual, rep.samples_used);
  EXPECT_LT(worst, kRecoveryTolerance8Bit);
  EXPECT_NO_THROW(m.validate());
  // The recovered table fits the data better than the linear assumption.
  EXPECT_LT(rep.rms_log_residual, 0.2 * evaluate_inverse_response(frames, {}, o).rms_log_residual);
}

TEST(Recover, LinearDataRecoversLinear) {
  const auto frames = response_bracket(65535, [](double l) { return l; }, 20, 8);
  RecoverOptions o;
  RecoverReport rep;
  const std::vector<double> table = recover_inverse_response(frames, o, &rep);
  EXPECT_EQ(table.size(), 4096u);
  const double worst = worst_relative_error(table, 65535, [](double v) { return v; }, 500, 65000);
  std::printf("[ recovery ] linear 16-bit: worst relative error %.5f over DN 500..65000, rms log residual %.5f\n", worst,
              rep.rms_log_residual);
  EXPECT_LT(worst, kRecoveryToleranceLinear);
  EXPECT_TRUE(rep.monotonic);
  const RecoverReport lin = evaluate_inverse_response(frames, {}, o);
  EXPECT_LT(lin.rms_log_residual, 0.01) << "linear data fits the identity";
}

TEST(Recover, TenfoldBracketOf12BitLinearData) {
  // Exposures 10x apart leave less overlap and a longer-period ambiguity (see RecoverOptions).
  const auto frames = response_bracket(4095, [](double l) { return l; }, 2, 10, 10);
  RecoverOptions o;
  o.saturation_dn = 4095;
  RecoverReport rep;
  const std::vector<double> table = recover_inverse_response(frames, o, &rep);
  EXPECT_EQ(table.size(), 4096u);
  EXPECT_NEAR(rep.exposure_ratio, 10, 1e-9);
  const double worst = worst_relative_error(table, 4095, [](double v) { return v; }, 100, 4050);
  std::printf("[ recovery ] linear 12-bit, 10x bracket: worst relative error %.5f over DN 100..4050\n", worst);
  EXPECT_LT(worst, kRecoveryToleranceTenfold);
}

TEST(Recover, RefusesMotionAndBadInput) {
  auto frames = response_bracket(255, linear_to_srgb, 0.5, 9);
  RecoverOptions o;
  o.saturation_dn = 255;
  EXPECT_THROW(recover_inverse_response({frames[0]}, o), InvalidArgument);
  // A darker patch in the longest exposure: DN falls as exposure rises there.
  for (int y = 0; y < frames[4].image.height; ++y)
    for (int x = 100; x < 400; ++x)
      for (int c = 0; c < 3; ++c) frames[4].image.pixel(x, y)[c] = static_cast<std::uint16_t>(frames[4].image.pixel(x, y)[c] / 4);
  RecoverReport rep;
  const auto table = recover_inverse_response(frames, o, &rep);
  EXPECT_GT(rep.pixels_inconsistent, 0u);
  EXPECT_LT(worst_relative_error(table, 255, srgb_to_linear, 8, 250), kRecoveryTolerance8Bit);
  o.knots = 2;
  EXPECT_THROW(recover_inverse_response(frames, o), InvalidArgument);
  o.knots = 0;
  o.saturation_dn = 1;
  EXPECT_THROW(recover_inverse_response(frames, o), InvalidArgument);
  // A flat scene has nothing to fit.
  std::vector<BracketFrame> flat;
  for (int k = 0; k < 3; ++k) flat.push_back(make_frame(8, 8, 1, k + 1.0, [](int, int, int) { return 0.0; }));
  RecoverOptions o8;
  o8.saturation_dn = 255;
  EXPECT_THROW(recover_inverse_response(flat, o8), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::luminance
