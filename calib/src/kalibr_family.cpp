// Kalibr's AprilGrid: the 2-bit-border variant of a libapriltag family and the detection steps
// its corner squares need (docs/DETECTION.md, "Kalibr AprilGrid").
#include "kalibr_family.hpp"

#include <apriltag.h>

#include <algorithm>
#include <cmath>
#include <string>

#include <opencv2/imgproc.hpp>

#include "apriltag_family.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib::detail {

void widen_family_border(apriltag_family_t* family, int border_bits) {
  if (border_bits < 1 || border_bits > 2)
    throw InvalidArgument("tag border_bits must be 1 or 2, got " + std::to_string(border_bits));
  const int extra = border_bits - 1;
  if (extra == 0) return;
  // libapriltag's bit positions count from the border's outer edge; its decoder samples the
  // black model at half a bit inside that edge and the white one half a bit outside, so only
  // the data bits move and the tag grows by 2 * extra bits.
  for (uint32_t i = 0; i < family->nbits; ++i) {
    family->bit_x[i] += static_cast<uint32_t>(extra);
    family->bit_y[i] += static_cast<uint32_t>(extra);
  }
  family->width_at_border += 2 * extra;
  family->total_width += 2 * extra;
}

const std::vector<KalibrPass>& kalibr_passes() {
  // Measured on the 30 real D435i frames (docs/DETECTION.md): the plain image alone finds 85 %
  // of the reference's corners (where blur breaks the diagonal necks); eroded passes at 1.5x
  // and 2x bring it to 96 %; a 3x pass adds 0.4 % for twice the time.
  static const std::vector<KalibrPass> passes = {{1.0, false}, {1.5, true}, {2.0, true}};
  return passes;
}

GrayImage kalibr_pass_image(const GrayImage& image, const KalibrPass& pass, double* sx, double* sy) {
  const cv::Mat in(image.height, image.width, CV_8UC1, const_cast<std::uint8_t*>(image.pixels.data()));
  const int w = std::max(1, static_cast<int>(std::lround(image.width * pass.scale)));
  const int h = std::max(1, static_cast<int>(std::lround(image.height * pass.scale)));
  cv::Mat out;
  if (w == image.width && h == image.height)
    out = in.clone();
  else
    cv::resize(in, out, cv::Size(w, h), 0, 0, cv::INTER_LINEAR);
  if (pass.erode) cv::dilate(out, out, cv::getStructuringElement(cv::MORPH_CROSS, cv::Size(3, 3)));
  *sx = static_cast<double>(w) / image.width;
  *sy = static_cast<double>(h) / image.height;
  GrayImage g;
  g.width = w;
  g.height = h;
  g.pixels.resize(static_cast<std::size_t>(w) * h);
  for (int y = 0; y < h; ++y) std::copy_n(out.ptr<std::uint8_t>(y), w, g.pixels.data() + static_cast<std::size_t>(y) * w);
  return g;
}

void kalibr_pass_corners_to_image(std::array<Eigen::Vector2d, 4>& c, double sx, double sy, bool eroded) {
  // cv::resize maps pixel centres as x_out + 0.5 = s (x_in + 0.5).
  for (auto& p : c) p = {(p.x() + 0.5) / sx - 0.5, (p.y() + 0.5) / sy - 0.5};
  if (!eroded) return;
  const std::array<Eigen::Vector2d, 4> o = c;
  const double r = 1.0 / std::min(sx, sy);  // one scaled pixel, in original pixels
  for (std::size_t j = 0; j < 4; ++j) {
    const Eigen::Vector2d a = o[j] - o[(j + 1) % 4], b = o[j] - o[(j + 3) % 4];
    if (a.norm() > 0 && b.norm() > 0) c[j] = o[j] + r * (a.normalized() + b.normalized());
  }
}

void refine_saddle_corners(const GrayImage& image, std::vector<TagDetection>& tags, int border_cells,
                           std::vector<std::array<bool, 4>>& ok) {
  const cv::Mat im(image.height, image.width, CV_8UC1, const_cast<std::uint8_t*>(image.pixels.data()));
  const cv::TermCriteria stop(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 60, 0.0005);
  for (std::size_t i = 0; i < tags.size(); ++i) {
    auto& c = tags[i].corners_px;
    double side = 1e300;
    for (std::size_t e = 0; e < 4; ++e) side = std::min(side, (c[e] - c[(e + 1) % 4]).norm());
    const double bit = side / std::max(1, border_cells);
    const int half = std::clamp(static_cast<int>(std::lround(1.2 * bit)), 2, 15);
    const double guard = std::max(1.5, 0.7 * bit);
    std::vector<cv::Point2f> pts, start;
    for (const auto& p : c) pts.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
    start = pts;
    // cornerSubPix needs its window inside the image; corners nearer the edge stay missing.
    const auto inside = [&](const cv::Point2f& p) {
      const double x = static_cast<double>(p.x), y = static_cast<double>(p.y);
      return x >= half + 1 && y >= half + 1 && x <= image.width - half - 2 && y <= image.height - half - 2;
    };
    std::vector<cv::Point2f> in_pts;
    std::vector<std::size_t> which;
    for (std::size_t k = 0; k < 4; ++k) {
      if (ok[i][k] && inside(pts[k])) {
        in_pts.push_back(pts[k]);
        which.push_back(k);
      } else {
        ok[i][k] = false;
      }
    }
    if (in_pts.empty()) continue;
    cv::cornerSubPix(im, in_pts, cv::Size(half, half), cv::Size(-1, -1), stop);
    for (std::size_t n = 0; n < which.size(); ++n) {
      const std::size_t k = which[n];
      const cv::Point2f d = in_pts[n] - start[k];
      // cornerSubPix returns the start point unchanged when it left its window: diverged. On
      // the real board these are the 4 outer corners, whose squares carry the mounting screws;
      // an edge-fit fallback there kept them but made cross-validation worse (DETECTION.md).
      if (in_pts[n] == start[k] || std::hypot(static_cast<double>(d.x), static_cast<double>(d.y)) > guard) {
        ok[i][k] = false;
        continue;
      }
      c[k] = {in_pts[n].x, in_pts[n].y};
    }
  }
}

}  // namespace skyshade::calib::detail
