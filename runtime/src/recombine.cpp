#include "skyshade/runtime/recombine.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <sstream>

#include <nlohmann/json.hpp>

#include "parallel.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/ray_caster.hpp"

namespace skyshade::runtime {

// ---- Sky input -----------------------------------------------------------------------------

void SkyFrame::validate() const {
  for (std::size_t i = 0; i < S_rgb.size(); ++i)
    for (const double s : S_rgb[i])
      if (!(std::isfinite(s) && s >= 0 && s <= 1e30))
        throw InvalidArgument("sky S_rgb[" + std::to_string(i) + "] = " + format_value(s) +
                              " (must be finite, >= 0 and <= 1e30)");
  if (sun_visible) {
    if (!sun_dir_enu.allFinite() || std::abs(sun_dir_enu.norm() - 1) > 1e-6)
      throw InvalidArgument("sun.dir_enu must be a unit vector, |d| = " + format_value(sun_dir_enu.norm()));
    if (!(std::isfinite(sun_illuminance_lux) && sun_illuminance_lux >= 0 && sun_illuminance_lux <= 1e30))
      throw InvalidArgument("sun.illuminance = " + format_value(sun_illuminance_lux) + " (must be finite, >= 0)");
  }
}

SkyFrame parse_sky(const std::string& text, const std::string& name) {
  using nlohmann::json;
  const std::string at = name + ": ";
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    throw ParseError(at + "not JSON: " + e.what());
  }
  try {
    SkyFrame s;
    if (j.contains("format") && j["format"] != "skyshade-sky") throw ParseError(at + "\"format\" is not skyshade-sky");
    s.dome_spec = j.at("dome").get<std::string>();
    const json& S = j.at("S_rgb");
    if (!S.is_array()) throw ParseError(at + "S_rgb must be an array of [r, g, b]");
    if (j.contains("cells") && j["cells"].size() != S.size())
      throw ParseError(at + "\"cells\" and \"S_rgb\" differ in length");
    for (const json& v : S) {
      if (!v.is_array() || v.size() != 3) throw ParseError(at + "S_rgb entries must be [r, g, b]");
      s.S_rgb.push_back({v[0].get<double>(), v[1].get<double>(), v[2].get<double>()});
    }
    if (j.contains("sun")) {
      const json& sun = j["sun"];
      s.sun_visible = sun.value("visible", false);
      if (s.sun_visible) {
        const json& d = sun.at("dir_enu");
        s.sun_dir_enu = {d.at(0).get<double>(), d.at(1).get<double>(), d.at(2).get<double>()};
        s.sun_illuminance_lux = sun.at("illuminance").get<double>();
      }
    }
    s.validate();
    return s;
  } catch (const json::exception& e) {
    throw ParseError(at + e.what());
  }
}

