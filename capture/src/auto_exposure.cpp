#include "skyshade/capture/auto_exposure.hpp"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "skyshade/error.hpp"

namespace skyshade::capture {
namespace {

void check_range(double v, double lo, double hi, const char* name, bool lo_open = false) {
  if (!std::isfinite(v) || v > hi || (lo_open ? v <= lo : v < lo))
    throw InvalidArgument(std::string("auto exposure: ") + name + " = " + std::to_string(v) +
                          " (must be in " + (lo_open ? "(" : "[") + std::to_string(lo) + ", " +
                          std::to_string(hi) + "])");
}

// Pixel access for the formats we measure: one or more samples per pixel position.
struct SampleView {
  const std::uint8_t* data = nullptr;
  int width = 0, height = 0;
  int channels = 1;       // samples per pixel
  int step_bytes = 1;     // bytes between pixels
  int sample_bytes = 1;   // 1 or 2
  int sample_step = 1;    // bytes between samples of one pixel
  std::uint32_t full = 255;

  std::uint32_t sample(int x, int y, int c) const {
    const std::size_t off = (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) +
                             static_cast<std::size_t>(x)) *
                                static_cast<std::size_t>(step_bytes) +
                            static_cast<std::size_t>(c * sample_step);
    if (sample_bytes == 1) return data[off];
    return static_cast<std::uint32_t>(data[off] | (data[off + 1] << 8));
  }
  std::uint32_t max_sample(int x, int y) const {
    std::uint32_t m = 0;
    for (int c = 0; c < channels; ++c) m = std::max(m, std::min(sample(x, y, c), full));
    return m;
  }
};

SampleView view_of(const Frame& f) {
  if (f.width <= 0 || f.height <= 0)
    throw InvalidArgument("auto exposure: empty frame " + std::to_string(f.width) + "x" +
                          std::to_string(f.height));
  if (f.format == PixelFormat::Mjpeg)
    throw InvalidArgument("auto exposure: MJPEG frames must be decoded first");
  const int bpp = bytes_per_pixel(f.format);
  const std::size_t need = static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) *
                           static_cast<std::size_t>(bpp);
  if (f.data.size() != need)
    throw InvalidArgument("auto exposure: frame holds " + std::to_string(f.data.size()) +
                          " bytes, " + std::to_string(f.width) + "x" + std::to_string(f.height) +
                          " " + to_string(f.format) + " needs " + std::to_string(need));
  SampleView v;
  v.data = f.data.data();
  v.width = f.width;
  v.height = f.height;
  v.step_bytes = bpp;
  int bits = 8;
  switch (f.format) {
    case PixelFormat::Rgb8:
      v.channels = 3;
      break;
    case PixelFormat::Yuyv:
      v.step_bytes = 2;  // luma is the first byte of every pixel's pair
      break;
    default:
      if (bpp == 2) {
        v.sample_bytes = 2;
        bits = f.bits_per_sample;
        if (bits < 1 || bits > 16)
          throw InvalidArgument("auto exposure: bits_per_sample = " +
                                std::to_string(f.bits_per_sample));
      }
      break;
  }
  v.full = (1u << bits) - 1u;
  return v;
}

// x range [x0, x1] of row y inside the circle (or the whole row); false if the row misses it.
bool row_span(const ImageCircle& c, int width, int y, int& x0, int& x1) {
  if (c.radius_px <= 0) {
    x0 = 0;
    x1 = width - 1;
    return true;
  }
  const double dy = y - c.cy_px;
  const double r2 = c.radius_px * c.radius_px - dy * dy;
  if (r2 < 0) return false;
  const double h = std::sqrt(r2);
  x0 = std::max(0, static_cast<int>(std::ceil(c.cx_px - h)));
  x1 = std::min(width - 1, static_cast<int>(std::floor(c.cx_px + h)));
  return x0 <= x1;
}

struct Histogram {
  std::vector<std::uint64_t> bins;
  std::uint64_t count = 0;
  explicit Histogram(std::uint32_t full) : bins(full + 1, 0) {}
  std::uint32_t percentile(double p) const {
    const auto want = static_cast<std::uint64_t>(std::ceil(p * static_cast<double>(count)));
    std::uint64_t acc = 0;
    for (std::size_t v = 0; v < bins.size(); ++v) {
      acc += bins[v];
      if (acc >= std::max<std::uint64_t>(want, 1)) return static_cast<std::uint32_t>(v);
    }
    return static_cast<std::uint32_t>(bins.size() - 1);
  }
  std::uint64_t at_least(std::uint32_t v) const {
    std::uint64_t n = 0;
    for (std::size_t i = v; i < bins.size(); ++i) n += bins[i];
    return n;
  }
  std::uint64_t at_most(std::uint32_t v) const {
    std::uint64_t n = 0;
    for (std::size_t i = 0; i <= v && i < bins.size(); ++i) n += bins[i];
    return n;
  }
};

}  // namespace

