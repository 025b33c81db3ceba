#include "skyshade/base/write_file.hpp"
#include "skyshade/luminance/radiometry.hpp"

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <limits>
#include <sstream>

#include <Eigen/Cholesky>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "cpu_dispatch.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::luminance {
namespace {

// ---------------------------------------------------------------------------------------------
// Inverse-response table (knots over [0, range], see the header).

double table_at(const std::vector<double>& t, double range, double x) {
  const double last = static_cast<double>(t.size() - 1);
  const double s = x / range * last;
  // The end segments extrapolate: below 0 and above the range the slope of the nearest segment.
  const double i = std::clamp(std::floor(s), 0.0, last - 1);
  const std::size_t k = static_cast<std::size_t>(i);
  return t[k] + (t[k + 1] - t[k]) * (s - i);
}

double table_slope(const std::vector<double>& t, double range, double x) {
  const double last = static_cast<double>(t.size() - 1);
  const double i = std::clamp(std::floor(x / range * last), 0.0, last - 1);
  const std::size_t k = static_cast<std::size_t>(i);
  return (t[k + 1] - t[k]) * last / range;
}

[[noreturn]] void bad_field(const std::string& field, double value, const std::string& why) {
  throw InvalidArgument("radiometric model: " + field + " = " + format_value(value) + " " + why);
}

// ---------------------------------------------------------------------------------------------
// JSON helpers: every failure names the file and the field.

struct JsonReader {
  const std::string& path;
  [[noreturn]] void fail(const std::string& what) const { throw ParseError(path + ": " + what); }
  double number(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_number()) fail("field '" + field + "' must be a number, got " + j.dump());
    const double v = j.get<double>();
    if (!std::isfinite(v)) fail("field '" + field + "' is not finite");
    return v;
  }
  std::vector<double> numbers(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_array()) fail("field '" + field + "' must be an array of numbers");
    std::vector<double> out;
    out.reserve(j.size());
    for (std::size_t i = 0; i < j.size(); ++i) out.push_back(number(j[i], field + "[" + std::to_string(i) + "]"));
    return out;
  }
  void only_keys(const nlohmann::json& j, const std::string& where, std::initializer_list<const char*> keys) const {
    for (const auto& item : j.items()) {
      bool known = false;
      for (const char* k : keys) known = known || item.key() == k;
      if (!known) fail("unknown field '" + item.key() + "' in " + where);
    }
  }
};

// ---------------------------------------------------------------------------------------------
// Merge. Samples are processed in internal units: linear signal divided by the linear signal at
// the saturation cut (so unclipped values lie in (0, 1)), and exposure x gain divided by the
// longest one's (so 1/a <= the bracket's ratio). That keeps every intermediate far from float
// overflow, whatever units the table or the exposures use.

constexpr int kMaxFrames = 32;
constexpr double kMaxExposureRatio = 1e8;  // 26 stops; beyond it float estimates lose range
constexpr float kMinTaper = 1e-6f;         // keeps the consensus sample's weight positive

struct FrameCoef {
  const std::uint16_t* data;
  float inv_a, a;  // 1 / a', a' = (t g) / (t g)_max
  float c1;        // 1 / a'^2: (read + quantisation) variance -> variance of the estimate
  float c2;        // g / (e_per_dn L_thr a'): shot-noise variance per unit of estimate
  float var0;      // (read + identity quantisation) variance of the estimate: (r2 + q_lin) c1
  float clipval;   // the clipped lower bound: lsat_u / a'
};

struct MergeConsts {
  float black = 0;      // DN
  float thr_dn = 0;     // measured DN >= thr_dn is clipped
  float inv_lthr = 1;   // 1 / linear(thr_dn - black)
  float floor_u = 0;    // noise floor, internal units
  float inv_floor = 0;  // 1 / floor_u (bottom taper from floor to 2 floor)
  float inv_band = 0;   // 1 / taper_fraction (top taper over the last fraction below 1)
  float lsat_u = 1;     // linear(saturation - black), internal units: the clipped lower bound
  float r2 = 0;         // read variance, internal units
  float q_lin = 0;      // quantisation variance of the identity response, internal units
  float s2 = 36;        // outlier_sigma^2
  const float* lut_u = nullptr;  // per DN: linear signal, internal units (tables only)
  const float* lut_q = nullptr;  // per DN: quantisation variance, internal units
};

enum : std::uint8_t { kMerged = 0, kClipped = 1, kDark = 2 };

template <bool kLinear>
inline void sample_scalar(const MergeConsts& c, std::uint16_t dn, float& u, float& q) {
  if constexpr (kLinear) {
    u = (static_cast<float>(dn) - c.black) * c.inv_lthr;
    q = c.q_lin;
  } else {
    u = c.lut_u[dn];
    q = c.lut_q[dn];
  }
}

// One element (pixel, channel) in scalar code: the reference semantics. The vector kernel below
// does the same operations in the same order (frames longest first, so the first usable one is
// the consensus and every later one is weighed against it in the same pass) and falls back here
// for the median case.
template <bool kLinear>
void merge_scalar(const MergeConsts& c, const FrameCoef* fr, int K, std::size_t i, float& value,
                  std::uint8_t& state, std::size_t& outliers) {
  float u[kMaxFrames], q[kMaxFrames];
  bool us[kMaxFrames], clip[kMaxFrames];
  int nus = 0;
  float clipval = 0;
  bool have_clip = false;
  for (int k = K - 1; k >= 0; --k) {
    const std::uint16_t dn = fr[k].data[i];
    sample_scalar<kLinear>(c, dn, u[k], q[k]);
    const float dnf = static_cast<float>(dn);
    us[k] = dnf < c.thr_dn && u[k] > c.floor_u;
    clip[k] = dnf >= c.thr_dn;
    if (clip[k]) clipval = fr[k].clipval, have_clip = true;  // ends at the shortest
    nus += us[k];
  }
  if (nus == 0) {
    value = have_clip ? clipval : std::max(u[K - 1] * fr[K - 1].inv_a, 0.0f);
    state = have_clip ? kClipped : kDark;
    return;
  }
  state = kMerged;
  // Weighs every usable sample against the consensus sample r; counts outliers.
  auto weigh = [&](int r, float& sw, float& swe, bool& any_sigma) {
    const float E0 = u[r] * fr[r].inv_a;  // > 0: usable samples lie above the noise floor
    const float var_ref = (kLinear ? fr[r].var0 : (c.r2 + q[r]) * fr[r].c1) + E0 * fr[r].c2;
    sw = 0, swe = 0, any_sigma = false;
    std::size_t out = 0;
    for (int k = K - 1; k >= 0; --k) {
      if (clip[k] && k < r) ++out;  // clipped while a longer exposure is usable: a stuck pixel
      if (!us[k]) continue;
      const float E = u[k] * fr[k].inv_a;
      const float var = (kLinear ? fr[k].var0 : (c.r2 + q[k]) * fr[k].c1) + E0 * fr[k].c2;
      const float d = E - E0;
      if (!(d * d <= c.s2 * (var + var_ref))) {
        any_sigma = true, ++out;
        continue;
      }
      const float p = E0 * fr[k].a;
      const float h = std::max(std::min(std::min((1.0f - p) * c.inv_band, (p - c.floor_u) * c.inv_floor), 1.0f), kMinTaper);
      const float w = h / var;
      sw += w;
      swe += w * E;
    }
    return out;
  };
  int ref = K - 1;
  while (!us[ref]) --ref;  // the longest usable exposure
  float sw, swe;
  bool any_sigma;
  std::size_t out = weigh(ref, sw, swe, any_sigma);
  if (any_sigma && nus >= 3) {
    // Median of the usable estimates; of the two middle ones the longer exposure (less noise).
    std::array<std::pair<float, int>, kMaxFrames> e{};
    int n = 0;
    for (int k = 0; k < K; ++k)
      if (us[k]) e[static_cast<std::size_t>(n++)] = {u[k] * fr[k].inv_a, k};
    std::sort(e.begin(), e.begin() + n);
    const auto m = static_cast<std::size_t>(n / 2);
    const int r = (n % 2 == 1) ? e[m].second : std::max(e[m - 1].second, e[m].second);
    out = weigh(r, sw, swe, any_sigma);
  }
  outliers += out;
  value = swe / sw;
}

