#pragma once
// mrcal's corners.vnl (mrcal-calibrate-cameras --corners-cache): board corners per image.
//
// Format: a legend `# filename x y level` (weight = 2^-level) or, written with
// --corners-cache-has-weights, `# filename x y weight`; then one row per grid point in grid order
// (row-major, width_n points per row), the rows of one image contiguous. `-` or a negative
// level/weight skips a point; `filename - - -` (one row) means the board was not detected.
// As in mrcal's own reader: a row may have only `x y` (weight 1), a weight <= 0 (weight column)
// or a negative x or y also skips the point. Pixels are mrcal's: (0,0) is the centre of the top-left pixel.
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

namespace skyshade::calib {

// The corners of one image: points[i] = (x_px, y_px, weight) of grid point i (row-major);
// weight < 0 marks a missing point (skipped, not detected, or refused). An image where the board
// was not found has an empty `points`. (The same shape as detect.hpp's GridObservation.)
struct ViewCorners {
  std::string image;
  std::vector<Eigen::Vector3d> points;
};

enum class VnlColumn {
  kAuto,    // follow the file's legend; `level` when it has none (mrcal's default)
  kLevel,   // the 4th column is a decimation level: weight = 2^-level
  kWeight,  // the 4th column is the weight itself
};

struct CornersVnlReadOptions {
  VnlColumn column = VnlColumn::kAuto;
  // Points per detected image (width_n * height_n); 0 = take it from the first detected image.
  // Every detected image must have exactly this many rows.
  int points_per_view = 0;
  // When both are > 0, points outside [-0.5 - margin, W - 0.5 + margin] x [..H..] are marked
  // missing and counted (they cannot be real observations of this imager).
  int imager_width_px = 0;
  int imager_height_px = 0;
  double out_of_image_margin_px = 0.0;
  void validate() const;  // throws InvalidArgument
};

struct CornersVnl {
  std::vector<ViewCorners> views;  // in file order, one per image (undetected ones included)
  int points_per_view = 0;
  bool weights_column = false;     // true: the 4th column was read as weights
  std::size_t nrows = 0;           // data rows read
  std::size_t nmissing = 0;        // points marked missing by the file (`-`, negative)
  std::size_t nnonfinite = 0;      // points with NaN/Inf coordinates or weight: marked missing
  std::size_t nout_of_image = 0;   // points outside the imager: marked missing
  std::size_t nundetected_views = 0;
  // Human-readable notes about what was refused, each naming the line (first few per kind).
  std::vector<std::string> warnings;

  std::size_t ndetected_views() const { return views.size() - nundetected_views; }
};

// Throws IoError (cannot read), ParseError (malformed: the message names the line number and the
// text), InvalidArgument (bad options). Non-finite or out-of-image points are not errors: they are
// marked missing and counted, with warnings.
CornersVnl read_corners_vnl(const std::string& path, const CornersVnlReadOptions& options = {});
CornersVnl parse_corners_vnl(std::string_view text, const CornersVnlReadOptions& options = {},
                             const std::string& source_name = "<string>");

// Writes views in the format above with the `weight` legend (with_weights) or the `level` legend
// (weights are then written as level = -log2(weight), rounded). A missing point is written
// `filename - - -`, as is an image with no points (one row). Coordinates with %.17g. Atomic
// (temp + rename). Throws IoError, InvalidArgument (image names with whitespace, non-finite
// coordinates of a present point, or a weight > 0 that is not finite).
void write_corners_vnl(const std::string& path, const std::vector<ViewCorners>& views,
                       bool with_weights = true);
std::string format_corners_vnl(const std::vector<ViewCorners>& views, bool with_weights = true);

}  // namespace skyshade::calib
