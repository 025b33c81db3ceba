#include "skyshade/luminance/sky_cells.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <cmath>
#include <deque>
#include <numbers>
#include <thread>

#include "cpu_dispatch.hpp"
#include "skyshade/base/parallel.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sh9.hpp"

namespace skyshade::luminance {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;
constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Solid angle of the spherical triangle (a, b, c), unit vectors (Van Oosterom & Strackee).
double triangle_sr(const Vector3d& a, const Vector3d& b, const Vector3d& c) {
  return 2 * std::atan2(std::abs(a.dot(b.cross(c))), 1 + a.dot(b) + b.dot(c) + c.dot(a));
}
double quad_sr(const Vector3d& a, const Vector3d& b, const Vector3d& c, const Vector3d& d) {
  return triangle_sr(a, b, c) + triangle_sr(a, c, d);
}

// One footprint's solid angle by cell: at most 8 cells (a pixel meets far fewer at F <= 32).
struct CellShares {
  int id[8] = {};
  double w[8] = {}, wz[8] = {};
  int used = 0;
  void add(int cell, double weight, double z) {
    int slot = 0;
    while (slot < used && id[slot] != cell) ++slot;
    if (slot == used) {
      if (used == 8) return;
      id[used++] = cell;
    }
    w[slot] += weight;
    wz[slot] += weight * z;
  }
};

// A footprint straddling a cell edge or the sky mask, split adaptively: a piece wholly inside
// one cell and above the mask is taken whole, one wholly below the mask is dropped, one that
// straddles is split in four, down to pieces of `leaf` px that go to the cell of their centre.
// The same answer as splitting the whole footprint into leaves (to the rounding of the pieces'
// areas), with pieces only along the edges: ~4m instead of m^2 for an edge across it.
// Corners c: (x0, y0), (x0 + size, y0), (x0 + size, y0 + size), (x0, y0 + size).
template <class Rays, class Mask, class Integrals>
void split_footprint(const Rays& rays, const Mask& mask, const Integrals& add_integrals, const Dome& dome, double leaf,
                     double x0, double y0, double size, const std::array<Vector3d, 4>& c, CellShares& shares) {
  const bool finite = c[0].allFinite() && c[1].allFinite() && c[2].allFinite() && c[3].allFinite();
  const bool is_leaf = size <= leaf * (1 + 1e-9);
  if (finite) {
    const Vector3d centre = (c[0] + c[1] + c[2] + c[3]).normalized();
    const double margin = mask(centre);
    double radius = 0;
    if (!is_leaf)
      for (const Vector3d& ci : c) radius = std::max(radius, std::acos(std::clamp(centre.dot(ci), -1.0, 1.0)));
    const double r = radius * 1.01 + 1e-12;
    if (is_leaf ? margin < 0 : margin < -r) return;  // below the sky mask
    const int cell = dome.cell_of(centre);
    if (is_leaf || (cell >= 0 && margin > r && dome.distance_to_boundary_rad(centre, cell) > r)) {
      if (cell < 0) return;
      const double w = quad_sr(c[0], c[1], c[2], c[3]);
      add_integrals(cell, centre, w);
      shares.add(cell, w, centre.z());
      return;
    }
  } else if (is_leaf) {
    return;  // a piece over the lens's valid edge
  }
  const double h = 0.5 * size;
  const Vector3d top = rays.at(x0 + h, y0), right = rays.at(x0 + size, y0 + h), bottom = rays.at(x0 + h, y0 + size),
                 left = rays.at(x0, y0 + h), mid = rays.at(x0 + h, y0 + h);
  split_footprint(rays, mask, add_integrals, dome, leaf, x0, y0, h, {c[0], top, mid, left}, shares);
  split_footprint(rays, mask, add_integrals, dome, leaf, x0 + h, y0, h, {top, c[1], right, mid}, shares);
  split_footprint(rays, mask, add_integrals, dome, leaf, x0 + h, y0 + h, h, {mid, right, c[2], bottom}, shares);
  split_footprint(rays, mask, add_integrals, dome, leaf, x0, y0 + h, h, {left, mid, bottom, c[3]}, shares);
}

// Piecewise-linear periodic skyline (deg) at an azimuth (deg from north, clockwise).
double skyline_deg(const std::vector<double>& profile, const Vector3d& d) {
  if (profile.empty()) return -90;
  double az = std::atan2(d.x(), d.y()) / kDeg;
  if (az < 0) az += 360;
  const double step = 360.0 / static_cast<double>(profile.size());
  const double t = az / step;
  const std::size_t i = static_cast<std::size_t>(std::floor(t)) % profile.size();
  const double f = t - std::floor(t);
  return profile[i] * (1 - f) + profile[(i + 1) % profile.size()] * f;
}

}  // namespace

// Bilinear interpolation of exactly unprojected rays on a grid of pixel positions.
class SkyTable::RayGrid {
 public:
  RayGrid(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam, int spacing_px)
      : spacing_(spacing_px) {
    nx_ = static_cast<int>(std::ceil((model.width_px() + 1.0) / spacing_px)) + 1;
    ny_ = static_cast<int>(std::ceil((model.height_px() + 1.0) / spacing_px)) + 1;
    std::vector<double> q(2 * static_cast<std::size_t>(nx_) * ny_), v(3 * static_cast<std::size_t>(nx_) * ny_);
    for (int j = 0; j < ny_; ++j)
      for (int i = 0; i < nx_; ++i) {
        const std::size_t k = static_cast<std::size_t>(j) * nx_ + i;
        q[2 * k] = -1.0 + i * spacing_px, q[2 * k + 1] = -1.0 + j * spacing_px;
      }
    std::vector<calib::PointStatus> status(q.size() / 2);
    model.unproject(q.data(), status.size(), v.data(), status.data());
    rays_.resize(status.size());
    for (std::size_t k = 0; k < status.size(); ++k) {
      rays_[k] = calib::has_value(status[k]) ? Vector3d(R_enu_cam * Vector3d(v[3 * k], v[3 * k + 1], v[3 * k + 2]))
                                             : Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
    }
  }
  // ENU unit ray at pixel position (u, v); NaN outside the lens's valid region.
  Vector3d at(double u, double v) const {
    const double fu = (u + 1.0) / spacing_, fv = (v + 1.0) / spacing_;
    int i = static_cast<int>(std::floor(fu)), j = static_cast<int>(std::floor(fv));
    i = std::clamp(i, 0, nx_ - 2), j = std::clamp(j, 0, ny_ - 2);
    const double a = fu - i, b = fv - j;
    const std::size_t k = static_cast<std::size_t>(j) * nx_ + i;
    const Vector3d r = (1 - a) * (1 - b) * rays_[k] + a * (1 - b) * rays_[k + 1] +
                       (1 - a) * b * rays_[k + nx_] + a * b * rays_[k + nx_ + 1];
    return r.normalized();
  }

 private:
  int spacing_, nx_ = 0, ny_ = 0;
  std::vector<Vector3d> rays_;
};

namespace {
constexpr std::pair<Cfa, const char*> kCfaNames[] = {
    {Cfa::None, "none"}, {Cfa::RGGB, "RGGB"}, {Cfa::GRBG, "GRBG"}, {Cfa::GBRG, "GBRG"}, {Cfa::BGGR, "BGGR"}};

// Offsets (dx + 2 dy) within a quad of R, G1, G2, B.
std::array<int, 4> cfa_offsets(Cfa cfa) {
  switch (cfa) {
    case Cfa::RGGB: return {0, 1, 2, 3};
    case Cfa::GRBG: return {1, 0, 3, 2};
    case Cfa::GBRG: return {2, 0, 3, 1};
    case Cfa::BGGR: return {3, 1, 2, 0};
    case Cfa::None: break;
  }
  throw InvalidArgument("no colour filter array given (Cfa::None)");
}

// One superpixel of a raw frame (W x H) at quad (qx, qy), into rgb[3], every channel at the quad's
// centre: G is the mean of the quad's two (diagonal, so centred) G; R and B, a quarter pixel
// diagonal from the centre, are bilinear over the four nearest of their colour (9:3:3:1), so a
// gradient does not shift them by half a pixel against G. A value that mixes in a clipped pixel
// (>= clip_dn) is returned as that clipped value, so the merge sees it clipped.
inline std::uint16_t bayer_corner(const std::uint16_t* raw, int W, int H, int x, int y, unsigned clip_dn) {
  const int dx = (x & 1) == 0 ? 2 : -2, dy = (y & 1) == 0 ? 2 : -2;  // towards the quad centre
  const int x2 = (x + dx >= 0 && x + dx < W) ? x + dx : x, y2 = (y + dy >= 0 && y + dy < H) ? y + dy : y;
  auto at = [&](int u, int v) -> unsigned { return raw[static_cast<std::size_t>(v) * W + u]; };
  const unsigned a = at(x, y), b = at(x2, y), c = at(x, y2), d = at(x2, y2);
  const unsigned hi = std::max(std::max(a, b), std::max(c, d));
  if (hi >= clip_dn) return static_cast<std::uint16_t>(hi);
  return static_cast<std::uint16_t>((9 * a + 3 * b + 3 * c + d + 8) >> 4);
}

inline void superpixel(const std::uint16_t* raw, int W, int H, int qx, int qy, const std::array<int, 4>& off,
                       unsigned clip_dn, std::uint16_t* rgb) {
  const int X = 2 * qx, Y = 2 * qy;
  auto at = [&](int o) -> unsigned { return raw[static_cast<std::size_t>(Y + (o >> 1)) * W + X + (o & 1)]; };
  const unsigned g1 = at(off[1]), g2 = at(off[2]);
  rgb[0] = bayer_corner(raw, W, H, X + (off[0] & 1), Y + (off[0] >> 1), clip_dn);
  rgb[1] = static_cast<std::uint16_t>(std::max(g1, g2) >= clip_dn ? std::max(g1, g2)
                                                                  : (g1 + g2 + static_cast<unsigned>((qx + qy) & 1)) >> 1);
  rgb[2] = bayer_corner(raw, W, H, X + (off[3] & 1), Y + (off[3] >> 1), clip_dn);
}
}  // namespace

int auto_stride_px(const calib::CameraModel& model, Cfa cfa, double max_spacing_deg) {
  if (!(max_spacing_deg > 0 && max_spacing_deg < 90))
    throw InvalidArgument("max_spacing_deg must be in (0, 90), got " + std::to_string(max_spacing_deg));
  const double cx = 0.5 * (model.width_px() - 1), cy = 0.5 * (model.height_px() - 1);
  const std::vector<Eigen::Vector3d> v = model.unproject({{cx, cy}, {cx + 1, cy}, {cx, cy + 1}});
  double spacing_deg = 0;
  for (int k = 1; k <= 2; ++k) {
    const double c = v[0].normalized().dot(v[static_cast<std::size_t>(k)].normalized());
    spacing_deg = std::max(spacing_deg, std::acos(std::clamp(c, -1.0, 1.0)) * 180 / std::numbers::pi);
  }
  if (!(spacing_deg > 0)) return 1;  // the model failed at its centre: no subsampling
  const double px = cfa == Cfa::None ? 1 : 2;
  int stride = 1;
  for (const int s : {2, 4})
    if (s * px * spacing_deg <= max_spacing_deg) stride = s;
  return stride;
}

Sampling sampling_from_string(const std::string& text) {
  if (text == "blocks") return Sampling::Blocks;
  if (text == "points") return Sampling::Points;
  throw InvalidArgument("unknown sampling '" + text + "' (blocks, points)");
}

const char* to_string(Sampling sampling) { return sampling == Sampling::Blocks ? "blocks" : "points"; }

Cfa cfa_from_string(const std::string& text) {
  for (const auto& [c, name] : kCfaNames)
    if (text == name) return c;
  throw InvalidArgument("unknown colour filter array '" + text + "' (none, RGGB, GRBG, GBRG, BGGR)");
}

const char* to_string(Cfa cfa) {
  for (const auto& [c, name] : kCfaNames)
    if (c == cfa) return name;
  return "?";
}

std::vector<BracketFrame> bin_bayer(const std::vector<BracketFrame>& raw, Cfa cfa, int x0, int y0, int x1, int y1,
                                    double clip_dn) {
  const std::array<int, 4> off = cfa_offsets(cfa);
  const unsigned clip = static_cast<unsigned>(std::clamp(std::ceil(clip_dn), 0.0, 65536.0));
  std::vector<BracketFrame> out;
  out.reserve(raw.size());
  for (const BracketFrame& f : raw) {
    if (f.image.channels != 1)
      throw InvalidArgument("Bayer frame '" + f.path + "' has " + std::to_string(f.image.channels) +
                            " channels (a raw mosaic has 1)");
    const int qw = f.image.width / 2, qh = f.image.height / 2;
    const int ex = x1 > 0 ? x1 : qw, ey = y1 > 0 ? y1 : qh;
    if (x0 < 0 || y0 < 0 || ex > qw || ey > qh || x0 >= ex || y0 >= ey)
      throw InvalidArgument("Bayer binning region [" + std::to_string(x0) + ", " + std::to_string(ex) + ") x [" +
                            std::to_string(y0) + ", " + std::to_string(ey) + ") is outside " + std::to_string(qw) +
                            "x" + std::to_string(qh) + " superpixels of '" + f.path + "'");
    BracketFrame b;
    b.exposure_s = f.exposure_s, b.gain = f.gain, b.path = f.path;
    b.image = Image16(ex - x0, ey - y0, 3);
    for (int y = y0; y < ey; ++y)
      for (int x = x0; x < ex; ++x)
        superpixel(f.image.data.data(), f.image.width, f.image.height, x, y, off, clip, b.image.pixel(x - x0, y - y0));
    out.push_back(std::move(b));
  }
  return out;
}

Vignetting binned_vignetting(const Vignetting& vignetting) {
  Vignetting b = vignetting;
  b.centre_px = (vignetting.centre_px - Eigen::Vector2d::Constant(0.5)) / 2;
  b.radius_px = vignetting.radius_px / 2;
  return b;
}

RadiometricModel binned_radiometry(const RadiometricModel& radiometry) {
  RadiometricModel b = radiometry;
  b.vignetting = binned_vignetting(radiometry.vignetting);
  return b;
}

void SkyTableOptions::validate() const {
  if (stride_px < 1 || stride_px > 16) throw InvalidArgument("sky table: stride_px out of [1, 16]: " + std::to_string(stride_px));
  if (boundary_subsamples < 1 || boundary_subsamples > 64)
    throw InvalidArgument("sky table: boundary_subsamples out of [1, 64]: " + std::to_string(boundary_subsamples));
  if (unproject_grid_px < 1 || unproject_grid_px > 64)
    throw InvalidArgument("sky table: unproject_grid_px out of [1, 64]: " + std::to_string(unproject_grid_px));
  if (!(std::isfinite(min_elevation_deg) && std::abs(min_elevation_deg) <= 90))
    throw InvalidArgument("sky table: min_elevation_deg out of [-90, 90]: " + format_value(min_elevation_deg));
  for (double e : horizon_elevation_deg)
    if (!(std::isfinite(e) && std::abs(e) <= 90))
      throw InvalidArgument("sky table: skyline elevation out of [-90, 90]: " + format_value(e));
}

Vector3d SkyTable::ray_enu(double x, double y) const { return rays_->at(scale_ * x + offset_, scale_ * y + offset_); }

double SkyTable::above_sky_mask_rad(const Vector3d& d) const {
  const double limit = std::max(options_.min_elevation_deg * kDeg, skyline_deg(options_.horizon_elevation_deg, d) * kDeg);
  return std::asin(std::clamp(d.z(), -1.0, 1.0)) - limit;
}

