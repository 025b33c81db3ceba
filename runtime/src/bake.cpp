#include "skyshade/base/resource_limits.hpp"
#include "skyshade/runtime/bake.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <mutex>
#include <numeric>
#include <thread>
#include <ctime>
#include <array>

#include <Eigen/Geometry>

#include "skyshade/base/parallel.hpp"
#include "rng.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/ray_caster.hpp"

namespace skyshade::runtime {

void BakeOptions::validate() const {
  if (samples_per_cell < 1 || samples_per_cell > 4096)
    throw InvalidArgument("samples_per_cell must be in [1, 4096], got " + std::to_string(samples_per_cell));
  if (tile_size < 4 || tile_size > 1024 || (tile_size % 4) != 0)
    throw InvalidArgument("tile_size must be a multiple of 4 in [4, 1024], got " + std::to_string(tile_size));
  if (threads < 0 || threads > 1024) throw InvalidArgument("threads must be in [0, 1024], got " + std::to_string(threads));
}

// ---- Cell sampling -------------------------------------------------------------------------

namespace {
double spherical_angle(const Eigen::Vector3d& at, const Eigen::Vector3d& p, const Eigen::Vector3d& q) {
  const Eigen::Vector3d tp = p - p.dot(at) * at, tq = q - q.dot(at) * at;
  return std::atan2(tp.cross(tq).norm(), tp.dot(tq));
}
Eigen::Vector3d safe_normalized(const Eigen::Vector3d& v, const Eigen::Vector3d& fallback) {
  const double n = v.norm();
  return n > 1e-300 ? Eigen::Vector3d(v / n) : fallback;
}
}  // namespace

CellSampler::CellSampler(const luminance::DomeCell& cell) : band_(cell.band) {
  if (band_) {
    if (!(cell.solid_angle_sr > 0)) throw InvalidArgument("dome cell with zero solid angle");
    return;
  }
  const auto& poly = cell.polygon;
  double total = 0;
  for (std::size_t k = 0; k < poly.size(); ++k) {
    Tri t;
    t.a = cell.dir_enu.normalized();
    t.b = poly[k].normalized();
    t.c = poly[(k + 1) % poly.size()].normalized();
    t.alpha = spherical_angle(t.a, t.b, t.c);
    const double beta = spherical_angle(t.b, t.c, t.a), gamma = spherical_angle(t.c, t.a, t.b);
    t.area = std::max(0.0, t.alpha + beta + gamma - M_PI);
    t.cos_c = std::clamp(t.a.dot(t.b), -1.0, 1.0);
    t.sin_alpha = std::sin(t.alpha);
    t.cos_alpha = std::cos(t.alpha);
    if (t.area <= 1e-15) continue;  // a sliver contributes nothing and breaks Arvo's formulas
    total += t.area;
    tris_.push_back(t);
    cdf_.push_back(total);
  }
  if (tris_.empty()) throw InvalidArgument("dome cell with zero solid angle");
  for (auto& c : cdf_) c /= total;
  cdf_.back() = 1;
}

Eigen::Vector3d CellSampler::sample(double u1, double u2) const {
  if (band_) {  // dOmega = d(azimuth) d(sin elevation): uniform in both is uniform by area
    const double a = band_->azimuth_lo_rad + u1 * (band_->azimuth_hi_rad - band_->azimuth_lo_rad);
    const double z0 = std::sin(band_->elevation_lo_rad), z1 = std::sin(band_->elevation_hi_rad);
    const double z = std::clamp(z0 + u2 * (z1 - z0), 0.0, 1.0), r = std::sqrt(std::max(0.0, 1 - z * z));
    return Eigen::Vector3d(r * std::sin(a), r * std::cos(a), z);
  }
  std::size_t k = static_cast<std::size_t>(std::upper_bound(cdf_.begin(), cdf_.end(), u1) - cdf_.begin());
  k = std::min(k, tris_.size() - 1);
  const double lo = k == 0 ? 0 : cdf_[k - 1];
  const double u = std::clamp((u1 - lo) / std::max(1e-300, cdf_[k] - lo), 0.0, 1.0);
  const Tri& t = tris_[k];
  // Arvo, "Stratified sampling of spherical triangles" (SIGGRAPH 1995).
  const double area_hat = u * t.area;
  const double s = std::sin(area_hat - t.alpha), c = std::cos(area_hat - t.alpha);
  const double uu = c - t.cos_alpha, vv = s + t.sin_alpha * t.cos_c;
  const double den = (vv * s + uu * c) * t.sin_alpha;
  const double q = std::clamp(std::abs(den) > 1e-300 ? ((vv * c - uu * s) * t.cos_alpha - vv) / den : 1.0, -1.0, 1.0);
  const Eigen::Vector3d e = safe_normalized(t.c - t.c.dot(t.a) * t.a, t.c);
  const Eigen::Vector3d c_hat = q * t.a + std::sqrt(std::max(0.0, 1 - q * q)) * e;
  const double z = std::clamp(1 - u2 * (1 - c_hat.dot(t.b)), -1.0, 1.0);
  const Eigen::Vector3d f = safe_normalized(c_hat - c_hat.dot(t.b) * t.b, c_hat);
  return (z * t.b + std::sqrt(std::max(0.0, 1 - z * z)) * f).normalized();
}

double CellSampler::mean_cosine(const Eigen::Vector3d& n, int k) const {
  double sum = 0;
  for (int j = 0; j < k; ++j)
    for (int i = 0; i < k; ++i) sum += std::max(0.0, n.dot(sample((i + 0.5) / k, (j + 0.5) / k)));
  return sum / (double(k) * k);
}

namespace {
// Integral of n.d over a lat-long patch, d = (sin a cos e, cos a cos e, sin e),
// dOmega = cos e de da: closed form.
double band_cosine_integral(const luminance::DomeBand& b, const Eigen::Vector3d& n) {
  const double a0 = b.azimuth_lo_rad, a1 = b.azimuth_hi_rad, e0 = b.elevation_lo_rad, e1 = b.elevation_hi_rad;
  const double cos2 = 0.5 * (e1 - e0) + 0.25 * (std::sin(2 * e1) - std::sin(2 * e0));  // int cos^2 e de
  const double sincos = 0.5 * (std::sin(e1) * std::sin(e1) - std::sin(e0) * std::sin(e0));
  return (n.x() * (std::cos(a0) - std::cos(a1)) + n.y() * (std::sin(a1) - std::sin(a0))) * cos2 +
         n.z() * (a1 - a0) * sincos;
}
}  // namespace

double CellSampler::exact_mean_cosine(const luminance::DomeCell& cell, const Eigen::Vector3d& n) {
  const auto& in = cell.polygon;
  if (cell.band && cell.solid_angle_sr > 0 &&
      std::all_of(in.begin(), in.end(), [&](const Eigen::Vector3d& v) { return n.dot(v) >= 0; }))
    return std::clamp(band_cosine_integral(*cell.band, n) / cell.solid_angle_sr, 0.0, 1.0);
  std::vector<Eigen::Vector3d> poly;
  for (std::size_t k = 0; k < in.size(); ++k) {  // Sutherland-Hodgman against the great circle
    const Eigen::Vector3d a = in[k].normalized(), b = in[(k + 1) % in.size()].normalized();
    const double fa = n.dot(a), fb = n.dot(b);
    if (fa >= 0) poly.push_back(a);
    if ((fa >= 0) != (fb >= 0)) poly.push_back((std::abs(fa) * b + std::abs(fb) * a).normalized());
  }
  if (poly.size() < 3 || !(cell.solid_angle_sr > 0)) return 0;
  double sum = 0;
  for (std::size_t k = 0; k < poly.size(); ++k) {
    const Eigen::Vector3d& a = poly[k];
    const Eigen::Vector3d& b = poly[(k + 1) % poly.size()];
    const Eigen::Vector3d c = a.cross(b);
    const double s = c.norm();
    if (s < 1e-300) continue;
    sum += std::atan2(s, a.dot(b)) * n.dot(c / s);
  }
  return std::clamp(0.5 * std::abs(sum) / cell.solid_angle_sr, 0.0, 1.0);
}

// ---- Culling -------------------------------------------------------------------------------

namespace {

constexpr int kSets = 64;

// CPU time of the calling thread: rays per CPU-second stay meaningful on a shared machine.
class CpuTimer {
 public:
  CpuTimer() : start_(now()) {}
  std::uint64_t elapsed_ns() const { return now() - start_; }