// GCC/Clang vector extensions, L lanes: SSE2 (the x86-64 baseline) or NEON at 4 lanes, AVX2 at
// 8 where the CPU has it (chosen at run time), without -march flags or intrinsics. AVX2 without
// FMA, so every path rounds alike.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"  // 32-byte vectors stay inside the AVX2 functions
template <int L>
struct Lanes;
template <>
struct Lanes<4> {
  typedef float F __attribute__((vector_size(16)));
  typedef std::int32_t I __attribute__((vector_size(16)));
  typedef std::uint16_t U __attribute__((vector_size(8)));
};
template <>
struct Lanes<8> {
  typedef float F __attribute__((vector_size(32)));
  typedef std::int32_t I __attribute__((vector_size(32)));
  typedef std::uint16_t U __attribute__((vector_size(16)));
};

template <typename I>
[[gnu::always_inline]] inline bool any_lane(const I& m) {
  std::uint64_t w[sizeof(I) / 8];
  std::memcpy(w, &m, sizeof w);
  std::uint64_t a = 0;
  for (const std::uint64_t v : w) a |= v;
  return a != 0;
}

template <int L, bool kLinear>
[[gnu::always_inline]] inline void merge_run(const MergeConsts& c, const FrameCoef* fr, int K, std::size_t begin,
                                             std::size_t n, float* value, std::uint8_t* state, std::size_t& outliers) {
  using F = typename Lanes<L>::F;
  using I = typename Lanes<L>::I;
  using U = typename Lanes<L>::U;
  const F zero = F{} + 0.0f, one = F{} + 1.0f, thr = F{} + c.thr_dn, floor_u = F{} + c.floor_u;
  std::size_t i = 0;
  for (; i + L <= n; i += L) {
    const std::size_t at = begin + i;
    F E0 = zero, var_ref = zero, sw = zero, swe = zero, clipval = zero, darkval = zero;
    I have_ref = I{}, nus = I{}, nout = I{}, sigma_out = I{}, have_clip = I{};
    for (int k = K - 1; k >= 0; --k) {
      U raw;
      std::memcpy(&raw, fr[k].data + at, sizeof raw);
      const F dn = __builtin_convertvector(raw, F);
      F u, q;
      if constexpr (kLinear) {
        u = (dn - c.black) * c.inv_lthr;
      } else {
        float tu[L], tq[L];
        for (int l = 0; l < L; ++l) tu[l] = c.lut_u[raw[l]], tq[l] = c.lut_q[raw[l]];
        std::memcpy(&u, tu, sizeof u);
        std::memcpy(&q, tq, sizeof q);
      }
      const I us = (dn < thr) & (u > floor_u);
      const I clip = dn >= thr;
      const F E = u * fr[k].inv_a;
      if (k == K - 1) darkval = E;
      clipval = clip ? F{} + fr[k].clipval : clipval;
      have_clip |= clip;
      nout -= clip & have_ref;  // true is -1
      nus -= us;
      if (!any_lane(us)) continue;
      const I first = us & ~have_ref;  // the longest usable exposure: the consensus
      have_ref |= us;
      E0 = first ? E : E0;  // > 0 where set: a usable sample is above the noise floor (>= 0)
      F var;
      if constexpr (kLinear) {
        var = fr[k].var0 + E0 * fr[k].c2;
      } else {
        var = (c.r2 + q) * fr[k].c1 + E0 * fr[k].c2;
      }
      var_ref = first ? var : var_ref;
      const F d = E - E0;
      const I inl = d * d <= c.s2 * (var + var_ref);
      const I so = us & ~inl;
      sigma_out |= so;
      nout -= so;
      const F p = E0 * fr[k].a;
      const F ht = (one - p) * c.inv_band, hb = (p - floor_u) * c.inv_floor;
      F h = ht < hb ? ht : hb;
      h = h < one ? h : one;
      h = h > kMinTaper ? h : F{} + kMinTaper;
      const F w = (us & inl) ? h / var : zero;
      sw += w;
      swe += w * E;
    }
    const I merged = nus != 0;
    const F val = merged ? swe / (merged ? sw : one) : (have_clip ? clipval : (darkval > zero ? darkval : zero));
    const I st = merged ? I{} + std::int32_t{kMerged} : (have_clip ? I{} + std::int32_t{kClipped} : I{} + std::int32_t{kDark});
    if (!any_lane(sigma_out & (nus >= 3))) {  // the common case: no median needed, whole block out
      std::memcpy(value + i, &val, sizeof val);
      for (int l = 0; l < L; ++l) state[i + l] = static_cast<std::uint8_t>(st[l]);
      if (any_lane(nout)) {
        for (int l = 0; l < L; ++l) outliers += static_cast<std::size_t>(nout[l]);
      }
      continue;
    }
    for (int l = 0; l < L; ++l) {
      if (sigma_out[l] && nus[l] >= 3) {
        merge_scalar<kLinear>(c, fr, K, at + static_cast<std::size_t>(l), value[i + l], state[i + l], outliers);
        continue;
      }
      value[i + l] = val[l];
      state[i + l] = static_cast<std::uint8_t>(st[l]);
      outliers += static_cast<std::size_t>(nout[l]);
    }
  }
  for (; i < n; ++i) merge_scalar<kLinear>(c, fr, K, begin + i, value[i], state[i], outliers);
}

using RunFn = void (*)(const MergeConsts&, const FrameCoef*, int, std::size_t, std::size_t, float*, std::uint8_t*,
                       std::size_t&);
