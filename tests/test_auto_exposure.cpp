// Sky auto-exposure on synthetic fisheye frames with known radiance: clipping statistics are
// exact, the sun is found and masked, and the controller converges to the target without
// oscillating from far too dark and far too bright starts.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "skyshade/capture/auto_exposure.hpp"
#include "skyshade/error.hpp"

namespace sc = skyshade::capture;

namespace {

constexpr int kSize = 256;
constexpr double kCx = 127.5, kCy = 127.5, kRadius = 120;
constexpr double kCounts = 2000;  // DN per (radiance unit x second)
constexpr int kBits = 12;

struct Sky {
  double sun_x = 170, sun_y = 80, sun_r = 4;
  double sun_radiance = 1e6;
  // Sky radiance: brighter toward the bottom of the image and toward the sun (a smooth glow).
  double radiance(double x, double y) const {
    const double dx = x - kCx, dy = y - kCy;
    if (dx * dx + dy * dy > kRadius * kRadius) return 0;  // outside the lens
    const double ds2 = (x - sun_x) * (x - sun_x) + (y - sun_y) * (y - sun_y);
    if (ds2 <= sun_r * sun_r) return sun_radiance;
    return 1000 * (1 + 0.5 * y / kSize) + 300 * std::exp(-ds2 / (2 * 30.0 * 30.0));
  }
  sc::Frame render(double exposure_s) const {
    sc::Frame f;
    f.format = sc::PixelFormat::Mono16;
    f.bits_per_sample = kBits;
    f.width = f.height = kSize;
    f.data.resize(kSize * kSize * 2);
    const double full = (1 << kBits) - 1;
    for (int y = 0; y < kSize; ++y)
      for (int x = 0; x < kSize; ++x) {
        const auto v = static_cast<std::uint16_t>(
            std::min(full, std::round(radiance(x, y) * exposure_s * kCounts)));
        f.data[2 * (y * kSize + x)] = static_cast<std::uint8_t>(v & 0xff);
        f.data[2 * (y * kSize + x) + 1] = static_cast<std::uint8_t>(v >> 8);
      }
    f.exposure_readback_s = exposure_s;
    return f;
  }
  // The exposure that puts the sun-free sky's percentile p at `target` of full scale, from the
  // radiance itself (no quantisation): the truth the controller must reach.
  double ideal_exposure(double p, double target, double mask_r) const {
    std::vector<double> l;
    for (int y = 0; y < kSize; ++y)
      for (int x = 0; x < kSize; ++x) {
        const double dx = x - kCx, dy = y - kCy;
        if (dx * dx + dy * dy > kRadius * kRadius) continue;
        const double ds2 = (x - sun_x) * (x - sun_x) + (y - sun_y) * (y - sun_y);
        if (ds2 <= mask_r * mask_r) continue;
        l.push_back(radiance(x, y));
      }
    std::sort(l.begin(), l.end());
    const auto i = static_cast<std::size_t>(std::ceil(p * static_cast<double>(l.size()))) - 1;
    return target * ((1 << kBits) - 1) / (l[i] * kCounts);
  }
};

const sc::ImageCircle kCircle{kCx, kCy, kRadius};

struct AeRun {
  std::vector<double> exposures;
  bool converged = false;
};

AeRun run_controller(const Sky& sky, sc::AutoExposureOptions o, double start_s, int max_updates) {
  sc::AutoExposureController c(o);
  AeRun r;
  double e = start_s;
  r.exposures.push_back(e);
  for (int i = 0; i < max_updates; ++i) {
    const auto m = sc::measure_exposure(sky.render(e), o, kCircle);
    e = c.update(e, m);
    r.exposures.push_back(e);
    if (c.converged()) {
      r.converged = true;
      break;
    }
  }
  return r;
}

int direction_changes(const std::vector<double>& e) {
  int changes = 0, last = 0;
  for (std::size_t i = 1; i < e.size(); ++i) {
    const int d = e[i] > e[i - 1] ? 1 : e[i] < e[i - 1] ? -1 : 0;
    if (d != 0 && last != 0 && d != last) ++changes;
    if (d != 0) last = d;
  }
  return changes;
}

sc::Frame mono8(int w, int h, std::vector<std::uint8_t> data) {
  sc::Frame f;
  f.format = sc::PixelFormat::Mono8;
  f.bits_per_sample = 8;
  f.width = w;
  f.height = h;
  f.data = std::move(data);
  return f;
}

}  // namespace

