// Chessboard detection: OpenCV's detectors, the lattice order (symmetric boards included) and
// cornerSubPix. docs/DETECTION.md "Saddles" and "Symmetric chessboards".
#include "chessboard_detect.hpp"

#include <algorithm>
#include <cmath>
#include <optional>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace skyshade::calib::detail {
namespace {

std::optional<double> sample(const cv::Mat& im, cv::Point2d p) {
  if (!(p.x >= 0 && p.y >= 0 && p.x <= im.cols - 1.0 && p.y <= im.rows - 1.0)) return std::nullopt;
  const int x0 = std::min(static_cast<int>(p.x), im.cols - 2), y0 = std::min(static_cast<int>(p.y), im.rows - 2);
  const double fx = p.x - x0, fy = p.y - y0;
  auto at = [&](int x, int y) { return static_cast<double>(im.at<std::uint8_t>(y, x)); };
  return (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) + fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
}

// Mean grey of a square's middle (9 samples within +-0.2 of the square around its centre c,
// square axes a, b), or nothing when a sample leaves the image.
std::optional<double> square_grey(const cv::Mat& im, cv::Point2d c, cv::Point2d a, cv::Point2d b) {
  double sum = 0;
  for (int i = -1; i <= 1; ++i)
    for (int j = -1; j <= 1; ++j) {
      const auto v = sample(im, c + 0.2 * i * a + 0.2 * j * b);
      if (!v) return std::nullopt;
      sum += *v;
    }
  return sum / 9;
}

// Whether the corner square diagonally outside lattice point 0 is black: darker than the mean of
// its two neighbours along the board's edges (which have the other colour). Relative, so shadows
// and exposure do not matter; nothing when a square is off the image.
std::optional<bool> corner_square_black(const cv::Mat& im, const std::vector<cv::Point2f>& q, int w) {
  const cv::Point2d p0 = q[0], a = cv::Point2d(q[1]) - p0, b = cv::Point2d(q[static_cast<std::size_t>(w)]) - p0;
  const auto diag = square_grey(im, p0 - 0.5 * a - 0.5 * b, a, b);
  const auto right = square_grey(im, p0 + 0.5 * a - 0.5 * b, a, b);
  const auto below = square_grey(im, p0 - 0.5 * a + 0.5 * b, a, b);
  if (!diag || !right || !below) return std::nullopt;
  return *diag < 0.5 * (*right + *below);
}

// Summed signed area of the lattice cells in the image (y down): > 0 when lattice +x, +y map to
// image right, down locally (the printed side seen by the camera).
double lattice_winding(const std::vector<cv::Point2f>& q, int w, int h) {
  double s = 0;
  for (int r = 0; r + 1 < h; ++r)
    for (int c = 0; c + 1 < w; ++c) {
      const cv::Point2d p = q[static_cast<std::size_t>(r * w + c)];
      const cv::Point2d u = cv::Point2d(q[static_cast<std::size_t>(r * w + c + 1)]) - p;
      const cv::Point2d v = cv::Point2d(q[static_cast<std::size_t>((r + 1) * w + c)]) - p;
      s += u.x * v.y - u.y * v.x;
    }
  return s;
}

// Image angle (rad, -pi..pi) of the lattice +x axis: the sum over rows of last - first point.
double x_axis_angle(const std::vector<cv::Point2f>& q, int w, int h) {
  cv::Point2d d(0, 0);
  for (int r = 0; r < h; ++r) {
    d += cv::Point2d(q[static_cast<std::size_t>(r * w + w - 1)]) - cv::Point2d(q[static_cast<std::size_t>(r * w)]);
  }
  return std::atan2(d.y, d.x);
}

}  // namespace

int saddle_half_window(const std::vector<cv::Point2f>& pts, double fraction, int fixed_px) {
  if (fixed_px > 0) return fixed_px;
  std::vector<double> nn;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    double best = 1e30;
    for (std::size_t j = 0; j < pts.size(); ++j)
      if (i != j) best = std::min(best, static_cast<double>(cv::norm(pts[i] - pts[j])));
    nn.push_back(best);
  }
  if (nn.empty()) return 3;
  std::nth_element(nn.begin(), nn.begin() + static_cast<long>(nn.size() / 2), nn.end());
  return std::clamp(static_cast<int>(fraction * nn[nn.size() / 2]), 2, 15);
}