template <bool kLinear>
void run_base(const MergeConsts& c, const FrameCoef* fr, int K, std::size_t begin, std::size_t n, float* value,
              std::uint8_t* state, std::size_t& outliers) {
  merge_run<4, kLinear>(c, fr, K, begin, n, value, state, outliers);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
template <bool kLinear>
__attribute__((target("avx2"))) void run_avx2(const MergeConsts& c, const FrameCoef* fr, int K, std::size_t begin,
                                               std::size_t n, float* value, std::uint8_t* state, std::size_t& outliers) {
  merge_run<8, kLinear>(c, fr, K, begin, n, value, state, outliers);
}
#endif
#pragma GCC diagnostic pop

RunFn choose_kernel(bool linear) {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (detail::avx2_enabled())
    return linear ? run_avx2<true> : run_avx2<false>;
#endif
  return linear ? run_base<true> : run_base<false>;
}

void check_bracket(const std::vector<const BracketFrame*>& frames) {
  if (frames.empty()) throw InvalidArgument("merge: empty bracket");
  if (frames.size() > static_cast<std::size_t>(kMaxFrames))
    throw InvalidArgument("merge: " + std::to_string(frames.size()) + " frames (at most " +
                          std::to_string(kMaxFrames) + ")");
  const Image16& first = frames[0]->image;
  for (const BracketFrame* f : frames) {
    const Image16& im = f->image;
    const std::string name = "'" + f->path + "'";
    if (im.channels != 1 && im.channels != 3)
      throw InvalidArgument("merge: frame " + name + " has " + std::to_string(im.channels) + " channels (1 or 3)");
    if (im.width <= 0 || im.height <= 0 || im.data.size() != im.pixel_count() * static_cast<std::size_t>(im.channels))
      throw InvalidArgument("merge: frame " + name + " is empty or its data does not match " +
                            std::to_string(im.width) + "x" + std::to_string(im.height));
    if (im.width != first.width || im.height != first.height || im.channels != first.channels)
      throw InvalidArgument("merge: frame " + name + " is " + std::to_string(im.width) + "x" +
                            std::to_string(im.height) + "x" + std::to_string(im.channels) + ", unlike '" +
                            frames[0]->path + "' (" + std::to_string(first.width) + "x" +
                            std::to_string(first.height) + "x" + std::to_string(first.channels) + ")");
    if (!std::isfinite(f->exposure_s) || !(f->exposure_s > 0))
      throw InvalidArgument("merge: frame " + name + " exposure_s = " + format_value(f->exposure_s) +
                            " (must be finite and > 0)");
    if (!std::isfinite(f->gain) || !(f->gain > 0))
      throw InvalidArgument("merge: frame " + name + " gain = " + format_value(f->gain) + " (must be finite and > 0)");
  }
}

// The merge's constants for one bracket: thresholds and the noise model in internal units
// (above), the response tables, each frame's coefficients. Filled in place: c.lut_u and c.lut_q
// point into lut_u and lut_q.
struct MergePlan {
  MergeConsts c;
  std::vector<float> lut_u, lut_q;
  std::vector<FrameCoef> fr;
  bool linear = true;
  double l_thr = 1;  // linear(thr_dn - black): the internal unit
  double a_max = 1;  // the longest exposure x gain
};

void plan_merge(std::vector<const BracketFrame*>& frames, const RadiometricModel& model, const MergeOptions& options,
                MergePlan& p) {
  model.validate();
  options.validate();
  check_bracket(frames);
  std::stable_sort(frames.begin(), frames.end(), [](const BracketFrame* a, const BracketFrame* b) {
    return a->exposure_s * a->gain < b->exposure_s * b->gain;
  });
  p.a_max = frames.back()->exposure_s * frames.back()->gain;
  const double a_min = frames.front()->exposure_s * frames.front()->gain;
  if (p.a_max / a_min > kMaxExposureRatio)
    throw InvalidArgument("merge: exposure x gain spans a ratio of " + format_value(p.a_max / a_min) +
                          " (at most " + format_value(kMaxExposureRatio) + ")");

  const double black = model.black_level_dn, sat = model.saturation_dn, range = sat - black;
  const double thr_dn = sat - options.saturation_margin * range;
  p.linear = model.inverse_response.empty();
  p.l_thr = model.linear_of(thr_dn - black);
  const double l_thr = p.l_thr;
  if (!(l_thr > 0))
    throw InvalidArgument("merge: the inverse response is not positive at the saturation cut (" + format_value(l_thr) + ")");
  const double slope0 = p.linear ? 1.0 : table_slope(model.inverse_response, range, 1.0);
  const double read_var = model.read_noise_dn * model.read_noise_dn;
  MergeConsts& c = p.c;
  c.black = static_cast<float>(black);
  c.thr_dn = static_cast<float>(thr_dn);
  c.inv_lthr = static_cast<float>(1.0 / l_thr);
  const double floor_lin = options.noise_floor_sigma * std::sqrt(read_var + slope0 * slope0 / 12.0);
  c.floor_u = static_cast<float>(floor_lin / l_thr);
  c.inv_floor = c.floor_u > 0 ? 1.0f / c.floor_u : 1e30f;
  c.inv_band = options.taper_fraction > 0 ? static_cast<float>(1.0 / options.taper_fraction) : 1e30f;
  c.lsat_u = static_cast<float>(model.linear_of(range) / l_thr);
  c.r2 = static_cast<float>(read_var / (l_thr * l_thr));
  c.q_lin = static_cast<float>(1.0 / 12.0 / (l_thr * l_thr));  // a uniform rounding error of 1 DN
  c.s2 = static_cast<float>(options.outlier_sigma * options.outlier_sigma);
  if (!p.linear) {
    // A per-DN table: DN is 16-bit, so the lookup replaces interpolation in the inner loop.
    // Up to saturation; above it only the clip test (on DN) looks at a sample, so the tail repeats.
    p.lut_u.resize(65536);
    p.lut_q.resize(65536);
    const std::size_t top = static_cast<std::size_t>(std::ceil(sat));
    for (std::size_t dn = 0; dn <= top; ++dn) {
      const double x = static_cast<double>(dn) - black;
      const double sl = table_slope(model.inverse_response, range, x);
      p.lut_u[dn] = static_cast<float>(model.linear_of(x) / l_thr);
      p.lut_q[dn] = static_cast<float>(std::max(sl * sl / 12.0, 1e-6) / (l_thr * l_thr));
    }
    std::fill(p.lut_u.begin() + static_cast<std::ptrdiff_t>(top) + 1, p.lut_u.end(), p.lut_u[top]);
    std::fill(p.lut_q.begin() + static_cast<std::ptrdiff_t>(top) + 1, p.lut_q.end(), p.lut_q[top]);
    c.lut_u = p.lut_u.data();
    c.lut_q = p.lut_q.data();
  }
  p.fr.resize(frames.size());
  for (std::size_t k = 0; k < frames.size(); ++k) {
    FrameCoef& f = p.fr[k];
    const double a = frames[k]->exposure_s * frames[k]->gain / p.a_max;
    f.data = frames[k]->image.data.data();
    f.inv_a = static_cast<float>(1.0 / a);
    f.a = static_cast<float>(a);
    f.c1 = static_cast<float>(1.0 / (a * a));
    f.c2 = static_cast<float>(frames[k]->gain / (model.gain_e_per_dn * l_thr * a));
    f.var0 = (c.r2 + c.q_lin) * f.c1;
    f.clipval = c.lsat_u * f.inv_a;
  }
}

// Internal units -> output radiance: linear = u l_thr, relative = linear / (a' a_max v nd),
// times scale; a coloured ND filter per camera channel before the colour matrix (mono frames
// ignore it). Float arithmetic unless the largest possible value could overflow it (absurd
// scales or matrices), then double with clamping: the output is never Inf or NaN.
struct MergeOutput {
  const RadiometricModel* model = nullptr;
  Eigen::Matrix3d M;  // camera_to_rgb x to_radiance
  float Mf[9] = {};
  double to_radiance = 1;
  float to_radiance_f = 1;
  bool vignetting = false;
  bool per_channel = false;  // colour frames and per-channel falloffs
  bool fast = true;
};

MergeOutput plan_output(const RadiometricModel& model, const MergePlan& p, int W, int H, int C) {
  MergeOutput o;
  o.model = &model;
  o.to_radiance = p.l_thr / p.a_max * model.scale / model.nd_transmittance;
  const bool neutral = model.nd_colour == Eigen::Vector3d::Ones();
  const Eigen::Matrix3d camera_to_rgb =
      neutral ? model.camera_to_rgb : Eigen::Matrix3d(model.camera_to_rgb * model.nd_colour.cwiseInverse().asDiagonal());
  o.M = camera_to_rgb * o.to_radiance;
  o.vignetting = !model.vignetting.empty();
  o.per_channel = o.vignetting && C == 3 && (model.vignetting.per_channel() || model.vignetting.shifted());
  const double black = model.black_level_dn;
  double max_u = p.linear ? (65535 - black) / p.l_thr : 0;
  for (const float v : p.lut_u) max_u = std::max(max_u, std::abs(static_cast<double>(v)));
  max_u = std::max({max_u, static_cast<double>(p.c.lsat_u), 2.0 * static_cast<double>(p.c.floor_u)});
  double min_v = 1;
  if (o.vignetting) {
    const Eigen::Vector2d& centre = model.vignetting.centre_px;
    const double far = std::hypot(std::max(centre.x(), W - 1 - centre.x()), std::max(centre.y(), H - 1 - centre.y()));
    for (int s = 0; s <= 1000; ++s)
      for (int c = o.per_channel ? 0 : -1; c < (o.per_channel ? 3 : 0); ++c) {
        const double x = centre.x() + far * s / 1000.0;
        min_v = std::min(min_v, c < 0 ? model.vignetting.at(x, centre.y()) : model.vignetting.at(x, centre.y(), c));
      }
  }
  const double row_sum = C == 3 ? (camera_to_rgb.cwiseAbs().rowwise().sum()).maxCoeff() : 1.0;
  const double bound = max_u * static_cast<double>(p.fr[0].inv_a) * o.to_radiance * row_sum / std::max(min_v, 1e-300);
  o.fast = std::isfinite(bound) && bound < 1e37 && min_v > 1e-30;
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) o.Mf[3 * r + k] = static_cast<float>(o.M(r, k));
  o.to_radiance_f = static_cast<float>(o.to_radiance);
  return o;
}

