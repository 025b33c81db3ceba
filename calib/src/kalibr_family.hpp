#pragma once
// Private: what detecting Kalibr's AprilGrid needs beyond libapriltag (docs/DETECTION.md,
// "Kalibr AprilGrid"): the images its quad finder runs on, and the saddle refinement of the
// corners, which on a board with corner squares are X-junctions.
#include <array>
#include <vector>

#include "skyshade/calib/detect.hpp"

namespace skyshade::calib::detail {

// One quad-finding pass: the image scaled by `scale` (bilinear), then its black eroded by one
// pixel of the scaled image (a 3x3 cross maximum) when `erode`, so that a corner square that
// touches a tag diagonally no longer joins it in libapriltag's 4-connected black segments.
struct KalibrPass {
  double scale = 1.0;
  bool erode = false;
};
// The passes detection runs, in order; a tag found in an earlier pass is kept from that pass.
const std::vector<KalibrPass>& kalibr_passes();

// The pass's image; sx, sy: the exact scale per axis (output size / input size).
GrayImage kalibr_pass_image(const GrayImage& image, const KalibrPass& pass, double* sx, double* sy);

// Corners found on a pass image, mapped back to the original image (project pixel convention
// both sides), with the erosion undone: an eroded quad is smaller by one scaled pixel per side,
// so each corner moves out along both of its edges by that much.
void kalibr_pass_corners_to_image(std::array<Eigen::Vector2d, 4>& corners, double sx, double sy, bool eroded);

// Saddle refinement (cv::cornerSubPix) of every corner of each tag, in a window of 1.2 tag bits
// (the X-junction is clean for 2 bits: the tag's border, the gap and the square). A corner whose
// refinement diverged or moved more than max(1.5 px, 0.7 bit) is marked not ok (reported
// missing). border_cells: bits across a tag's outer border (10 for Kalibr's 36h11).
void refine_saddle_corners(const GrayImage& image, std::vector<TagDetection>& tags, int border_cells,
                           std::vector<std::array<bool, 4>>& ok);

}  // namespace skyshade::calib::detail
