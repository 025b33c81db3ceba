// The compositor (runtime/compositor) on llvmpipe: a box on a ground plane seen through an
// OPENCV8 lens; edges land where mrcal projects them, plane pixels are real * (1 - alpha).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <optional>

#include <Eigen/Geometry>

#include "skyshade/error.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/egl_context.hpp"
#include "skyshade/runtime/mesh.hpp"

#include "gl_test_support.hpp"

namespace skyshade::runtime {
namespace {

constexpr double kPi = std::numbers::pi;

calib::CameraModel hmd_model() {
  return calib::CameraModel::from_parameters(
      "LENSMODEL_OPENCV8", {400, 410, 322.3, 236.8, -0.25, 0.06, 0.001, -0.0015, 0, 0.01, 0, 0}, 640, 480);
}

// Camera at (0, -6, 1.7) looking north, 12 degrees down.
Eigen::Matrix4d pose() {
  const double a = 12 * kPi / 180;
  const Eigen::Vector3d x(1, 0, 0), z(0, std::cos(a), -std::sin(a));
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R;
  R.row(0) = x, R.row(1) = y, R.row(2) = z;
  const Eigen::Vector3d C(0, -6, 1.7);
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = -R * C;
  return T;
}

ShadowPlane ground() {
  ShadowPlane p;
  p.name = "ground";
  p.origin_enu = {-10, -10, 0};
  p.size_m = {20, 20};
  p.texel_m = 20.0 / 64;
  return p;
}

std::vector<Eigen::Vector3f> corners(const Mesh& m) {
  std::vector<Eigen::Vector3f> c;
  for (const auto& t : m.triangles)
    for (const auto i : t) c.push_back(m.vertices[i]);
  return c;
}

std::optional<Compositor> make(const CompositorOptions& o, std::string* why) {
  try {
    return Compositor(hmd_model(), o);
  } catch (const IoError& e) {
    *why = e.what();
    return std::nullopt;
  }
}

RgbImage constant(int w, int h, std::uint8_t v) {
  RgbImage im;
  im.width = w, im.height = h;
  im.rgb.assign(static_cast<std::size_t>(w) * static_cast<std::size_t>(h) * 3, v);
  return im;
}

// The pixel column where the 3D segment a-b crosses image row `row` (CPU, through mrcal).
double crossing_column(const calib::CameraModel& m, const Eigen::Matrix4d& T, const Eigen::Vector3d& a,
                       const Eigen::Vector3d& b, double row, bool by_row) {
  std::vector<Eigen::Vector3d> p;
  for (int k = 0; k <= 4000; ++k) {
    const Eigen::Vector3d w = a + (b - a) * (k / 4000.0);
    p.push_back(T.topLeftCorner<3, 3>() * w + T.topRightCorner<3, 1>());
  }
  const auto q = m.project(p);
  for (std::size_t k = 1; k < q.size(); ++k) {
    const double s0 = by_row ? q[k - 1].y() : q[k - 1].x(), s1 = by_row ? q[k].y() : q[k].x();
    if ((s0 - row) * (s1 - row) <= 0 && s0 != s1) {
      const double f = (row - s0) / (s1 - s0);
      return by_row ? q[k - 1].x() + f * (q[k].x() - q[k - 1].x()) : q[k - 1].y() + f * (q[k].y() - q[k - 1].y());
    }
  }
  return std::nan("");
}

// Where the value along a row (or column) crosses 127.5 between `from` and `to` (sub-pixel).
double image_crossing(const RgbImage& im, int fixed, int from, int to, bool along_row) {
  for (int k = from; k != to; k += (to > from ? 1 : -1)) {
    const int k1 = k + (to > from ? 1 : -1);
    const double v0 = along_row ? im.at(k, fixed, 0) : im.at(fixed, k, 0);
    const double v1 = along_row ? im.at(k1, fixed, 0) : im.at(fixed, k1, 0);
    if ((v0 - 127.5) * (v1 - 127.5) <= 0 && v0 != v1) return k + (127.5 - v0) / (v1 - v0) * (k1 - k);
  }
  return std::nan("");
}

TEST(Compositor, BoxEdgesLandWhereMrcalProjectsThem) {
  const IgnoreLlvmpipeLeaks ignore;
  CompositorOptions o;
  o.srgb = false;
  o.supersample = 2;
  std::string why;
  auto c = make(o, &why);
  if (!c) GTEST_SKIP() << "EGL/OpenGL unavailable: " << why;
  const Mesh box = box_mesh({-1, 2, 0}, {1, 4, 2});
  const auto pos = corners(box);
  c->set_model(pos);
  c->set_model_colours(std::vector<Eigen::Vector3f>(pos.size(), Eigen::Vector3f(1, 1, 1)));
  const calib::CameraModel m = hmd_model();
  const Eigen::Matrix4d T = pose();
  const RgbImage out = c->render(T, constant(640, 480, 0));
  // Vertical silhouette edges (x = -1 and x = 1 at y = 2) on a few rows, and the top edge
  // (z = 2, y = 2) on a few columns: together they place the near top corners.
  int checked = 0;
  for (const double row : {150.0, 190.0, 225.0}) {
    const double left = crossing_column(m, T, {-1, 2, 0}, {-1, 2, 2}, row, true);
    const double right = crossing_column(m, T, {1, 2, 0}, {1, 2, 2}, row, true);
    ASSERT_TRUE(std::isfinite(left) && std::isfinite(right));
    const int mid = static_cast<int>(0.5 * (left + right));
    EXPECT_NEAR(image_crossing(out, static_cast<int>(row), mid, 0, true), left, 0.5) << "row " << row;
    EXPECT_NEAR(image_crossing(out, static_cast<int>(row), mid, 639, true), right, 0.5) << "row " << row;
    checked += 2;
  }
  for (const double col : {280.0, 320.0, 360.0}) {
    const double top = crossing_column(m, T, {-1, 2, 2}, {1, 2, 2}, col, false);
    ASSERT_TRUE(std::isfinite(top));
    EXPECT_NEAR(image_crossing(out, static_cast<int>(col), static_cast<int>(top) + 15, 0, false), top, 0.5)
        << "column " << col;
    ++checked;
  }
  EXPECT_EQ(checked, 9);
}

TEST(Compositor, PlanePixelsAreRealTimesOneMinusAlpha) {
  const IgnoreLlvmpipeLeaks ignore;
  for (const bool srgb : {false, true}) {
    CompositorOptions o;
    o.srgb = srgb;
    std::string why;
    auto c = make(o, &why);
    if (!c) GTEST_SKIP() << "EGL/OpenGL unavailable: " << why;
    const ShadowPlane g = ground();
    c->set_planes({g});
    PlaneImage a;
    a.columns = g.columns(), a.rows = g.rows();
    for (int r = 0; r < a.rows; ++r)
      for (int q = 0; q < a.columns; ++q) {
        a.alpha_unorm16.push_back(to_unorm16(static_cast<float>(q) / static_cast<float>(a.columns)));  // R ramps along u (columns)
        a.alpha_unorm16.push_back(to_unorm16(static_cast<float>(r) / static_cast<float>(a.rows)));     // G along v (rows)
        a.alpha_unorm16.push_back(to_unorm16(0.5f));
      }
    c->set_plane_alpha(0, a);
    const Mesh box = box_mesh({-1, 2, 0}, {1, 4, 2});
    const auto pos = corners(box);
    c->set_model(pos);
    c->set_model_colours(std::vector<Eigen::Vector3f>(pos.size(), Eigen::Vector3f(0.2f, 0.9f, 0.4f)));
    RgbImage bg = constant(640, 480, 0);
    for (int y = 0; y < 480; ++y)
      for (int x = 0; x < 640; ++x)
        for (int ch = 0; ch < 3; ++ch)
          bg.rgb[(static_cast<std::size_t>(y) * 640 + static_cast<std::size_t>(x)) * 3 + static_cast<std::size_t>(ch)] =
              static_cast<std::uint8_t>(40 + (x * 3 + y * 5 + ch * 70) % 210);
    const Eigen::Matrix4d T = pose();
    CompositorTimings t;
    const RgbImage out = c->render(T, bg, &t);
    EXPECT_GE(t.ms_draw, 0);
    const calib::CameraModel m = hmd_model();
    const Eigen::Matrix3d R_enu_cam = T.topLeftCorner<3, 3>().transpose();
    const Eigen::Vector3d C(0, -6, 1.7);
    const auto dec = [](double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); };
    const auto enc = [](double v) { return v <= 0.0031308 ? 12.92 * v : 1.055 * std::pow(v, 1 / 2.4) - 0.055; };
    int plane_px = 0, sky_px = 0, worst = 0;
    for (int y = 0; y < 480; y += 3)
      for (int x = 0; x < 640; x += 3) {
        const auto v = m.unproject({Eigen::Vector2d(x, y)});
        const Eigen::Vector3d d = R_enu_cam * v[0];
        // Skip rays near the box (dilated 0.3 m): slab test.
        const Eigen::Vector3d lo(-1.3, 1.7, -1), hi(1.3, 4.3, 2.3);
        double t0 = 0, t1 = 1e9;
        for (int k = 0; k < 3; ++k) {
          const double ta = (lo[k] - C[k]) / d[k], tb = (hi[k] - C[k]) / d[k];
          t0 = std::max(t0, std::min(ta, tb)), t1 = std::min(t1, std::max(ta, tb));
        }
        if (t0 <= t1) continue;
        Eigen::Vector3d alpha = Eigen::Vector3d::Zero();
        if (d.z() < -1e-3) {
          const Eigen::Vector3d X = C - C.z() / d.z() * d;
          const Eigen::Vector2d s = g.texel_coordinates(X);
          const bool inside = s.x() > 1 && s.x() < 63 && s.y() > 1 && s.y() < 63;
          const bool near_edge = s.x() > -2 && s.x() < 66 && s.y() > -2 && s.y() < 66 && !inside;
          if (near_edge || (X - C).norm() > 25) continue;  // the plane's border is blurred
          if (inside) alpha = {(s.x() - 0.5) / 64, (s.y() - 0.5) / 64, 0.5};
        }
        for (int ch = 0; ch < 3; ++ch) {
          const double b = bg.at(x, y, ch);
          double want = b * (1 - alpha[ch]);
          if (srgb) want = 255 * enc(dec(b / 255) * (1 - alpha[ch]));
          const int diff = static_cast<int>(std::abs(out.at(x, y, ch) - want) + 0.5 - 1e-9);
          worst = std::max(worst, diff);
          EXPECT_LE(std::abs(out.at(x, y, ch) - want), 1.0)
              << "pixel " << x << "," << y << " ch " << ch << " alpha " << alpha[ch] << (srgb ? " srgb" : " linear");
        }
        (alpha[2] > 0 ? plane_px : sky_px)++;
      }
    EXPECT_GT(plane_px, 3000);
    EXPECT_GT(sky_px, 1000);
  }
}

// The warp on the CPU (what a software renderer uses) and in the shader (a GPU's) resample the
// same two pinhole images: the composites agree within rounding everywhere.
TEST(Compositor, CpuWarpEqualsTheShaderWarp) {
  const IgnoreLlvmpipeLeaks ignore;
  std::vector<RgbImage> outs;
  for (const WarpOn w : {WarpOn::kGpu, WarpOn::kCpu}) {
    CompositorOptions o;
    o.warp = w;
    std::string why;
    auto c = make(o, &why);
    if (!c) GTEST_SKIP() << "EGL/OpenGL unavailable: " << why;
    EXPECT_EQ(c->warps_on_cpu(), w == WarpOn::kCpu);
    const ShadowPlane g = ground();
    c->set_planes({g});
    PlaneImage a;
    a.columns = g.columns(), a.rows = g.rows();
    for (int r = 0; r < a.rows; ++r)
      for (int q = 0; q < a.columns; ++q)
        for (int ch = 0; ch < 3; ++ch)
          a.alpha_unorm16.push_back(to_unorm16(static_cast<float>((q / 7 + r / 5 + ch) % 3) * 0.45f));  // blocks: edges everywhere
    c->set_plane_alpha(0, a);
    const Mesh box = box_mesh({-1, 2, 0}, {1, 4, 2});
    const auto pos = corners(box);
    c->set_model(pos);
    std::vector<Eigen::Vector3f> col;
    for (std::size_t k = 0; k < pos.size(); ++k) col.emplace_back(0.02f * static_cast<float>(k % 40), 0.5f, 0.9f);
    c->set_model_colours(col);
    RgbImage bg = constant(640, 480, 0);
    for (std::size_t k = 0; k < bg.rgb.size(); ++k) bg.rgb[k] = static_cast<std::uint8_t>(30 + (k * 7) % 220);
    outs.push_back(c->render(pose(), bg));
  }
  ASSERT_EQ(outs[0].rgb.size(), outs[1].rgb.size());
  int worst = 0;
  double sum = 0;
  for (std::size_t k = 0; k < outs[0].rgb.size(); ++k) {
    const int d = std::abs(int(outs[0].rgb[k]) - int(outs[1].rgb[k]));
    worst = std::max(worst, d);
    sum += d;
  }
  EXPECT_LE(worst, 3) << "the two warps differ by more than filtering rounding";
  EXPECT_LT(sum / static_cast<double>(outs[0].rgb.size()), 0.05);
}

TEST(Compositor, BadInputsAreRefused) {
  const IgnoreLlvmpipeLeaks ignore;
  std::string why;
  auto c = make({}, &why);
  if (!c) GTEST_SKIP() << "EGL/OpenGL unavailable: " << why;
  EXPECT_THROW(c->render(pose(), constant(320, 240, 0)), InvalidArgument);
  Eigen::Matrix4d T = pose();
  T(0, 0) = std::nan("");
  EXPECT_THROW(c->render(T, constant(640, 480, 0)), InvalidArgument);
  T = pose() * 2.0;
  T(3, 3) = 1;
  EXPECT_THROW(c->render(T, constant(640, 480, 0)), InvalidArgument);
  EXPECT_THROW(c->set_model(std::vector<Eigen::Vector3f>(4)), InvalidArgument);
  c->set_model(std::vector<Eigen::Vector3f>(3, Eigen::Vector3f::Zero()));
  EXPECT_THROW(c->set_model_colours(std::vector<Eigen::Vector3f>(6)), InvalidArgument);
  c->set_planes({ground()});
  PlaneImage a;
  a.columns = 3, a.rows = 3;
  a.alpha_unorm16.assign(27, to_unorm16(0.5f));
  EXPECT_THROW(c->set_plane_alpha(0, a), InvalidArgument);
  EXPECT_THROW(c->set_plane_alpha(1, a), InvalidArgument);
  // NaN colours are taken as 0, and alpha 0 removes no light: the frame is the background.
  // (alpha is unorm16: no NaN can reach the compositor; a NaN the recombiner met is 0.)
  a.columns = 64, a.rows = 64;
  a.alpha_unorm16.assign(64 * 64 * 3, to_unorm16(std::numeric_limits<float>::quiet_NaN()));
  c->set_plane_alpha(0, a);
  c->set_model_colours(std::vector<Eigen::Vector3f>(3, Eigen::Vector3f::Constant(std::nanf(""))));
  const RgbImage bg = constant(640, 480, 77);
  const RgbImage out = c->render(pose(), bg);
  EXPECT_EQ(out.rgb, bg.rgb);
  EXPECT_THROW(Compositor(hmd_model(), [] {
                 CompositorOptions o;
                 o.supersample = 0;
                 return o;
               }()),
               InvalidArgument);
}

TEST(Compositor, EglContextIsCoreThreeThreeOrBetter) {
  const IgnoreLlvmpipeLeaks ignore;
  try {
    const EglContext e = EglContext::create();
    const std::string v = e.gl_version();
    ASSERT_FALSE(v.empty());
    EXPECT_GE(std::stod(v.substr(0, 3)), 3.3) << v;
  } catch (const IoError& e) {
    GTEST_SKIP() << "EGL/OpenGL unavailable: " << e.what();
  }
}

}  // namespace
}  // namespace skyshade::runtime