 private:
  static std::uint64_t now() {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return static_cast<std::uint64_t>(ts.tv_sec) * 1000000000ull + static_cast<std::uint64_t>(ts.tv_nsec);
  }
  std::uint64_t start_;
};

struct Sphere {
  Eigen::Vector3d centre;
  double radius;
};

// Bounding spheres of the triangles grouped on a 4x4x4 grid over the mesh's bounds: a tight
// enough stand-in for the model to decide which (cell, tile) pairs can see it at all.
std::vector<Sphere> clusters(const Mesh& m) {
  std::vector<Sphere> out;
  if (m.empty()) return out;
  Eigen::Vector3d lo, hi;
  m.bounds(lo, hi);
  constexpr int g = 4;
  const Eigen::Vector3d ext = (hi - lo).cwiseMax(Eigen::Vector3d::Constant(1e-9));
  std::vector<Eigen::Vector3d> bmin(g * g * g, Eigen::Vector3d::Constant(1e300)),
      bmax(g * g * g, Eigen::Vector3d::Constant(-1e300));
  std::vector<std::vector<std::uint32_t>> members(g * g * g);
  for (std::size_t t = 0; t < m.triangles.size(); ++t) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (const auto i : m.triangles[t]) c += m.vertices[i].cast<double>() / 3;
    int id = 0;
    for (int a = 2; a >= 0; --a)
      id = id * g + std::clamp(static_cast<int>((c[a] - lo[a]) / ext[a] * g), 0, g - 1);
    for (const auto i : m.triangles[t]) {
      bmin[static_cast<std::size_t>(id)] = bmin[static_cast<std::size_t>(id)].cwiseMin(m.vertices[i].cast<double>());
      bmax[static_cast<std::size_t>(id)] = bmax[static_cast<std::size_t>(id)].cwiseMax(m.vertices[i].cast<double>());
    }
    members[static_cast<std::size_t>(id)].push_back(static_cast<std::uint32_t>(t));
  }
  for (std::size_t id = 0; id < members.size(); ++id) {
    if (members[id].empty()) continue;
    const Eigen::Vector3d c = 0.5 * (bmin[id] + bmax[id]);
    double r = 0;
    for (const auto t : members[id])
      for (const auto i : m.triangles[t]) r = std::max(r, (m.vertices[i].cast<double>() - c).norm());
    out.push_back({c, r * (1 + 1e-6) + 1e-6});
  }
  return out;
}

// Can a ray from inside sphere (c, r_t), with a direction within `theta` of `axis` and
// pointing to the plane's front (normal n), reach sphere s? Conservative: the spheres subtend
// at most asin(R / L) from each other's centres.
bool may_reach(const Eigen::Vector3d& c, double r_t, const Eigen::Vector3d& n, const Eigen::Vector3d& axis,
               double theta, const Sphere& s) {
  const Eigen::Vector3d w = s.centre - c;
  if (n.dot(w) + s.radius + r_t < 0) return false;  // wholly behind the plane
  const double R = r_t + s.radius, L = w.norm();
  if (L <= R) return true;
  const double angle = std::acos(std::clamp(w.dot(axis) / L, -1.0, 1.0));
  return angle <= theta + std::asin(R / L) + 1e-9;
}

bool any_reach(const std::vector<Sphere>& ss, const Eigen::Vector3d& c, double r_t, const Eigen::Vector3d& n,
               const Eigen::Vector3d& axis, double theta) {
  for (const auto& s : ss)
    if (may_reach(c, r_t, n, axis, theta, s)) return true;
  return false;
}

struct RayBuffers {
  std::vector<float> ox, oy, oz, dx, dy, dz, w;
  std::vector<std::uint32_t> texel;
  std::vector<std::uint8_t> hit_proxy, hit_model;
  void clear() {
    for (auto* v : {&ox, &oy, &oz, &dx, &dy, &dz, &w}) v->clear();
    texel.clear();
  }
};

// One tile of one plane: the bake's unit of work.
struct BakeItem {
  std::size_t plane;
  int tx, ty;
};

// Per cell, kSets Latin-hypercube sets of N directions (Arvo's map is the costly part of a
// ray; drawing it per texel would cost more than the ray itself).
std::vector<std::vector<Eigen::Vector3f>> direction_pools(const std::vector<CellSampler>& samplers, std::uint64_t seed,
                                                          int N) {
  std::vector<std::vector<Eigen::Vector3f>> pools(samplers.size());
  for (std::size_t i = 0; i < samplers.size(); ++i) {
    Rng rng(seed, ~std::uint64_t{0}, i, 0);
    std::vector<int> perm(static_cast<std::size_t>(N));
    pools[i].resize(static_cast<std::size_t>(kSets * N));
    for (int set = 0; set < kSets; ++set) {
      std::iota(perm.begin(), perm.end(), 0);
      rng.shuffle(perm);
      for (int k = 0; k < N; ++k) {
        const double u1 = (k + rng.uniform()) / N, u2 = (perm[static_cast<std::size_t>(k)] + rng.uniform()) / N;
        pools[i][static_cast<std::size_t>(set * N + k)] = samplers[i].sample(u1, u2).cast<float>();
      }
    }
  }
  return pools;
}

// Multipliers that make (a k + b) mod N a permutation.
std::vector<int> coprimes_of(int N) {
  std::vector<int> coprimes;
  for (int a = 1; a <= std::max(1, N - 1); ++a)
    if (std::gcd(a, N) == 1) coprimes.push_back(a);
  return coprimes;
}

// Where a tile lies on its plane.
struct TileFrame {
  std::size_t plane = 0;
  int c0 = 0, r0 = 0, cw = 0, rh = 0;
  std::uint32_t tile = 0;
  Eigen::Vector3d n, tile_centre, lifted_origin, du, dv;
  double tile_radius = 0;
};

// A tile's buffers, reused over its cells.
struct TileScratch {
  explicit TileScratch(int T) : acc_w(static_cast<std::size_t>(T * T)), acc_m(acc_w.size()), acc_p(acc_w.size()) {}
  RayBuffers rb;
  std::vector<float> acc_w, acc_m, acc_p;
  std::vector<Rng> texel_rng;
  std::vector<std::array<int, 5>> texel_perm;  // set, a1, b1, a2, b2: position strata (a k + b) mod N
};

// What every tile of the bake reads, and the counters the tiles add to.
struct TileBaker {
  const luminance::Dome& dome;
  const BakeOptions& options;
  const RayCaster& model;
  const RayCaster& proxy;
  const std::vector<Sphere>& model_spheres;
  const std::vector<Sphere>& proxy_spheres;
  const std::vector<std::vector<Eigen::Vector3f>>& pools;
  const std::vector<int>& coprimes;
  double offset = 0;
  int T = 0, N = 0;
  std::atomic<std::uint64_t> cpu_ns{0}, rays{0}, below{0}, culled{0}, empty{0};