SkyFrame read_sky(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw IoError("cannot open sky file '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return parse_sky(ss.str(), path);
}

void RecombineOptions::validate() const {
  if (!(negligible_relative >= 0 && negligible_relative < 1))
    throw InvalidArgument("negligible_relative must be in [0, 1), got " + format_value(negligible_relative));
  if (!(unchanged_relative >= 0 && unchanged_relative < 1))
    throw InvalidArgument("unchanged_relative must be in [0, 1), got " + format_value(unchanged_relative));
  if (threads < 0 || threads > 1024) throw InvalidArgument("threads must be in [0, 1024]");
}

// ---- Kernels -------------------------------------------------------------------------------

namespace {

const float* half_table() {
  static const std::vector<float> table = [] {
    std::vector<float> t(65536);
    for (std::size_t k = 0; k < t.size(); ++k) t[k] = half_to_float(static_cast<std::uint16_t>(k));
    return t;
  }();
  return table.data();
}

// acc_c[t] += k_c * value[t] over one strip of a tile. The strip length is a compile-time
// constant and the accumulators are three small planar arrays that stay in L1 while every
// entry of the tile streams through them; GCC vectorises the widening conversion and the
// multiply-adds, and target_clones adds an AVX2 version picked at load time.
// Four entries at once: one read-modify-write of the accumulators per four inputs, so the
// loads and stores of the accumulators stop bounding the loop.
template <typename Q, std::size_t S>
__attribute__((target_clones("avx2", "default"))) void accumulate4(const std::uint8_t* const* raw, const float* k,
                                                                  float* __restrict a0, float* __restrict a1,
                                                                  float* __restrict a2) {
  const Q* __restrict q0 = reinterpret_cast<const Q*>(raw[0]);
  const Q* __restrict q1 = reinterpret_cast<const Q*>(raw[1]);
  const Q* __restrict q2 = reinterpret_cast<const Q*>(raw[2]);
  const Q* __restrict q3 = reinterpret_cast<const Q*>(raw[3]);
  for (std::size_t t = 0; t < S; ++t) {
    const float v0 = static_cast<float>(q0[t]), v1 = static_cast<float>(q1[t]), v2 = static_cast<float>(q2[t]),
                v3 = static_cast<float>(q3[t]);
    a0[t] += (k[0] * v0 + k[3] * v1) + (k[6] * v2 + k[9] * v3);
    a1[t] += (k[1] * v0 + k[4] * v1) + (k[7] * v2 + k[10] * v3);
    a2[t] += (k[2] * v0 + k[5] * v1) + (k[8] * v2 + k[11] * v3);
  }
}

template <typename Q, std::size_t S>
__attribute__((target_clones("avx2", "default"))) void accumulate(const std::uint8_t* raw, const float* k,
                                                                 float* __restrict a0, float* __restrict a1,
                                                                 float* __restrict a2) {
  const Q* q = reinterpret_cast<const Q*>(raw);
  const float k0 = k[0], k1 = k[1], k2 = k[2];
  for (std::size_t t = 0; t < S; ++t) {
    const float v = static_cast<float>(q[t]);
    a0[t] += k0 * v;
    a1[t] += k1 * v;
    a2[t] += k2 * v;
  }
}
template <std::size_t S>
void accumulate_fp16(const std::uint8_t* raw, const float* k, float* __restrict a0, float* __restrict a1,
                     float* __restrict a2) {
  const float* table = half_table();
  const std::uint16_t* q = reinterpret_cast<const std::uint16_t*>(raw);
  for (std::size_t t = 0; t < S; ++t) {
    const float v = table[q[t]];
    a0[t] += k[0] * v;
    a1[t] += k[1] * v;
    a2[t] += k[2] * v;
  }
}

template <std::size_t S>
void accumulate_any(Quantisation q, const std::uint8_t* raw, const float* k, float* a0, float* a1, float* a2) {
  switch (q) {
    case Quantisation::u8: accumulate<std::uint8_t, S>(raw, k, a0, a1, a2); break;
    case Quantisation::u16: accumulate<std::uint16_t, S>(raw, k, a0, a1, a2); break;
    case Quantisation::fp16: accumulate_fp16<S>(raw, k, a0, a1, a2); break;
    case Quantisation::f32: accumulate<float, S>(raw, k, a0, a1, a2); break;
  }
}

struct UsedEntry {
  const std::uint8_t* data;
  float k[3];
  std::uint8_t layer;
};

// One tile, strip by strip: num/den for S texels at a time over all of the tile's entries.
template <std::size_t S>
void sum_tile(Quantisation q, std::size_t bpv, std::size_t T2, const std::vector<UsedEntry>& entries,
              const float den0[3], bool proxy, const std::function<void(std::size_t, const float*, const float*)>& emit) {
  alignas(64) float acc[6][S];
  for (std::size_t s0 = 0; s0 < T2; s0 += S) {
    for (int c = 0; c < 3; ++c) {
      std::fill_n(acc[c], S, 0.f);
      std::fill_n(acc[3 + c], S, den0[c]);
    }
    std::size_t first = 0;
    if (q == Quantisation::u8 || q == Quantisation::u16) {  // groups of four layer-0 entries
      for (; first + 4 <= entries.size() && entries[first + 3].layer == 0; first += 4) {
        const std::uint8_t* raw[4];
        float k[12];
        for (std::size_t m = 0; m < 4; ++m) {
          raw[m] = entries[first + m].data + s0 * bpv;
          for (std::size_t c = 0; c < 3; ++c) k[3 * m + c] = entries[first + m].k[c];
        }
        if (q == Quantisation::u8)
          accumulate4<std::uint8_t, S>(raw, k, acc[0], acc[1], acc[2]);
        else
          accumulate4<std::uint16_t, S>(raw, k, acc[0], acc[1], acc[2]);
      }
    }
    for (std::size_t m = first; m < entries.size(); ++m) {
      const UsedEntry& e = entries[m];
      if (e.layer == 0) {
        accumulate_any<S>(q, e.data + s0 * bpv, e.k, acc[0], acc[1], acc[2]);
      } else if (proxy) {  // the proxy's share leaves the denominator: that light never arrived
        const float neg[3] = {-e.k[0], -e.k[1], -e.k[2]};
        accumulate_any<S>(q, e.data + s0 * bpv, neg, acc[3], acc[4], acc[5]);
      }
    }
    emit(s0, &acc[0][0], &acc[3][0]);
  }
}

// Texel-space bounds of the model's sun shadow on a plane: the box's part in front of the
// plane, projected along the sun. Returns false when nothing can land on the plane.
bool sun_shadow_bounds(const Mesh& m, const ShadowPlane& p, const Eigen::Vector3d& s, Eigen::Vector2d& lo,
                       Eigen::Vector2d& hi) {
  if (m.empty()) return false;
  Eigen::Vector3d bmin, bmax;
  m.bounds(bmin, bmax);
  const Eigen::Vector3d n = p.normal();
  const double ns = n.dot(s);
  if (ns <= 0) return false;
  std::vector<Eigen::Vector3d> pts;
  Eigen::Vector3d corner[8];
  double h[8];
  for (int k = 0; k < 8; ++k) {
    corner[k] = {(k & 1) ? bmax.x() : bmin.x(), (k & 2) ? bmax.y() : bmin.y(), (k & 4) ? bmax.z() : bmin.z()};
    h[k] = n.dot(corner[k] - p.origin_enu);
    if (h[k] >= 0) pts.push_back(corner[k]);
  }
  for (int a = 0; a < 8; ++a)
    for (int bit = 1; bit < 8; bit <<= 1) {
      const int b = a | bit;
      if (b == a) continue;
      if ((h[a] < 0) != (h[b] < 0)) pts.push_back(corner[a] + (corner[b] - corner[a]) * (h[a] / (h[a] - h[b])));
    }
  if (pts.empty()) return false;
  lo.setConstant(1e300);
  hi.setConstant(-1e300);
  for (const auto& q : pts) {
    const double hq = std::max(0.0, n.dot(q - p.origin_enu));
    const Eigen::Vector2d t = p.texel_coordinates(q - s * (hq / ns));
    lo = lo.cwiseMin(t);
    hi = hi.cwiseMax(t);
  }
  lo -= Eigen::Vector2d::Ones();  // one texel of slack for float rounding in the rays
  hi += Eigen::Vector2d::Ones();
  return true;
}

struct PlaneFrame {
  bool visible = true;
  std::vector<std::array<float, 3>> k;  // per cell, normalised S_ic C_ij (0 = skipped)
  std::vector<std::uint8_t> use;        // per cell
  float den[3] = {0, 0, 0};             // normalised sum over all cells (skipped ones too)
  float sun[3] = {0, 0, 0};             // normalised E_c * cos
  bool sun_on = false, sun_box = false, proxy_sun = false;
  Eigen::Vector2d box_lo = Eigen::Vector2d::Zero(), box_hi = Eigen::Vector2d::Zero();
  std::vector<std::uint8_t> sun_model, sun_proxy;  // per texel: shadowed by the model / the proxy
};

}  // namespace

struct Recombiner::Impl {
  const BasisStore* store;
  RayCaster model, proxy;
  std::vector<PlaneImage> images;
  std::vector<PlaneFrame> frames;
  bool have_previous = false;
  SkyFrame previous;
  Impl(const BasisStore& s) : store(&s), model(s.model_enu()), proxy(s.proxy_enu()) {}
};

Recombiner::Recombiner(const BasisStore& store, RecombineOptions options)
    : impl_(std::make_unique<Impl>(store)), options_(std::move(options)) {
  options_.validate();
  if (!options_.plane_visible.empty() && options_.plane_visible.size() != store.planes())
    throw InvalidArgument("plane_visible has " + std::to_string(options_.plane_visible.size()) + " flags for " +
                          std::to_string(store.planes()) + " planes");
  for (std::size_t j = 0; j < store.planes(); ++j) {
    PlaneImage im;
    im.columns = store.plane(j).plane.columns();
    im.rows = store.plane(j).plane.rows();
    im.alpha_rgb.assign(static_cast<std::size_t>(im.columns) * static_cast<std::size_t>(im.rows) * 3, 0.f);
    impl_->images.push_back(std::move(im));
  }
  impl_->frames.resize(store.planes());
}
Recombiner::~Recombiner() = default;
Recombiner::Recombiner(Recombiner&&) noexcept = default;

void Recombiner::set_plane_visible(std::vector<bool> visible) {
  if (!visible.empty() && visible.size() != impl_->store->planes())
    throw InvalidArgument("plane_visible needs one flag per plane");
  options_.plane_visible = std::move(visible);
  impl_->have_previous = false;
}

namespace {
bool same_sky(const SkyFrame& a, const SkyFrame& b, double rel) {
  if (a.dome_spec != b.dome_spec || a.S_rgb.size() != b.S_rgb.size() || a.sun_visible != b.sun_visible) return false;
  double mx = 0;
  for (const auto& s : b.S_rgb) mx = std::max({mx, s[0], s[1], s[2]});
  if (b.sun_visible) mx = std::max(mx, b.sun_illuminance_lux);
  const double tol = rel * mx;
  for (std::size_t i = 0; i < a.S_rgb.size(); ++i)
    for (int c = 0; c < 3; ++c)
      if (std::abs(a.S_rgb[i][static_cast<std::size_t>(c)] - b.S_rgb[i][static_cast<std::size_t>(c)]) > tol) return false;
  if (a.sun_visible) {
    if (std::abs(a.sun_illuminance_lux - b.sun_illuminance_lux) > tol) return false;
    if ((a.sun_dir_enu - b.sun_dir_enu).norm() > rel) return false;
  }
  return true;
}
}  // namespace

const std::vector<PlaneImage>& Recombiner::run(const SkyFrame& sky) {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  const BasisStore& store = *impl_->store;
  sky.validate();
  if (sky.dome_spec != store.dome_spec() || sky.S_rgb.size() != store.cells())
    throw InvalidArgument("the sky is for dome " + sky.dome_spec + " (" + std::to_string(sky.S_rgb.size()) +
                          " cells) but the basis was baked for " + store.dome_spec() + " (" +
                          std::to_string(store.cells()) + " cells): re-bake or measure the sky on the basis's dome");
  const std::uint64_t reused_before = stats_.frames_reused;
  if (impl_->have_previous && same_sky(sky, impl_->previous, options_.unchanged_relative)) {
    stats_ = RecombineStats{};
    stats_.reused = true;
    stats_.frames_reused = reused_before + 1;
    stats_.ms_total = std::chrono::duration<double, std::milli>(clock::now() - t0).count();
    return impl_->images;
  }
  stats_ = RecombineStats{};
  stats_.frames_reused = reused_before;
  const bool sun_on = options_.sun && sky.sun_visible && sky.sun_illuminance_lux > 0;
  const int T = store.tile_size();
  const std::size_t T2 = static_cast<std::size_t>(T) * static_cast<std::size_t>(T);

  // Per plane: weights, normalised by the largest so that S of any size stays in float range.
  for (std::size_t j = 0; j < store.planes(); ++j) {
    const PlaneView& pv = store.plane(j);
    PlaneFrame& f = impl_->frames[j];
    f = PlaneFrame{};
    f.visible = options_.plane_visible.empty() || options_.plane_visible[j];
    if (!f.visible) {
      ++stats_.planes_skipped_view;
      continue;
    }
    const Eigen::Vector3d n = pv.plane.normal();
    std::vector<std::array<double, 3>> w(store.cells());
    double total_lum = 0, norm = 0;
    for (std::size_t i = 0; i < store.cells(); ++i) {
      for (int c = 0; c < 3; ++c) {
        w[i][static_cast<std::size_t>(c)] = sky.S_rgb[i][static_cast<std::size_t>(c)] * pv.cos_weight[i];
        norm = std::max(norm, w[i][static_cast<std::size_t>(c)]);
      }
      total_lum += std::max({w[i][0], w[i][1], w[i][2]});
    }
    const double cos_sun = sun_on ? std::max(0.0, n.dot(sky.sun_dir_enu)) : 0.0;
    const double e_sun = sky.sun_illuminance_lux * cos_sun;
    norm = std::max(norm, e_sun);
    f.k.assign(store.cells(), {0.f, 0.f, 0.f});
    f.use.assign(store.cells(), 0);
    double skipped = 0;
    double den[3] = {0, 0, 0};
    for (std::size_t i = 0; i < store.cells(); ++i) {
      if (pv.cos_weight[i] <= 0) {
        ++stats_.cells_below_horizon;
        continue;
      }
      for (int c = 0; c < 3; ++c) den[c] += norm > 0 ? w[i][static_cast<std::size_t>(c)] / norm : 0;
      const double lum = std::max({w[i][0], w[i][1], w[i][2]});
      if (norm <= 0 || lum <= options_.negligible_relative * total_lum) {
        ++stats_.cells_skipped_negligible;
        skipped += lum;
        continue;
      }
      ++stats_.cells_used;
      f.use[i] = 1;
      for (int c = 0; c < 3; ++c) f.k[i][static_cast<std::size_t>(c)] = static_cast<float>(w[i][static_cast<std::size_t>(c)] / norm);
    }
    for (int c = 0; c < 3; ++c) f.den[c] = static_cast<float>(den[c]);
    const double all = total_lum + e_sun;
    stats_.skipped_weight_fraction = std::max(stats_.skipped_weight_fraction, all > 0 ? skipped / all : 0.0);
    if (e_sun > 0 && norm > 0) {
      f.sun_on = true;
      for (int c = 0; c < 3; ++c) f.sun[c] = static_cast<float>(e_sun / norm);
      f.sun_box = sun_shadow_bounds(store.model_enu(), pv.plane, sky.sun_dir_enu, f.box_lo, f.box_hi);
      f.proxy_sun = !impl_->proxy.empty();
    }
  }

  struct Item {
    std::size_t plane, tile;
  };
  std::vector<Item> items;
  for (std::size_t j = 0; j < store.planes(); ++j)
    if (impl_->frames[j].visible)
      for (std::size_t t = 0; t + 1 < store.plane(j).tile_begin.size(); ++t) items.push_back({j, t});
  const int threads = resolve_threads(options_.threads);

  // Pass 1: the sun's shadow, one ray per texel centre toward the sun's true direction.
  const auto t_sun = clock::now();
  std::atomic<std::uint64_t> sun_rays{0};
  for (std::size_t j = 0; j < store.planes(); ++j) {
    PlaneFrame& f = impl_->frames[j];
    if (!f.sun_on || (!f.sun_box && !f.proxy_sun)) continue;
    const std::size_t texels = impl_->images[j].alpha_rgb.size() / 3;
    f.sun_model.assign(texels, 0);
    f.sun_proxy.assign(texels, 0);
  }
  parallel_for(items.size(), threads, nullptr, [&](std::size_t item) {
    set_flush_denormals();
    const auto [j, tile] = items[item];
    PlaneFrame& f = impl_->frames[j];
    if (!f.sun_on || (!f.sun_box && !f.proxy_sun)) return;
    const PlaneView& pv = store.plane(j);
    const ShadowPlane& pl = pv.plane;
    const int tx = static_cast<int>(tile) % pv.tiles_x, ty = static_cast<int>(tile) / pv.tiles_x;
    const int c0 = tx * T, r0 = ty * T, c1 = std::min(c0 + T, pl.columns()), r1 = std::min(r0 + T, pl.rows());
    const Eigen::Vector3d n = pl.normal();
    const Eigen::Vector3f d = sky.sun_dir_enu.cast<float>();
    const double offset = std::max(impl_->model.ray_offset_m(), impl_->proxy.ray_offset_m());
    std::vector<float> ox, oy, oz, dx, dy, dz;
    std::vector<std::size_t> texel;
    for (int r = r0; r < r1; ++r)
      for (int c = c0; c < c1; ++c) {
        const bool in_box = f.sun_box && c + 0.5 >= f.box_lo.x() && c + 0.5 <= f.box_hi.x() && r + 0.5 >= f.box_lo.y() &&
                            r + 0.5 <= f.box_hi.y();
        if (!in_box && !f.proxy_sun) continue;
        const Eigen::Vector3f o = (pl.texel_centre_enu(c, r) + offset * n).cast<float>();
        ox.push_back(o.x()), oy.push_back(o.y()), oz.push_back(o.z());
        dx.push_back(d.x()), dy.push_back(d.y()), dz.push_back(d.z());
        texel.push_back(static_cast<std::size_t>(r) * static_cast<std::size_t>(pl.columns()) + static_cast<std::size_t>(c));
      }
    if (texel.empty()) return;
    std::vector<std::uint8_t> hit(texel.size());
    impl_->model.occluded_batch(texel.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0,
                                hit.data());
    for (std::size_t k = 0; k < texel.size(); ++k) f.sun_model[texel[k]] = hit[k];
    if (f.proxy_sun) {
      impl_->proxy.occluded_batch(texel.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0,
                                  hit.data());
      for (std::size_t k = 0; k < texel.size(); ++k) f.sun_proxy[texel[k]] = hit[k];
    }
    sun_rays.fetch_add(texel.size() * (f.proxy_sun ? 2 : 1), std::memory_order_relaxed);
  });
  stats_.sun_rays = sun_rays.load();
  stats_.ms_sun = std::chrono::duration<double, std::milli>(clock::now() - t_sun).count();

  // Pass 2: the sums over stored tiles, then alpha.
  const auto t_sum = clock::now();
  std::atomic<std::uint64_t> used{0}, skipped{0}, empty{0}, bytes{0};
  const std::size_t tile_bytes = T2 * bytes_per_value(store.quantisation());
  parallel_for(items.size(), threads, nullptr, [&](std::size_t item) {
    const auto [j, tile] = items[item];
    const PlaneView& pv = store.plane(j);
    const PlaneFrame& f = impl_->frames[j];
    PlaneImage& im = impl_->images[j];
    const int tx = static_cast<int>(tile) % pv.tiles_x, ty = static_cast<int>(tile) / pv.tiles_x;
    const int c0 = tx * T, r0 = ty * T, cw = std::min(T, im.columns - c0), rh = std::min(T, im.rows - r0);
    const bool sun_here = !f.sun_model.empty();
    std::uint64_t my_used = 0, my_skipped = 0;
    const std::uint32_t b = pv.tile_begin[tile], e = pv.tile_begin[tile + 1];
    for (std::uint32_t k = b; k < e; ++k) (f.use[pv.entries[k].cell] ? my_used : my_skipped)++;
    if (my_used == 0 && !sun_here) {  // nothing the model removes here: alpha = 0
      for (int r = 0; r < rh; ++r)
        std::fill_n(im.alpha_rgb.begin() + static_cast<std::ptrdiff_t>((static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0)) * 3),
                    cw * 3, 0.f);
      empty.fetch_add(1, std::memory_order_relaxed);
      skipped.fetch_add(my_skipped, std::memory_order_relaxed);
      return;
    }
    thread_local std::vector<UsedEntry> list;
    list.clear();
    std::uint64_t my_bytes = 0;
    for (std::uint32_t k = b; k < e; ++k) {
      const TileEntry& en = pv.entries[k];
      if (!f.use[en.cell]) continue;
      list.push_back({pv.data + en.offset,
                      {f.k[en.cell][0] * en.scale, f.k[en.cell][1] * en.scale, f.k[en.cell][2] * en.scale},
                      en.layer});
      my_bytes += tile_bytes;
    }
    const float floor_den = 1e-6f * (f.den[0] + f.den[1] + f.den[2] + f.sun[0] + f.sun[1] + f.sun[2]) / 3;
    const std::size_t strip = T2 % 256 == 0 ? 256 : 16;
    const auto emit = [&](std::size_t s0, const float* num, const float* den) {
      for (std::size_t i = 0; i < strip; ++i) {
        const std::size_t t = s0 + i;
        const int r = static_cast<int>(t / static_cast<std::size_t>(T)), c = static_cast<int>(t % static_cast<std::size_t>(T));
        if (r >= rh || c >= cw) continue;
        const std::size_t g = static_cast<std::size_t>(r0 + r) * static_cast<std::size_t>(im.columns) + static_cast<std::size_t>(c0 + c);
        const float lit = sun_here ? (f.sun_proxy[g] ? 0.f : 1.f) : (f.sun_on && !f.proxy_sun ? 1.f : 0.f);
        const float shadow = sun_here ? static_cast<float>(f.sun_model[g]) * lit : 0.f;
        float* out = im.alpha_rgb.data() + 3 * g;
        for (std::size_t ch = 0; ch < 3; ++ch) {
          const float nn = num[ch * strip + i] + f.sun[ch] * shadow;
          const float dd = den[ch * strip + i] + f.sun[ch] * lit;
          const float a = dd > floor_den ? nn / dd : 0.f;
          out[ch] = a > 0.f ? (a < 1.f ? a : 1.f) : 0.f;  // also maps a NaN to 0
        }
      }
    };
    if (strip == 256)
      sum_tile<256>(store.quantisation(), bytes_per_value(store.quantisation()), T2, list, f.den, pv.has_proxy_layer, emit);
    else
      sum_tile<16>(store.quantisation(), bytes_per_value(store.quantisation()), T2, list, f.den, pv.has_proxy_layer, emit);
    used.fetch_add(my_used, std::memory_order_relaxed);
    skipped.fetch_add(my_skipped, std::memory_order_relaxed);
    bytes.fetch_add(my_bytes, std::memory_order_relaxed);
  });
  stats_.entries_used = used.load();
  stats_.entries_skipped = skipped.load();
  stats_.tiles_empty = empty.load();
  stats_.bytes_read = bytes.load();
  stats_.ms_sum = std::chrono::duration<double, std::milli>(clock::now() - t_sum).count();
  stats_.ms_total = std::chrono::duration<double, std::milli>(clock::now() - t0).count();
  impl_->previous = sky;
  impl_->have_previous = true;
  return impl_->images;
}

}  // namespace skyshade::runtime