// One merged row (internal units and states per sample) to radiance, clipped and dark flags;
// adds the row's clipped and dark pixels to the totals.
void write_merged_row(const MergeOutput& o, const float* value, const std::uint8_t* state, int y, int W, int C,
                      float* out, std::uint8_t* clipped, std::uint8_t* dark, std::size_t& clipped_total,
                      std::size_t& dark_total) {
  static constexpr double kFloatMax = static_cast<double>(std::numeric_limits<float>::max());
  auto to_float = [](double v) { return static_cast<float>(std::clamp(v, -kFloatMax, kFloatMax)); };
  const float* Mf = o.Mf;
  std::size_t n_clipped = 0, n_dark = 0;
  for (int x = 0; x < W; ++x) {
    const double f = o.vignetting ? 1.0 / o.model->vignetting.at(x, y) : 1.0;
    // Per channel (in camera channels, before the colour matrix): each channel's own falloff.
    const Eigen::Vector3d fc = o.per_channel ? Eigen::Vector3d(1.0 / o.model->vignetting.at(x, y, 0),
                                                               1.0 / o.model->vignetting.at(x, y, 1),
                                                               1.0 / o.model->vignetting.at(x, y, 2))
                                             : Eigen::Vector3d::Constant(f);
    const std::size_t e = static_cast<std::size_t>(x) * static_cast<std::size_t>(C);
    float* px = out + 3 * x;
    if (C == 3) {
      if (o.fast) {
        const float v0 = value[e] * static_cast<float>(fc[0]), v1 = value[e + 1] * static_cast<float>(fc[1]),
                    v2 = value[e + 2] * static_cast<float>(fc[2]);
        px[0] = Mf[0] * v0 + Mf[1] * v1 + Mf[2] * v2;
        px[1] = Mf[3] * v0 + Mf[4] * v1 + Mf[5] * v2;
        px[2] = Mf[6] * v0 + Mf[7] * v1 + Mf[8] * v2;
      } else {
        const Eigen::Vector3d v(static_cast<double>(value[e]), static_cast<double>(value[e + 1]),
                                static_cast<double>(value[e + 2]));
        const Eigen::Vector3d rgb = o.per_channel ? Eigen::Vector3d(o.M * v.cwiseProduct(fc)) : Eigen::Vector3d(o.M * v * f);
        for (int ch = 0; ch < 3; ++ch) px[ch] = to_float(rgb[ch]);
      }
      const std::uint8_t s0 = state[e], s1 = state[e + 1], s2 = state[e + 2];
      clipped[x] = static_cast<std::uint8_t>((s0 == kClipped) | (s1 == kClipped) | (s2 == kClipped));
      dark[x] = static_cast<std::uint8_t>((s0 == kDark) | (s1 == kDark) | (s2 == kDark));
    } else {
      // Mono: a sensor without colour filters; camera_to_rgb does not apply.
      const float v = o.fast ? value[e] * static_cast<float>(f) * o.to_radiance_f
                             : to_float(static_cast<double>(value[e]) * f * o.to_radiance);
      px[0] = px[1] = px[2] = v;
      clipped[x] = state[e] == kClipped;
      dark[x] = state[e] == kDark;
    }
    n_clipped += clipped[x];
    n_dark += dark[x];
  }
  clipped_total += n_clipped;
  dark_total += n_dark;
}

// rows (optional): merge only rows [first, second) into those rows of a result already of the
// frames' size, counts into *counts instead of result's.
void merge_frames(std::vector<const BracketFrame*> frames, const RadiometricModel& model, const MergeOptions& options,
                  MergeResult& result, const std::pair<int, int>* rows = nullptr, MergeCounts* counts = nullptr) {
  MergePlan plan;
  plan_merge(frames, model, options, plan);
  const Image16& first = frames[0]->image;
  const int K = static_cast<int>(frames.size());
  const int W = first.width, H = first.height, C = first.channels;
  const std::size_t row_n = static_cast<std::size_t>(W) * static_cast<std::size_t>(C);
  // Reuse the caller's buffers when the size is unchanged (a stream of brackets): allocating and
  // faulting in 50 MB per 2048 x 2048 merge costs as much as the merge.
  const bool sized = result.radiance.width == W && result.radiance.height == H && result.radiance.channels == 3 &&
                     result.radiance.data.size() == first.pixel_count() * 3 &&
                     result.clipped.size() == first.pixel_count() && result.dark.size() == first.pixel_count();
  MergeCounts local;
  MergeCounts& n_out = counts ? *counts : local;
  int y_begin = 0, y_end = H;
  if (rows) {
    if (!sized) throw InvalidArgument("merge_bracket_rows: the result is not of the frames' size");
    if (rows->first < 0 || rows->second > H || rows->first > rows->second)
      throw InvalidArgument("merge_bracket_rows: rows [" + std::to_string(rows->first) + ", " +
                            std::to_string(rows->second) + ") outside 0.." + std::to_string(H));
    y_begin = rows->first, y_end = rows->second;
    n_out = MergeCounts{};
  } else {
    if (!sized) {
      result.radiance = ImageF(W, H, 3);
      result.clipped.resize(first.pixel_count());
      result.dark.resize(first.pixel_count());
    }
    result.clipped_pixels = result.dark_pixels = result.outliers_rejected = 0;
  }
  std::size_t& clipped_total = rows ? n_out.clipped_pixels : result.clipped_pixels;
  std::size_t& dark_total = rows ? n_out.dark_pixels : result.dark_pixels;
  std::size_t& outliers_total = rows ? n_out.outliers_rejected : result.outliers_rejected;
  const MergeOutput output = plan_output(model, plan, W, H, C);
  std::vector<float> value(row_n);
  std::vector<std::uint8_t> state(row_n);
  const RunFn run = choose_kernel(plan.linear);
  for (int y = y_begin; y < y_end; ++y) {
    run(plan.c, plan.fr.data(), K, static_cast<std::size_t>(y) * row_n, row_n, value.data(), state.data(), outliers_total);
    const std::size_t row0 = static_cast<std::size_t>(y) * static_cast<std::size_t>(W);
    write_merged_row(output, value.data(), state.data(), y, W, C, result.radiance.pixel(0, y), result.clipped.data() + row0,
                     result.dark.data() + row0, clipped_total, dark_total);
  }
}

// ---------------------------------------------------------------------------------------------
// Response recovery: sampling shared by the fit and the evaluation.

struct Observation {
  double z;      // DN - black
  double log_t;  // ln(exposure x gain)
  double w;      // hat weight, zero at z = 0 and z = range
};
using SampleElement = std::vector<Observation>;

double hat(double z, double range) {
  if (!(z > 0) || !(z < range)) return 0;
  return 1 - std::abs(2 * z / range - 1);
}

// The fit's grid: knots equally spaced in u = ln z from z_lo to the range. A power law (linear or
// gamma) is a straight line there, so the smoothness prior on d2g/du2 does not bend it, and the
// ambiguity that exposures in a fixed ratio r leave (g + any function of period ln r in u: Debevec
// & Malik's system cannot see it) is what that prior removes. Below z_lo the table is linear
// in z down to 0, as the output table is.
struct LogGrid {
  double u0 = 0, du = 1, z_lo = 1;
  int n = 2;
  LogGrid(double range, int knots) : z_lo(std::max(1.0, range / 4096)), n(knots) {
    u0 = std::log(z_lo);
    du = (std::log(range) - u0) / (n - 1);
  }
  // Knot a and weight f of knot a + 1 for z > 0, plus the offset of g below z_lo.
  void locate(double z, int& a, double& f, double& offset) const {
    if (z < z_lo) {
      a = 0, f = 0, offset = std::log(z / z_lo);
      return;
    }
    const double pos = (std::log(z) - u0) / du;
    a = std::clamp(static_cast<int>(std::floor(pos)), 0, n - 2);
    f = pos - a, offset = 0;
  }
  std::size_t bin(double z) const {
    int a;
    double f, off;
    locate(z, a, f, off);
    return static_cast<std::size_t>(f < 0.5 ? a : a + 1);
  }
};