double SkyTable::coverage(std::size_t cell) const { return seen_sr_[cell] / dome_.cell(cell).solid_angle_sr; }

bool SkyTable::is_sample(int x, int y) const {
  const int s = options_.stride_px;
  if (blocks_) return x >= 0 && y >= 0 && x < block_w_ * s && y < block_h_ * s;
  return x >= 0 && y >= 0 && x < width_ && y < height_ && x % s == s / 2 && y % s == s / 2;
}

void SkyTable::sample_entries(int x, int y, std::vector<std::pair<int, float>>* out) const {
  out->clear();
  if (!is_sample(x, y)) return;
  const int s = options_.stride_px;
  const int lw = blocks_ ? block_w_ : (width_ - s / 2 + s - 1) / s;
  const std::size_t k = static_cast<std::size_t>(y / s) * lw + x / s;
  // A block's pixel holds 1 / s^2 of the block's mean.
  const float share = blocks_ ? 1.0f / static_cast<float>(s * s) : 1.0f;
  const std::int32_t cell = sample_cell_[k];
  if (cell >= 0) {
    out->emplace_back(cell, sample_weight_[k] * share);
  } else if (cell == -2) {
    const std::uint32_t pixel = blocks_ ? static_cast<std::uint32_t>(k) : static_cast<std::uint32_t>(y) * width_ + x;
    auto it = std::lower_bound(splits_.begin(), splits_.end(), pixel,
                               [](const Split& a, std::uint32_t p) { return a.pixel < p; });
    for (; it != splits_.end() && it->pixel == pixel; ++it) out->emplace_back(it->cell, it->weight_sr * share);
  }
}

namespace {
// The unprojection grid's spacing (px) and the boundary subsamples per side of a sample of
// sample_px imager pixels, from the lens's largest angle per pixel.
struct TableSampling {
  int spacing, subsamples;
};
TableSampling table_sampling(const calib::CameraModel& model, const SkyTableOptions& options, double sample_px) {
  // Bilinear ray interpolation errs in area by about (grid spacing in rad)^2: keep the exact
  // grid within 0.3 deg (5e-5 relative at 2048 px / 200 deg, where 4 px = 0.4 deg).
  int spacing = options.unproject_grid_px;
  int m = options.boundary_subsamples;
  double max_pixel_angle = 0;
  for (const auto& [x, y] : {std::pair{0.5, 0.5}, {0.5, 0.25}, {0.25, 0.5}, {0.75, 0.5}, {0.5, 0.75}}) {
    const double MW = model.width_px(), MH = model.height_px();
    const double q[4] = {x * MW, y * MH, x * MW + 1, y * MH};
    double v[6];
    calib::PointStatus st[2];
    model.unproject(q, 2, v, st);
    if (calib::has_value(st[0]) && calib::has_value(st[1]))
      max_pixel_angle = std::max(max_pixel_angle, std::acos(std::clamp(v[0] * v[3] + v[1] * v[4] + v[2] * v[5], -1.0, 1.0)));
  }
  if (max_pixel_angle > 0) {
    spacing = std::clamp(static_cast<int>(std::floor(0.3 * kDeg / max_pixel_angle)), 1, options.unproject_grid_px);
    // Boundary pieces go to the cell of their centre: keep pieces within 0.025 deg, so that
    // coarse lenses are split as finely as fine ones (error ~ piece size / cell size).
    m = std::clamp(static_cast<int>(std::ceil(sample_px * max_pixel_angle / (0.025 * kDeg))),
                   options.boundary_subsamples, 32);
  }
  return {spacing, m};
}
}  // namespace

SkyTable SkyTable::build(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam, const Dome& dome,
                         const SkyTableOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  options.validate();
  if (!R_enu_cam.allFinite() || (R_enu_cam.transpose() * R_enu_cam - Eigen::Matrix3d::Identity()).norm() > 1e-6 ||
      R_enu_cam.determinant() < 0)
    throw InvalidArgument("R_enu_cam is not a rotation (orthonormal, det +1)");
  const bool binned = options.cfa != Cfa::None;
  const int W = binned ? model.width_px() / 2 : model.width_px(), H = binned ? model.height_px() / 2 : model.height_px();
  const int s = options.stride_px;
  if (static_cast<double>(W) * H >= 4e9) throw InvalidArgument("sky table: imager too large");
  if (W < 1 || H < 1) throw InvalidArgument("sky table: imager too small for 2x2 superpixels");
  SkyTable t(model, dome);
  t.R_enu_cam_ = R_enu_cam;
  t.options_ = options;
  t.width_ = W, t.height_ = H;
  t.scale_ = binned ? 2 : 1, t.offset_ = binned ? 0.5 : 0;
  const std::size_t n = dome.size();
  t.seen_sr_.assign(n, 0);
  t.sh_integrals_.assign(n, {});
  const auto [spacing, m] = table_sampling(model, options, s * t.scale_);
  t.rays_ = std::make_shared<const RayGrid>(model, R_enu_cam, spacing);
  // Rays at table pixel positions (superpixel coordinates for a Bayer table).
  struct TableRays {
    const SkyTable& t;
    Vector3d at(double u, double v) const { return t.ray_enu(u, v); }
  } const grid{t};
  auto above_mask = [&t](const Vector3d& d) { return t.above_sky_mask_rad(d); };
  auto add_integrals = [&](int cell, const Vector3d& d, double w) {
    t.seen_sr_[cell] += w;
    const auto y = sh9_basis(d);
    for (int k = 0; k < 9; ++k) t.sh_integrals_[cell][k] += w * y[k];
  };

  // Point samples: pixel (kx s + s/2, ky s + s/2), footprint s x s centred on it. Blocks: the
  // block's pixels [kx s, kx s + s) x [ky s, ky s + s) (whole blocks only), centre between them.
  const bool blocks = options.sampling == Sampling::Blocks && s > 1;
  const int lw = blocks ? W / s : (W - s / 2 + s - 1) / s, lh = blocks ? H / s : (H - s / 2 + s - 1) / s;
  t.blocks_ = blocks;
  t.block_w_ = blocks ? lw : 0, t.block_h_ = blocks ? lh : 0;
  t.block_spans_.assign(blocks ? static_cast<std::size_t>(lh) : 0, {0, 0});
  t.sample_cell_.assign(static_cast<std::size_t>(lw) * lh, -1);
  t.sample_weight_.assign(static_cast<std::size_t>(lw) * lh, 0.0f);
  // The finest boundary piece: s / m rounded down to a power-of-two fraction of the footprint.
  double leaf = s;
  while (leaf > s / static_cast<double>(m) * (1 + 1e-9)) leaf *= 0.5;
  const double half = 0.5 * s;
  const double sample_at = blocks ? 0.5 * (s - 1) : s / 2;
  // The footprints' corner rays, a row above and a row below the samples: neighbours share
  // them (x + half of one sample is exactly x - half of the next, all multiples of 0.5).
  std::vector<Vector3d> top(static_cast<std::size_t>(lw) + 1), bottom(top.size());
  auto corner_row = [&](std::vector<Vector3d>& row, double y_edge) {
    for (int kx = 0; kx <= lw; ++kx) row[static_cast<std::size_t>(kx)] = grid.at(kx * s + sample_at - half, y_edge);
  };
  if (lh > 0) corner_row(bottom, sample_at - half);
  for (int ky = 0; ky < lh; ++ky) {
    const double y = ky * s + sample_at;
    std::swap(top, bottom);
    corner_row(bottom, y + half);
    Run run{0, 0, 0, 0};
    auto close_run = [&] {
      if (run.count) t.runs_.push_back(run);
      run.count = 0;
    };
    auto note_sample = [&](int kx) {
      if (!blocks) return;
      auto& span = t.block_spans_[static_cast<std::size_t>(ky)];
      if (span.second == span.first) span = {kx, kx + 1};
      else span.second = kx + 1;
    };
    for (int kx = 0; kx < lw; ++kx) {
      const double x = kx * s + sample_at;
      const std::size_t k = static_cast<std::size_t>(ky) * lw + kx;
      const Vector3d d = grid.at(x, y);
      const Vector3d c[4] = {top[kx], top[kx + 1], bottom[kx + 1], bottom[kx]};
      bool corners_valid = d.allFinite();
      double radius = 0;
      for (const auto& ci : c) {
        corners_valid = corners_valid && ci.allFinite();
        if (ci.allFinite() && d.allFinite()) radius = std::max(radius, std::acos(std::clamp(d.dot(ci), -1.0, 1.0)));
      }
      int cell = -1;
      bool interior = false;
      if (corners_valid) {
        const double mask_margin = above_mask(d);
        if (mask_margin < -radius * 1.01 - 1e-12) {  // wholly below the sky mask
          close_run();
          continue;
        }
        cell = dome.cell_of(d);
        interior = cell >= 0 && mask_margin > radius * 1.01 + 1e-12 &&
                   dome.distance_to_boundary_rad(d, cell) > radius * 1.01 + 1e-12;
      } else if (!d.allFinite() && std::none_of(c, c + 4, [](const Vector3d& v) { return v.allFinite(); })) {
        close_run();
        continue;  // wholly outside the lens's valid region
      }
      const std::uint32_t pixel = blocks ? static_cast<std::uint32_t>(k)
                                         : static_cast<std::uint32_t>(y) * W + static_cast<std::uint32_t>(x);
      if (interior) {
        note_sample(kx);
        const double w = quad_sr(c[0], c[1], c[2], c[3]);
        add_integrals(cell, d, w);
        t.sample_cell_[k] = cell;
        t.sample_weight_[k] = static_cast<float>(w);
        if (run.count == 0 || run.cell != static_cast<std::uint32_t>(cell)) {
          close_run();
          run = Run{pixel, static_cast<std::uint32_t>(t.weights_.size()), 0, static_cast<std::uint32_t>(cell)};
        }
        t.weights_.push_back(static_cast<float>(w));
        t.weights_z_.push_back(static_cast<float>(w * d.z()));
        ++run.count;
        ++t.stats_.samples;
        continue;
      }
      close_run();
      // Split: the footprint's pieces go to the cells of their centres.
      CellShares shares;
      split_footprint(grid, above_mask, add_integrals, dome, leaf, x - half, y - half, s, {c[0], c[1], c[2], c[3]}, shares);
      const int used = shares.used;
      if (used == 0) continue;
      note_sample(kx);
      t.sample_cell_[k] = -2;
      ++t.stats_.samples;
      ++t.stats_.boundary_samples;
      for (int slot = 0; slot < used; ++slot)
        t.splits_.push_back(Split{pixel, static_cast<std::uint32_t>(shares.id[slot]), static_cast<float>(shares.w[slot]),
                                  static_cast<float>(shares.wz[slot])});
    }
    close_run();
  }
  t.stats_.runs = t.runs_.size();
  t.stats_.build_s = seconds_since(t0);
  return t;
}

void SkyTable::reduce(const float* image, std::vector<Vector3d>* S, std::vector<double>* H_out, std::uint32_t* best_pixel,
                      float* best_value) const {
  S->assign(dome_.size(), Vector3d::Zero());
  std::vector<double>& H = *H_out;
  H.assign(dome_.size(), 0.0);
  // Point tables read the imager's pixels stride apart; block tables their block means, in turn.
  const std::uint32_t pixel_step = blocks_ ? 1u : static_cast<std::uint32_t>(options_.stride_px);
  const std::size_t step = 3 * static_cast<std::size_t>(pixel_step);
  float best = -1;
  std::size_t best_run = 0;
  for (std::size_t r = 0; r < runs_.size(); ++r) {
    const Run& run = runs_[r];
    const float* L = image + 3 * static_cast<std::size_t>(run.pixel);
    const float* w = weights_.data() + run.weight;
    const float* wz = weights_z_.data() + run.weight;
    // Two independent accumulator sets: the adds' latency, not memory, bound a single chain.
    float sr0 = 0, sg0 = 0, sb0 = 0, sr1 = 0, sg1 = 0, sb1 = 0, h0 = 0, h1 = 0, run_max = 0;
    std::uint32_t i = 0;
    for (; i + 1 < run.count; i += 2) {
      const float* p = L + i * step;
      const float* q = p + step;
      sr0 += w[i] * p[0], sg0 += w[i] * p[1], sb0 += w[i] * p[2];
      sr1 += w[i + 1] * q[0], sg1 += w[i + 1] * q[1], sb1 += w[i + 1] * q[2];
      h0 += wz[i] * (0.2126f * p[0] + 0.7152f * p[1] + 0.0722f * p[2]);
      h1 += wz[i + 1] * (0.2126f * q[0] + 0.7152f * q[1] + 0.0722f * q[2]);
      run_max = std::max(run_max, std::max(p[1], q[1]));
    }
    if (i < run.count) {
      const float* p = L + i * step;
      sr0 += w[i] * p[0], sg0 += w[i] * p[1], sb0 += w[i] * p[2];
      h0 += wz[i] * (0.2126f * p[0] + 0.7152f * p[1] + 0.0722f * p[2]);
      run_max = std::max(run_max, p[1]);
    }
    (*S)[run.cell] += Vector3d(static_cast<double>(sr0 + sr1), static_cast<double>(sg0 + sg1), static_cast<double>(sb0 + sb1));
    H[run.cell] += static_cast<double>(h0 + h1);
    if (run_max > best) best = run_max, best_run = r;
  }
  std::uint32_t best_split_pixel = 0;
  bool best_is_split = false;
  for (const Split& sp : splits_) {
    const float* p = image + 3 * static_cast<std::size_t>(sp.pixel);
    (*S)[sp.cell] += static_cast<double>(sp.weight_sr) * rgb_of(p);
    H[sp.cell] += static_cast<double>(sp.weight_z) * luminance_of(p);
    if (p[1] > best) best = p[1], best_split_pixel = sp.pixel, best_is_split = true;
  }
  std::uint32_t pixel = best_split_pixel;
  if (!best_is_split && !runs_.empty()) {
    const Run& run = runs_[best_run];
    for (std::uint32_t i = 0; i < run.count; ++i)
      if (image[3 * (run.pixel + i * pixel_step) + 1] == best) pixel = run.pixel + i * pixel_step;
  }
  *best_pixel = pixel;
  *best_value = best;
}

namespace {
// Per-channel means of each s x s block of a float RGB image (blocks_x x blocks_y, row spans
// only), into means (3 per block): the s rows added per element in registers (vectorised, the
// row count a constant for 2, 4, 8), then every s pixels folded. The sums' order is the plain
// loop's (0 + row 0 + row 1 ...; then pixel 0 + pixel 1 ...), so the means are bit for bit
// those of the first version, which added row by row into a memset accumulator (16-byte
// vectors, no AVX2 clone, 3.3x the frame's read floor with the reduction; bench_luminance).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
template <int N>
[[gnu::always_inline]] inline void add_rows_f_n(const float* const* rows_in, int count_rt, std::size_t n,
                                                float* __restrict acc) {
  typedef float F __attribute__((vector_size(32)));
  const int count = N > 0 ? N : count_rt;
  const float* rows[32];
  for (int j = 0; j < count; ++j) rows[j] = rows_in[j];
  std::size_t e = 0;
  for (; e + 16 <= n; e += 16) {
    F t0 = F{}, t1 = F{};
    for (int j = 0; j < count; ++j) {
      F r0, r1;
      std::memcpy(&r0, rows[j] + e, sizeof r0), std::memcpy(&r1, rows[j] + e + 8, sizeof r1);
      __builtin_prefetch(rows[j] + e + 256);
      t0 += r0, t1 += r1;
    }
    std::memcpy(acc + e, &t0, sizeof t0), std::memcpy(acc + e + 8, &t1, sizeof t1);
  }
  for (; e < n; ++e) {
    float t = 0;
    for (int j = 0; j < count; ++j) t += rows[j][e];
    acc[e] = t;
  }
}
[[gnu::always_inline]] inline void add_rows_f_impl(const float* const* rows, int count, std::size_t n, float* acc) {
  switch (count) {
    case 2: add_rows_f_n<2>(rows, count, n, acc); break;
    case 4: add_rows_f_n<4>(rows, count, n, acc); break;
    case 8: add_rows_f_n<8>(rows, count, n, acc); break;
    default: add_rows_f_n<0>(rows, count, n, acc); break;
  }
}
void add_rows_f_base(const float* const* rows, int count, std::size_t n, float* acc) {
  add_rows_f_impl(rows, count, n, acc);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx2"))) void add_rows_f_avx2(const float* const* rows, int count, std::size_t n, float* acc) {
  add_rows_f_impl(rows, count, n, acc);
}
#endif
#pragma GCC diagnostic pop
using AddRowsFFn = void (*)(const float* const*, int, std::size_t, float*);
AddRowsFFn choose_add_rows_f() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (detail::avx2_enabled()) return add_rows_f_avx2;
#endif
  return add_rows_f_base;
}