void AutoExposureOptions::validate() const {
  check_range(percentile, 0, 1, "percentile", true);
  check_range(target_fraction, 0, 1, "target_fraction", true);
  check_range(saturated_fraction_of_full, 0, 1, "saturated_fraction_of_full", true);
  check_range(black_fraction_of_full, 0, 1, "black_fraction_of_full");
  if (black_fraction_of_full >= saturated_fraction_of_full)
    throw InvalidArgument("auto exposure: black_fraction_of_full " +
                          std::to_string(black_fraction_of_full) +
                          " must be below saturated_fraction_of_full " +
                          std::to_string(saturated_fraction_of_full));
  check_range(sun_relative_threshold, 0, 1, "sun_relative_threshold", true);
  check_range(sun_contrast, 1, 1e9, "sun_contrast");
  check_range(max_sun_fraction, 0, 1, "max_sun_fraction", true);
  check_range(sun_margin_px, 0, 1e6, "sun_margin_px");
  check_range(sun_margin_factor, 0, 100, "sun_margin_factor");
  if (stride < 1 || stride > 64)
    throw InvalidArgument("auto exposure: stride = " + std::to_string(stride) + " (1..64)");
  check_range(min_exposure_s, 0, 1e6, "min_exposure_s", true);
  check_range(max_exposure_s, min_exposure_s, 1e6, "max_exposure_s");
  check_range(damping, 0, 1, "damping", true);
  check_range(deadband, 0, 0.5, "deadband");
  check_range(max_step, 1, 1e6, "max_step", true);
}