std::vector<SampleElement> sample_elements(const std::vector<BracketFrame>& frames, const RecoverOptions& o,
                                           const LogGrid& grid, RecoverReport& report) {
  std::vector<const BracketFrame*> ptrs;
  for (const auto& f : frames) ptrs.push_back(&f);
  check_bracket(ptrs);
  if (frames.size() < 2) throw InvalidArgument("response recovery: needs at least 2 exposures, got " + std::to_string(frames.size()));
  std::stable_sort(ptrs.begin(), ptrs.end(), [](const BracketFrame* a, const BracketFrame* b) {
    return a->exposure_s * a->gain < b->exposure_s * b->gain;
  });
  const Image16& im = ptrs[0]->image;
  const double range = o.saturation_dn - o.black_level_dn;
  const std::size_t C = static_cast<std::size_t>(im.channels);
  // Candidates from the R2 low-discrepancy sequence (Roberts 2018): well spread over the image
  // whatever its layout, deterministic, and never aliased with a row stride.
  const double phi2 = 1.32471795724474602596;
  const double alpha_x = 1 / phi2, alpha_y = 1 / (phi2 * phi2);
  const std::size_t candidates = std::min<std::size_t>(im.pixel_count() * C, static_cast<std::size_t>(o.max_pixels) * 20);
  // Stratified by fit knot, so that every decade of DN is covered, not only the common ones.
  std::vector<int> per_knot(static_cast<std::size_t>(grid.n), 0);
  const int target = std::max(4, 3 * o.max_pixels / grid.n);
  const double slack = std::max(4.0, 0.002 * range);
  std::vector<SampleElement> out;
  for (std::size_t m = 0; m < candidates && out.size() < static_cast<std::size_t>(o.max_pixels); ++m) {
    const double fm = static_cast<double>(m);
    const int x = std::min(im.width - 1, static_cast<int>((0.5 + fm * alpha_x - std::floor(0.5 + fm * alpha_x)) * im.width));
    const int y = std::min(im.height - 1, static_cast<int>((0.5 + fm * alpha_y - std::floor(0.5 + fm * alpha_y)) * im.height));
    const std::size_t e = (static_cast<std::size_t>(y) * static_cast<std::size_t>(im.width) + static_cast<std::size_t>(x)) * C + m % C;
    SampleElement s;
    bool consistent = true;
    double prev = -1e300;
    int weighted = 0;
    bool needed = false;
    for (const BracketFrame* f : ptrs) {
      const double dn = f->image.data[e];
      // A static scene's DN never falls as the exposure rises (beyond noise, here 5 % plus 4 DN
      // at 8 bits, 131 DN at 16): motion otherwise.
      if (dn < prev - (0.05 * prev + slack)) consistent = false;
      prev = std::max(prev, dn);
      const double z = dn - o.black_level_dn;
      const double w = hat(z, range);
      s.push_back({z, std::log(f->exposure_s * f->gain), w});
      if (w > 0) {
        ++weighted;
        needed = needed || per_knot[grid.bin(z)] < target;
      }
    }
    if (!consistent) {
      ++report.pixels_inconsistent;
      continue;
    }
    if (weighted < 2 || !needed) continue;  // one weighted sample says nothing about the curve
    for (const auto& ob : s)
      if (ob.w > 0) ++per_knot[grid.bin(ob.z)];
    out.push_back(std::move(s));
  }
  if (out.size() < 2)
    throw InvalidArgument("response recovery: only " + std::to_string(out.size()) +
                          " sample elements seen unclipped in two exposures (need a scene with a range of radiances)");
  return out;
}

// Fills the residual statistics of a fitted or given log table.
template <typename LogAt>
void residuals(const std::vector<SampleElement>& elements, LogAt log_at, RecoverReport& r) {
  double sw = 0, swr = 0;
  r.samples_used = 0;
  r.dn_min_with_data = std::numeric_limits<double>::infinity();
  r.dn_max_with_data = -std::numeric_limits<double>::infinity();
  r.max_abs_log_residual = 0;
  for (const auto& s : elements) {
    double d = 0, n = 0;
    for (const auto& ob : s)
      if (ob.w > 0) d += ob.w * ob.w * (log_at(ob.z) - ob.log_t), n += ob.w * ob.w;
    if (!(n > 0)) continue;
    const double log_e = d / n;
    for (const auto& ob : s) {
      if (!(ob.w > 0)) continue;
      const double res = log_at(ob.z) - ob.log_t - log_e;
      sw += ob.w * ob.w;
      swr += ob.w * ob.w * res * res;
      ++r.samples_used;
      if (ob.w >= 0.1) r.max_abs_log_residual = std::max(r.max_abs_log_residual, std::abs(res));
      r.dn_min_with_data = std::min(r.dn_min_with_data, ob.z);
      r.dn_max_with_data = std::max(r.dn_max_with_data, ob.z);
    }
  }
  r.rms_log_residual = sw > 0 ? std::sqrt(swr / sw) : 0;
  if (r.samples_used == 0) r.dn_min_with_data = r.dn_max_with_data = 0;
}

// Debevec & Malik's least squares on the log grid. Normal equations of the rows
// w [g(z) - u_i - ln t] = 0 (g = ln linear, linear in u = ln z between the two knots around z;
// u_i = ln E of element i), with u eliminated: per element the u-block is the scalar D_i, so
// S = A_gg - sum c_i c_i^T / D_i and b = b_g - sum c_i b_i / D_i, one dense knots x knots system.
Eigen::VectorXd solve_log_response(const std::vector<SampleElement>& elements, const LogGrid& grid, double lambda,
                                   double ratio) {
  const int N = grid.n;
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(N, N);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(N);
  double total_w = 0;
  std::vector<std::pair<int, double>> ci;
  for (const auto& s : elements) {
    ci.clear();
    double D = 0, bu = 0;
    for (const auto& ob : s) {
      if (!(ob.w > 0)) continue;
      int a;
      double f, offset;
      grid.locate(ob.z, a, f, offset);
      const double W = ob.w * ob.w, rhs = ob.log_t - offset;
      const int idx[2] = {a, a + 1};
      const double coef[2] = {1 - f, f};
      for (int p = 0; p < 2; ++p) {
        for (int q = 0; q < 2; ++q) S(idx[p], idx[q]) += W * coef[p] * coef[q];
        b(idx[p]) += W * coef[p] * rhs;
        ci.push_back({idx[p], -W * coef[p]});
      }
      D += W;
      bu -= W * rhs;
      total_w += W;
    }
    for (const auto& [p, vp] : ci) {
      for (const auto& [q, vq] : ci) S(p, q) -= vp * vq / D;
      b(p) -= vp * bu / D;
    }
  }
  // Smoothness: lambda * sqrt(data weight per knot) * d2g/du2 (in knot steps) at every interior
  // knot, unweighted, so knots without data follow a power law. The data leave g free by any
  // function of period P = ln(exposure ratio) in u; the penalty on such a wiggle falls as P^-2,
  // so lambda is scaled by (P / ln 4)^2: the same suppression for brackets 2x, 4x or 10x apart
  // (lambda was tuned at 4x).
  const double period = std::log(std::max(ratio, 1.05)) / std::log(4.0);
  const double rho = lambda * period * period * std::sqrt(total_w / N);
  for (int k = 1; k + 1 < N; ++k) {
    const int idx[3] = {k - 1, k, k + 1};
    const double coef[3] = {1, -2, 1};
    for (int p = 0; p < 3; ++p)
      for (int q = 0; q < 3; ++q) S(idx[p], idx[q]) += rho * rho * coef[p] * coef[q];
  }
  // Gauge: g = 0 at the middle knot (the scale is fixed afterwards).
  S(N / 2, N / 2) += total_w;
  const Eigen::VectorXd g = S.ldlt().solve(b);
  if (!g.allFinite()) throw InvalidArgument("response recovery: the least-squares system is singular (too few samples)");
  return g;
}

