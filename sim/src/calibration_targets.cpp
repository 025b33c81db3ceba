#include "skyshade/sim/calibration_targets.hpp"

#include <cmath>
#include <string>

#include "skyshade/error.hpp"

namespace skyshade::sim {
namespace {

void check_size(int w, int h, const char* what) {
  if (w < 1 || h < 1 || w > 65536 || h > 65536)
    throw InvalidArgument(std::string(what) + ": size " + std::to_string(w) + "x" + std::to_string(h) + " must be in [1, 65536]");
}

// Inside a convex quad given in order (either winding): the pixel centre on one side of every edge.
bool inside(const std::array<Eigen::Vector2d, 4>& q, const Eigen::Vector2d& p) {
  int pos = 0, neg = 0;
  for (int k = 0; k < 4; ++k) {
    const Eigen::Vector2d a = q[std::size_t(k)], b = q[std::size_t((k + 1) % 4)];
    const double cross = (b - a).x() * (p - a).y() - (b - a).y() * (p - a).x();
    pos += cross > 0, neg += cross < 0;
  }
  return pos == 0 || neg == 0;
}

}  // namespace

luminance::ImageF flat_field_radiance(int width, int height, const Eigen::Vector3d& rgb, const Eigen::Vector2d& gradient,
                                      double heading_deg) {
  check_size(width, height, "flat_field_radiance");
  if (!(rgb.allFinite() && rgb.minCoeff() >= 0)) throw InvalidArgument("flat_field_radiance: rgb must be finite and >= 0");
  const double h = heading_deg * 3.14159265358979323846 / 180;
  const Eigen::Vector2d g(std::cos(h) * gradient.x() - std::sin(h) * gradient.y(), std::sin(h) * gradient.x() + std::cos(h) * gradient.y());
  const double cx = (width - 1) / 2.0, cy = (height - 1) / 2.0;
  luminance::ImageF out(width, height, 3);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      const double f = 1 + g.x() * (x - cx) + g.y() * (y - cy);
      if (!(f >= 0)) throw InvalidArgument("flat_field_radiance: the gradient makes the radiance negative at (" + std::to_string(x) + ", " + std::to_string(y) + ")");
      float* o = out.pixel(x, y);
      for (int c = 0; c < 3; ++c) o[c] = static_cast<float>(rgb[c] * f);
    }
  return out;
}

std::vector<luminance::ChartPatch> chart_layout(const Eigen::Vector2d& origin, double patch_px, double gap_px) {
  std::vector<luminance::ChartPatch> patches = luminance::Chart::colour_checker_24();
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 6; ++c) {
      const Eigen::Vector2d tl = origin + Eigen::Vector2d(c * (patch_px + gap_px), r * (patch_px + gap_px));
      patches[std::size_t(6 * r + c)].corners_px = {tl, tl + Eigen::Vector2d(patch_px, 0), tl + Eigen::Vector2d(patch_px, patch_px),
                                                    tl + Eigen::Vector2d(0, patch_px)};
    }
  return patches;
}

luminance::ImageF chart_radiance(int width, int height, const std::vector<luminance::ChartPatch>& patches,
                                 const Eigen::Vector3d& white, const Eigen::Vector3d& background) {
  check_size(width, height, "chart_radiance");
  luminance::ImageF out(width, height, 3);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      Eigen::Vector3d L = background;
      for (const auto& p : patches)
        if (inside(p.corners_px, Eigen::Vector2d(x, y))) {
          L = p.reference_rgb.cwiseProduct(white);
          break;
        }
      float* o = out.pixel(x, y);
      for (int c = 0; c < 3; ++c) o[c] = static_cast<float>(L[c]);
    }
  return out;
}

}  // namespace skyshade::sim
