#pragma once
// Tag and board detection (libapriltag 3.3, OpenCV inside the .cpp only) with sub-pixel corner
// refinement that holds through strongly distorted (>= 180 deg fisheye) lenses. docs/DETECTION.md.
//
// Pixels: (0,0) is the centre of the top-left pixel (AprilTag's 0.5 px shift is removed here).
#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/base/resource_limits.hpp"

#include "skyshade/calib/board.hpp"

namespace skyshade::calib {

// 8-bit grey image, row-major, width * height bytes.
struct GrayImage {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> pixels;
  std::uint8_t at(int x, int y) const { return pixels[static_cast<std::size_t>(y) * width + x]; }
};
// Detection refuses images with a side below this: no tag fits, and libapriltag 3.3 crashes
// (SIGSEGV) on images 1 or 2 pixels tall.
inline constexpr int kMinDetectImageSide_px = 8;
// Any format OpenCV reads, converted to grey. The size is read from the file's header (PNG,
// JPEG, TIFF, BMP, PNM) before decoding, and images of more than max_pixels pixels or a side
// under kMinDetectImageSide_px are refused (LimitExceeded / InvalidArgument naming the file and
// its size). The default cap is the process's (resource_limits().max_image_pixels): OpenCV would
// decode a 30000 x 30000 PNG (6 GB) first.
// Throws IoError (unreadable/missing/not a regular file), ParseError (not an image / corrupt).
GrayImage load_gray_image(const std::string& path, std::uint64_t max_pixels);
GrayImage load_gray_image(const std::string& path);  // resource_limits().max_image_pixels
void save_gray_image(const GrayImage& image, const std::string& path);  // PNG; throws IoError

enum class CornerRefine {
  kNone,            // AprilTag's corners as they are (quads with straight edges)
  kEdgeFit,         // the project's: each edge fitted as a curve from the image, edges intersected
  kCornerSubPix,    // OpenCV cornerSubPix on the tag corners (naive; worse on L-corners)
  kAprilTagEdges,   // AprilTag's own refine_edges (buggy in 3.3; for comparison)
};
const char* to_string(CornerRefine refine);
CornerRefine corner_refine_from_string(const std::string& name);  // throws InvalidArgument

struct DetectOptions {
  int threads = 0;                  // detect_board_images: images in parallel; 0 = hardware
  int apriltag_threads = 1;         // libapriltag's own worker threads per image
  double quad_decimate = 1.0;       // 1 = full resolution (3.3's decimation shifts corners)
  double quad_sigma = 0.0;          // AprilTag's Gaussian blur before quad detection
  CornerRefine refine = CornerRefine::kEdgeFit;
  int max_hamming = 1;              // accepted bit errors per tag
  double min_decision_margin = 20;  // weaker detections are dropped
  // Edge fit: polynomial degree of each edge (offset along the normal as a function of the
  // position along the edge); 2 captures the curvature a fisheye gives a straight edge; 1 was
  // measured better on near-pinhole photographs with small tags (docs/DETECTION.md).
  int edge_degree = 2;
  // ChArUco / chessboard saddle refinement: half window, px (0 = from the square size).
  int saddle_half_window_px = 0;
  // detect_board_images: larger images are refused before decoding (load_gray_image).
  std::uint64_t max_image_pixels = resource_limits().max_image_pixels;
  void validate() const;  // throws InvalidArgument
};

struct TagDetection {
  int id = -1;
  std::array<Eigen::Vector2d, 4> corners_px;  // AprilTag's corner order, project pixel convention
  double decision_margin = 0.0;
  int hamming = 0;
};

// All tags of `family` (e.g. "tag36h11") in the image, refined per options.refine. Throws
// InvalidArgument (unknown family, bad options, empty image).
std::vector<TagDetection> detect_tags(const GrayImage& image, const std::string& family,
                                      const DetectOptions& options = {});

// A rectangle of pixels: columns x0 .. x0 + width - 1, rows y0 .. y0 + height - 1.
struct PixelRect {
  int x0 = 0, y0 = 0, width = 0, height = 0;
};

// A detector kept between frames (detect_tags builds one and its decode tables per call) that
// can also look only inside windows of a frame: the pose tracker's (runtime/pose_tracker.hpp)
// crops around the tags it predicts. Not thread-safe: one per thread.
class TagDetector {
 public:
  // InvalidArgument (unknown family, bad options).
  explicit TagDetector(const std::string& family, const DetectOptions& options = {});
  ~TagDetector();
  TagDetector(TagDetector&&) noexcept;
  TagDetector& operator=(TagDetector&&) noexcept;

  // As detect_tags. InvalidArgument (empty or inconsistent image).
  std::vector<TagDetection> detect(const GrayImage& image);
  // Only inside `windows` (clipped to the image; overlapping ones merged first, so a tag is
  // decoded once; under kMinDetectImageSide_px a side skips the window). AprilTag runs on each
  // crop in place (no copy); corners come back in the whole image's pixels (the project's
  // convention) and are refined on the whole image. Sorted as detect_tags; a tag seen in two
  // windows that do not overlap is reported twice (the pose solve refuses duplicates).
  std::vector<TagDetection> detect_in(const GrayImage& image, const std::vector<PixelRect>& windows);
  const std::string& family() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Clips each window to a width x height image and merges overlapping ones into their bounding
// box until none overlap; empty windows are dropped.
std::vector<PixelRect> merge_windows(std::vector<PixelRect> windows, int width, int height);

// One view of a board: points.size() == width_n * height_n, each (x_px, y_px, weight), weight < 0
// for a point not observed (or refused). Row-major lattice order (board.hpp).
struct GridObservation {
  std::string image;
  std::vector<Eigen::Vector3d> points;
  int tags_found = 0;        // board tags/markers detected and used
  int tags_rejected = 0;     // detections refused (duplicated id, mirrored, off-board id, ...)
  bool mirrored = false;     // the board was seen mirrored: refused, every point missing
  // Chessboards: how the lattice order was fixed. "pattern": the printed pattern gives one order
  // (the black top-left square); "image-x": a board symmetric under a half turn, of the orders
  // the pattern allows the one whose lattice +x points nearest the image's +x (docs/DETECTION.md).
  std::string order;
  // Chessboards: "sb" (findChessboardCornersSB) or "classic" (findChessboardCorners, tried when
  // SB finds nothing).
  std::string detector;
  std::vector<std::string> notes;  // why detections were refused
  int npoints() const;       // points with weight >= 0
};

// The chessboard order rules in words (detect's JSON `order_rule`, the calibration report).
inline constexpr const char* kPatternOrderRule =
    "chessboard order from the printed pattern: lattice point 0 at the black top-left square, right-handed";
inline constexpr const char* kSymmetricOrderRule =
    "chessboard symmetric under a half turn: of the two right-handed orders starting at a black corner "
    "square, each view takes the one whose lattice +x points nearest the image's +x (with one camera and "
    "free board poses both orders give the same calibration; docs/DETECTION.md)";

GridObservation detect_board(const GrayImage& image, const BoardDefinition& board,
                             const DetectOptions& options = {});

// Progress: called after each image with (done, total); from worker threads, serialised.
using DetectProgress = std::function<void(std::size_t done, std::size_t total)>;
// Loads and detects every image (options.threads in parallel). Results in the order of `paths`.
// An unreadable image throws (IoError/ParseError naming it) after the workers have stopped.
std::vector<GridObservation> detect_board_images(const std::vector<std::string>& paths,
                                                 const BoardDefinition& board,
                                                 const DetectOptions& options = {},
                                                 const DetectProgress& progress = {});

}  // namespace skyshade::calib