int output_knots(const RecoverOptions& o) {
  const double range = o.saturation_dn - o.black_level_dn;
  if (o.knots > 0) return o.knots;
  return range <= 4096 ? static_cast<int>(std::lround(range)) + 1 : 4096;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

namespace {
double falloff(const Vignetting& vg, const std::vector<double>& coefficients, double x, double y) {
  const double r2 = ((x - vg.centre_px.x()) * (x - vg.centre_px.x()) + (y - vg.centre_px.y()) * (y - vg.centre_px.y())) /
                    (vg.radius_px * vg.radius_px);
  double v = 1, p = 1;
  for (const double a : coefficients) p *= r2, v += a * p;
  return v;
}
}  // namespace

double Vignetting::at(double x, double y) const { return falloff(*this, coefficients, x, y); }

double Vignetting::at(double x, double y, int channel) const {
  const std::size_t c = static_cast<std::size_t>(channel);
  return falloff(*this, per_channel() ? channel_coefficients[c] : coefficients, x + channel_shift_px[c].x(),
                 y + channel_shift_px[c].y());
}

double RadiometricModel::linear_of(double x_dn) const {
  if (inverse_response.empty()) return x_dn;
  return table_at(inverse_response, saturation_dn - black_level_dn, x_dn);
}

double RadiometricModel::dn_of_linear(double linear) const {
  if (inverse_response.empty()) return linear;
  const std::vector<double>& t = inverse_response;
  const double range = saturation_dn - black_level_dn, step = range / static_cast<double>(t.size() - 1);
  // The segment whose values bracket `linear` (end segments extrapolate), then invert it.
  const auto it = std::upper_bound(t.begin() + 1, t.end() - 1, linear);
  const std::size_t k = static_cast<std::size_t>(it - t.begin()) - 1;
  return (static_cast<double>(k) + (linear - t[k]) / (t[k + 1] - t[k])) * step;
}

void RadiometricModel::validate() const {
  auto finite = [](const std::string& f, double v) {
    if (!std::isfinite(v)) bad_field(f, v, "is not finite");
  };
  finite("black_level_dn", black_level_dn);
  finite("saturation_dn", saturation_dn);
  if (black_level_dn < 0) bad_field("black_level_dn", black_level_dn, "is negative");
  if (!(saturation_dn > black_level_dn))
    bad_field("saturation_dn", saturation_dn, "must exceed black_level_dn = " + format_value(black_level_dn));
  if (saturation_dn > 65535) bad_field("saturation_dn", saturation_dn, "exceeds 16-bit DN (65535)");
  if (!inverse_response.empty()) {
    if (inverse_response.size() < 2)
      bad_field("inverse_response size", static_cast<double>(inverse_response.size()), "(need at least 2 knots or none)");
    for (std::size_t i = 0; i < inverse_response.size(); ++i) {
      const std::string f = "inverse_response[" + std::to_string(i) + "]";
      finite(f, inverse_response[i]);
      if (i > 0 && !(inverse_response[i] > inverse_response[i - 1]))
        bad_field(f, inverse_response[i], "is not above inverse_response[" + std::to_string(i - 1) + "] = " +
                                              format_value(inverse_response[i - 1]) + " (must strictly increase)");
    }
  }
  finite("vignetting.centre_px.x", vignetting.centre_px.x());
  finite("vignetting.centre_px.y", vignetting.centre_px.y());
  finite("vignetting.radius_px", vignetting.radius_px);
  if (!(vignetting.radius_px > 0)) bad_field("vignetting.radius_px", vignetting.radius_px, "must be > 0");
  for (std::size_t i = 0; i < vignetting.coefficients.size(); ++i)
    finite("vignetting.coefficients[" + std::to_string(i) + "]", vignetting.coefficients[i]);
  if (vignetting.per_channel())
    for (int c = 0; c < 3; ++c) {
      const auto& k = vignetting.channel_coefficients[static_cast<std::size_t>(c)];
      const std::string f = "vignetting.channel_coefficients[" + std::to_string(c) + "]";
      if (k.empty()) bad_field(f + " size", 0, "(give all three channels' falloffs or none)");
      for (std::size_t i = 0; i < k.size(); ++i) finite(f + "[" + std::to_string(i) + "]", k[i]);
    }
  // v(r) must stay positive over the image circle and beyond (r <= 1.5), every channel's:
  // sampled every 0.001 in r, enough for the low-order even polynomials used.
  for (int c = -1; c < (vignetting.per_channel() ? 3 : 0); ++c)
    for (int s = 0; s <= 1500; ++s) {
      const double r = s / 1000.0, x = vignetting.centre_px.x() + r * vignetting.radius_px, y = vignetting.centre_px.y();
      const double v = c < 0 ? vignetting.at(x, y) : vignetting.at(x, y, c);
      if (!(v > 0) || !std::isfinite(v))
        bad_field(c < 0 ? std::string("vignetting.coefficients") : "vignetting.channel_coefficients[" + std::to_string(c) + "]",
                  v, "give v(r = " + format_value(r) + ") = " + format_value(v) + " (must be > 0 for r in [0, 1.5])");
    }
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) finite("camera_to_rgb[" + std::to_string(r) + "][" + std::to_string(k) + "]", camera_to_rgb(r, k));
  finite("scale", scale);
  if (!(scale > 0)) bad_field("scale", scale, "must be > 0");
  finite("nd_transmittance", nd_transmittance);
  if (!(nd_transmittance > 0) || nd_transmittance > 1) bad_field("nd_transmittance", nd_transmittance, "must be in (0, 1]");
  for (int c = 0; c < 3; ++c) {
    const std::string f = "nd_colour[" + std::to_string(c) + "]";
    finite(f, nd_colour[c]);
    if (!(nd_colour[c] >= 1e-3 && nd_colour[c] <= 1e3)) bad_field(f, nd_colour[c], "must be in [1e-3, 1e3]");
  }
  if (cfa != "none" && cfa != "RGGB" && cfa != "GRBG" && cfa != "GBRG" && cfa != "BGGR")
    throw InvalidArgument("radiometric model: cfa '" + cfa + "' is not one of none, RGGB, GRBG, GBRG, BGGR");
  finite("read_noise_dn", read_noise_dn);
  if (read_noise_dn < 0) bad_field("read_noise_dn", read_noise_dn, "is negative");
  finite("gain_e_per_dn", gain_e_per_dn);
  if (!(gain_e_per_dn > 0)) bad_field("gain_e_per_dn", gain_e_per_dn, "must be > 0");
}

namespace {

// What a radiometric model read from a file may hold. validate() takes any finite model (the
// merge keeps every intermediate finite, tests drive it to 1e30); a *file* with values far outside
// what any camera has is a typo or a hostile input, and would give radiances that overflow float
// (scale 1e308: S_rgb null, NaN illuminance) or vanish. Ranges are wide: decades beyond real
// cameras (scale ~1e-3..1e1 cd/m^2 per DN/s, colour matrices |m| < 10, ND filters down to OD 5).
constexpr double kMaxScale = 1e15, kMinScale = 1e-15;
constexpr double kMinNdTransmittance = 1e-12;        // optical density 12
constexpr double kMaxColourMatrix = 1e3;
constexpr double kMaxTableValue = 1e15;              // inverse_response, linear units
constexpr double kMaxPixels = 1e6;                   // vignetting centre and radius
constexpr double kMinVignetting = 1e-6, kMaxVignetting = 1e6;
constexpr double kMinGainEPerDn = 1e-6, kMaxGainEPerDn = 1e6;

void require_plausible(const RadiometricModel& m) {
  auto bound = [](double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%g", v);
    return std::string(buf);
  };
  auto within = [&](const std::string& field, double v, double lo, double hi, const std::string& what) {
    if (!(v >= lo && v <= hi)) bad_field(field, v, "is outside " + what + " [" + bound(lo) + ", " + bound(hi) + "]");
  };
  within("scale", m.scale, kMinScale, kMaxScale, "the plausible range");
  within("nd_transmittance", m.nd_transmittance, kMinNdTransmittance, 1, "the plausible range");
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k)
      within("camera_to_rgb[" + std::to_string(r) + "][" + std::to_string(k) + "]", m.camera_to_rgb(r, k),
             -kMaxColourMatrix, kMaxColourMatrix, "the plausible range");
  if (m.camera_to_rgb.isZero()) bad_field("camera_to_rgb", 0, "is all zeros (every radiance would be 0)");
  for (std::size_t i = 0; i < m.inverse_response.size(); ++i)
    within("inverse_response[" + std::to_string(i) + "]", m.inverse_response[i], -kMaxTableValue, kMaxTableValue,
           "the plausible range");
  within("vignetting.centre_px.x", m.vignetting.centre_px.x(), -kMaxPixels, kMaxPixels, "the plausible range");
  within("vignetting.centre_px.y", m.vignetting.centre_px.y(), -kMaxPixels, kMaxPixels, "the plausible range");
  within("vignetting.radius_px", m.vignetting.radius_px, 1e-3, kMaxPixels, "the plausible range");
  for (int c = -1; c < (m.vignetting.per_channel() ? 3 : 0); ++c)
    for (int s = 0; s <= 1500; s += 10) {
      const double r = s / 1000.0, x = m.vignetting.centre_px.x() + r * m.vignetting.radius_px, y = m.vignetting.centre_px.y();
      const double v = c < 0 ? m.vignetting.at(x, y) : m.vignetting.at(x, y, c);
      if (!(v >= kMinVignetting && v <= kMaxVignetting))
        bad_field(c < 0 ? std::string("vignetting.coefficients") : "vignetting.channel_coefficients[" + std::to_string(c) + "]",
                  v, "give v(r = " + format_value(r) + ") = " + format_value(v) + " (must stay in [" +
                         bound(kMinVignetting) + ", " + bound(kMaxVignetting) + "] for r in [0, 1.5])");
    }
  within("read_noise_dn", m.read_noise_dn, 0, 65535, "the plausible range");
  within("gain_e_per_dn", m.gain_e_per_dn, kMinGainEPerDn, kMaxGainEPerDn, "the plausible range");
}

}  // namespace