ExposureMeasurement measure_exposure(const Frame& frame, const AutoExposureOptions& o,
                                     const ImageCircle& circle) {
  o.validate();
  const SampleView v = view_of(frame);
  if (!std::isfinite(circle.cx_px) || !std::isfinite(circle.cy_px) ||
      !std::isfinite(circle.radius_px))
    throw InvalidArgument("auto exposure: image circle is not finite");
  const auto sat_level = static_cast<std::uint32_t>(std::ceil(o.saturated_fraction_of_full * v.full));
  const auto black_level = static_cast<std::uint32_t>(std::floor(o.black_fraction_of_full * v.full));
  ExposureMeasurement m;

  // Pass 1: every sample in the circle; the brightest pixel seeds the sun search.
  Histogram all(v.full);
  std::uint32_t peak = 0;
  int peak_x = -1, peak_y = -1;
  std::size_t circle_pixels = 0;  // at full resolution, for the sun size limit
  for (int y = 0; y < v.height; ++y) {
    int x0 = 0, x1 = 0;
    if (!row_span(circle, v.width, y, x0, x1)) continue;
    circle_pixels += static_cast<std::size_t>(x1 - x0 + 1);
    if (y % o.stride != 0) continue;
    for (int x = x0; x <= x1; x += o.stride) {
      for (int c = 0; c < v.channels; ++c) {
        const std::uint32_t s = std::min(v.sample(x, y, c), v.full);
        ++all.bins[s];
        if (s > peak) {
          peak = s;
          peak_x = x;
          peak_y = y;
        }
      }
    }
  }
  all.count = 0;
  for (auto b : all.bins) all.count += b;
  if (all.count == 0)
    throw InvalidArgument("auto exposure: the image circle (" + std::to_string(circle.cx_px) +
                          ", " + std::to_string(circle.cy_px) + ", r " +
                          std::to_string(circle.radius_px) + ") covers no pixel of the " +
                          std::to_string(v.width) + "x" + std::to_string(v.height) + " frame");
  m.samples_in_circle = all.count;
  m.saturated_fraction_all =
      static_cast<double>(all.at_least(sat_level)) / static_cast<double>(all.count);

  // The sun: the connected blob around the peak, at full resolution.
  if (o.mask_sun && peak > 0 && peak_x >= 0) {
    const std::uint32_t median = all.percentile(0.5);
    const bool bright_enough =
        peak >= sat_level || static_cast<double>(peak) >= o.sun_contrast * std::max<double>(median, 1);
    if (bright_enough) {
      const auto thr = static_cast<std::uint32_t>(
          std::max(1.0, std::ceil(o.sun_relative_threshold * static_cast<double>(peak))));
      const auto limit = static_cast<std::size_t>(o.max_sun_fraction * static_cast<double>(circle_pixels));
      std::vector<std::uint8_t> seen(static_cast<std::size_t>(v.width) * static_cast<std::size_t>(v.height), 0);
      std::vector<std::pair<int, int>> todo{{peak_x, peak_y}};
      seen[static_cast<std::size_t>(peak_y) * static_cast<std::size_t>(v.width) + static_cast<std::size_t>(peak_x)] = 1;
      std::vector<std::pair<int, int>> blob;
      bool too_big = false;
      while (!todo.empty()) {
        auto [x, y] = todo.back();
        todo.pop_back();
        blob.emplace_back(x, y);
        if (blob.size() > limit) {
          too_big = true;
          break;
        }
        const int nx[4] = {x - 1, x + 1, x, x};
        const int ny[4] = {y, y, y - 1, y + 1};
        for (int k = 0; k < 4; ++k) {
          if (nx[k] < 0 || ny[k] < 0 || nx[k] >= v.width || ny[k] >= v.height) continue;
          const std::size_t i = static_cast<std::size_t>(ny[k]) * static_cast<std::size_t>(v.width) +
                                static_cast<std::size_t>(nx[k]);
          if (seen[i] != 0) continue;
          seen[i] = 1;
          if (v.max_sample(nx[k], ny[k]) >= thr) todo.emplace_back(nx[k], ny[k]);
        }
      }
      if (!too_big && !blob.empty()) {
        double sx = 0, sy = 0;
        for (auto [x, y] : blob) {
          sx += x;
          sy += y;
        }
        sx /= static_cast<double>(blob.size());
        sy /= static_cast<double>(blob.size());
        double r2 = 0;
        for (auto [x, y] : blob) r2 = std::max(r2, (x - sx) * (x - sx) + (y - sy) * (y - sy));
        m.sun_found = true;
        m.sun_x_px = sx;
        m.sun_y_px = sy;
        m.sun_radius_px = std::sqrt(r2) + 0.5;  // to the pixel's edge
        m.sun_mask_radius_px =
            m.sun_radius_px + std::max(o.sun_margin_px, o.sun_margin_factor * m.sun_radius_px);
        m.sun_clipped = peak >= sat_level;
      }
    }
  }

  // Pass 2: the sky without the sun.
  const Histogram* sky = &all;
  Histogram masked(v.full);
  if (m.sun_found) {
    const double rr = m.sun_mask_radius_px * m.sun_mask_radius_px;
    for (int y = 0; y < v.height; y += o.stride) {
      int x0 = 0, x1 = 0;
      if (!row_span(circle, v.width, y, x0, x1)) continue;
      // Align with pass 1's sampling grid.
      const int xs = x0 + (o.stride - x0 % o.stride) % o.stride;
      for (int x = xs; x <= x1; x += o.stride) {
        const double dx = x - m.sun_x_px, dy = y - m.sun_y_px;
        if (dx * dx + dy * dy <= rr) continue;
        for (int c = 0; c < v.channels; ++c) ++masked.bins[std::min(v.sample(x, y, c), v.full)];
      }
    }
    for (auto b : masked.bins) masked.count += b;
    if (masked.count > 0) sky = &masked;
  }
  m.samples = sky->count;
  m.percentile_value = static_cast<double>(sky->percentile(o.percentile)) / v.full;
  m.saturated_fraction = static_cast<double>(sky->at_least(sat_level)) / static_cast<double>(sky->count);
  m.black_fraction = static_cast<double>(sky->at_most(black_level)) / static_cast<double>(sky->count);
  return m;
}

AutoExposureController::AutoExposureController(AutoExposureOptions options)
    : options_(std::move(options)) {
  options_.validate();
}

double AutoExposureController::update(double frame_exposure_s, const ExposureMeasurement& m) {
  if (!std::isfinite(frame_exposure_s) || frame_exposure_s <= 0)
    throw InvalidArgument("auto exposure: frame exposure " + std::to_string(frame_exposure_s) + " s");
  ++updates_;
  const AutoExposureOptions& o = options_;
  const double e = std::clamp(frame_exposure_s, o.min_exposure_s, o.max_exposure_s);
  if (m.samples == 0) {
    converged_ = false;
    return e;
  }
  const double measured = m.percentile_value;
  double ratio = 0;
  if (measured >= o.saturated_fraction_of_full) {
    // Clipped: the true value is higher than what we see, so the linear ratio would step too
    // little; step down by the largest allowed factor instead.
    ratio = 1.0 / o.max_step;
  } else if (measured <= o.black_fraction_of_full || measured <= 0) {
    ratio = o.max_step;  // in the noise: the ratio means nothing either
  } else {
    ratio = o.target_fraction / measured;
    if (std::abs(measured / o.target_fraction - 1.0) <= o.deadband) {
      converged_ = true;
      return e;
    }
    ratio = std::pow(ratio, o.damping);
  }
  converged_ = false;
  ratio = std::clamp(ratio, 1.0 / o.max_step, o.max_step);
  return std::clamp(e * ratio, o.min_exposure_s, o.max_exposure_s);
}

}  // namespace skyshade::capture