template <int S>
void fold_f(const float* __restrict a, int b0, int b1, int s_rt, float inv, float* __restrict out) {
  const int s = S > 0 ? S : s_rt;
  for (int b = b0; b < b1; ++b) {
    const float* p = a + 3 * static_cast<std::size_t>(b - b0) * s;
    float r = 0, g = 0, bl = 0;
    for (int i = 0; i < s; ++i) r += p[3 * i], g += p[3 * i + 1], bl += p[3 * i + 2];
    out[3 * b] = r * inv, out[3 * b + 1] = g * inv, out[3 * b + 2] = bl * inv;
  }
}

void block_means_f(const ImageF& image, int s, int bw, const std::vector<std::pair<int, int>>& spans,
                   std::vector<float>* means) {
  // Blocks outside the spans are not written: the table's runs and splits read only blocks inside.
  means->resize(3 * static_cast<std::size_t>(bw) * spans.size());
  const float inv = 1.0f / static_cast<float>(s * s);
  const AddRowsFFn add_rows = choose_add_rows_f();
  thread_local std::vector<float> acc;
  const float* rows[32];  // s <= 16
  for (std::size_t by = 0; by < spans.size(); ++by) {
    const auto [b0, b1] = spans[by];
    if (b1 <= b0) continue;
    const std::size_t e0 = 3 * static_cast<std::size_t>(b0) * s, n = 3 * static_cast<std::size_t>(b1 - b0) * s;
    if (acc.size() < n) acc.resize(n);
    for (int j = 0; j < s; ++j) rows[j] = image.pixel(0, static_cast<int>(by) * s + j) + e0;
    add_rows(rows, s, n, acc.data());
    float* out = means->data() + 3 * (by * static_cast<std::size_t>(bw));
    switch (s) {
      case 2: fold_f<2>(acc.data(), b0, b1, s, inv, out); break;
      case 4: fold_f<4>(acc.data(), b0, b1, s, inv, out); break;
      case 8: fold_f<8>(acc.data(), b0, b1, s, inv, out); break;
      default: fold_f<0>(acc.data(), b0, b1, s, inv, out); break;
    }
  }
}
}  // namespace

void SkyTable::accumulate(const ImageF& radiance, std::vector<Vector3d>* S, Peak* peak,
                          std::vector<double>* horizontal) const {
  if (radiance.width != width_ || radiance.height != height_ || radiance.channels != 3)
    throw InvalidArgument("sky radiance is " + std::to_string(radiance.width) + "x" + std::to_string(radiance.height) +
                          "x" + std::to_string(radiance.channels) + ", the sky table wants " + std::to_string(width_) +
                          "x" + std::to_string(height_) + "x3" +
                          (options_.cfa != Cfa::None ? " (Bayer superpixels: bin_bayer, then merge)" : ""));
  std::vector<double> H_local;
  std::vector<double>& H = horizontal ? *horizontal : H_local;
  std::uint32_t best_pixel = 0;
  float best = -1;
  if (!blocks_) {
    reduce(radiance.data.data(), S, &H, &best_pixel, &best);
  } else {
    thread_local std::vector<float> means;  // 3 MB at 2048 px, stride 4: fresh pages cost more than the fold
    block_means_f(radiance, options_.stride_px, block_w_, block_spans_, &means);
    std::uint32_t best_block = 0;
    reduce(means.data(), S, &H, &best_block, &best);
    // The peak: the brightest pixel (by G) of the brightest block, for the sun's search.
    const int s = options_.stride_px;
    const int bx = static_cast<int>(best_block % static_cast<std::uint32_t>(block_w_));
    const int by = static_cast<int>(best_block / static_cast<std::uint32_t>(block_w_));
    best = -1;
    for (int y = by * s; y < by * s + s; ++y)
      for (int x = bx * s; x < bx * s + s; ++x)
        if (radiance.pixel(x, y)[1] > best) best = radiance.pixel(x, y)[1], best_pixel = static_cast<std::uint32_t>(y) * width_ + x;
  }
  if (!peak) return;
  peak->value = best;
  peak->x = static_cast<int>(best_pixel % static_cast<std::uint32_t>(width_));
  peak->y = static_cast<int>(best_pixel / static_cast<std::uint32_t>(width_));
}

namespace {

// The mean DN of sample (x, y)'s footprint, [x - s/2, x + s/2] x [y - s/2, y + s/2] in imager
// coordinates: s + 1 pixels per axis, the two end ones at weight 1/2 (even s; odd s: s pixels at
// weight 1), each channel, rounded to the nearest DN. Any pixel at or above cut_dn makes that
// channel clipped (clip_dn). Pixels beyond the imager's edge are clamped to it. Integer sums in
// weights doubled per axis (ends 1, inside 2): exact, and 2-3x faster than doubles.
template <int C>
void footprint_mean_c(const Image16& image, int x, int y, int s, unsigned cut_dn, unsigned clip_dn, std::uint16_t* out) {
  const int W = image.width, H = image.height;
  const bool even = s % 2 == 0;
  const int n = even ? s + 1 : s, start = even ? -s / 2 : -(s - 1) / 2;
  std::uint32_t sum[C] = {}, hi[C] = {};
  const bool inside = x + start >= 0 && y + start >= 0 && x + start + n <= W && y + start + n <= H;
  for (int j = 0; j < n; ++j) {
    const std::uint32_t wy = (even && (j == 0 || j == n - 1)) ? 1 : 2;
    const int yy = inside ? y + start + j : std::clamp(y + start + j, 0, H - 1);
    const std::uint16_t* row = image.data.data() + static_cast<std::size_t>(yy) * W * C;
    for (int i = 0; i < n; ++i) {
      const std::uint32_t w = wy * ((even && (i == 0 || i == n - 1)) ? 1 : 2);
      const int xx = inside ? x + start + i : std::clamp(x + start + i, 0, W - 1);
      const std::uint16_t* p = row + static_cast<std::size_t>(xx) * C;
      for (int ch = 0; ch < C; ++ch) sum[ch] += w * p[ch], hi[ch] = std::max<std::uint32_t>(hi[ch], p[ch]);
    }
  }
  const std::uint32_t total = 4u * static_cast<std::uint32_t>(s) * static_cast<std::uint32_t>(s);
  for (int ch = 0; ch < C; ++ch)
    out[ch] = hi[ch] >= cut_dn ? static_cast<std::uint16_t>(std::min(clip_dn, 65535u))
                               : static_cast<std::uint16_t>(std::min<std::uint32_t>((sum[ch] + total / 2) / total, 65535u));
}
void footprint_mean(const Image16& image, int x, int y, int s, double cut_dn, unsigned clip_dn, std::uint16_t* out) {
  // DN are integers: a DN at or above cut_dn is one at or above its ceiling.
  const unsigned cut = static_cast<unsigned>(std::clamp(std::ceil(cut_dn), 0.0, 65536.0));
  if (image.channels == 3) footprint_mean_c<3>(image, x, y, s, cut, clip_dn, out);
  else footprint_mean_c<1>(image, x, y, s, cut, clip_dn, out);
}

// Point samples (one pixel each, as without block sums) for the samples within kPointBoxPx of
// the brightest footprint mean (by G): their indices (increasing) and their merge.
constexpr int kPointBoxPx = 64;
void box_point_samples(const std::vector<BracketFrame>& frames, const RadiometricModel& flat, const MergeOptions& merge,
                       const std::vector<std::uint32_t>& pixels, const std::vector<MergeResult>& merged, std::size_t n,
                       std::size_t T, std::vector<std::size_t>* box_idx, MergeResult* box_merged) {
  const int W = frames[0].image.width;
  float best = -1;
  std::size_t best_i = 0;
  double sum = 0;
  for (std::size_t t = 0; t < T; ++t) {
    const std::size_t p0 = n * t / T, p1 = n * (t + 1) / T;
    for (std::size_t i = p0; i < p1; ++i) {
      const float g = merged[t].radiance.data[3 * (i - p0) + 1];
      sum += static_cast<double>(g);
      if (g > best) best = g, best_i = i;
    }
  }
  // Only around a sun candidate: a peak 100x the mean (sun_detected asks 200x by default), so a
  // sky without a sun keeps footprint means everywhere.
  if (n == 0 || !(static_cast<double>(best) > 100 * sum / static_cast<double>(n))) return;
  const int bx = static_cast<int>(pixels[best_i] % static_cast<std::uint32_t>(W));
  const int by = static_cast<int>(pixels[best_i] / static_cast<std::uint32_t>(W));
  for (std::size_t i = 0; i < n; ++i) {
    const int x = static_cast<int>(pixels[i] % static_cast<std::uint32_t>(W)), y = static_cast<int>(pixels[i] / static_cast<std::uint32_t>(W));
    if (std::abs(x - bx) <= kPointBoxPx && std::abs(y - by) <= kPointBoxPx) box_idx->push_back(i);
  }
  std::vector<BracketFrame> compact(frames.size());
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const int c = frames[k].image.channels;
    compact[k].exposure_s = frames[k].exposure_s, compact[k].gain = frames[k].gain, compact[k].path = frames[k].path;
    compact[k].image = Image16(static_cast<int>(box_idx->size()), 1, c);
    for (std::size_t b = 0; b < box_idx->size(); ++b)
      for (int ch = 0; ch < c; ++ch)
        compact[k].image.data[b * c + ch] = frames[k].image.data[static_cast<std::size_t>(pixels[(*box_idx)[b]]) * c + ch];
  }
  merge_bracket(compact, flat, merge, *box_merged);
}

// Frames of the table's imager size, raw (1 channel) for a Bayer table, 1 or 3 channels else.
void check_bracket_frames(const std::vector<BracketFrame>& frames, int width, int height, Cfa cfa) {
  if (frames.empty()) throw InvalidArgument("empty bracket");
  const bool bayer = cfa != Cfa::None;
  for (const auto& f : frames)
    if (f.image.width != width || f.image.height != height ||
        (bayer ? f.image.channels != 1 : (f.image.channels != 1 && f.image.channels != 3)))
      throw InvalidArgument("bracket frame '" + f.path + "' is " + std::to_string(f.image.width) + "x" +
                            std::to_string(f.image.height) + "x" + std::to_string(f.image.channels) +
                            ", the sky table wants " + std::to_string(width) + "x" + std::to_string(height) +
                            (bayer ? std::string(" raw ") + to_string(cfa) + " (1 channel)" : " with 1 or 3 channels"));
}

// How accumulate_bracket reads its samples [p0, p1) of each frame into a compact bracket (one
// row): a pixel's value, a Bayer quad binned to RGB, or the footprint's mean.
struct SampleGather {
  enum Mode { kPixel, kBayerQuad, kFootprintMean } mode;
  int image_width;
  int stride_px;
  std::array<int, 4> quad;  // CFA offsets (kBayerQuad)
  unsigned clip_dn;
  double cut_dn;  // the merge's saturation cut (kFootprintMean)

  void run(const std::vector<BracketFrame>& frames, const std::vector<std::uint32_t>& pixels, std::size_t p0,
           std::size_t p1, std::vector<BracketFrame>& compact) const {
    compact.resize(frames.size());
    const auto W = static_cast<std::uint32_t>(image_width);
    for (std::size_t k = 0; k < frames.size(); ++k) {
      const int c = mode == kBayerQuad ? 3 : frames[k].image.channels;
      compact[k].exposure_s = frames[k].exposure_s, compact[k].gain = frames[k].gain, compact[k].path = frames[k].path;
      const int width = static_cast<int>(std::max<std::size_t>(p1 - p0, 1));
      if (compact[k].image.width != width || compact[k].image.channels != c) compact[k].image = Image16(width, 1, c);
      const std::uint16_t* src = frames[k].image.data.data();
      std::uint16_t* dst = compact[k].image.data.data();
      // One loop per mode: this runs per sample and exposure.
      if (mode == kBayerQuad) {  // each sample is a quad of the mosaic: gathered and binned in one step
        for (std::size_t i = p0; i < p1; ++i)
          superpixel(src, frames[k].image.width, frames[k].image.height, static_cast<int>(pixels[i] % W),
                     static_cast<int>(pixels[i] / W), quad, clip_dn, dst + 3 * (i - p0));
      } else if (mode == kFootprintMean) {
        for (std::size_t i = p0; i < p1; ++i)
          footprint_mean(frames[k].image, static_cast<int>(pixels[i] % W), static_cast<int>(pixels[i] / W), stride_px,
                         cut_dn, clip_dn, dst + static_cast<std::size_t>(c) * (i - p0));
      } else {
        for (std::size_t i = p0; i < p1; ++i)
          for (int ch = 0; ch < c; ++ch) dst[(i - p0) * c + ch] = src[static_cast<std::size_t>(pixels[i]) * c + ch];
      }
    }
  }
};

}  // namespace