  TileFrame frame_of(const BakedPlane& bp, const BakeItem& it) const {
    const ShadowPlane& pl = bp.plane;
    TileFrame tf;
    tf.plane = it.plane;
    tf.n = pl.normal();
    tf.c0 = it.tx * T, tf.r0 = it.ty * T;
    tf.cw = std::min(T, pl.columns() - tf.c0), tf.rh = std::min(T, pl.rows() - tf.r0);
    tf.tile_centre = pl.origin_enu + (tf.c0 + 0.5 * tf.cw) * pl.texel_m * pl.u_axis +
                     (tf.r0 + 0.5 * tf.rh) * pl.texel_m * pl.v_axis;
    tf.tile_radius = 0.5 * pl.texel_m * std::hypot(tf.cw, tf.rh) * (1 + 1e-9) + offset;  // + the lift
    tf.tile = static_cast<std::uint32_t>(it.ty * bp.tiles_x + it.tx);
    tf.lifted_origin = pl.origin_enu + offset * tf.n, tf.du = pl.texel_m * pl.u_axis, tf.dv = pl.texel_m * pl.v_axis;
    return tf;
  }

  // Rays ordered [sample][texel]: neighbouring rays leave neighbouring texels in nearby
  // directions, so a packet of 16 stays coherent. Each texel draws one of kSets
  // stratified direction sets of the cell and its own stratified, jittered positions.
  void cell_rays(const TileFrame& tf, std::size_t i, TileScratch& s) const {
    RayBuffers& rb = s.rb;
    rb.clear();
    const std::size_t nt = static_cast<std::size_t>(tf.cw * tf.rh);
    s.texel_rng.clear();
    s.texel_perm.clear();
    for (int r = 0; r < tf.rh; ++r)
      for (int c = 0; c < tf.cw; ++c) {
        // One stream per (seed, plane, cell, texel): the same numbers whatever the threads.
        Rng rng(options.seed, tf.plane, i, static_cast<std::uint64_t>(tf.r0 + r) << 32 | static_cast<std::uint64_t>(tf.c0 + c));
        const auto pick = [&](std::size_t n_) { return static_cast<int>(rng.next() % n_); };
        s.texel_perm.push_back({pick(kSets), coprimes[static_cast<std::size_t>(pick(coprimes.size()))], pick(static_cast<std::size_t>(N)),
                                coprimes[static_cast<std::size_t>(pick(coprimes.size()))], pick(static_cast<std::size_t>(N))});
        s.texel_rng.push_back(rng);
      }
    const std::vector<Eigen::Vector3f>& pool = pools[i];
    const Eigen::Vector3f nf = tf.n.cast<float>();
    for (int k = 0; k < N; ++k)
      for (std::size_t tix = 0; tix < nt; ++tix) {
        const auto& tp = s.texel_perm[tix];
        const Eigen::Vector3f& d = pool[static_cast<std::size_t>(tp[0] * N + k)];
        const float w = nf.dot(d);
        if (w <= 0) continue;  // a cell straddling the horizon has samples below it
        Rng& rng = s.texel_rng[tix];
        const double px = ((tp[1] * k + tp[2]) % N + rng.uniform()) / N, py = ((tp[3] * k + tp[4]) % N + rng.uniform()) / N;
        const int c = static_cast<int>(tix % static_cast<std::size_t>(tf.cw)), r = static_cast<int>(tix / static_cast<std::size_t>(tf.cw));
        const Eigen::Vector3d o = tf.lifted_origin + (tf.c0 + c + px) * tf.du + (tf.r0 + r + py) * tf.dv;
        rb.ox.push_back(static_cast<float>(o.x())), rb.oy.push_back(static_cast<float>(o.y())), rb.oz.push_back(static_cast<float>(o.z()));
        rb.dx.push_back(d.x()), rb.dy.push_back(d.y()), rb.dz.push_back(d.z());
        rb.w.push_back(w);
        rb.texel.push_back(static_cast<std::uint32_t>(tix));
      }
  }