RadiometricModel RadiometricModel::load(const std::string& path) {
  const std::string text = read_regular_file(path, 64u << 20, "radiometry");  // a response table is kilobytes
  const JsonReader r{path};
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    r.fail(std::string("not valid JSON (") + e.what() + ")");
  }
  if (!j.is_object()) r.fail("not a JSON object");
  r.only_keys(j, "the radiometric model",
              {"format_version", "black_level_dn", "saturation_dn", "inverse_response", "vignetting", "camera_to_rgb",
               "scale", "nd_transmittance", "nd_colour", "read_noise_dn", "gain_e_per_dn", "cfa"});
  if (!j.contains("format_version")) r.fail("missing field 'format_version'");
  const auto& version = j["format_version"];
  if (!version.is_number_integer() || version.get<long long>() != kFormatVersion)
    r.fail("unknown format_version " + version.dump() + " (this build reads " + std::to_string(kFormatVersion) + ")");
  RadiometricModel m;
  for (const char* required : {"black_level_dn", "saturation_dn"})
    if (!j.contains(required)) r.fail(std::string("missing field '") + required + "'");
  m.black_level_dn = r.number(j["black_level_dn"], "black_level_dn");
  m.saturation_dn = r.number(j["saturation_dn"], "saturation_dn");
  if (j.contains("inverse_response")) m.inverse_response = r.numbers(j["inverse_response"], "inverse_response");
  if (j.contains("vignetting")) {
    const auto& v = j["vignetting"];
    if (!v.is_object()) r.fail("field 'vignetting' must be an object");
    r.only_keys(v, "vignetting", {"centre_px", "radius_px", "coefficients", "channel_coefficients"});
    if (v.contains("centre_px")) {
      const auto c = r.numbers(v["centre_px"], "vignetting.centre_px");
      if (c.size() != 2) r.fail("field 'vignetting.centre_px' must be [x, y]");
      m.vignetting.centre_px = {c[0], c[1]};
    }
    if (v.contains("radius_px")) m.vignetting.radius_px = r.number(v["radius_px"], "vignetting.radius_px");
    if (v.contains("coefficients")) m.vignetting.coefficients = r.numbers(v["coefficients"], "vignetting.coefficients");
    if (v.contains("channel_coefficients")) {
      const auto& cc = v["channel_coefficients"];
      if (!cc.is_array() || cc.size() != 3)
        r.fail("field 'vignetting.channel_coefficients' must be 3 lists of numbers (R, G, B)");
      for (std::size_t c = 0; c < 3; ++c)
        m.vignetting.channel_coefficients[c] = r.numbers(cc[c], "vignetting.channel_coefficients[" + std::to_string(c) + "]");
    }
  }
  if (j.contains("camera_to_rgb")) {
    const auto& M = j["camera_to_rgb"];
    if (!M.is_array() || M.size() != 3) r.fail("field 'camera_to_rgb' must be 3 rows of 3 numbers");
    for (std::size_t row = 0; row < 3; ++row) {
      const auto v = r.numbers(M[row], "camera_to_rgb[" + std::to_string(row) + "]");
      if (v.size() != 3) r.fail("field 'camera_to_rgb' must be 3 rows of 3 numbers");
      for (std::size_t k = 0; k < 3; ++k) m.camera_to_rgb(static_cast<Eigen::Index>(row), static_cast<Eigen::Index>(k)) = v[k];
    }
  }
  if (j.contains("scale")) m.scale = r.number(j["scale"], "scale");
  if (j.contains("nd_transmittance")) m.nd_transmittance = r.number(j["nd_transmittance"], "nd_transmittance");
  if (j.contains("nd_colour")) {
    const auto c = r.numbers(j["nd_colour"], "nd_colour");
    if (c.size() != 3) r.fail("field 'nd_colour' must be [r, g, b]");
    m.nd_colour = {c[0], c[1], c[2]};
  }
  if (j.contains("read_noise_dn")) m.read_noise_dn = r.number(j["read_noise_dn"], "read_noise_dn");
  if (j.contains("gain_e_per_dn")) m.gain_e_per_dn = r.number(j["gain_e_per_dn"], "gain_e_per_dn");
  if (j.contains("cfa")) {
    if (!j["cfa"].is_string()) r.fail("field 'cfa' must be a string (none, RGGB, GRBG, GBRG, BGGR)");
    m.cfa = j["cfa"].get<std::string>();
  }
  try {
    m.validate();
    require_plausible(m);
  } catch (const InvalidArgument& e) {
    r.fail(e.what());  // well-formed JSON, invalid or absurd content: a malformed file
  }
  return m;
}

void RadiometricModel::save(const std::string& path) const {
  validate();
  nlohmann::ordered_json j;
  j["format_version"] = kFormatVersion;
  j["black_level_dn"] = black_level_dn;
  j["saturation_dn"] = saturation_dn;
  if (!inverse_response.empty()) j["inverse_response"] = inverse_response;
  j["vignetting"] = {{"centre_px", {vignetting.centre_px.x(), vignetting.centre_px.y()}},
                     {"radius_px", vignetting.radius_px},
                     {"coefficients", vignetting.coefficients}};
  if (vignetting.per_channel())
    j["vignetting"]["channel_coefficients"] = {vignetting.channel_coefficients[0], vignetting.channel_coefficients[1],
                                               vignetting.channel_coefficients[2]};
  nlohmann::ordered_json M = nlohmann::ordered_json::array();
  for (int r = 0; r < 3; ++r) M.push_back({camera_to_rgb(r, 0), camera_to_rgb(r, 1), camera_to_rgb(r, 2)});
  j["camera_to_rgb"] = M;
  j["scale"] = scale;
  j["nd_transmittance"] = nd_transmittance;
  if (nd_colour != Eigen::Vector3d::Ones()) j["nd_colour"] = {nd_colour[0], nd_colour[1], nd_colour[2]};
  j["cfa"] = cfa;
  j["read_noise_dn"] = read_noise_dn;
  j["gain_e_per_dn"] = gain_e_per_dn;
  // nlohmann prints the shortest text that reads back to the same double: the round trip is exact.
  write_file_replacing(path, j.dump(2) + "\n", "radiometry");
}

void MergeOptions::validate() const {
  auto bad = [](const std::string& f, double v, const std::string& why) {
    throw InvalidArgument("merge options: " + f + " = " + format_value(v) + " " + why);
  };
  if (!std::isfinite(saturation_margin) || saturation_margin < 0 || saturation_margin >= 1)
    bad("saturation_margin", saturation_margin, "must be in [0, 1)");
  if (!std::isfinite(outlier_sigma) || !(outlier_sigma > 0)) bad("outlier_sigma", outlier_sigma, "must be > 0");
  if (!std::isfinite(noise_floor_sigma) || noise_floor_sigma < 0) bad("noise_floor_sigma", noise_floor_sigma, "must be >= 0");
  if (!std::isfinite(taper_fraction) || taper_fraction < 0 || taper_fraction >= 1)
    bad("taper_fraction", taper_fraction, "must be in [0, 1)");
}

MergeResult merge_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& model,
                          const MergeOptions& options) {
  std::vector<const BracketFrame*> ptrs;
  ptrs.reserve(frames.size());
  for (const auto& f : frames) ptrs.push_back(&f);
  MergeResult result;
  merge_frames(std::move(ptrs), model, options, result);
  return result;
}

void merge_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& model, const MergeOptions& options,
                   MergeResult& result) {
  std::vector<const BracketFrame*> ptrs;
  ptrs.reserve(frames.size());
  for (const auto& f : frames) ptrs.push_back(&f);
  merge_frames(std::move(ptrs), model, options, result);
}