namespace {

// --- Block means in one streaming pass --------------------------------------------------------
// Each block row is read once, row by row: a vertical pass adds each row's values into per-
// element sums and maxima (contiguous, vectorised), then a horizontal pass folds every s (RGB) or
// 2s (raw Bayer) columns into the block's per-channel means. A block channel with any pixel at or
// above the merge's saturation cut gets that pixel's value, so the merge sees it clipped there.
// The vertical pass in GCC/Clang vector extensions (as merge_bracket's kernel; gcc -O2's cheap
// vectoriser left the plain loop scalar: 6 ns per element, 7x the read floor, bench_luminance).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"
// rows[0..count): the block row's rows (of one plane); their per-element sums and maxima into
// sum and hi, kept in registers over all rows (one store per element, not one per row and
// element), in 32-byte vectors of 8 sums: a 64-byte generic vector under AVX2 (no AVX-512) is
// split badly by gcc and ran 40x slower (a micro-benchmark: 1.5 ms per 2048 x 2048 RGB frame
// at stride 4 with 8 lanes, 100 ms with 16 in one vector). Returns the largest value.
// N > 0: the row count at compile time (the loads' pointers stay in registers, the row loop
// unrolls). 16 elements a step, each row's next cache lines prefetched: the first version (8 a
// step, run-time count) stalled on its loads (perf: 62 % of its samples on the first use of a
// load) and ran at ~14 GB/s where the read floor reaches ~45.
template <int N>
[[gnu::always_inline]] inline std::uint16_t add_rows_n(const std::uint16_t* const* rows_in, int count_rt, std::size_t n,
                                                       std::uint32_t* __restrict sum, std::uint16_t* __restrict hi) {
  typedef std::uint16_t U __attribute__((vector_size(16)));
  typedef std::uint32_t V __attribute__((vector_size(32)));
  const int count = N > 0 ? N : count_rt;
  const std::uint16_t* rows[32];
  for (int j = 0; j < count; ++j) rows[j] = rows_in[j];
  U top = U{};
  std::size_t e = 0;
  for (; e + 16 <= n; e += 16) {
    V t0 = V{}, t1 = V{};
    U h0 = U{}, h1 = U{};
    for (int j = 0; j < count; ++j) {
      U r0, r1;
      std::memcpy(&r0, rows[j] + e, sizeof r0);
      std::memcpy(&r1, rows[j] + e + 8, sizeof r1);
      __builtin_prefetch(rows[j] + e + 512);
      t0 += __builtin_convertvector(r0, V), t1 += __builtin_convertvector(r1, V);
      h0 = r0 > h0 ? r0 : h0, h1 = r1 > h1 ? r1 : h1;
    }
    top = h0 > top ? h0 : top, top = h1 > top ? h1 : top;
    std::memcpy(sum + e, &t0, sizeof t0), std::memcpy(sum + e + 8, &t1, sizeof t1);
    std::memcpy(hi + e, &h0, sizeof h0), std::memcpy(hi + e + 8, &h1, sizeof h1);
  }
  std::uint16_t m = 0;
  for (int l = 0; l < 8; ++l) m = std::max(m, static_cast<std::uint16_t>(top[l]));
  for (; e < n; ++e) {
    std::uint32_t t = 0;
    std::uint16_t h = 0;
    for (int j = 0; j < count; ++j) t += rows[j][e], h = std::max(h, rows[j][e]);
    sum[e] = t, hi[e] = h, m = std::max(m, h);
  }
  return m;
}
[[gnu::always_inline]] inline std::uint16_t add_rows_impl(const std::uint16_t* const* rows, int count, std::size_t n,
                                                          std::uint32_t* __restrict sum, std::uint16_t* __restrict hi) {
  switch (count) {
    case 1: return add_rows_n<1>(rows, count, n, sum, hi);
    case 2: return add_rows_n<2>(rows, count, n, sum, hi);
    case 4: return add_rows_n<4>(rows, count, n, sum, hi);
    case 8: return add_rows_n<8>(rows, count, n, sum, hi);
    default: return add_rows_n<0>(rows, count, n, sum, hi);
  }
}
std::uint16_t add_rows_base(const std::uint16_t* const* rows, int count, std::size_t n, std::uint32_t* sum,
                            std::uint16_t* hi) {
  return add_rows_impl(rows, count, n, sum, hi);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx2"))) std::uint16_t add_rows_avx2(const std::uint16_t* const* rows, int count,
                                                            std::size_t n, std::uint32_t* sum, std::uint16_t* hi) {
  return add_rows_impl(rows, count, n, sum, hi);
}
#endif

// The horizontal fold, vectorised (power-of-two blocks, RGB or mono): per element k of a block
// row's vertical sums, Q[k] = the mean of elements k, k + C, ..., k + (s - 1) C rounded half to
// even, branch-free ((w + n/2 - 1 + parity) >> log2 n), or their maximum where that reaches the
// cut; the block's channel c is then Q[b s C + c]. The scalar fold (4 loads, adds and a
// branchy rounding per block and channel) took 2.5-6x the vertical pass (micro-benchmark).
// kMax: a value of the block row reaches the cut (else the maxima are not read); S > 0: s at
// compile time (the block loop unrolls).
template <bool kMax, int S>
[[gnu::always_inline]] inline void fold_q_t(const std::uint32_t* __restrict v, const std::uint16_t* __restrict h,
                                            std::size_t n_out, int s_rt, int C, int shift, unsigned cut,
                                            std::uint32_t* __restrict q) {
  typedef std::uint32_t V __attribute__((vector_size(32)));
  typedef std::uint16_t U __attribute__((vector_size(16)));
  const int s = S > 0 ? S : s_rt;
  const std::uint32_t half_m1 = (1u << shift) / 2 - 1;
  std::size_t k = 0;
  for (; k + 8 <= n_out; k += 8) {
    V t = V{};
    U m = U{};
    for (int i = 0; i < s; ++i) {
      V a;
      std::memcpy(&a, v + k + static_cast<std::size_t>(i) * C, sizeof a);
      t += a;
      if constexpr (kMax) {
        U b;
        std::memcpy(&b, h + k + static_cast<std::size_t>(i) * C, sizeof b);
        m = b > m ? b : m;
      }
    }
    V r = (t + half_m1 + ((t >> shift) & 1u)) >> shift;
    r = r > 65535u ? V{} + 65535u : r;
    if constexpr (kMax) {
      const V mw = __builtin_convertvector(m, V);
      r = mw >= cut ? mw : r;
    }
    std::memcpy(q + k, &r, sizeof r);
  }
  for (; k < n_out; ++k) {
    std::uint32_t t = 0;
    std::uint16_t m = 0;
    for (int i = 0; i < s; ++i) {
      t += v[k + static_cast<std::size_t>(i) * C];
      if constexpr (kMax) m = std::max(m, h[k + static_cast<std::size_t>(i) * C]);
    }
    const std::uint32_t r = std::min<std::uint32_t>((t + half_m1 + ((t >> shift) & 1u)) >> shift, 65535u);
    q[k] = kMax && m >= cut ? m : r;
  }
}
template <bool kMax>
[[gnu::always_inline]] inline void fold_q_s(const std::uint32_t* v, const std::uint16_t* h, std::size_t n_out, int s,
                                            int C, int shift, unsigned cut, std::uint32_t* q) {
  switch (s) {
    case 2: fold_q_t<kMax, 2>(v, h, n_out, s, C, shift, cut, q); break;
    case 4: fold_q_t<kMax, 4>(v, h, n_out, s, C, shift, cut, q); break;
    case 8: fold_q_t<kMax, 8>(v, h, n_out, s, C, shift, cut, q); break;
    default: fold_q_t<kMax, 0>(v, h, n_out, s, C, shift, cut, q); break;
  }
}
// h = nullptr: no value of the block row reaches the cut.
[[gnu::always_inline]] inline void fold_q_impl(const std::uint32_t* v, const std::uint16_t* h, std::size_t n_out, int s,
                                               int C, int shift, unsigned cut, std::uint32_t* q) {
  if (h) fold_q_s<true>(v, h, n_out, s, C, shift, cut, q);
  else fold_q_s<false>(v, h, n_out, s, C, shift, cut, q);
}
void fold_q_base(const std::uint32_t* v, const std::uint16_t* h, std::size_t n_out, int s, int C, int shift, unsigned cut,
                 std::uint32_t* q) {
  fold_q_impl(v, h, n_out, s, C, shift, cut, q);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx2"))) void fold_q_avx2(const std::uint32_t* v, const std::uint16_t* h, std::size_t n_out,
                                                 int s, int C, int shift, unsigned cut, std::uint32_t* q) {
  fold_q_impl(v, h, n_out, s, C, shift, cut, q);
}
#endif
using FoldQFn = void (*)(const std::uint32_t*, const std::uint16_t*, std::size_t, int, int, int, unsigned, std::uint32_t*);
FoldQFn choose_fold_q() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (detail::avx2_enabled()) return fold_q_avx2;
#endif
  return fold_q_base;
}

// The Bayer fold, vectorised (power-of-two s): a block row's two planes (even, odd raw rows) of
// vertical sums hold, per block, 2s elements with the quad's two columns alternating. Halving
// steps add neighbouring column pairs ((e0, e1) + (e2, e3) -> the even and odd sums of 4
// columns) until each block keeps one even and one odd sum per plane; then each channel takes
// its quad positions (G two), is rounded half to even as block_value does, and where its
// maximum reaches the cut takes that maximum. q: 3 planes of nb values (R, G, B). The scalar
// fold (fold_bayer) took 17 ns per block, 22x the raw bracket's read floor (bench_luminance).
#if defined(__clang__)
#define SKY_SHUFFLE2(a, b, ...) __builtin_shufflevector(a, b, __VA_ARGS__)
#else
#define SKY_SHUFFLE2(a, b, ...) __builtin_shuffle(a, b, decltype(a){__VA_ARGS__})
#endif
[[gnu::always_inline]] inline std::uint32_t round_half_even(std::uint32_t t, int shift) {
  if (shift == 0) return t;
  return (t + ((1u << shift) / 2 - 1) + ((t >> shift) & 1u)) >> shift;
}
template <typename T>
[[gnu::always_inline]] inline void halve_scalar(T* p, std::size_t from4, std::size_t len, bool max) {
  for (std::size_t k = from4; k + 4 <= len; k += 4) {
    const T a0 = max ? std::max(p[k], p[k + 2]) : static_cast<T>(p[k] + p[k + 2]);
    const T a1 = max ? std::max(p[k + 1], p[k + 3]) : static_cast<T>(p[k + 1] + p[k + 3]);
    p[k / 2] = a0, p[k / 2 + 1] = a1;
  }
}
[[gnu::always_inline]] inline void fold_bayer_v_impl(std::uint32_t* __restrict sum, std::uint16_t* __restrict hi,
                                                     std::size_t n, int s, bool any_clipped,
                                                     const std::array<int, 4>& quad, unsigned cut,
                                                     std::uint32_t* __restrict q) {
  typedef std::uint32_t V __attribute__((vector_size(32)));
  typedef std::uint16_t U __attribute__((vector_size(16)));
  const std::size_t nb = n / (2 * static_cast<std::size_t>(s));
  for (int plane = 0; plane < 2; ++plane) {
    std::uint32_t* p = sum + plane * n;
    std::uint16_t* h = hi + plane * n;
    for (std::size_t len = n; len > 2 * nb; len /= 2) {
      // In place: group g writes [8g, 8g + 8) after reading [16g, 16g + 16).
      std::size_t k = 0;
      for (; k + 16 <= len; k += 16) {
        V a, b;
        std::memcpy(&a, p + k, sizeof a), std::memcpy(&b, p + k + 8, sizeof b);
        const V r = SKY_SHUFFLE2(a, b, 0, 1, 4, 5, 8, 9, 12, 13) + SKY_SHUFFLE2(a, b, 2, 3, 6, 7, 10, 11, 14, 15);
        std::memcpy(p + k / 2, &r, sizeof r);
      }
      halve_scalar(p, k, len, false);
      if (!any_clipped) continue;
      k = 0;
      for (; k + 16 <= len; k += 16) {
        U a, b;
        std::memcpy(&a, h + k, sizeof a), std::memcpy(&b, h + k + 8, sizeof b);
        const U lo = SKY_SHUFFLE2(a, b, 0, 1, 4, 5, 8, 9, 12, 13), up = SKY_SHUFFLE2(a, b, 2, 3, 6, 7, 10, 11, 14, 15);
        const U r = lo > up ? lo : up;
        std::memcpy(h + k / 2, &r, sizeof r);
      }
      halve_scalar(h, k, len, true);
    }
  }
  // Quad position (dx + 2 dy) -> plane dy, column parity dx; R quad[0], G quad[1] + quad[2], B quad[3].
  auto at = [&](int pos) { return static_cast<std::size_t>(pos / 2) * n + static_cast<std::size_t>(pos % 2); };
  const std::size_t src[4] = {at(quad[0]), at(quad[1]), at(quad[2]), at(quad[3])};
  const int shift_rb = 2 * __builtin_ctz(static_cast<unsigned>(s)), shift_g = shift_rb + 1;
  const std::uint32_t hm_rb = shift_rb ? (1u << shift_rb) / 2 - 1 : 0u, pm_rb = shift_rb ? 1u : 0u;
  const std::uint32_t hm_g = (1u << shift_g) / 2 - 1;
  std::size_t b = 0;
  // Every other element of 16 (macros: a vector-returning lambda changes the ABI, -Wpsabi).
#define SKY_EVENS(x, out)                                                   \
  do {                                                                      \
    V a_, c_;                                                               \
    std::memcpy(&a_, (x), sizeof a_), std::memcpy(&c_, (x) + 8, sizeof c_); \
    out = SKY_SHUFFLE2(a_, c_, 0, 2, 4, 6, 8, 10, 12, 14);                  \
  } while (0)
#define SKY_EVENS_MAX(x, out)                                                          \
  do {                                                                                 \
    U a_, c_;                                                                          \
    std::memcpy(&a_, (x), sizeof a_), std::memcpy(&c_, (x) + 8, sizeof c_);            \
    out = __builtin_convertvector(SKY_SHUFFLE2(a_, c_, 0, 2, 4, 6, 8, 10, 12, 14), V); \
  } while (0)
  // 8 blocks at a time; reads reach 2 b + 17 elements into a plane (b + 9 <= nb keeps them inside).
  for (; b + 9 <= nb; b += 8) {
    V tr, tg, tg2, tb;
    SKY_EVENS(sum + src[0] + 2 * b, tr);
    SKY_EVENS(sum + src[1] + 2 * b, tg);
    SKY_EVENS(sum + src[2] + 2 * b, tg2);
    SKY_EVENS(sum + src[3] + 2 * b, tb);
    tg += tg2;
    V r = (tr + hm_rb + ((tr >> shift_rb) & pm_rb)) >> shift_rb;
    V g = (tg + hm_g + ((tg >> shift_g) & 1u)) >> shift_g;
    V bl = (tb + hm_rb + ((tb >> shift_rb) & pm_rb)) >> shift_rb;
    if (any_clipped) {
      V mr, mg, mg2, mb;
      SKY_EVENS_MAX(hi + src[0] + 2 * b, mr);
      SKY_EVENS_MAX(hi + src[1] + 2 * b, mg);
      SKY_EVENS_MAX(hi + src[2] + 2 * b, mg2);
      SKY_EVENS_MAX(hi + src[3] + 2 * b, mb);
      mg = mg2 > mg ? mg2 : mg;
      r = mr >= cut ? mr : r, g = mg >= cut ? mg : g, bl = mb >= cut ? mb : bl;
    }
    std::memcpy(q + b, &r, sizeof r), std::memcpy(q + nb + b, &g, sizeof g), std::memcpy(q + 2 * nb + b, &bl, sizeof bl);
  }
  for (; b < nb; ++b) {
    const std::size_t i = 2 * b;
    std::uint32_t t[3] = {sum[src[0] + i], sum[src[1] + i] + sum[src[2] + i], sum[src[3] + i]};
    const int sh[3] = {shift_rb, shift_g, shift_rb};
    for (int c = 0; c < 3; ++c) t[c] = round_half_even(t[c], sh[c]);
    if (any_clipped) {
      const std::uint32_t m[3] = {hi[src[0] + i], std::max(hi[src[1] + i], hi[src[2] + i]), hi[src[3] + i]};
      for (int c = 0; c < 3; ++c) t[c] = m[c] >= cut ? m[c] : t[c];
    }
    q[b] = t[0], q[nb + b] = t[1], q[2 * nb + b] = t[2];
  }
}
#undef SKY_EVENS
#undef SKY_EVENS_MAX
#undef SKY_SHUFFLE2
void fold_bayer_v_base(std::uint32_t* sum, std::uint16_t* hi, std::size_t n, int s, bool any_clipped,
                       const std::array<int, 4>& quad, unsigned cut, std::uint32_t* q) {
  fold_bayer_v_impl(sum, hi, n, s, any_clipped, quad, cut, q);
}
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
__attribute__((target("avx2"))) void fold_bayer_v_avx2(std::uint32_t* sum, std::uint16_t* hi, std::size_t n, int s,
                                                       bool any_clipped, const std::array<int, 4>& quad, unsigned cut,
                                                       std::uint32_t* q) {
  fold_bayer_v_impl(sum, hi, n, s, any_clipped, quad, cut, q);
}
#endif
using FoldBayerFn = void (*)(std::uint32_t*, std::uint16_t*, std::size_t, int, bool, const std::array<int, 4>&, unsigned,
                             std::uint32_t*);