void refine_saddles(const cv::Mat& image, std::vector<cv::Point2f>& pts, int half_window) {
  if (pts.empty()) return;
  cv::cornerSubPix(image, pts, cv::Size(half_window, half_window), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 60, 0.0005));
}

std::vector<std::vector<int>> grid_orders(int w, int h) {
  std::vector<std::vector<int>> out;
  for (int transpose = 0; transpose < (w == h ? 2 : 1); ++transpose)
    for (int flip = 0; flip < 4; ++flip) {
      std::vector<int> m(static_cast<std::size_t>(w) * h);
      for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
          int sc = (flip & 1) ? w - 1 - c : c, sr = (flip & 2) ? h - 1 - r : r;
          if (transpose) std::swap(sc, sr);
          m[static_cast<std::size_t>(r * w + c)] = sr * w + sc;
        }
      out.push_back(std::move(m));
    }
  return out;
}

OrderedGrid order_chessboard(const cv::Mat& image, const std::vector<cv::Point2f>& corners, int w, int h,
                             bool half_turn_symmetric) {
  OrderedGrid best;
  double best_angle = 10;
  int nblack = 0, nright = 0;
  for (const auto& m : grid_orders(w, h)) {
    std::vector<cv::Point2f> q(m.size());
    for (std::size_t i = 0; i < m.size(); ++i) q[i] = corners[static_cast<std::size_t>(m[i])];
    if (lattice_winding(q, w, h) <= 0) continue;  // left-handed: the mirror of the printed side
    ++nright;
    const auto black = corner_square_black(image, q, w);
    if (!black || !*black) continue;
    ++nblack;
    // Ties (+x exactly vertical in the image) go to the order whose +x points up: never a toss.
    const double a = x_axis_angle(q, w, h), key = std::abs(a) - (a < 0 ? 1e-9 : 0);
    if (key < best_angle) {
      best_angle = key;
      best.points = std::move(q);
    }
  }
  if (nblack == 0) {
    best.points.clear();
    best.why = nright == 0 ? "chessboard corners wind the wrong way: refused"
                           : "chessboard seen mirrored (no right-handed order starts at a black corner square): refused";
    return best;
  }
  if (nblack > 1 && !half_turn_symmetric) {
    best.points.clear();
    best.why = "chessboard orientation ambiguous (" + std::to_string(nblack) +
               " right-handed orders start at a black corner square): refused";
    return best;
  }
  best.rule = half_turn_symmetric ? "image-x" : "pattern";
  return best;
}

GridObservation detect_chessboard(const GrayImage& image, const BoardDefinition& b, const DetectOptions& o) {
  GridObservation g;
  g.points.assign(static_cast<std::size_t>(b.width_n) * b.height_n, Eigen::Vector3d(-1, -1, -1));
  const cv::Mat img(image.height, image.width, CV_8UC1, const_cast<std::uint8_t*>(image.pixels.data()));
  const cv::Size size(b.width_n, b.height_n);
  const std::size_t n = static_cast<std::size_t>(b.width_n) * b.height_n;
  std::vector<cv::Point2f> pts;
  // SB first (sub-pixel on its own); the classic detector when SB finds nothing: through a
  // > 180 deg fisheye SB misses strongly curved close-up boards that the classic quad grouping
  // finds (measured: docs/DETECTION.md "Symmetric chessboards / real fisheye set").
  if (cv::findChessboardCornersSB(img, size, pts, cv::CALIB_CB_EXHAUSTIVE | cv::CALIB_CB_ACCURACY) && pts.size() == n) {
    g.detector = "sb";
  } else {
    pts.clear();
    if (!cv::findChessboardCorners(img, size, pts, cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE) ||
        pts.size() != n)
      return g;
    g.detector = "classic";
    g.notes.push_back("found by findChessboardCorners (findChessboardCornersSB found nothing)");
  }
  OrderedGrid ordered = order_chessboard(img, pts, b.width_n, b.height_n, board_half_turn_symmetric(b));
  if (ordered.points.empty()) {
    g.mirrored = true;
    g.notes.push_back(ordered.why);
    return g;
  }
  g.order = ordered.rule;
  if (o.refine != CornerRefine::kNone)
    refine_saddles(img, ordered.points, saddle_half_window(ordered.points, 0.3, o.saddle_half_window_px));
  for (std::size_t i = 0; i < n; ++i) g.points[i] = {static_cast<double>(ordered.points[i].x), static_cast<double>(ordered.points[i].y), 1.0};
  return g;
}

}  // namespace skyshade::calib::detail
