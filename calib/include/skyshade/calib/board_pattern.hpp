#pragma once
// The printed pattern of a board as a function of board-frame position: what the raster/SVG
// writers print, what detection expects and what the board renderer (sim/) draws.
#include <map>
#include <vector>

#include "skyshade/calib/board.hpp"

namespace skyshade::calib {

// Points per tag edge (k) and per gap (m) of an aprilgrid lattice: spacing = tag / k,
// gap = m * spacing. Throws InvalidArgument when gap / tag is not m / k with k <= kMaxAprilGridSteps
// or the lattice would exceed kMaxLatticePoints (docs/DETECTION.md: memory of the fine lattice).
inline constexpr int kMaxAprilGridSteps = 100;
inline constexpr long kMaxLatticePoints = 250000;
struct AprilGridSteps {
  int k = 1;
  int m = 1;
};
AprilGridSteps aprilgrid_steps(const BoardDefinition& board);

// Bits of one tag or marker including its 1-cell white quiet zone for AprilTag families
// (total_width x total_width, AprilTag's own tag image), or the 1-bit black-bordered marker
// (8 x 8 for 36h11) for ChArUco (OpenCV's dictionary). 1 = white.
struct TagBits {
  int n = 0;               // cells per side of `bits`
  int border_offset = 0;   // cells from bits' edge to the black border's outer edge
  int border_cells = 0;    // cells across the black border's outer edge (the tag size)
  std::vector<unsigned char> bits;
};
// border_bits 2: the family's Kalibr variant (its codes, a 2-bit black border).
TagBits apriltag_bits(const std::string& family, int id, int border_bits = 1);  // throws InvalidArgument
TagBits aruco_bits(const std::string& family, int id);      // throws InvalidArgument
int family_code_count(const std::string& family);           // throws InvalidArgument

class BoardPattern {
 public:
  explicit BoardPattern(const BoardDefinition& board);
  // 1 = white, 0 = black, -1 = outside the printed page.
  int value(double x_m, double y_m) const;
  // Page rectangle in the board frame.
  double page_x0_m() const { return x0_; }
  double page_y0_m() const { return y0_; }
  double page_x1_m() const { return x1_; }
  double page_y1_m() const { return y1_; }
  const BoardDefinition& board() const { return board_; }
  // ChArUco: marker index -> (square col, square row); ids are first_id + index.
  const std::vector<std::pair<int, int>>& charuco_marker_squares() const { return markers_; }
  const TagBits& bits(int index) const { return bits_[static_cast<std::size_t>(index)]; }

 private:
  BoardDefinition board_;
  double x0_ = 0, y0_ = 0, x1_ = 0, y1_ = 0;
  double pitch_m_ = 0;
  std::vector<TagBits> bits_;  // per tag/marker index (ids - first_id)
  std::vector<std::pair<int, int>> markers_;
};

}  // namespace skyshade::calib