  void trace(const RayCaster& rc, const RayBuffers& rb, std::vector<std::uint8_t>& hit, std::uint64_t& my_rays) const {
    const std::size_t nr = rb.w.size();
    if (options.packets) {
      rc.occluded_batch(nr, rb.ox.data(), rb.oy.data(), rb.oz.data(), rb.dx.data(), rb.dy.data(), rb.dz.data(), 0,
                        hit.data());
    } else {
      for (std::size_t s = 0; s < nr; ++s)
        hit[s] = rc.occluded({rb.ox[s], rb.oy[s], rb.oz[s]}, {rb.dx[s], rb.dy[s], rb.dz[s]}) ? 1 : 0;
    }
    my_rays += nr;
  }

  // The tile of cell i for one layer: per texel the blocked share of its rays' weight.
  BakedTile layer_tile(const TileFrame& tf, std::size_t i, const TileScratch& s, const std::vector<float>& acc,
                       std::uint8_t layer) const {
    BakedTile bt;
    bt.cell = static_cast<std::uint32_t>(i);
    bt.tile = tf.tile;
    bt.layer = layer;
    bt.values.assign(static_cast<std::size_t>(T * T), 0.f);
    for (int r = 0; r < tf.rh; ++r)
      for (int c = 0; c < tf.cw; ++c) {
        const std::size_t tix = static_cast<std::size_t>(r * tf.cw + c);
        if (s.acc_w[tix] > 0)
          bt.values[static_cast<std::size_t>(r * T + c)] = std::min(1.f, acc[tix] / s.acc_w[tix]);
      }
    return bt;
  }