TEST(AutoExposure, ClippingStatisticsAreExact) {
  std::vector<std::uint8_t> px(100, 128);
  for (int i = 0; i < 10; ++i) px[static_cast<std::size_t>(i)] = 255;
  for (int i = 10; i < 30; ++i) px[static_cast<std::size_t>(i)] = 0;
  sc::AutoExposureOptions o;
  o.mask_sun = false;
  o.percentile = 0.5;
  const auto m = sc::measure_exposure(mono8(10, 10, px), o);
  EXPECT_EQ(m.samples, 100u);
  EXPECT_DOUBLE_EQ(m.saturated_fraction, 0.10);
  EXPECT_DOUBLE_EQ(m.saturated_fraction_all, 0.10);
  EXPECT_DOUBLE_EQ(m.black_fraction, 0.20);
  EXPECT_DOUBLE_EQ(m.percentile_value, 128.0 / 255.0);
}

TEST(AutoExposure, OnlyTheImageCircleCounts) {
  // Outside the circle everything is black; inside, 200.
  std::vector<std::uint8_t> px(64 * 64, 0);
  std::size_t inside = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x)
      if ((x - 31.5) * (x - 31.5) + (y - 31.5) * (y - 31.5) <= 20 * 20) {
        px[static_cast<std::size_t>(y * 64 + x)] = 200;
        ++inside;
      }
  sc::AutoExposureOptions o;
  o.mask_sun = false;
  const auto m = sc::measure_exposure(mono8(64, 64, px), o, {31.5, 31.5, 20});
  EXPECT_EQ(m.samples, inside);
  EXPECT_DOUBLE_EQ(m.black_fraction, 0.0);
  EXPECT_DOUBLE_EQ(m.percentile_value, 200.0 / 255.0);
}

TEST(AutoExposure, FindsAndMasksTheClippedSun) {
  Sky sky;
  sc::AutoExposureOptions o;
  const auto m = sc::measure_exposure(sky.render(1e-3), o, kCircle);
  ASSERT_TRUE(m.sun_found);
  EXPECT_TRUE(m.sun_clipped);
  EXPECT_NEAR(m.sun_x_px, sky.sun_x, 0.5);
  EXPECT_NEAR(m.sun_y_px, sky.sun_y, 0.5);
  EXPECT_NEAR(m.sun_radius_px, sky.sun_r + 0.5, 1.0);
  EXPECT_GE(m.sun_mask_radius_px, m.sun_radius_px + o.sun_margin_px);
  EXPECT_DOUBLE_EQ(m.saturated_fraction, 0.0);  // the sky itself is not clipped
  EXPECT_GT(m.saturated_fraction_all, 0.0);     // the sun is
  EXPECT_LT(m.samples, m.samples_in_circle);
}

TEST(AutoExposure, UnclippedSunIsStillFoundByContrast) {
  Sky sky;
  sky.sun_radiance = 2e4;  // 20x the sky, unclipped at 10 us
  sc::AutoExposureOptions o;
  const auto m = sc::measure_exposure(sky.render(1e-5 * 5), o, kCircle);
  ASSERT_TRUE(m.sun_found);
  EXPECT_FALSE(m.sun_clipped);
  EXPECT_NEAR(m.sun_x_px, sky.sun_x, 0.5);
}

TEST(AutoExposure, OverexposedSkyIsNotMistakenForTheSun) {
  Sky sky;
  sc::AutoExposureOptions o;
  const auto m = sc::measure_exposure(sky.render(1.0), o, kCircle);  // everything clipped
  EXPECT_FALSE(m.sun_found);
  EXPECT_DOUBLE_EQ(m.saturated_fraction, 1.0);
  sc::AutoExposureController c(o);
  EXPECT_DOUBLE_EQ(c.update(1.0, m), 1.0 / o.max_step);
}

TEST(AutoExposure, ConvergesFromTooDarkAndTooBrightWithoutOscillating) {
  Sky sky;
  sky.sun_r = 12;  // a big glare disc: ~450 px, 1% of the circle
  sc::AutoExposureOptions o;
  o.percentile = 0.99;
  o.min_exposure_s = 1e-7;
  for (double start : {1e-6, 1e-4, 1.0}) {
    const AeRun r = run_controller(sky, o, start, 30);
    ASSERT_TRUE(r.converged) << "start " << start;
    EXPECT_LE(r.exposures.size(), 16u) << "start " << start;
    EXPECT_LE(direction_changes(r.exposures), 1) << "start " << start;
    // The converged exposure puts the sun-free 99th percentile within the deadband of target
    // (the mask radius the measurement used bounds which pixels count).
    const auto m = sc::measure_exposure(sky.render(r.exposures.back()), o, kCircle);
    ASSERT_TRUE(m.sun_found);
    const double ideal = sky.ideal_exposure(o.percentile, o.target_fraction, m.sun_mask_radius_px);
    EXPECT_NEAR(r.exposures.back() / ideal, 1.0, o.deadband + 0.01) << "start " << start;
    // Once converged it stays.
    sc::AutoExposureController again(o);
    EXPECT_DOUBLE_EQ(again.update(r.exposures.back(), m), r.exposures.back());
    EXPECT_TRUE(again.converged());
  }
}