FoldBayerFn choose_fold_bayer() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (detail::avx2_enabled()) return fold_bayer_v_avx2;
#endif
  return fold_bayer_v_base;
}
#pragma GCC diagnostic pop
using AddRowFn = std::uint16_t (*)(const std::uint16_t* const*, int, std::size_t, std::uint32_t*, std::uint16_t*);
AddRowFn choose_add_row() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  if (detail::avx2_enabled()) return add_rows_avx2;
#endif
  return add_rows_base;
}

bool scalar_block_folds() {
  const char* v = std::getenv("SKYSHADE_SCALAR_BLOCKS");
  return v && *v && std::string(v) != "0";
}

// The mean rounded half to even: rounding halves up biased every even-sized block by +1/8 DN
// on average (1.3e-4 of S_i at ~1000 DN in test_sky_cells' BracketPathEqualsMergeThenReduce).
// A power-of-two n (strides 2, 4, 8) divides by shifts: a division per block and channel was
// most of the pass's time at stride 2 (bench_luminance: 150 ms of a 190 ms bracket, loaded).
inline std::uint16_t block_value(std::uint32_t sum, std::uint32_t n, std::uint16_t hi, unsigned cut) {
  if (hi >= cut) return hi;
  std::uint32_t q, r2;
  if ((n & (n - 1)) == 0) {
    const int shift = __builtin_ctz(n);
    q = sum >> shift, r2 = 2 * (sum & (n - 1));
  } else {
    q = sum / n, r2 = 2 * (sum % n);
  }
  q += (r2 > n || (r2 == n && (q & 1u))) ? 1u : 0u;
  return static_cast<std::uint16_t>(std::min<std::uint32_t>(q, 65535u));
}

struct BlockMeans {
  int s;                       // block size in table pixels
  bool bayer;
  std::array<int, 4> quad;     // CFA offsets (Bayer)
  unsigned cut;                // the merge's saturation cut, DN
  AddRowFn add_row;
  FoldQFn fold_q;
  FoldBayerFn fold_bayer_v;
  bool scalar_folds;           // SKYSHADE_SCALAR_BLOCKS: the scalar folds, the vector ones' reference (tests)

  // Blocks [b0, b1) of a block row's vertical sums (C channels interleaved) into their means;
  // the maxima are folded only where some value in the row reaches the cut (S, C constant: the
  // folds unroll, 3-4x faster than with a run-time s).
  template <int C, int S>
  static void fold(const std::uint32_t* __restrict sum, const std::uint16_t* __restrict hi, int b0, int b1, int s_rt,
                   unsigned cut, bool any_clipped, std::uint16_t* __restrict out) {
    const int s = S > 0 ? S : s_rt;
    const std::uint32_t count = static_cast<std::uint32_t>(s * s);
    for (int b = b0; b < b1; ++b) {
      const std::size_t base = static_cast<std::size_t>(b - b0) * s * C;
      std::uint32_t t[C] = {};
      for (int i = 0; i < s; ++i)
        for (int c = 0; c < C; ++c) t[c] += sum[base + i * C + c];
      std::uint16_t m[C] = {};
      if (any_clipped)
        for (int i = 0; i < s; ++i)
          for (int c = 0; c < C; ++c) m[c] = std::max(m[c], hi[base + i * C + c]);
      for (int c = 0; c < C; ++c) out[static_cast<std::size_t>(b) * C + c] = block_value(t[c], count, m[c], cut);
    }
  }
  template <int C>
  void fold_c(const std::uint32_t* sum, const std::uint16_t* hi, int b0, int b1, bool any_clipped, std::uint16_t* out) const {
    switch (s) {
      case 2: fold<C, 2>(sum, hi, b0, b1, s, cut, any_clipped, out); break;
      case 4: fold<C, 4>(sum, hi, b0, b1, s, cut, any_clipped, out); break;
      case 8: fold<C, 8>(sum, hi, b0, b1, s, cut, any_clipped, out); break;
      default: fold<C, 0>(sum, hi, b0, b1, s, cut, any_clipped, out); break;
    }
  }

  // Block row `by` of `image`, blocks [b0, b1), into out (3 channels per block for Bayer, else the
  // image's), zero elsewhere untouched. sum / hi: scratch of at least 2 x the row's elements.
  void row(const Image16& image, int by, int b0, int b1, std::uint16_t* out, std::vector<std::uint32_t>& sum,
           std::vector<std::uint16_t>& hi) const {
    if (b1 <= b0) return;
    const int C = image.channels, W = image.width;
    const int px = bayer ? 2 * s : s;  // imager pixels per block side
    const std::size_t e0 = static_cast<std::size_t>(b0) * px * C, n = static_cast<std::size_t>(b1 - b0) * px * C;
    const int planes = bayer ? 2 : 1;  // Bayer: even and odd rows apart
    if (sum.size() < planes * n) sum.resize(planes * n), hi.resize(planes * n);
    std::uint16_t top = 0;
    const std::uint16_t* rows[32];  // px <= 32 (stride <= 16)
    for (int plane = 0; plane < planes; ++plane) {
      int count = 0;
      for (int j = plane; j < px; j += planes)
        rows[count++] = image.data.data() + (static_cast<std::size_t>(by) * px + j) * W * C + e0;
      top = std::max(top, add_row(rows, count, n, sum.data() + plane * n, hi.data() + plane * n));
    }
    if (!bayer) {
      if ((s & (s - 1)) == 0 && s > 1 && !scalar_folds) {
        // Vectorised: Q for every element that starts a block's channel run, then picked.
        const std::size_t n_out = n - static_cast<std::size_t>(s - 1) * C;
        thread_local std::vector<std::uint32_t> qbuf;  // one block row's folded means (~24 kB)
        if (qbuf.size() < n_out) qbuf.resize(n_out);
        fold_q(sum.data(), top >= cut ? hi.data() : nullptr, n_out, s, C, 2 * __builtin_ctz(static_cast<unsigned>(s)), cut, qbuf.data());
        if (C == 3) pick<3>(qbuf.data(), b0, b1, out);
        else pick<1>(qbuf.data(), b0, b1, out);
        return;
      }
      if (C == 3) fold_c<3>(sum.data(), hi.data(), b0, b1, top >= cut, out);
      else fold_c<1>(sum.data(), hi.data(), b0, b1, top >= cut, out);
      return;
    }
    if ((s & (s - 1)) == 0 && !scalar_folds) {
      const std::size_t nb = static_cast<std::size_t>(b1 - b0);
      thread_local std::vector<std::uint32_t> qbuf;  // R, G, B planes of the block row's means
      if (qbuf.size() < 3 * nb) qbuf.resize(3 * nb);
      fold_bayer_v(sum.data(), hi.data(), n, s, top >= cut, quad, cut, qbuf.data());
      std::uint16_t* o = out + 3 * static_cast<std::size_t>(b0);
      for (std::size_t b = 0; b < nb; ++b)
        o[3 * b] = static_cast<std::uint16_t>(qbuf[b]), o[3 * b + 1] = static_cast<std::uint16_t>(qbuf[nb + b]),
        o[3 * b + 2] = static_cast<std::uint16_t>(qbuf[2 * nb + b]);
      return;
    }
    switch (s) {
      case 1: fold_bayer<1>(sum.data(), hi.data(), n, b0, b1, top >= cut, out); break;
      case 2: fold_bayer<2>(sum.data(), hi.data(), n, b0, b1, top >= cut, out); break;
      case 4: fold_bayer<4>(sum.data(), hi.data(), n, b0, b1, top >= cut, out); break;
      default: fold_bayer<0>(sum.data(), hi.data(), n, b0, b1, top >= cut, out); break;
    }
  }

  // The vector fold's means (Q at every element) of blocks [b0, b1): each block's first C.
  template <int C>
  void pick(const std::uint32_t* __restrict qv, int b0, int b1, std::uint16_t* __restrict out) const {
    const std::size_t step = static_cast<std::size_t>(s) * C;
    std::uint16_t* o = out + static_cast<std::size_t>(b0) * C;
    for (std::size_t b = 0, nb = static_cast<std::size_t>(b1 - b0); b < nb; ++b)
      for (int c = 0; c < C; ++c) o[b * C + c] = static_cast<std::uint16_t>(qv[b * step + c]);
  }

  // A raw block row's two planes (even, odd rows) of vertical sums into R, G, B means: per quad
  // position first (constant pattern, unrolled), then per channel.
  template <int S>
  void fold_bayer(const std::uint32_t* __restrict sum, const std::uint16_t* __restrict hi, std::size_t n, int b0, int b1,
                  bool any_clipped, std::uint16_t* __restrict out) const {
    const int ss = S > 0 ? S : s, px = 2 * ss;
    int chan[4];  // channel of each position in the quad (dx + 2 dy): R 0, G 1, B 2
    chan[quad[0]] = 0, chan[quad[1]] = 1, chan[quad[2]] = 1, chan[quad[3]] = 2;
    const std::uint32_t count[3] = {static_cast<std::uint32_t>(ss * ss), static_cast<std::uint32_t>(2 * ss * ss),
                                    static_cast<std::uint32_t>(ss * ss)};
    for (int b = b0; b < b1; ++b) {
      const std::size_t base = static_cast<std::size_t>(b - b0) * px;
      std::uint32_t tq[4] = {0, 0, 0, 0};
      std::uint16_t mq[4] = {0, 0, 0, 0};
      for (int dy = 0; dy < 2; ++dy) {
        const std::uint32_t* p = sum + dy * n + base;
        for (int i = 0; i < px; i += 2) tq[2 * dy] += p[i], tq[2 * dy + 1] += p[i + 1];
        if (any_clipped) {
          const std::uint16_t* h = hi + dy * n + base;
          for (int i = 0; i < px; i += 2) mq[2 * dy] = std::max(mq[2 * dy], h[i]), mq[2 * dy + 1] = std::max(mq[2 * dy + 1], h[i + 1]);
        }
      }
      std::uint32_t t[3] = {0, 0, 0};
      std::uint16_t m[3] = {0, 0, 0};
      for (int q = 0; q < 4; ++q) t[chan[q]] += tq[q], m[chan[q]] = std::max(m[chan[q]], mq[q]);
      for (int c = 0; c < 3; ++c) out[3 * static_cast<std::size_t>(b) + c] = block_value(t[c], count[c], m[c], cut);
    }
  }
};

}  // namespace

// Every pixel (stride 1, RGB or mono): the rows that hold samples merged in place into one
// frame-sized result (threads on disjoint rows, no gathered copy), then the table's float
// reduction, as merge-then-reduce. The gathered path cost 2.4x the two-stage one here: the copy
// into a compact bracket, a per-sample double reduction with vignetting, and, without a
// workspace, twice the fresh buffers (2.7x the page faults; bench_luminance, BENCHMARKS.md).
void SkyTable::accumulate_bracket_every_pixel(const std::vector<BracketFrame>& frames,
                                              const RadiometricModel& radiometry, const MergeOptions& merge,
                                              int threads, std::vector<Vector3d>* S_out, Peak* peak_out,
                                              std::vector<double>* horizontal, BracketWorkspace& ws,
                                              std::size_t* samples_merged, std::size_t* samples_clipped) const {
  const auto t0 = std::chrono::steady_clock::now();
  const int W = width_, Hpx = height_;
  // Rows with samples: runs and splits are in row order.
  int y_first = Hpx, y_last = -1;
  for (const Run& run : runs_) y_first = std::min(y_first, static_cast<int>(run.pixel / W)), y_last = std::max(y_last, static_cast<int>(run.pixel / W));
  for (const Split& sp : splits_) y_first = std::min(y_first, static_cast<int>(sp.pixel / W)), y_last = std::max(y_last, static_cast<int>(sp.pixel / W));
  ws.merged.resize(1);
  MergeResult& m = ws.merged[0];
  if (m.radiance.width != W || m.radiance.height != Hpx || m.radiance.channels != 3) m.radiance = ImageF(W, Hpx, 3);
  m.clipped.resize(m.radiance.pixel_count());
  m.dark.resize(m.radiance.pixel_count());
  const int rows = std::max(0, y_last - y_first + 1);
  const int T = std::clamp(threads, 1, std::max(1, std::min(8, rows)));
  std::vector<std::string> errors(T);
  if (rows > 0)
    parallel_for(static_cast<std::size_t>(T), T, [&](std::size_t t) {
      try {
        merge_bracket_rows(frames, radiometry, merge, y_first + static_cast<int>(rows * t / T),
                           y_first + static_cast<int>(rows * (t + 1) / T), m);
      } catch (const std::exception& e) {
        errors[t] = e.what();
      }
    });
  for (const auto& e : errors)
    if (!e.empty()) throw InvalidArgument(e);
  const auto t1 = std::chrono::steady_clock::now();
  std::uint32_t best_pixel = 0;
  float best = -1;
  reduce(m.radiance.data.data(), S_out, horizontal, &best_pixel, &best);
  std::size_t clipped = 0;
  for (const Run& run : runs_)
    for (std::uint32_t i = 0; i < run.count; ++i) clipped += m.clipped[run.pixel + i];
  for (std::size_t k = 0; k < splits_.size(); ++k)
    if (k == 0 || splits_[k].pixel != splits_[k - 1].pixel) clipped += m.clipped[splits_[k].pixel];
  if (samples_merged) *samples_merged = stats_.samples;
  if (samples_clipped) *samples_clipped = clipped;
  if (peak_out) {
    Peak peak;
    if (stats_.samples > 0) {
      peak.value = best;
      peak.x = static_cast<int>(best_pixel % static_cast<std::uint32_t>(W));
      peak.y = static_cast<int>(best_pixel / static_cast<std::uint32_t>(W));
      peak.clipped = m.clipped[best_pixel] != 0;
    }
    *peak_out = peak;
  }
  ws.timings.gather_s = 0;
  ws.timings.merge_s = std::chrono::duration<double>(t1 - t0).count();
  ws.timings.reduce_s = seconds_since(t1);
}

namespace {

// A Bayer block's R (or B) mean is the mean of its own R pixels, whose centroid sits half a raw
// pixel (1 / (4 s) of a block) from the block's centre along each axis, towards the quad
// position's side; G's two are diagonal, so centred. Under a sky gradient that shift moved every
// cell's R and B by half a pixel against G: stride-2 blocks were 1.13x the every-superpixel RMS
// (whose 9:3:3:1 R/B interpolation is centred; bench_luminance). Bilinear interpolation towards
// the neighbouring blocks by 1 / (4 s) per axis puts the estimate back at the centre (x within
// each of the two rows, then y between them); a neighbour outside its row's span (not read) or
// clipped in every exposure leaves that axis unmoved. Reads the merged parts, writes the
// assembled image: rows are independent, so the threads' bands need no order.
struct BayerCentring {
  const std::vector<const float*>& rows;  // each block row's merged means (3 per block), as merged
  const std::vector<std::uint8_t>& clipped;  // bw x bh
  int bw, bh;
  const std::vector<std::pair<int, int>>& spans;
  float eps;            // 1 / (4 s)
  int dx[3], dy[3];     // per channel (R 0, B 2): the neighbour towards the block centre