  // Cell i's traced rays summed per texel, into the model's and the proxy's tiles.
  void accumulate(const TileFrame& tf, std::size_t i, TileScratch& s, std::vector<BakedTile>& out_model,
                  std::vector<BakedTile>& out_proxy) {
    const RayBuffers& rb = s.rb;
    std::fill(s.acc_w.begin(), s.acc_w.end(), 0.f);
    std::fill(s.acc_m.begin(), s.acc_m.end(), 0.f);
    std::fill(s.acc_p.begin(), s.acc_p.end(), 0.f);
    bool any_m = false, any_p = false;
    for (std::size_t k = 0; k < rb.w.size(); ++k) {
      const std::uint32_t t = rb.texel[k];
      s.acc_w[t] += rb.w[k];
      if (rb.hit_proxy[k]) {
        s.acc_p[t] += rb.w[k];
        any_p = true;
      } else if (rb.hit_model[k]) {  // the proxy already darkens what it blocks
        s.acc_m[t] += rb.w[k];
        any_m = true;
      }
    }
    if (any_m) out_model.push_back(layer_tile(tf, i, s, s.acc_m, 0));
    if (any_p) out_proxy.push_back(layer_tile(tf, i, s, s.acc_p, 1));
    if (!any_m && !any_p) empty.fetch_add(1, std::memory_order_relaxed);
  }

