#include "skyshade/sim/site_sim.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "skyshade/base/parallel.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/error.hpp"

namespace skyshade::sim {

using namespace runtime;  // the site is drawn with the runtime's planes, images and ray caster

namespace {

constexpr double kPi = 3.14159265358979323846;

// The tag's board frame on the ground: board x along `right`, board y along `down_page`
// (towards the reader), board z = x cross y into the ground, so the tag reads upright from above.
struct TagFrame {
  calib::BoardDefinition board;
  calib::BoardRaster raster;
  Eigen::Vector3d origin, right, down_page;  // board (0, 0) = the black border's top-left corner
};

TagFrame tag_frame(const GroundTag& tag, const std::string& family) {
  TagFrame f;
  calib::BoardDefinition b;
  b.layout = calib::BoardLayout::kAprilGrid;
  b.family = family;
  b.cols = b.rows = 1;
  b.tag_size_m = tag.size_m;
  b.gap_m = tag.size_m;
  b.margin_m = tag.size_m / 4;
  b.first_id = tag.id;
  f.board = calib::finalize_board(b);
  f.raster = calib::board_raster(f.board);
  const double yaw = tag.yaw_deg * kPi / 180;
  if (tag.upright) {
    f.right = Eigen::Vector3d(std::cos(yaw), -std::sin(yaw), 0);  // east when facing south
    f.down_page = -Eigen::Vector3d::UnitZ();
  } else {
    const Eigen::Vector3d up_page(std::sin(yaw), std::cos(yaw), 0);  // the printed top edge's direction
    f.down_page = -up_page;
    f.right = up_page.cross(Eigen::Vector3d::UnitZ()).normalized();  // clockwise of up_page, seen from above
  }
  f.origin = tag.centre_enu - 0.5 * tag.size_m * (f.right + f.down_page);
  return f;
}

// The printed value at board coordinates (x, y) m: 1 white, 0 black, -1 off the page.
int tag_value(const TagFrame& tf, double bx, double by) {
  const int c = static_cast<int>(std::floor((bx - tf.raster.origin_x_m) * tf.raster.px_per_m));
  const int r = static_cast<int>(std::floor((by - tf.raster.origin_y_m) * tf.raster.px_per_m));
  if (c < 0 || r < 0 || c >= tf.raster.width || r >= tf.raster.height) return -1;
  return tf.raster.pixels[static_cast<std::size_t>(r) * static_cast<std::size_t>(tf.raster.width) + static_cast<std::size_t>(c)] != 0;
}

std::uint64_t splitmix(std::uint64_t& s) {
  std::uint64_t z = (s += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
double uniform01(std::uint64_t& s) { return static_cast<double>(splitmix(s) >> 11) * 0x1.0p-53; }

// Shirley-Chiu concentric map [0,1)^2 -> unit disc (area-preserving: strata stay strata).
Eigen::Vector2d concentric(double u1, double u2) {
  const double a = 2 * u1 - 1, b = 2 * u2 - 1;
  if (a == 0 && b == 0) return {0, 0};
  double r, phi;
  if (std::abs(a) > std::abs(b)) {
    r = a, phi = kPi / 4 * (b / a);
  } else {
    r = b, phi = kPi / 2 - kPi / 4 * (a / b);
  }
  return {r * std::cos(phi), r * std::sin(phi)};
}

void tangent_frame(const Eigen::Vector3d& n, Eigen::Vector3d& t1, Eigen::Vector3d& t2) {
  const Eigen::Vector3d a = std::abs(n.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  t1 = n.cross(a).normalized();
  t2 = n.cross(t1);
}

std::uint8_t to_byte(double linear) {
  return static_cast<std::uint8_t>(std::lround(std::clamp(srgb_encode(linear), 0.0, 1.0) * 255));
}

}  // namespace

double srgb_encode(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x <= 0.0031308 ? 12.92 * x : 1.055 * std::pow(x, 1 / 2.4) - 0.055;
}
double srgb_decode(double c) {
  c = std::clamp(c, 0.0, 1.0);
  return c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4);
}

std::array<Eigen::Vector3d, 4> ground_tag_corners_enu(const GroundTag& tag) {
  const TagFrame f = tag_frame(tag, "tag36h11");
  const std::vector<Eigen::Vector3d> lattice = calib::board_points_m(f.board);
  const std::array<int, 4> idx = calib::aprilgrid_corner_indices(f.board, tag.id);
  std::array<Eigen::Vector3d, 4> out;
  for (std::size_t k = 0; k < 4; ++k) {
    const Eigen::Vector3d& b = lattice.at(static_cast<std::size_t>(idx[k]));
    out[k] = f.origin + b.x() * f.right + b.y() * f.down_page;
  }
  return out;
}

void SiteLook::validate() const {
  if (!(ground_albedo.minCoeff() >= 0 && ground_albedo.maxCoeff() <= 1))
    throw InvalidArgument("site look: ground_albedo must be in [0, 1]");
  if (!(paving_m >= 0) || !(joint_m >= 0) || (paving_m > 0 && joint_m >= paving_m))
    throw InvalidArgument("site look: paving_m " + format_value(paving_m) + " / joint_m " + format_value(joint_m));
  for (const GroundTag& t : tags)
    if (!(t.size_m > 0) || !t.centre_enu.allFinite() || !std::isfinite(t.yaw_deg))
      throw InvalidArgument("site look: tag " + std::to_string(t.id) + " has a bad size, centre or yaw");
  for (const SiteWall& w : walls) {
    w.rect.validate();
    if (!(w.albedo.minCoeff() >= 0 && w.albedo.maxCoeff() <= 1))
      throw InvalidArgument("site look: wall '" + w.rect.name + "' albedo must be in [0, 1]");
  }
}

SiteRenderer::SiteRenderer(const calib::CameraModel& hmd, int supersample)
    : width_(hmd.width_px()), height_(hmd.height_px()), supersample_(supersample) {
  if (supersample < 1 || supersample > 8) throw InvalidArgument("supersample " + std::to_string(supersample) + " not in 1..8");
  const int S = supersample;
  const std::size_t per_row = static_cast<std::size_t>(width_) * static_cast<std::size_t>(S * S);
  rays_cam_.assign(per_row * static_cast<std::size_t>(height_), Eigen::Vector3f::Constant(std::numeric_limits<float>::quiet_NaN()));
  // Row by row: the temporaries stay a row's size (a 1280 x 720 view at 3 x 3 is 8 M rays).
  std::vector<double> q(2 * per_row), v(3 * per_row);
  std::vector<calib::PointStatus> status(per_row);
  for (int y = 0; y < height_; ++y) {
    std::size_t k = 0;
    for (int x = 0; x < width_; ++x)
      for (int sy = 0; sy < S; ++sy)
        for (int sx = 0; sx < S; ++sx, ++k) {
          // Pixel (x, y) spans [x - 0.5, x + 0.5] (docs/CONVENTIONS.md).
          q[2 * k] = x - 0.5 + (sx + 0.5) / S;
          q[2 * k + 1] = y - 0.5 + (sy + 0.5) / S;
        }
    hmd.unproject(q.data(), per_row, v.data(), status.data());
    for (std::size_t i = 0; i < per_row; ++i) {
      const Eigen::Vector3d d(v[3 * i], v[3 * i + 1], v[3 * i + 2]);
      if (status[i] == calib::PointStatus::kOk && d.allFinite())
        rays_cam_[static_cast<std::size_t>(y) * per_row + i] = d.normalized().cast<float>();
    }
  }
}

RgbImage SiteRenderer::render(const Eigen::Isometry3d& T_enu_hmd, const SiteLook& look,
                              const SkyEvaluator& sky, double white_lux) const {
  look.validate();
  if (!(white_lux > 0) || !std::isfinite(white_lux)) throw InvalidArgument("white_lux must be > 0, got " + format_value(white_lux));
  std::vector<TagFrame> tags;
  for (const GroundTag& t : look.tags) tags.push_back(tag_frame(t, look.family));
  // Each wall's display value: albedo x its unshadowed irradiance (the sky integral once).
  std::vector<Eigen::Vector3d> wall_display;
  for (const SiteWall& w : look.walls)
    wall_display.push_back(w.albedo.cwiseProduct(sky_irradiance(sky, w.rect.normal(), 1024)) / white_lux);
  const Eigen::Vector3d ground_display = look.ground_albedo.cwiseProduct(sky_irradiance(sky, Eigen::Vector3d::UnitZ(), 1024)) / white_lux;

  const Eigen::Matrix3d R = T_enu_hmd.rotation();
  const Eigen::Vector3d eye = T_enu_hmd.translation();
  const int S = supersample_;
  RgbImage out;
  out.width = width_, out.height = height_;
  out.rgb.resize(static_cast<std::size_t>(width_) * static_cast<std::size_t>(height_) * 3);
  // Rows in parallel: every pixel is its own, so the image is the same for any thread count.
  const std::size_t per_row = static_cast<std::size_t>(width_) * static_cast<std::size_t>(S * S);
  parallel_for(static_cast<std::size_t>(height_), resolve_threads(0), [&](std::size_t row) {
    const int y = static_cast<int>(row);
    std::size_t k = row * per_row;
    for (int x = 0; x < width_; ++x) {
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      for (int s = 0; s < S * S; ++s, ++k) {
        const Eigen::Vector3f& rc = rays_cam_[k];
        if (!rc.allFinite()) continue;  // outside the lens: black
        const Eigen::Vector3d d = R * rc.cast<double>();
        double best_t = std::numeric_limits<double>::infinity();
        Eigen::Vector3d value = Eigen::Vector3d::Zero();
        bool hit = false;
        // Walls: rectangles seen from their front.
        for (std::size_t w = 0; w < look.walls.size(); ++w) {
          const ShadowPlane& r = look.walls[w].rect;
          const Eigen::Vector3d n = r.normal();
          const double den = d.dot(n);
          if (den >= 0) continue;
          const double t = (r.origin_enu - eye).dot(n) / den;
          if (!(t > 0 && t < best_t)) continue;
          const Eigen::Vector3d p = eye + t * d - r.origin_enu;
          const double a = p.dot(r.u_axis), b = p.dot(r.v_axis);
          if (a < 0 || b < 0 || a > r.size_m.x() || b > r.size_m.y()) continue;
          best_t = t, value = wall_display[w], hit = true;
        }
        // Upright tags: cards facing the viewer's side (board z points away from the reader).
        for (const TagFrame& tf : tags) {
          if (tf.down_page.z() > -0.5) continue;  // flat: drawn with the ground
          const Eigen::Vector3d n = tf.down_page.cross(tf.right);  // towards the reader
          const double den = d.dot(n);
          if (den >= 0) continue;
          const double t = (tf.origin - eye).dot(n) / den;
          if (!(t > 0 && t < best_t)) continue;
          const Eigen::Vector3d q = eye + t * d - tf.origin;
          const int printed = tag_value(tf, q.dot(tf.right), q.dot(tf.down_page));
          if (printed < 0) continue;
          const bool white = printed == 1;
          // Paper facing n, lit as a vertical wall would be (the ground's display scaled).
          best_t = t, value = ground_display * ((white ? 0.85 : 0.04) / look.ground_albedo.mean()), hit = true;
        }
        if (d.z() < 0) {
          const double t = -eye.z() / d.z();
          if (t > 0 && t < best_t) {
            const Eigen::Vector3d p = eye + t * d;
            double shade = 1;
            if (look.paving_m > 0) {
              const double fx = p.x() - look.paving_m * std::floor(p.x() / look.paving_m);
              const double fy = p.y() - look.paving_m * std::floor(p.y() / look.paving_m);
              if (fx < look.joint_m || fy < look.joint_m) shade = 0.6;
            }
            for (const TagFrame& tf : tags) {
              if (tf.down_page.z() < -0.5) continue;  // upright: a card, above
              const Eigen::Vector3d q = p - tf.origin;
              const int printed = tag_value(tf, q.dot(tf.right), q.dot(tf.down_page));
              if (printed < 0) continue;
              // Printed paper: white 0.85, black 0.04 (matte), on the ground's light.
              const bool white = printed == 1;
              shade = (white ? 0.85 : 0.04) / look.ground_albedo.mean();
              break;
            }
            best_t = t, value = ground_display * shade, hit = true;
          }
        }
        if (!hit) value = kPi * sky.radiance(d) / white_lux;  // the sky seen directly
        sum += value.cwiseMin(Eigen::Vector3d::Ones());
      }
      const Eigen::Vector3d v = sum / (S * S);
      std::uint8_t* px = &out.rgb[(static_cast<std::size_t>(y) * static_cast<std::size_t>(width_) + static_cast<std::size_t>(x)) * 3];
      for (int c = 0; c < 3; ++c) px[c] = to_byte(v[c]);
    }
  });
  return out;
}

Eigen::Vector3d sky_irradiance(const SkyEvaluator& sky, const Eigen::Vector3d& n, int directions) {
  const int m = std::max(1, static_cast<int>(std::lround(std::sqrt(static_cast<double>(directions)))));
  Eigen::Vector3d t1, t2;
  tangent_frame(n, t1, t2);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < m; ++j) {
      const Eigen::Vector2d dxy = concentric((i + 0.5) / m, (j + 0.5) / m);
      const double dz = std::sqrt(std::max(0.0, 1 - dxy.squaredNorm()));
      sum += sky.sky_radiance((dxy.x() * t1 + dxy.y() * t2 + dz * n).normalized());
    }
  Eigen::Vector3d e = kPi * sum / (m * m);
  const SkyScene& sc = sky.scene();
  if (sc.sun_visible && sky.sun_dir().z() > 0) e += sc.sun_illuminance_lux * std::max(0.0, n.dot(sky.sun_dir())) * sky.sun_rgb_unit();
  return e;
}

void AttenuationTruthOptions::validate() const {
  const int m = static_cast<int>(std::lround(std::sqrt(static_cast<double>(directions))));
  if (directions < 16 || m * m != directions) throw InvalidArgument("truth directions " + std::to_string(directions) + " must be a square >= 16");
  if (sun_rays < 1) throw InvalidArgument("truth sun_rays " + std::to_string(sun_rays) + " must be >= 1");
}

Eigen::Vector3d true_attenuation(const Eigen::Vector3d& p, const Eigen::Vector3d& n, const RayCaster& model,
                                 const RayCaster& proxy, const SkyEvaluator& sky,
                                 const AttenuationTruthOptions& options, std::uint64_t seed) {
  options.validate();
  const int m = static_cast<int>(std::lround(std::sqrt(static_cast<double>(options.directions))));
  Eigen::Vector3d t1, t2;
  tangent_frame(n, t1, t2);
  const double offset = std::max(model.ray_offset_m(), proxy.ray_offset_m()) * 4;
  const Eigen::Vector3f origin = (p + offset * n).cast<float>();
  std::uint64_t rng = seed * 0x632be59bd9b4e019ULL + 1;

  // Every direction that carries light, its radiance, then both casters in batches.
  std::vector<float> ox, oy, oz, dx, dy, dz;
  std::vector<Eigen::Vector3d> weight;  // radiance x (pi / N) for the sky, E cos / rays for the sun
  auto add = [&](const Eigen::Vector3d& d, const Eigen::Vector3d& w) {
    if (w.maxCoeff() <= 0) return;
    ox.push_back(origin.x()), oy.push_back(origin.y()), oz.push_back(origin.z());
    dx.push_back(static_cast<float>(d.x())), dy.push_back(static_cast<float>(d.y())), dz.push_back(static_cast<float>(d.z()));
    weight.push_back(w);
  };
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < m; ++j) {
      const Eigen::Vector2d dxy = concentric((i + uniform01(rng)) / m, (j + uniform01(rng)) / m);
      const double z = std::sqrt(std::max(0.0, 1 - dxy.squaredNorm()));
      const Eigen::Vector3d d = (dxy.x() * t1 + dxy.y() * t2 + z * n).normalized();
      add(d, sky.sky_radiance(d) * (kPi / (m * m)));
    }
  const SkyScene& sc = sky.scene();
  if (sc.sun_visible && sky.sun_dir().z() > 0) {
    Eigen::Vector3d s1, s2;
    tangent_frame(sky.sun_dir(), s1, s2);
    const int ms = std::max(1, static_cast<int>(std::lround(std::sqrt(static_cast<double>(options.sun_rays)))));
    const double r = sky.sun_radius_rad();
    for (int i = 0; i < ms; ++i)
      for (int j = 0; j < ms; ++j) {
        const Eigen::Vector2d o = r * concentric((i + uniform01(rng)) / ms, (j + uniform01(rng)) / ms);
        const Eigen::Vector3d d = (sky.sun_dir() + o.x() * s1 + o.y() * s2).normalized();
        const double c = n.dot(d);
        if (c <= 0 || d.z() <= 0) continue;
        add(d, sc.sun_illuminance_lux * c / (ms * ms) * sky.sun_rgb_unit());
      }
  }
  const std::size_t count = weight.size();
  std::vector<std::uint8_t> hit_proxy(count), hit_model(count);
  proxy.occluded_batch(count, ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, hit_proxy.data());
  model.occluded_batch(count, ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(), 0, hit_model.data());
  Eigen::Vector3d open = Eigen::Vector3d::Zero(), kept = Eigen::Vector3d::Zero();
  for (std::size_t k = 0; k < count; ++k) {
    if (hit_proxy[k]) continue;
    open += weight[k];
    if (!hit_model[k]) kept += weight[k];
  }
  Eigen::Vector3d alpha = Eigen::Vector3d::Zero();
  for (int c = 0; c < 3; ++c)
    if (open[c] > 0) alpha[c] = 1 - kept[c] / open[c];
  return alpha;
}

Eigen::Isometry3d look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - eye).normalized();
  const Eigen::Vector3d x0 = z.cross(Eigen::Vector3d::UnitZ());
  if (!(x0.norm() > 1e-9)) throw InvalidArgument("look_at: the target is straight above or below the eye");
  const Eigen::Vector3d x = x0.normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear().col(0) = x;
  T.linear().col(1) = y;
  T.linear().col(2) = z;
  T.translation() = eye;
  return T;
}

}  // namespace skyshade::sim