  // Row by's R and B into out (the row's 3 x bw values, G and the rest already there).
  void row(int by, float* __restrict out) const {
    const std::uint8_t* k0 = clipped.data() + static_cast<std::size_t>(by) * bw;
    const auto [a0, e0] = spans[by];
    for (int c : {0, 2}) {
      const int by1 = by + dy[c], ddx = dx[c];
      const bool has1 = by1 >= 0 && by1 < bh;
      const float* v0 = rows[by] + c;
      const float* v1 = (has1 ? rows[by1] : rows[by]) + c;
      const std::uint8_t* k1 = has1 ? clipped.data() + static_cast<std::size_t>(by1) * bw : k0;
      const auto [a1, e1] = has1 ? spans[by1] : std::pair<int, int>{0, 0};
      for (int bx = a0; bx < e0; ++bx) {
        if (k0[bx]) continue;
        const int nx = bx + ddx;
        float x0 = v0[3 * bx];
        if (nx >= a0 && nx < e0 && !k0[nx]) x0 += eps * (v0[3 * nx] - x0);
        if (bx >= a1 && bx < e1 && !k1[bx]) {
          float x1 = v1[3 * bx];
          if (nx >= a1 && nx < e1 && !k1[nx]) x1 += eps * (v1[3 * nx] - x1);
          x0 += eps * (x1 - x0);
        }
        out[3 * bx + c] = x0;
      }
    }
  }
};

}  // namespace

void SkyTable::accumulate_bracket_blocks(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                         const MergeOptions& merge, int threads, std::vector<Vector3d>* S_out,
                                         Peak* peak_out, std::vector<double>* horizontal, BracketWorkspace& ws,
                                         std::size_t* samples_merged, std::size_t* samples_clipped) const {
  const auto t0 = std::chrono::steady_clock::now();
  const bool bayer = options_.cfa != Cfa::None;
  const int s = options_.stride_px, bw = block_w_, bh = block_h_;
  const int T = std::clamp(threads, 1, std::max(1, std::min(8, bh)));
  const double cut_dn = radiometry.saturation_dn - merge.saturation_margin * (radiometry.saturation_dn - radiometry.black_level_dn);
  const BlockMeans means{s, bayer, bayer ? cfa_offsets(options_.cfa) : std::array<int, 4>{},
                         static_cast<unsigned>(std::clamp(std::ceil(cut_dn), 0.0, 65536.0)), choose_add_row(),
                         choose_fold_q(), choose_fold_bayer(), scalar_block_folds()};
  // Vignetting at the block centres: table pixel (s bx + (s - 1) / 2, ...), shifted per part.
  RadiometricModel flat = radiometry;
  Vignetting& v = flat.vignetting;
  if (bayer) v = binned_vignetting(radiometry.vignetting);
  v.centre_px = (v.centre_px - Eigen::Vector2d::Constant(0.5 * (s - 1))) / s;
  v.radius_px /= s;
  if (bayer) {
    // A block's R and B means sit at their pixels' centroid, half a raw pixel (1 / (4 s) of a
    // block) off its centre towards their quad position: the falloff is undone there, before
    // BayerCentring moves them to the centre (at the centre it left a first-order error of half
    // a pixel's falloff gradient: 0.2 % at the edge of a 512 px fisheye, test_sky_cells).
    const std::array<int, 4> quad = cfa_offsets(options_.cfa);
    for (const auto& [c, pos] : {std::pair{0, quad[0]}, std::pair{2, quad[3]}})
      v.channel_shift_px[static_cast<std::size_t>(c)] = Eigen::Vector2d(pos % 2 - 0.5, pos / 2 - 0.5) / (2.0 * s);
  }
  // The merge's noise model for a mean of N = s^2 pixels (R and B; G has 2 s^2 in a Bayer
  // block, so its noise is overstated by sqrt 2, as the G of a superpixel already was): read
  // noise / sqrt N, shot variance / N (electrons per DN x N); the mean's rounding stays 1/12 DN^2.
  // So the noise floor and the outlier test judge a block by its own noise, not a pixel's.
  flat.read_noise_dn /= s;
  flat.gain_e_per_dn *= static_cast<double>(s) * s;
  ws.merged.resize(T);
  ws.compact.resize(T);
  ws.block_sums.resize(T);
  ws.block_max.resize(T);
  std::vector<std::string> errors(T);
  std::vector<double> gather_s(T, 0), merge_s(T, 0);
  auto work = [&](int t) {
    try {
      const auto ta = std::chrono::steady_clock::now();
      const int r0 = bh * t / T, r1 = bh * (t + 1) / T;
      std::vector<BracketFrame>& compact = ws.compact[t];
      compact.resize(frames.size());
      for (std::size_t k = 0; k < frames.size(); ++k) {
        const int c = bayer ? 3 : frames[k].image.channels;
        compact[k].exposure_s = frames[k].exposure_s, compact[k].gain = frames[k].gain, compact[k].path = frames[k].path;
        if (compact[k].image.width != bw || compact[k].image.height != r1 - r0 || compact[k].image.channels != c)
          compact[k].image = Image16(bw, r1 - r0, c);
        for (int by = r0; by < r1; ++by)
          means.row(frames[k].image, by, block_spans_[by].first, block_spans_[by].second,
                    compact[k].image.pixel(0, by - r0), ws.block_sums[t], ws.block_max[t]);
      }
      const auto tb = std::chrono::steady_clock::now();
      RadiometricModel part = flat;
      part.vignetting.centre_px.y() -= r0;
      merge_bracket(compact, part, merge, ws.merged[t]);
      gather_s[t] = std::chrono::duration<double>(tb - ta).count();
      merge_s[t] = seconds_since(tb);
    } catch (const std::exception& e) {
      errors[t] = e.what();
    }
  };
  parallel_for(static_cast<std::size_t>(T), T, [&](std::size_t t) { work(static_cast<int>(t)); });
  for (const auto& e : errors)
    if (!e.empty()) throw InvalidArgument(e);
  const auto t1 = std::chrono::steady_clock::now();
  // The parts' block means as one image (blocks_x x blocks_y), the threads on their own bands;
  // a Bayer table's R and B moved to the block centres on the way (BayerCentring).
  const std::size_t nb = static_cast<std::size_t>(bw) * bh;
  ws.block_values.resize(3 * nb);
  ws.block_clipped.resize(nb);
  std::vector<const float*>& rows = ws.block_rows;
  rows.resize(static_cast<std::size_t>(bh));
  for (int t = 0; t < T; ++t) {
    const int r0 = bh * t / T, r1 = bh * (t + 1) / T;
    for (int by = r0; by < r1; ++by) rows[by] = ws.merged[t].radiance.pixel(0, by - r0);
    std::copy(ws.merged[t].clipped.begin(), ws.merged[t].clipped.end(),
              ws.block_clipped.begin() + static_cast<std::ptrdiff_t>(r0) * bw);
  }
  auto towards_centre = [](int pos, int axis) { return (axis == 0 ? pos % 2 : pos / 2) == 0 ? 1 : -1; };
  const std::array<int, 4> quad = bayer ? cfa_offsets(options_.cfa) : std::array<int, 4>{0, 1, 2, 3};
  const BayerCentring centring{rows, ws.block_clipped, bw, bh, block_spans_, 1.0f / (4.0f * static_cast<float>(s)),
                               {towards_centre(quad[0], 0), 0, towards_centre(quad[3], 0)},
                               {towards_centre(quad[0], 1), 0, towards_centre(quad[3], 1)}};
  const bool centre = bayer && options_.centre_bayer_blocks;
  parallel_for(static_cast<std::size_t>(T), T, [&](std::size_t t) {
    for (int by = bh * static_cast<int>(t) / T, r1 = bh * (static_cast<int>(t) + 1) / T; by < r1; ++by) {
      float* out = ws.block_values.data() + 3 * static_cast<std::size_t>(by) * bw;
      std::copy_n(rows[by], 3 * static_cast<std::size_t>(bw), out);
      if (centre) centring.row(by, out);
    }
  });
  std::vector<double> H_local;
  std::uint32_t best_block = 0;
  float best = -1;
  reduce(ws.block_values.data(), S_out, horizontal ? horizontal : &H_local, &best_block, &best);
  std::size_t clipped = 0;
  for (const Run& run : runs_)
    for (std::uint32_t i = 0; i < run.count; ++i) clipped += ws.block_clipped[run.pixel + i];
  for (std::size_t k = 0; k < splits_.size(); ++k)
    if (k == 0 || splits_[k].pixel != splits_[k - 1].pixel) clipped += ws.block_clipped[splits_[k].pixel];
  if (samples_merged) *samples_merged = static_cast<std::size_t>(stats_.samples);
  if (samples_clipped) *samples_clipped = clipped;
  if (peak_out) {
    // The brightest block, at its centre pixel (measure_sky_bracket finds the brightest pixel
    // of the block in the sun's full-resolution window).
    Peak peak;
    if (best >= 0 && stats_.samples > 0) {
      peak.value = best;
      peak.x = static_cast<int>(best_block % static_cast<std::uint32_t>(bw)) * s + s / 2;
      peak.y = static_cast<int>(best_block / static_cast<std::uint32_t>(bw)) * s + s / 2;
      peak.clipped = ws.block_clipped[best_block] != 0;
    }
    *peak_out = peak;
  }
  ws.timings.gather_s = *std::max_element(gather_s.begin(), gather_s.end());
  ws.timings.merge_s = *std::max_element(merge_s.begin(), merge_s.end());
  ws.timings.reduce_s = seconds_since(t1);
  (void)t0;
}

void SkyTable::accumulate_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                  const MergeOptions& merge, int threads, std::vector<Vector3d>* S_out,
                                  Peak* peak_out, std::vector<double>* horizontal,
                                  BracketWorkspace* workspace, std::size_t* samples_merged,
                                  std::size_t* samples_clipped, bool block_sums) const {
  std::vector<double> H_local;
  std::vector<double>& H = horizontal ? *horizontal : H_local;
  BracketWorkspace local;
  BracketWorkspace& ws = workspace ? *workspace : local;
  check_bracket_frames(frames, model_.width_px(), model_.height_px(), options_.cfa);
  if (blocks_) {
    accumulate_bracket_blocks(frames, radiometry, merge, threads, S_out, peak_out, &H, ws, samples_merged, samples_clipped);
    return;
  }
  if (options_.stride_px == 1 && options_.cfa == Cfa::None) {
    accumulate_bracket_every_pixel(frames, radiometry, merge, threads, S_out, peak_out, &H, ws, samples_merged,
                                   samples_clipped);
    return;
  }
  accumulate_bracket_points(frames, radiometry, merge, threads, S_out, peak_out, &H, ws, samples_merged, samples_clipped,
                            block_sums);
}

namespace {

// A cursor over the per-thread merged parts of n gathered samples (part t holds samples
// [n t / T, n (t + 1) / T)), for samples visited in increasing order.
struct PartCursor {
  const std::vector<MergeResult>* parts;
  std::size_t n, T;
  std::size_t part = 0, start = 0, end = 0;
  const float* at(std::size_t i) {
    while (i >= end || i < start) {
      if (i < start) part = 0;
      else ++part;
      start = n * part / T, end = n * (part + 1) / T;
    }
    return (*parts)[part].radiance.data.data() + 3 * (i - start);
  }
};

}  // namespace

namespace {

// The falloff undone at a point sample after its merge (superpixel coordinates for a Bayer
// table). One falloff for all channels divides the sample's weights; per-channel falloffs act on
// the camera channels, before the colour matrix the merge applied, so the sample's RGB goes back
// through it (camera_to_rgb; the ND's diagonal commutes).
struct SampleFalloff {
  Vignetting at_samples;
  bool any = false, per_channel = false;
  Eigen::Matrix3d to_rgb = Eigen::Matrix3d::Identity(), to_camera = Eigen::Matrix3d::Identity();
  std::uint32_t W = 1;

  // The sample's RGB and luminance, and its S and horizontal weights f and fz, falloff undone.
  void apply(const float* L, std::uint32_t pixel, double& f, double& fz, Vector3d& rgb, double& y) const {
    if (per_channel) {
      const double x = pixel % W, yy = pixel / W;
      const Vector3d v(at_samples.at(x, yy, 0), at_samples.at(x, yy, 1), at_samples.at(x, yy, 2));
      rgb = to_rgb * (to_camera * rgb_of(L)).cwiseQuotient(v);
      y = Vector3d(0.2126, 0.7152, 0.0722).dot(rgb);
      return;
    }
    rgb = rgb_of(L);
    y = luminance_of(L);
    if (any) {
      const double v = at_samples.at(pixel % W, pixel / W);
      f /= v, fz /= v;
    }
  }
};

}  // namespace

// The sample pixels of a point table in table order: the runs', then the split samples' (each
// once). Returns how many belong to the runs.
std::size_t SkyTable::point_sample_pixels(std::vector<std::uint32_t>& pixels) const {
  pixels.clear();
  pixels.reserve(weights_.size() + splits_.size());
  for (const Run& run : runs_)
    for (std::uint32_t i = 0; i < run.count; ++i) pixels.push_back(run.pixel + i * options_.stride_px);
  const std::size_t interior = pixels.size();
  for (std::size_t k = 0; k < splits_.size(); ++k)
    if (k == 0 || splits_[k].pixel != splits_[k - 1].pixel) pixels.push_back(splits_[k].pixel);
  return interior;
}