  // One tile over every cell: its stored tiles, the model's then the proxy's.
  std::vector<BakedTile> bake_tile(const BakedPlane& bp, const BakeItem& it) {
    const TileFrame tf = frame_of(bp, it);
    TileScratch s(T);
    std::vector<BakedTile> out_model, out_proxy;
    std::uint64_t my_rays = 0;
    const CpuTimer cpu;
    for (std::size_t i = 0; i < dome.size(); ++i) {
      if (bp.cos_weight[i] <= 0) {
        below.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      const auto& cell = dome.cell(i);
      const bool m_maybe = any_reach(model_spheres, tf.tile_centre, tf.tile_radius, tf.n, cell.dir_enu, cell.radius_rad);
      const bool p_maybe = any_reach(proxy_spheres, tf.tile_centre, tf.tile_radius, tf.n, cell.dir_enu, cell.radius_rad);
      if (!m_maybe && !p_maybe) {
        culled.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      cell_rays(tf, i, s);
      const std::size_t nr = s.rb.w.size();
      s.rb.hit_proxy.assign(nr, 0);
      s.rb.hit_model.assign(nr, 0);
      if (p_maybe) trace(proxy, s.rb, s.rb.hit_proxy, my_rays);
      if (m_maybe) trace(model, s.rb, s.rb.hit_model, my_rays);
      accumulate(tf, i, s, out_model, out_proxy);
    }
    rays.fetch_add(my_rays, std::memory_order_relaxed);
    cpu_ns.fetch_add(cpu.elapsed_ns(), std::memory_order_relaxed);
    for (auto& t : out_proxy) out_model.push_back(std::move(t));
    return out_model;
  }
};

}  // namespace

// ---- The bake ------------------------------------------------------------------------------

namespace {
// The bake keeps every stored tile in memory as floats: its worst case is 4 bytes per texel-cell
// and layer. Refused before any tracing, with the figure (resource_limits().max_texel_cells).
void check_texel_cells(const Scene& scene, const luminance::Dome& dome) {
  std::uint64_t texels = 0;
  for (const auto& plane : scene.planes)
    texels += static_cast<std::uint64_t>(plane.columns()) * static_cast<std::uint64_t>(plane.rows());
  const std::uint64_t limit = resource_limits().max_texel_cells;
  // texels < 2^26 a plane and a few hundred planes, cells < 2^14: the product fits 64 bits.
  const std::uint64_t texel_cells = texels * dome.size();
  if (texel_cells > limit)
    throw LimitExceeded("max_texel_cells", "bake: " + std::to_string(texels) + " texels x " + std::to_string(dome.size()) +
                                               " cells = " + std::to_string(texel_cells) + " texel-cells, more than " +
                                               std::to_string(limit) + " (up to " + format_value(8.0 * static_cast<double>(texel_cells) / 1e9) +
                                               " GB of shadow values): a coarser texel_m, smaller planes or a coarser dome");
}
}  // namespace

Basis bake(const Scene& scene, const luminance::Dome& dome, const BakeOptions& options) {
  options.validate();
  scene.validate();
  check_texel_cells(scene, dome);
  const auto t0 = std::chrono::steady_clock::now();
  Basis basis;
  basis.dome_spec = dome.spec();
  basis.cells = dome.size();
  basis.tile_size = options.tile_size;
  basis.samples_per_cell = options.samples_per_cell;
  basis.seed = options.seed;
  basis.model_enu = scene.model_enu();
  basis.proxy_enu = scene.proxy_enu;
  const RayCaster model(basis.model_enu), proxy(basis.proxy_enu);
  const std::vector<Sphere> model_spheres = clusters(basis.model_enu), proxy_spheres = clusters(basis.proxy_enu);
  const double offset = std::max(model.ray_offset_m(), proxy.ray_offset_m());

  std::vector<CellSampler> samplers;
  samplers.reserve(dome.size());
  for (std::size_t i = 0; i < dome.size(); ++i) samplers.emplace_back(dome.cell(i));

  const int T = options.tile_size, N = options.samples_per_cell;
  std::vector<BakeItem> items;
  for (std::size_t j = 0; j < scene.planes.size(); ++j) {
    BakedPlane bp;
    bp.plane = scene.planes[j];
    bp.tiles_x = (bp.plane.columns() + T - 1) / T;
    bp.tiles_y = (bp.plane.rows() + T - 1) / T;
    const Eigen::Vector3d n = bp.plane.normal();
    bp.cos_weight.resize(dome.size());
    for (std::size_t i = 0; i < dome.size(); ++i) bp.cos_weight[i] = CellSampler::exact_mean_cosine(dome.cell(i), n);
    for (int ty = 0; ty < bp.tiles_y; ++ty)
      for (int tx = 0; tx < bp.tiles_x; ++tx) items.push_back({j, tx, ty});
    basis.planes.push_back(std::move(bp));
  }

  const std::vector<std::vector<Eigen::Vector3f>> pools = direction_pools(samplers, options.seed, N);
  const std::vector<int> coprimes = coprimes_of(N);

  std::vector<std::vector<BakedTile>> results(items.size());
  TileBaker baker{.dome = dome, .options = options, .model = model, .proxy = proxy, .model_spheres = model_spheres,
                  .proxy_spheres = proxy_spheres, .pools = pools, .coprimes = coprimes, .offset = offset, .T = T, .N = N};
  const int threads = resolve_threads(options.threads);

  parallel_for(items.size(), threads, [&](std::size_t item) {
    set_flush_denormals();
    results[item] = baker.bake_tile(basis.planes[items[item].plane], items[item]);
  }, options.progress);

  for (std::size_t k = 0; k < items.size(); ++k)
    for (auto& t : results[k]) basis.planes[items[k].plane].tiles.push_back(std::move(t));
  for (auto& bp : basis.planes) {
    std::stable_sort(bp.tiles.begin(), bp.tiles.end(), [](const BakedTile& a, const BakedTile& b) {
      return std::tie(a.tile, a.layer, a.cell) < std::tie(b.tile, b.layer, b.cell);
    });
    basis.stats.tiles_stored += bp.tiles.size();
  }
  BakeStats& st = basis.stats;
  st.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  st.rays = baker.rays.load();
  st.rays_per_s = st.seconds > 0 ? static_cast<double>(st.rays) / st.seconds : 0;
  st.cpu_seconds = static_cast<double>(baker.cpu_ns.load()) * 1e-9;
  st.rays_per_cpu_s = st.cpu_seconds > 0 ? static_cast<double>(st.rays) / st.cpu_seconds : 0;
  st.pairs = static_cast<std::uint64_t>(items.size()) * dome.size();
  st.pairs_below_horizon = baker.below.load();
  st.pairs_culled = baker.culled.load();
  st.pairs_traced_empty = baker.empty.load();
  st.threads = threads;
  return basis;
}

}  // namespace skyshade::runtime