TEST(AutoExposure, WithoutTheSunMaskTheSunDrivesTheSkyDark) {
  Sky sky;
  sky.sun_r = 12;
  sc::AutoExposureOptions o;
  o.percentile = 0.995;
  o.min_exposure_s = 1e-7;
  const AeRun masked = run_controller(sky, o, 1e-3, 30);
  ASSERT_TRUE(masked.converged);
  o.mask_sun = false;
  const AeRun unmasked = run_controller(sky, o, 1e-3, 30);
  // The sun's 450 clipped pixels are above the 99.5th percentile: the unmasked controller
  // keeps cutting exposure to un-clip the sun, leaving the sky far below its target.
  EXPECT_LT(unmasked.exposures.back(), masked.exposures.back() / 10);
}

TEST(AutoExposure, AllBlackStepsUpByTheLargestFactor) {
  sc::AutoExposureOptions o;
  const auto m = sc::measure_exposure(mono8(8, 8, std::vector<std::uint8_t>(64, 0)), o);
  EXPECT_DOUBLE_EQ(m.black_fraction, 1.0);
  EXPECT_FALSE(m.sun_found);
  sc::AutoExposureController c(o);
  EXPECT_DOUBLE_EQ(c.update(1e-3, m), 1e-3 * o.max_step);
  EXPECT_DOUBLE_EQ(c.update(o.max_exposure_s, m), o.max_exposure_s);  // clamped
}

TEST(AutoExposure, FormatsRgbYuyvBayer) {
  sc::AutoExposureOptions o;
  o.mask_sun = false;
  o.percentile = 1.0;
  sc::Frame rgb = mono8(2, 1, {10, 20, 30, 40, 50, 250});
  rgb.format = sc::PixelFormat::Rgb8;
  EXPECT_EQ(sc::measure_exposure(rgb, o).samples, 6u);
  EXPECT_DOUBLE_EQ(sc::measure_exposure(rgb, o).percentile_value, 250.0 / 255);
  sc::Frame yuyv = mono8(2, 1, {100, 255, 120, 255});  // luma 100, 120; chroma ignored
  yuyv.format = sc::PixelFormat::Yuyv;
  EXPECT_EQ(sc::measure_exposure(yuyv, o).samples, 2u);
  EXPECT_DOUBLE_EQ(sc::measure_exposure(yuyv, o).percentile_value, 120.0 / 255);
  sc::Frame bayer = mono8(2, 2, {0xff, 0x0f, 0x00, 0x00, 0x00, 0x08, 0x00, 0x00});
  bayer.format = sc::PixelFormat::BayerRG16;
  bayer.bits_per_sample = 12;
  const auto m = sc::measure_exposure(bayer, o);
  EXPECT_DOUBLE_EQ(m.percentile_value, 1.0);
  EXPECT_DOUBLE_EQ(m.saturated_fraction, 0.25);
}

TEST(AutoExposure, BadInputIsRefused) {
  sc::AutoExposureOptions o;
  EXPECT_THROW(sc::measure_exposure(mono8(0, 0, {}), o), skyshade::InvalidArgument);
  EXPECT_THROW(sc::measure_exposure(mono8(4, 4, std::vector<std::uint8_t>(15)), o),
               skyshade::InvalidArgument);
  sc::Frame mj = mono8(4, 4, std::vector<std::uint8_t>(16));
  mj.format = sc::PixelFormat::Mjpeg;
  EXPECT_THROW(sc::measure_exposure(mj, o), skyshade::InvalidArgument);
  const auto f = mono8(4, 4, std::vector<std::uint8_t>(16, 9));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(sc::measure_exposure(f, o, {nan, 1, 1}), skyshade::InvalidArgument);
  EXPECT_THROW(sc::measure_exposure(f, o, {100, 100, 2}), skyshade::InvalidArgument);  // off
  sc::Frame bits = mono8(1, 1, {0, 0});
  bits.format = sc::PixelFormat::Mono16;
  bits.bits_per_sample = 0;
  EXPECT_THROW(sc::measure_exposure(bits, o), skyshade::InvalidArgument);
  auto bad = o;
  bad.percentile = nan;
  EXPECT_THROW(bad.validate(), skyshade::InvalidArgument);
  bad = o;
  bad.black_fraction_of_full = 0.995;
  EXPECT_THROW(bad.validate(), skyshade::InvalidArgument);
  bad = o;
  bad.max_exposure_s = bad.min_exposure_s / 2;
  EXPECT_THROW(sc::AutoExposureController{bad}, skyshade::InvalidArgument);
  sc::AutoExposureController c(o);
  EXPECT_THROW(c.update(nan, {}), skyshade::InvalidArgument);
  EXPECT_THROW(c.update(-1, {}), skyshade::InvalidArgument);
  EXPECT_DOUBLE_EQ(c.update(1e-3, {}), 1e-3);  // no samples: no change
}