void SkyTable::accumulate_bracket_points(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                         const MergeOptions& merge, int threads, std::vector<Vector3d>* S_out,
                                         Peak* peak_out, std::vector<double>* horizontal, BracketWorkspace& ws,
                                         std::size_t* samples_merged, std::size_t* samples_clipped,
                                         bool block_sums) const {
  std::vector<double>& H = *horizontal;
  const auto t_gather = std::chrono::steady_clock::now();
  const bool bayer = options_.cfa != Cfa::None;
  std::vector<std::uint32_t>& pixels = ws.pixels;
  const std::size_t interior = point_sample_pixels(pixels), n = pixels.size();
  // Merge the gathered samples as a compact bracket (one row per thread): the same per-pixel
  // merge as merge_bracket on the whole frame, on a quarter of the bytes at stride 2. Vignetting
  // is applied afterwards, at the samples' own positions.
  RadiometricModel flat = radiometry;
  flat.vignetting.clear();
  const std::array<int, 4> quad = bayer ? cfa_offsets(options_.cfa) : std::array<int, 4>{};
  const unsigned clip_dn = static_cast<unsigned>(std::clamp(std::ceil(radiometry.saturation_dn), 0.0, 65536.0));
  // Footprint means (see BracketMeasureOptions::block_sums): a footprint is clipped in an exposure
  // when any of its pixels reaches the merge's saturation cut.
  const bool blocks = block_sums && !bayer && options_.stride_px > 1;
  const double cut_dn = radiometry.saturation_dn - merge.saturation_margin * (radiometry.saturation_dn - radiometry.black_level_dn);
  const int T = std::clamp(threads, 1, 8);
  ws.merged.resize(T);
  ws.compact.resize(T);
  std::vector<MergeResult>& merged = ws.merged;
  // (merge_bracket applies camera_to_rgb and scale: the sums come back in RGB.)
  std::vector<std::string> errors(T);
  const SampleGather gather{bayer ? SampleGather::kBayerQuad : blocks ? SampleGather::kFootprintMean : SampleGather::kPixel,
                            width_, options_.stride_px, quad, clip_dn, cut_dn};
  std::vector<double> gather_s(T, 0), merge_s(T, 0);
  const double list_s = seconds_since(t_gather);
  auto work = [&](int t) {
    try {
      const auto ta = std::chrono::steady_clock::now();
      std::vector<BracketFrame>& compact = ws.compact[t];
      gather.run(frames, pixels, n * t / T, n * (t + 1) / T, compact);
      const auto tb = std::chrono::steady_clock::now();
      merge_bracket(compact, flat, merge, merged[t]);
      gather_s[t] = std::chrono::duration<double>(tb - ta).count();
      merge_s[t] = seconds_since(tb);
    } catch (const std::exception& e) {
      errors[t] = e.what();
    }
  };
  parallel_for(static_cast<std::size_t>(T), T, [&](std::size_t t) { work(static_cast<int>(t)); });
  for (const auto& e : errors)
    if (!e.empty()) throw InvalidArgument(e);
  ws.timings.gather_s = list_s + *std::max_element(gather_s.begin(), gather_s.end());
  ws.timings.merge_s = *std::max_element(merge_s.begin(), merge_s.end());
  const auto t_reduce = std::chrono::steady_clock::now();
  if (samples_merged) *samples_merged = n;
  if (samples_clipped) {
    *samples_clipped = 0;
    for (int t = 0; t < T; ++t)
      if (n * (t + 1) / T > n * t / T) *samples_clipped += merged[t].clipped_pixels;  // an empty part merged one dummy
  }
  SampleFalloff falloff;
  falloff.at_samples = bayer ? binned_vignetting(radiometry.vignetting) : radiometry.vignetting;
  falloff.any = !radiometry.vignetting.empty();
  falloff.per_channel = falloff.any && radiometry.vignetting.per_channel() && (bayer || frames.front().image.channels == 3);
  if (falloff.per_channel) falloff.to_rgb = radiometry.camera_to_rgb, falloff.to_camera = falloff.to_rgb.inverse();
  falloff.W = static_cast<std::uint32_t>(width_);
  const int W = width_;
  S_out->assign(dome_.size(), Vector3d::Zero());
  H.assign(dome_.size(), 0.0);
  Peak best;
  PartCursor cursor{&merged, n, static_cast<std::size_t>(T)};
  cursor.end = n / T;
  // Footprint means around the brightest sample (the sun, if any) are replaced by point samples
  // within kPointBoxPx: measure_sun takes the sun out sample by sample from the full-resolution
  // window's pixel at each sample, which a footprint mean (the sun's light spread over its
  // neighbours' footprints) would not match.
  std::vector<std::size_t> box_idx;
  MergeResult box_merged;
  if (blocks) {
    box_point_samples(frames, flat, merge, pixels, merged, n, T, &box_idx, &box_merged);
  }
  auto value_at = [&](std::size_t i, bool* clipped) -> const float* {
    if (!box_idx.empty()) {
      const auto it = std::lower_bound(box_idx.begin(), box_idx.end(), i);
      if (it != box_idx.end() && *it == i) {
        const std::size_t k = static_cast<std::size_t>(it - box_idx.begin());
        *clipped = box_merged.clipped[k] != 0;
        return box_merged.radiance.data.data() + 3 * k;
      }
    }
    const float* L = cursor.at(i);
    *clipped = merged[cursor.part].clipped[i - cursor.start] != 0;
    return L;
  };
  // The brightest sample: by G, or for a Bayer table by its brightest channel. A superpixel's R
  // and B are interpolated 9:3:3:1 from its neighbour quads, its G is its own quad's: at stride
  // > 1 the sun's quad is a sample one time in s^2, and otherwise only the R or B of a neighbour
  // sample holds its light (a sun of 1 raw px was missed, and that light left in the cells).
  // measure_sky_bracket moves the peak to the window's brightest pixel nearby (move_peak_to_window).
  auto consider = [&](const float* L, std::uint32_t pixel, bool clipped) {
    const float v = bayer ? std::max(L[1], std::max(L[0], L[2])) : L[1];
    if (v > best.value) {
      best.value = v, best.x = static_cast<int>(pixel % W), best.y = static_cast<int>(pixel / W);
      best.clipped = clipped;
    }
  };
  std::size_t i = 0;
  for (const Run& run : runs_) {
    const float* w = weights_.data() + run.weight;
    const float* wz = weights_z_.data() + run.weight;
    double sr = 0, sg = 0, sb = 0, h = 0;
    for (std::uint32_t k = 0; k < run.count; ++k, ++i) {
      bool clipped = false;
      const float* L = value_at(i, &clipped);
      double f = static_cast<double>(w[k]), fz = static_cast<double>(wz[k]), y = 0;
      Vector3d rgb;
      falloff.apply(L, pixels[i], f, fz, rgb, y);
      sr += f * rgb[0], sg += f * rgb[1], sb += f * rgb[2];
      h += fz * y;
      consider(L, pixels[i], clipped);
    }
    (*S_out)[run.cell] += Vector3d(sr, sg, sb);
    H[run.cell] += h;
  }
  std::size_t j = interior;
  for (std::size_t k = 0; k < splits_.size(); ++k) {
    if (k > 0 && splits_[k].pixel != splits_[k - 1].pixel) ++j;
    bool clipped = false;
    const float* L = value_at(j, &clipped);
    double f = static_cast<double>(splits_[k].weight_sr), fz = static_cast<double>(splits_[k].weight_z), y = 0;
    Vector3d rgb;
    falloff.apply(L, splits_[k].pixel, f, fz, rgb, y);
    (*S_out)[splits_[k].cell] += f * rgb;
    H[splits_[k].cell] += fz * y;
    consider(L, splits_[k].pixel, clipped);
  }
  if (peak_out) *peak_out = best;
  ws.timings.reduce_s = seconds_since(t_reduce);
}

double clear_sky_direct_normal_lux(double sun_elevation_deg) {
  if (!(sun_elevation_deg > 0)) return 0;
  const double z = 90 - sun_elevation_deg;
  const double air_mass = 1 / (std::cos(z * kDeg) + 0.50572 * std::pow(96.07995 - z, -1.6364));
  return 1353 * std::pow(0.7, std::pow(air_mass, 0.678)) * 93;
}

namespace {

struct WindowPixel {
  int x, y;
  Vector3d dir;    // ENU
  double sr;       // pixel solid angle
  double chi;      // angle from the sun
  double phi;      // position angle around the sun
};

// The sun is a peak far above the mean sky, or one clipped in every exposure well above it.
bool sun_detected(const SkyTable::Peak& peak, double mean_sky, const SunMeasureOptions& options) {
  if (peak.x < 0) return false;
  const double ratio = peak.clipped ? options.detect_ratio_clipped : options.detect_ratio;
  return static_cast<double>(peak.value) > ratio * std::max(mean_sky, 1e-30);
}

// A window of radiance in image coordinates (the whole image, or a crop around the sun).
struct RadianceWindow {
  const ImageF* image;
  int x0 = 0, y0 = 0;
  const std::vector<std::uint8_t>* clipped = nullptr;  // same size as image, or null
  bool contains(int x, int y) const { return x >= x0 && y >= y0 && x < x0 + image->width && y < y0 + image->height; }
  std::size_t index(int x, int y) const { return static_cast<std::size_t>(y - y0) * image->width + (x - x0); }
  const float* pixel(int x, int y) const { return image->pixel(x - x0, y - y0); }
  bool is_clipped(int x, int y) const { return clipped && (*clipped)[index(x, y)]; }
};

// Finds, measures and takes out the sun around `peak` (image coordinates, inside win);
// S (seen sums per cell) gets the fill instead of the sun.
void measure_sun(const SkyTable& table, const RadianceWindow& win, const SkyTable::Peak& peak, double mean_sky,
                 const SunMeasureOptions& options, std::vector<Vector3d>* S_out, std::vector<double>* H_out,
                 SunEstimate* sun_out) {
  SunEstimate& sun = *sun_out;
  std::vector<Vector3d>& S = *S_out;
  std::vector<double>& H = *H_out;
  auto Y = [&](int x, int y) { return luminance_of(win.pixel(x, y)); };
  // Each pixel's ray and solid angle (from its corners) through the table's ray grid: exact
  // unprojection of every window pixel cost ~5 splined unprojections per pixel (most of the
  // per-frame sun time) for a direction change below 0.001 deg.
  auto unproject_pixels = [&](const std::vector<std::pair<int, int>>& px, std::vector<WindowPixel>* result) {
    result->clear();
    result->reserve(px.size());
    for (const auto& [x, y] : px) {
      const Vector3d d = table.ray_enu(x, y);
      const Vector3d c0 = table.ray_enu(x - 0.5, y - 0.5), c1 = table.ray_enu(x + 0.5, y - 0.5);
      const Vector3d c2 = table.ray_enu(x + 0.5, y + 0.5), c3 = table.ray_enu(x - 0.5, y + 0.5);
      if (d.allFinite() && c0.allFinite() && c1.allFinite() && c2.allFinite() && c3.allFinite())
        result->push_back({x, y, d, quad_sr(c0, c1, c2, c3), 0, 0});
    }
  };
  // Flood the disc (or clipped blob) from the peak above the geometric mean of peak and sky.
  const double threshold = std::sqrt(static_cast<double>(peak.value) * std::max(mean_sky, 1e-30));
  std::vector<std::uint8_t> visited(win.image->pixel_count(), 0);
  std::vector<std::pair<int, int>> blob;
  std::deque<std::pair<int, int>> queue{{peak.x, peak.y}};
  visited[win.index(peak.x, peak.y)] = 1;
  // Only through pixels that see sky (a camera pointing down must not find a sun in the ground)
  // and within max_blob_radius_deg of the peak.
  const Vector3d peak_dir = table.ray_enu(peak.x, peak.y);
  const double cos_max = std::cos(options.max_blob_radius_deg * kDeg);
  auto in_sky = [&](int x, int y) {
    const Vector3d d = table.ray_enu(x, y);
    return d.allFinite() && table.above_sky_mask_rad(d) >= 0 && d.dot(peak_dir) >= cos_max;
  };
  if (!peak_dir.allFinite() || !in_sky(peak.x, peak.y)) return;
  while (!queue.empty()) {
    const auto [x, y] = queue.front();
    queue.pop_front();
    blob.emplace_back(x, y);
    for (const auto& [dx, dy] : {std::pair{1, 0}, {-1, 0}, {0, 1}, {0, -1}}) {
      const int nx = x + dx, ny = y + dy;
      if (!win.contains(nx, ny)) continue;
      const std::size_t k = win.index(nx, ny);
      if (visited[k] || !(Y(nx, ny) > threshold) || !in_sky(nx, ny)) continue;
      visited[k] = 1;
      queue.emplace_back(nx, ny);
    }
  }
  std::vector<WindowPixel> disc;
  unproject_pixels(blob, &disc);
  if (!disc.empty()) {
    for (const auto& p : disc) sun.clipped = sun.clipped || win.is_clipped(p.x, p.y);
    Vector3d centroid = Vector3d::Zero();
    for (const auto& p : disc) centroid += (sun.clipped ? 1.0 : Y(p.x, p.y)) * p.sr * p.dir;
    sun.dir_enu = centroid.normalized();
    double blob_radius = 0, pixel_angle = 0;
    for (const auto& p : disc) {
      blob_radius = std::max(blob_radius, std::acos(std::clamp(sun.dir_enu.dot(p.dir), -1.0, 1.0)));
      pixel_angle = std::max(pixel_angle, std::sqrt(p.sr));
    }
    // A bright patch that fills the search radius (a reflection, a cloud edge lit from behind, a
    // bright ground seen below a tilted camera) is not the sun: leave the cells as measured.
    if (blob_radius > 0.9 * options.max_blob_radius_deg * kDeg) {
      sun = SunEstimate{};
      return;
    }
    const double r_excl = std::max(blob_radius + 0.5 * pixel_angle, options.sun_radius_deg * kDeg) + options.margin_deg * kDeg;
    const double r_ring = options.annulus_factor * r_excl;
    // Window: every pixel within r_ring, found around the centroid's pixel.
    double sum_x = 0, sum_y = 0, sum_w = 0;
    for (const auto& p : disc) {
      const double w = (sun.clipped ? 1.0 : Y(p.x, p.y)) * p.sr;
      sum_x += w * p.x, sum_y += w * p.y, sum_w += w;
    }
    sun.centroid_px = {sum_x / sum_w, sum_y / sum_w};
    const int half = static_cast<int>(std::ceil(r_ring / pixel_angle * 1.5)) + 2;
    std::vector<std::pair<int, int>> window;
    for (int y = std::max(win.y0, int(sun.centroid_px.y()) - half); y <= std::min(win.y0 + win.image->height - 1, int(sun.centroid_px.y()) + half); ++y)
      for (int x = std::max(win.x0, int(sun.centroid_px.x()) - half); x <= std::min(win.x0 + win.image->width - 1, int(sun.centroid_px.x()) + half); ++x)
        window.emplace_back(x, y);
    std::vector<WindowPixel> pixels;
    unproject_pixels(window, &pixels);
    const Vector3d e1 = (std::abs(sun.dir_enu.z()) < 0.9 ? Vector3d::UnitZ() : Vector3d::UnitX()).cross(sun.dir_enu).normalized();
    const Vector3d e2 = sun.dir_enu.cross(e1);
    // Fill model per channel, fitted on the ring: L = c0 + c1 chi + c2 chi cos(phi) + c3 chi sin(phi).
    Eigen::Matrix4d A = Eigen::Matrix4d::Zero();
    Eigen::Matrix<double, 4, 3> b = Eigen::Matrix<double, 4, 3>::Zero();
    int ring_count = 0;
    for (auto& p : pixels) {
      p.chi = std::acos(std::clamp(sun.dir_enu.dot(p.dir), -1.0, 1.0));
      p.phi = std::atan2(p.dir.dot(e2), p.dir.dot(e1));
      if (p.chi < r_excl || p.chi > r_ring || win.is_clipped(p.x, p.y)) continue;
      const Eigen::Vector4d f(1, p.chi, p.chi * std::cos(p.phi), p.chi * std::sin(p.phi));
      const float* L = win.pixel(p.x, p.y);
      A += f * f.transpose();
      b += f * rgb_of(L).transpose();
      ++ring_count;
    }
    Eigen::Matrix<double, 4, 3> coeffs = Eigen::Matrix<double, 4, 3>::Zero();
    if (ring_count >= 12) {
      coeffs = A.ldlt().solve(b);
    } else if (ring_count > 0) {
      coeffs.row(0) = b.row(0) / A(0, 0);  // too few ring pixels: a constant
    }
    if (!coeffs.allFinite()) coeffs.setZero();
    std::vector<std::pair<int, float>> entries;
    double energy = 0;
    for (const auto& p : pixels) {
      if (p.chi >= r_excl) continue;
      const Eigen::Vector4d f(1, p.chi, p.chi * std::cos(p.phi), p.chi * std::sin(p.phi));
      const Eigen::Vector3d fill = (coeffs.transpose() * f).cwiseMax(0.0);
      const float* L = win.pixel(p.x, p.y);
      const Vector3d here = rgb_of(L);
      energy += (luminance_of(L) - fill.dot(Vector3d(0.2126, 0.7152, 0.0722))) * p.sr * std::cos(p.chi);
      ++sun.pixels;
      sun.filled_sr += p.sr;
      table.sample_entries(p.x, p.y, &entries);
      const double dY = fill.dot(Vector3d(0.2126, 0.7152, 0.0722)) - luminance_of(L);
      for (const auto& [cell, w] : entries) {
        S[cell] += static_cast<double>(w) * (fill - here);
        H[cell] += static_cast<double>(w) * p.dir.z() * dY;
      }
    }
    sun.visible = true;
    sun.centroid_px = table.imager_px(sun.centroid_px.x(), sun.centroid_px.y());  // reported in imager pixels
    sun.exclusion_radius_deg = r_excl / kDeg;
    sun.illuminance_lux = std::max(0.0, energy);
    if (sun.clipped) {
      // The measured energy is only a lower bound: estimate, and say so.
      const double elevation = std::asin(std::clamp(sun.dir_enu.z(), -1.0, 1.0)) / kDeg;
      sun.illuminance_lux = std::max(sun.illuminance_lux, clear_sky_direct_normal_lux(elevation));
      sun.estimated = true;
    }
  }
}

// Half-size (px) of the window of sun_window_deg around the peak.
constexpr double kSunWindowDeg = 8;
int sun_window_half_px(const SkyTable& table, const SkyTable::Peak& peak, double sun_window_deg) {
  const Vector3d a = table.ray_enu(peak.x - 0.5, peak.y), b = table.ray_enu(peak.x + 0.5, peak.y);
  double pixel_angle = 0.1 * kDeg;
  if (a.allFinite() && b.allFinite()) pixel_angle = std::max(1e-6, std::acos(std::clamp(a.dot(b), -1.0, 1.0)));
  return std::clamp(static_cast<int>(std::ceil(sun_window_deg * kDeg / pixel_angle)), 16, 2048);
}

// Block tables: inside the sun's window, every pixel is merged on its own; the blocks the window
// covers take the mean of those pixels instead of their merged block mean (near the sun the two
// differ: a block holding sun and sky merges at the exposure that the sun leaves unclipped, or
// none), so that measure_sun, which replaces window pixels within the exclusion radius by the
// fill at 1 / s^2 of their block's weight each, takes out exactly what the block holds. The peak
// moves from its block's centre to the block's brightest pixel, where the disc's search starts.
// block_value(bx, by): the block's mean as the table's reduction took it. (From a merged frame the
// mean is the window's own, and only the horizontal sums change: the block's cos(zenith) at its
// centre becomes each pixel's own, which matters where the sun is in the block.)
template <typename BlockValue>
void use_window_in_blocks(const SkyTable& table, const RadianceWindow& win, BlockValue&& block_value,
                          SkyTable::Peak* peak, std::vector<Vector3d>* S, std::vector<double>* H) {
  const int s = table.options().stride_px, bw = table.blocks_x();
  const int x1 = win.x0 + win.image->width, y1 = win.y0 + win.image->height;
  const int pbx = peak->x / s, pby = peak->y / s;
  float best = -1;
  for (int y = pby * s; y < pby * s + s; ++y)
    for (int x = pbx * s; x < pbx * s + s; ++x)
      if (win.contains(x, y) && win.pixel(x, y)[1] > best) {
        best = win.pixel(x, y)[1];
        peak->x = x, peak->y = y, peak->value = best, peak->clipped = win.is_clipped(x, y);
      }
  std::vector<std::pair<int, float>> entries;
  const Vector3d kY(0.2126, 0.7152, 0.0722);
  for (int by = (win.y0 + s - 1) / s; (by + 1) * s <= y1 && by < table.blocks_y(); ++by)
    for (int bx = (win.x0 + s - 1) / s; (bx + 1) * s <= x1 && bx < bw; ++bx) {
      table.sample_entries(bx * s, by * s, &entries);  // each pixel's share of the block
      if (entries.empty()) continue;
      const Vector3d block = block_value(bx, by);
      // Over the block's pixels: the sum of (L - block), and of cos(zenith) (Y - Y_block).
      Vector3d dS = Vector3d::Zero();
      double dH = 0;
      for (int y = by * s; y < by * s + s; ++y)
        for (int x = bx * s; x < bx * s + s; ++x) {
          const float* L = win.pixel(x, y);
          const Vector3d d = rgb_of(L) - block;
          const double z = table.ray_enu(x, y).z();
          dS += d;
          dH += (std::isfinite(z) ? z : 0.0) * d.dot(kY);
        }
      for (const auto& [cell, w] : entries) {
        (*S)[cell] += static_cast<double>(w) * dS;
        (*H)[cell] += static_cast<double>(w) * dH;
      }
    }
}

// Bayer point tables: the peak (the sample with the brightest channel, which may be a neighbour of
// the sun's quad that sees it only through its R or B) moves to the window's brightest pixel (G)
// within `reach` px, so that measure_sun starts its disc where a stride-1 table would.
void move_peak_to_window(const RadianceWindow& win, int reach, SkyTable::Peak* peak) {
  const int px = peak->x, py = peak->y;
  float best = -1;
  for (int y = py - reach; y <= py + reach; ++y)
    for (int x = px - reach; x <= px + reach; ++x)
      if (win.contains(x, y) && win.pixel(x, y)[1] > best) {
        best = win.pixel(x, y)[1];
        peak->x = x, peak->y = y, peak->value = best, peak->clipped = win.is_clipped(x, y);
      }
}

// Scales each cell from its seen part to the whole cell; SH9 and horizontal illuminance.
void finish_measurement(const SkyTable& table, const std::vector<Vector3d>& S, const std::vector<double>& H,
                        SkyMeasurement* out_ptr) {
  SkyMeasurement& out = *out_ptr;
  const Dome& dome = table.dome();
  const SunEstimate& sun = out.sun;
  const std::size_t n = dome.size();
  out.S_rgb.assign(n, Vector3d::Zero());
  out.S.assign(n, 0);
  out.coverage.assign(n, 0);
  for (auto& c : out.sh9) c.setZero();
  for (std::size_t i = 0; i < n; ++i) {
    const double seen = table.seen_solid_angle_sr()[i];
    out.coverage[i] = table.coverage(i);
    if (!(seen > 0)) continue;
    const Vector3d mean = S[i] / seen;  // mean radiance over the seen part
    out.S_rgb[i] = mean * dome.cell(i).solid_angle_sr;
    out.S[i] = out.S_rgb[i].dot(Vector3d(0.2126, 0.7152, 0.0722));
    const double scale = 1 / out.coverage[i];
    for (int k = 0; k < 9; ++k) out.sh9[k] += mean * table.sh_integrals()[i][k] * scale;
    // Summed per sample (weight * cos * luminance), not mean radiance times the cell's mean
    // cosine: low cells near a low sun hold a strong gradient (1.5 % off that way).
    out.horizontal_illuminance_sky_lux += H[i] * scale;
  }
  out.horizontal_illuminance_lux =
      out.horizontal_illuminance_sky_lux + (sun.visible ? sun.illuminance_lux * std::max(0.0, sun.dir_enu.z()) : 0.0);
}

// A result that overflowed (a radiometric scale near DBL_MAX, exposures that make the radiance
// infinite) is refused, never written as null / NaN.
void require_finite(const SkyMeasurement& m) {
  auto bad = [](const std::string& what, double v) {
    throw InvalidArgument("sky measurement: " + what + " = " + format_value(v) +
                          " is not finite (the radiometric model's scale or the exposures overflow the radiance)");
  };
  for (std::size_t i = 0; i < m.S_rgb.size(); ++i)
    for (int c = 0; c < 3; ++c)
      if (!std::isfinite(m.S_rgb[i][c])) bad("S_rgb of cell " + std::to_string(i), m.S_rgb[i][c]);
  for (std::size_t i = 0; i < m.S.size(); ++i)
    if (!std::isfinite(m.S[i])) bad("S of cell " + std::to_string(i), m.S[i]);
  for (int k = 0; k < 9; ++k)
    for (int c = 0; c < 3; ++c)
      if (!std::isfinite(m.sh9[k][c])) bad("sh9[" + std::to_string(k) + "]", m.sh9[k][c]);
  if (!std::isfinite(m.sun.illuminance_lux)) bad("the sun's illuminance", m.sun.illuminance_lux);
  if (!std::isfinite(m.horizontal_illuminance_sky_lux)) bad("the sky's horizontal illuminance", m.horizontal_illuminance_sky_lux);
  if (!std::isfinite(m.horizontal_illuminance_lux)) bad("the horizontal illuminance", m.horizontal_illuminance_lux);
}

}  // namespace

