#pragma once
// Chessboard saddles (OpenCV inside calib only) and the lattice order of a view, including boards
// symmetric under a half turn (docs/DETECTION.md "Symmetric chessboards").
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "skyshade/calib/board.hpp"
#include "skyshade/calib/detect.hpp"

namespace skyshade::calib::detail {

// cornerSubPix half window: `fixed_px` when > 0, else `fraction` of the median nearest-neighbour
// spacing of the corners (the square in pixels), clamped to 2..15 px.
int saddle_half_window(const std::vector<cv::Point2f>& pts, double fraction, int fixed_px);
void refine_saddles(const cv::Mat& image, std::vector<cv::Point2f>& pts, int half_window);

// The orders of a w x h grid of corners that the lattice's symmetries allow: each entry maps
// lattice index -> index into the detector's list (4 maps, 8 when w == h). The first is identity.
std::vector<std::vector<int>> grid_orders(int w, int h);

// Of `corners` (a full w x h grid in the detector's order), the lattice order: right-handed in
// the image (lattice +x right, +y down as seen from the printed side), lattice point 0 touching
// a black corner square; of several such (a half-turn symmetric board) the one whose lattice +x
// points nearest the image's +x. Returns the corners in lattice order, or empty when no order is
// right-handed with a black corner (a mirrored view: `why` says so).
struct OrderedGrid {
  std::vector<cv::Point2f> points;  // lattice order; empty = refused
  std::string rule;                 // "pattern" or "image-x" (GridObservation::order)
  std::string why;                  // the refusal
};
OrderedGrid order_chessboard(const cv::Mat& image, const std::vector<cv::Point2f>& corners, int w, int h,
                             bool half_turn_symmetric);

GridObservation detect_chessboard(const GrayImage& image, const BoardDefinition& board,
                                  const DetectOptions& options);

}  // namespace skyshade::calib::detail
