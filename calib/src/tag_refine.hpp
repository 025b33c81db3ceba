#pragma once
// Private: sub-pixel refinement of tag corners by fitting each tag edge as a curve.
#include <array>

#include <Eigen/Core>

#include "skyshade/calib/detect.hpp"

namespace skyshade::calib::detail {

// Bilinear sample at (x, y) in the project's pixel convention; false outside the image.
bool sample_bilinear(const GrayImage& image, double x, double y, double* value);

// Refines the 4 corners (AprilTag's order, which winds around the tag) of a tag whose black
// border has `border_cells` bits across: each edge's position is measured along its normal at
// many points (the black-to-white step located by its area, in a window of +-0.55 bit measured
// across that edge), fitted by a polynomial of `degree` in the position along the edge (a
// straight edge through a fisheye is curved; a line where the sampled span is under 20 px),
// twice; adjacent curves are intersected. ok[i] is false where corner i could not be refined
// reliably (border under ~2.3 px across, samples that scatter, a move over max(1 px, 0.6 bit)):
// it is then left as AprilTag gave it.
void refine_tag_corners_edgefit(const GrayImage& image, std::array<Eigen::Vector2d, 4>& corners,
                                int border_cells, int degree, std::array<bool, 4>& ok);

}  // namespace skyshade::calib::detail