SkyMeasurement measure_sky(const SkyTable& table, const ImageF& radiance, const std::vector<std::uint8_t>* clipped,
                           const SunMeasureOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  if (clipped && clipped->size() != radiance.pixel_count())
    throw InvalidArgument("clipped mask has " + std::to_string(clipped->size()) + " entries for " +
                          std::to_string(radiance.pixel_count()) + " pixels");
  SkyMeasurement out;
  std::vector<Vector3d> S;
  SkyTable::Peak peak;
  std::vector<double> H;
  table.accumulate(radiance, &S, &peak, &H);
  for (std::size_t i = 0; i < S.size(); ++i) {
    if (!S[i].allFinite()) {
      // Say where: the first non-finite pixel.
      for (std::size_t p = 0; p < radiance.data.size(); ++p)
        if (!std::isfinite(radiance.data[p]))
          throw InvalidArgument("sky radiance is not finite at pixel (" + std::to_string(p / 3 % radiance.width) +
                                ", " + std::to_string(p / 3 / radiance.width) + "): " + format_value(static_cast<double>(radiance.data[p])));
      throw InvalidArgument("sky radiance sums to a non-finite value in cell " + std::to_string(i));
    }
  }
  out.reduce_ms = seconds_since(t0) * 1e3;
  const auto t1 = std::chrono::steady_clock::now();
  double seen_total = 0, Y_total = 0;
  for (std::size_t i = 0; i < S.size(); ++i) seen_total += table.seen_solid_angle_sr()[i], Y_total += S[i].dot(Vector3d(0.2126, 0.7152, 0.0722));
  const double mean_sky = seen_total > 0 ? Y_total / seen_total : 0;

  // The sun: a peak far above the mean sky.
  if (clipped && peak.x >= 0) peak.clipped = (*clipped)[static_cast<std::size_t>(peak.y) * radiance.width + peak.x] != 0;
  if (sun_detected(peak, mean_sky, options)) {
    const RadianceWindow whole{&radiance, 0, 0, clipped};
    if (table.block_sampling()) {
      // Around the sun, as measure_sky_bracket does with its window (the block means are the
      // image's here, so only the horizontal sums change).
      const int half = sun_window_half_px(table, peak, kSunWindowDeg);
      const int x0 = std::max(0, peak.x - half), y0 = std::max(0, peak.y - half);
      const int x1 = std::min(table.width_px(), peak.x + half + 1), y1 = std::min(table.height_px(), peak.y + half + 1);
      ImageF crop(x1 - x0, y1 - y0, 3);
      std::vector<std::uint8_t> crop_clipped(crop.pixel_count(), 0);
      for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
          std::copy(radiance.pixel(x, y), radiance.pixel(x, y) + 3, crop.pixel(x - x0, y - y0));
          if (clipped)
            crop_clipped[static_cast<std::size_t>(y - y0) * crop.width + (x - x0)] =
                (*clipped)[static_cast<std::size_t>(y) * radiance.width + x];
        }
      const int s = table.options().stride_px;
      auto image_block = [&](int bx, int by) {
        double m[3] = {0, 0, 0};
        for (int y = by * s; y < by * s + s; ++y)
          for (int x = bx * s; x < bx * s + s; ++x)
            for (int c = 0; c < 3; ++c) m[c] += static_cast<double>(radiance.pixel(x, y)[c]);
        const double inv = 1.0 / (s * s);
        return Vector3d(m[0] * inv, m[1] * inv, m[2] * inv);
      };
      use_window_in_blocks(table, RadianceWindow{&crop, x0, y0, &crop_clipped}, image_block, &peak, &S, &H);
    }
    measure_sun(table, whole, peak, mean_sky, options, &S, &H, &out.sun);
  }

  finish_measurement(table, S, H, &out);
  require_finite(out);
  out.sun_ms = seconds_since(t1) * 1e3;
  return out;
}

}  // namespace skyshade::luminance

namespace skyshade::luminance {

SkyMeasurement measure_sky_bracket(const SkyTable& table, const std::vector<BracketFrame>& frames,
                                   const RadiometricModel& radiometry, const BracketMeasureOptions& options,
                                   BracketWorkspace* workspace) {
  const auto t0 = std::chrono::steady_clock::now();
  SkyMeasurement out;
  std::vector<Vector3d> S;
  SkyTable::Peak peak;
  std::vector<double> H;
  BracketWorkspace local;
  BracketWorkspace& ws = workspace ? *workspace : local;
  table.accumulate_bracket(frames, radiometry, options.merge, options.threads, &S, &peak, &H, &ws, &out.samples,
                           &out.samples_clipped, options.block_sums);
  out.reduce_ms = seconds_since(t0) * 1e3;
  const auto t1 = std::chrono::steady_clock::now();
  double seen_total = 0, Y_total = 0;
  for (std::size_t i = 0; i < S.size(); ++i)
    seen_total += table.seen_solid_angle_sr()[i], Y_total += S[i].dot(Vector3d(0.2126, 0.7152, 0.0722));
  const double mean_sky = seen_total > 0 ? Y_total / seen_total : 0;
  if (sun_detected(peak, mean_sky, options.sun)) {
    // Merge a window around the sun in full (every pixel, every exposure), then measure there.
    const int half = sun_window_half_px(table, peak, options.sun_window_deg);
    const int x0 = std::max(0, peak.x - half), y0 = std::max(0, peak.y - half);
    const int x1 = std::min(table.width_px(), peak.x + half + 1), y1 = std::min(table.height_px(), peak.y + half + 1);
    const bool bayer = table.options().cfa != Cfa::None;
    std::vector<BracketFrame> crops;
    if (bayer) {
      crops = bin_bayer(frames, table.options().cfa, x0, y0, x1, y1, radiometry.saturation_dn);
    } else {
      for (const auto& f : frames) {
        BracketFrame c;
        c.exposure_s = f.exposure_s, c.gain = f.gain, c.path = f.path;
        c.image = Image16(x1 - x0, y1 - y0, f.image.channels);
        for (int y = y0; y < y1; ++y)
          std::copy(f.image.pixel(x0, y), f.image.pixel(x0, y) + static_cast<std::size_t>(x1 - x0) * f.image.channels,
                    c.image.pixel(0, y - y0));
        crops.push_back(std::move(c));
      }
    }
    RadiometricModel shifted = bayer ? binned_radiometry(radiometry) : radiometry;
    shifted.vignetting.centre_px -= Eigen::Vector2d(x0, y0);
    const MergeResult window = merge_bracket(crops, shifted, options.merge);
    const RadianceWindow win{&window.radiance, x0, y0, &window.clipped};
    if (table.block_sampling()) {
      const int bw = table.blocks_x();
      auto merged_block = [&](int bx, int by) {
        const float* B = ws.block_values.data() + 3 * (static_cast<std::size_t>(by) * bw + bx);
        return rgb_of(B);
      };
      use_window_in_blocks(table, win, merged_block, &peak, &S, &H);
    } else if (bayer) {
      // The sun's quad is within the peak sample's footprint (s / 2) and one superpixel of
      // interpolation of it.
      move_peak_to_window(win, table.options().stride_px, &peak);
    }
    measure_sun(table, win, peak, mean_sky, options.sun, &S, &H, &out.sun);
  }
  finish_measurement(table, S, H, &out);
  require_finite(out);
  // Clipped in every exposure: the value is the shortest exposure's saturation, a lower bound,
  // and so is every S_i and illuminance summed from it. Legal (a sky too bright for the bracket)
  // but never to be taken for a measurement without a word.
  if (out.samples > 0 && static_cast<double>(out.samples_clipped) > kSaturatedSkyWarnFraction * static_cast<double>(out.samples)) {
    char percent[32];
    std::snprintf(percent, sizeof percent, "%.1f", 100.0 * static_cast<double>(out.samples_clipped) / static_cast<double>(out.samples));
    out.warnings.push_back("every exposure is saturated at " + std::string(percent) + " % of the sky pixels (" +
                           std::to_string(out.samples_clipped) + " of " + std::to_string(out.samples) +
                           " samples clipped; saturation_dn " + format_value(radiometry.saturation_dn) +
                           "): S_i and the illuminances there are only lower bounds; shorten the exposures or "
                           "check the saturation level");
  }
  out.sun_ms = seconds_since(t1) * 1e3;
  return out;
}

}  // namespace skyshade::luminance
