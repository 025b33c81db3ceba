// Synthetic board views with exact truth (docs/DETECTION.md, "Synthetic views").
#include "skyshade/sim/board_render.hpp"

#include <algorithm>
#include <cmath>
#include <random>

#include <Eigen/Geometry>
#include <opencv2/imgproc.hpp>

#include "skyshade/calib/board_pattern.hpp"
#include "skyshade/error.hpp"

namespace skyshade::sim {

using namespace calib;  // boards, their pattern and camera models


void RenderOptions::validate() const {
  if (supersample < 1 || supersample > 16)
    throw InvalidArgument("render supersample must be 1..16, got " + std::to_string(supersample));
  auto finite_nonneg = [](double v, const char* name) {
    if (!std::isfinite(v) || v < 0)
      throw InvalidArgument(std::string("render ") + name + " must be finite and >= 0, got " + format_value(v));
  };
  finite_nonneg(blur_sigma_px, "blur_sigma_px");
  finite_nonneg(noise_sigma, "noise_sigma");
  finite_nonneg(vignetting, "vignetting");
  if (vignetting >= 1) throw InvalidArgument("render vignetting must be < 1, got " + format_value(vignetting));
  for (double v : {black, white, background})
    if (!(v >= 0 && v <= 255)) throw InvalidArgument("render grey levels must be in [0, 255], got " + format_value(v));
}

RenderedView render_board_view(const BoardDefinition& board_in, const CameraModel& model,
                               const std::array<double, 6>& rt, const RenderOptions& o) {
  o.validate();
  for (double v : rt)
    if (!std::isfinite(v)) throw InvalidArgument("render rt_cam_board has a non-finite value " + format_value(v));
  const BoardPattern pattern(board_in);
  const BoardDefinition& board = pattern.board();
  const Eigen::Vector3d r(rt[0], rt[1], rt[2]);
  const Eigen::Matrix3d R =
      r.norm() > 0 ? Eigen::AngleAxisd(r.norm(), r.normalized()).toRotationMatrix() : Eigen::Matrix3d::Identity();
  const Eigen::Vector3d t(rt[3], rt[4], rt[5]);
  const int W = model.width_px(), H = model.height_px();
  // The printed side (board -z) faces the camera when the camera centre is at board z < 0.
  const Eigen::Vector3d cam_in_board = -R.transpose() * t;
  const bool visible = cam_in_board.z() < 0;

  RenderedView view;
  view.image.width = W;
  view.image.height = H;
  std::vector<float> img(static_cast<std::size_t>(W) * H, static_cast<float>(o.background));

  // Truth: the exact projections of the lattice.
  {
    const std::vector<Eigen::Vector3d> pb = board_points_m(board);
    std::vector<Eigen::Vector3d> pc;
    for (const auto& p : pb) pc.push_back(R * p + t);
    std::vector<PointStatus> st;
    const std::vector<Eigen::Vector2d> q = model.project(pc, &st);
    for (std::size_t i = 0; i < q.size(); ++i) {
      const bool in = visible && st[i] == PointStatus::kOk && q[i].x() >= -0.5 && q[i].y() >= -0.5 &&
                      q[i].x() <= W - 0.5 && q[i].y() <= H - 0.5;
      view.truth_px.emplace_back(q[i].x(), q[i].y(), in ? 1.0 : -1.0);
    }
  }

  if (visible) {
    // Image region the page covers: project a dense grid over the page.
    double x0 = 1e30, y0 = 1e30, x1 = -1e30, y1 = -1e30;
    std::vector<Eigen::Vector3d> page;
    constexpr int kGrid = 64;
    for (int j = 0; j <= kGrid; ++j)
      for (int i = 0; i <= kGrid; ++i) {
        const double bx = pattern.page_x0_m() + (pattern.page_x1_m() - pattern.page_x0_m()) * i / kGrid;
        const double by = pattern.page_y0_m() + (pattern.page_y1_m() - pattern.page_y0_m()) * j / kGrid;
        page.push_back(R * Eigen::Vector3d(bx, by, 0) + t);
      }
    std::vector<PointStatus> st;
    const auto q = model.project(page, &st);
    for (std::size_t i = 0; i < q.size(); ++i)
      if (has_value(st[i])) {
        x0 = std::min(x0, q[i].x());
        y0 = std::min(y0, q[i].y());
        x1 = std::max(x1, q[i].x());
        y1 = std::max(y1, q[i].y());
      }
    const int ix0 = std::max(0, static_cast<int>(std::floor(x0)) - 4);
    const int iy0 = std::max(0, static_cast<int>(std::floor(y0)) - 4);
    const int ix1 = std::min(W - 1, static_cast<int>(std::ceil(x1)) + 4);
    const int iy1 = std::min(H - 1, static_cast<int>(std::ceil(y1)) + 4);
    if (ix0 <= ix1 && iy0 <= iy1) {
      // Board coordinates at every pixel corner of the region (exact unprojection), then
      // bilinear within a pixel for the sub-samples (the map is smooth at 1 px scale).
      const int cw = ix1 - ix0 + 2, ch = iy1 - iy0 + 2;
      std::vector<double> uv(static_cast<std::size_t>(cw) * ch * 2);
      for (int j = 0; j < ch; ++j)
        for (int i = 0; i < cw; ++i) {
          uv[2 * (static_cast<std::size_t>(j) * cw + i)] = ix0 + i - 0.5;
          uv[2 * (static_cast<std::size_t>(j) * cw + i) + 1] = iy0 + j - 0.5;
        }
      std::vector<double> v(static_cast<std::size_t>(cw) * ch * 3);
      std::vector<PointStatus> vs(static_cast<std::size_t>(cw) * ch);
      model.unproject(uv.data(), vs.size(), v.data(), vs.data());
      // Ray c + s d (camera frame, c = 0) hits the plane n.(p - t) = 0 with n = R z.
      const Eigen::Vector3d n = R.col(2);
      const double nt = n.dot(t);
      std::vector<Eigen::Vector2d> bxy(vs.size(), Eigen::Vector2d(NAN, NAN));
      for (std::size_t k = 0; k < vs.size(); ++k) {
        if (!has_value(vs[k])) continue;
        const Eigen::Vector3d d(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
        const double dn = n.dot(d);
        if (std::abs(dn) < 1e-12) continue;
        const double s = nt / dn;
        if (!(s > 0)) continue;
        const Eigen::Vector3d pb = R.transpose() * (s * d - t);
        bxy[k] = pb.head<2>();
      }
      const int S = o.supersample;
      for (int y = iy0; y <= iy1; ++y)
        for (int x = ix0; x <= ix1; ++x) {
          const std::size_t k00 = static_cast<std::size_t>(y - iy0) * cw + (x - ix0);
          const Eigen::Vector2d& a = bxy[k00];
          const Eigen::Vector2d& b = bxy[k00 + 1];
          const Eigen::Vector2d& c = bxy[k00 + static_cast<std::size_t>(cw)];
          const Eigen::Vector2d& d = bxy[k00 + static_cast<std::size_t>(cw) + 1];
          if (!(a.allFinite() && b.allFinite() && c.allFinite() && d.allFinite())) continue;
          double sum = 0;
          for (int sj = 0; sj < S; ++sj)
            for (int si = 0; si < S; ++si) {
              const double fx = (si + 0.5) / S, fy = (sj + 0.5) / S;
              const Eigen::Vector2d p = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d);
              const int val = pattern.value(p.x(), p.y());
              sum += val < 0 ? o.background : (val ? o.white : o.black);
            }
          img[static_cast<std::size_t>(y) * W + x] = static_cast<float>(sum / (S * S));
        }
    }
  }

  cv::Mat m(H, W, CV_32FC1, img.data());
  if (o.blur_sigma_px > 0) cv::GaussianBlur(m, m, cv::Size(0, 0), o.blur_sigma_px, o.blur_sigma_px, cv::BORDER_REPLICATE);
  std::mt19937 rng(o.seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  const double cx = 0.5 * (W - 1), cy = 0.5 * (H - 1);
  const double r2max = cx * cx + cy * cy;
  view.image.pixels.resize(img.size());
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const std::size_t k = static_cast<std::size_t>(y) * W + x;
      const double r2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy)) / r2max;
      double val = static_cast<double>(img[k]) * (1 - o.vignetting * r2);
      if (o.noise_sigma > 0) val += o.noise_sigma * noise(rng);
      view.image.pixels[k] = static_cast<std::uint8_t>(std::clamp(std::lround(val), 0L, 255L));
    }
  return view;
}

}  // namespace skyshade::sim