MergeCounts merge_bracket_rows(const std::vector<BracketFrame>& frames, const RadiometricModel& model,
                               const MergeOptions& options, int y0, int y1, MergeResult& result) {
  std::vector<const BracketFrame*> ptrs;
  ptrs.reserve(frames.size());
  for (const auto& f : frames) ptrs.push_back(&f);
  MergeCounts counts;
  const std::pair<int, int> rows{y0, y1};
  merge_frames(std::move(ptrs), model, options, result, &rows, &counts);
  return counts;
}

MergeResult radiance_of_frame(const BracketFrame& frame, const RadiometricModel& model, const MergeOptions& options) {
  MergeResult result;
  merge_frames({&frame}, model, options, result);
  return result;
}

void write_radiance_exr(const std::string& path, const ImageF& radiance) {
  if (radiance.channels != 3) throw InvalidArgument("write_radiance_exr: " + std::to_string(radiance.channels) + " channels (3 expected)");
  const std::string ext = std::filesystem::path(path).extension().string();
  if (ext != ".exr" && ext != ".EXR") throw InvalidArgument("write_radiance_exr: '" + path + "' does not end in .exr");
  cv::Mat bgr(radiance.height, radiance.width, CV_32FC3);
  for (int y = 0; y < radiance.height; ++y) {
    const float* src = radiance.pixel(0, y);
    float* dst = bgr.ptr<float>(y);
    for (int x = 0; x < radiance.width; ++x) {
      dst[3 * x] = src[3 * x + 2];
      dst[3 * x + 1] = src[3 * x + 1];
      dst[3 * x + 2] = src[3 * x];
    }
  }
  bool ok = false;
  try {
    // Debian's OpenCV 4.6 writes EXR without OPENCV_IO_ENABLE_OPENEXR (checked); builds that gate
    // it throw here, and the message says which variable to set.
    ok = cv::imwrite(path, bgr, {cv::IMWRITE_EXR_TYPE, cv::IMWRITE_EXR_TYPE_FLOAT});
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what() +
                  " (if OpenEXR is disabled, set OPENCV_IO_ENABLE_OPENEXR=1)");
  }
  if (!ok) throw IoError("cannot write '" + path + "'");
}

void RecoverOptions::validate() const {
  auto bad = [](const std::string& f, double v, const std::string& why) {
    throw InvalidArgument("response recovery: " + f + " = " + format_value(v) + " " + why);
  };
  if (!std::isfinite(black_level_dn) || black_level_dn < 0) bad("black_level_dn", black_level_dn, "must be finite and >= 0");
  if (!std::isfinite(saturation_dn) || !(saturation_dn > black_level_dn + 2) || saturation_dn > 65535)
    bad("saturation_dn", saturation_dn, "must exceed black_level_dn + 2 and be <= 65535");
  if (knots != 0 && (knots < 3 || knots > 65536)) bad("knots", knots, "must be 0 (automatic) or in [3, 65536]");
  if (fit_knots < 8 || fit_knots > 2048) bad("fit_knots", fit_knots, "must be in [8, 2048]");
  if (!std::isfinite(lambda) || lambda < 0) bad("lambda", lambda, "must be finite and >= 0");
  if (max_pixels < 2) bad("max_pixels", max_pixels, "must be >= 2");
}

std::vector<double> recover_inverse_response(const std::vector<BracketFrame>& frames, const RecoverOptions& o,
                                             RecoverReport* report_out) {
  o.validate();
  RecoverReport report;
  const double range = o.saturation_dn - o.black_level_dn;
  const LogGrid grid(range, o.fit_knots);
  std::vector<SampleElement> elements = sample_elements(frames, o, grid, report);
  // Median ratio of consecutive exposures (x gain): what the data cannot tell apart (above).
  std::vector<double> exposure;
  for (const auto& f : frames) exposure.push_back(f.exposure_s * f.gain);
  std::sort(exposure.begin(), exposure.end());
  std::vector<double> ratios;
  for (std::size_t k = 1; k < exposure.size(); ++k)
    if (exposure[k] > exposure[k - 1] * 1.0001) ratios.push_back(exposure[k] / exposure[k - 1]);
  if (ratios.empty()) throw InvalidArgument("response recovery: the exposures do not differ");
  std::nth_element(ratios.begin(), ratios.begin() + static_cast<std::ptrdiff_t>(ratios.size() / 2), ratios.end());
  const double ratio = ratios[ratios.size() / 2];
  report.exposure_ratio = ratio;
  Eigen::VectorXd g = solve_log_response(elements, grid, o.lambda, ratio);
  auto log_at = [&](double z) {
    int a;
    double f, offset;
    grid.locate(z, a, f, offset);
    return g(a) + (g(a + 1) - g(a)) * f + offset;
  };
  // Motion the monotonicity check missed (small DN) and stuck pixels: drop elements whose
  // worst weighted residual is far beyond the robust spread (5 x 1.4826 MAD, at least 0.01) and
  // refit; twice, since the first fit is pulled by what it drops.
  for (int round = 0; round < 2; ++round) {
    std::vector<double> worst_of;
    std::vector<double> all;
    for (const auto& s : elements) {
      double d = 0, n = 0, worst = 0;
      for (const auto& ob : s)
        if (ob.w > 0) d += ob.w * ob.w * (log_at(ob.z) - ob.log_t), n += ob.w * ob.w;
      for (const auto& ob : s)
        if (ob.w > 0) {
          // Weighted like the fit: log residuals near DN 0 and saturation are large by nature
          // (quantisation), and count as little.
          const double r = ob.w * std::abs(log_at(ob.z) - ob.log_t - d / n);
          worst = std::max(worst, r);
          all.push_back(r);
        }
      worst_of.push_back(worst);
    }
    if (all.empty()) break;
    std::nth_element(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(all.size() / 2), all.end());
    const double limit = std::max(0.01, 5 * 1.4826 * all[all.size() / 2]);
    const auto keep = static_cast<std::size_t>(std::count_if(worst_of.begin(), worst_of.end(), [&](double w) { return w <= limit; }));
    if (keep == elements.size() || keep < 2) break;
    std::vector<SampleElement> kept;
    for (std::size_t i = 0; i < elements.size(); ++i)
      if (worst_of[i] <= limit) kept.push_back(std::move(elements[i]));
    report.pixels_rejected += elements.size() - kept.size();
    elements = std::move(kept);
    g = solve_log_response(elements, grid, o.lambda, ratio);
  }
  report.pixels_used = elements.size();
  residuals(elements, log_at, report);

  // The output table: knots equally spaced in z (see the header), zero at z = 0 (zero signal
  // above black is zero light; ln 0 is outside the log-space fit).
  const int n_out = output_knots(o);
  report.knots = n_out;
  std::vector<double> table;
  table.push_back(0);
  for (int k = 1; k < n_out; ++k) table.push_back(std::exp(log_at(range * k / (n_out - 1))));
  const double mid = range / 2, norm = mid / table_at(table, range, mid);
  for (double& v : table) v *= norm;
  const double eps = 1e-9 * mid;
  for (std::size_t k = 1; k < table.size(); ++k) {
    if (!(table[k] > table[k - 1])) {
      report.monotonic = false;
      ++report.knots_adjusted;
      table[k] = table[k - 1] + eps;
    }
  }
  if (report_out) *report_out = report;
  return table;
}

RecoverReport evaluate_inverse_response(const std::vector<BracketFrame>& frames,
                                        const std::vector<double>& inverse_response, const RecoverOptions& o) {
  o.validate();
  RecoverReport report;
  RadiometricModel m;
  m.black_level_dn = o.black_level_dn;
  m.saturation_dn = o.saturation_dn;
  m.inverse_response = inverse_response;
  m.validate();
  report.knots = static_cast<int>(inverse_response.size());
  const std::vector<SampleElement> elements = sample_elements(frames, o, LogGrid(o.saturation_dn - o.black_level_dn, o.fit_knots), report);
  report.pixels_used = elements.size();
  residuals(elements, [&](double z) { return std::log(std::max(m.linear_of(z), 1e-300)); }, report);
  for (std::size_t k = 1; k < inverse_response.size(); ++k)
    report.monotonic = report.monotonic && inverse_response[k] > inverse_response[k - 1];
  return report;
}

}  // namespace skyshade::luminance
