#pragma once
// Calibration boards: the definition file, the regular point lattice mrcal solves with, and
// print-ready output (SVG at exact physical scale, PNG). Formats and conventions: docs/DETECTION.md.
//
// Board frame: origin at the lattice point (0,0) = the top-left point of the lattice as printed
// (board seen from the front, the printed side), x to the right, y down the printed page, z into
// the board (right-handed). Lattice points are row-major: index = row * width_n + col, point
// (col, row) at (col * spacing_m, row * spacing_m, 0).
#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace skyshade::calib {

enum class BoardLayout {
  kAprilGrid,   // tags on a grid; every tag corner is a lattice point (needs gap = tag size)
  kCharuco,     // chessboard with ArUco/AprilTag markers in the white squares; inner corners
  kChessboard,  // plain chessboard; inner corners
};
const char* to_string(BoardLayout layout);
BoardLayout board_layout_from_string(const std::string& name);  // throws InvalidArgument

struct BoardDefinition {
  BoardLayout layout = BoardLayout::kAprilGrid;
  std::string family = "tag36h11";  // AprilTag family of the tags/markers (aprilgrid, charuco)
  // Aprilgrid: tags per row / per column. ChArUco, chessboard: squares per row / per column.
  int cols = 6;
  int rows = 6;
  // Aprilgrid: edge of a tag's black border (the detector's corners). ChArUco: marker edge.
  double tag_size_m = 0.03;
  // Aprilgrid: white gap between neighbouring tags (= tag_size_m for the default layout).
  double gap_m = 0.03;
  // ChArUco, chessboard: edge of one chessboard square.
  double square_size_m = 0.04;
  int first_id = 0;  // id of the first tag/marker; ids run row-major from the top-left
  // Aprilgrid only: true when ids run row-major from the BOTTOM-left (Kalibr's order).
  bool ids_from_bottom = false;
  // Aprilgrid only: width of each tag's black border in tag bits: 1 = AprilTag's own tags,
  // 2 = Kalibr's (a 36h11 tag is then 10 bits across, not 8). Detection uses the family variant.
  int border_bits = 1;
  // Aprilgrid only: Kalibr's black squares (gap x gap) at every crossing of the gaps, the outer
  // ones included; each touches its tags' corners diagonally, so every tag corner is a saddle.
  bool corner_squares = false;
  double margin_m = 0.01;  // white margin around the pattern on the printed page
  std::string source;      // provenance note (e.g. "imported from Kalibr aprilgrid.yaml X")

  // The lattice mrcal takes (derived by finalize_board, stored in the file for readers).
  int width_n = 0;
  int height_n = 0;
  double spacing_m = 0.0;

  // Throws InvalidArgument naming the bad value (sizes, counts, families, even ChArUco rows,
  // an aprilgrid whose tag corners do not fall on a regular lattice, ...).
  void validate() const;
};

// Checks the layout and fills width_n, height_n, spacing_m. Throws InvalidArgument.
BoardDefinition finalize_board(BoardDefinition board);

// Definition file (JSON, docs/DETECTION.md). load_board validates and checks that a stored lattice
// matches the one derived. Throws IoError / ParseError / InvalidArgument.
BoardDefinition load_board(const std::string& path);
void save_board(const BoardDefinition& board, const std::string& path);
std::string board_to_json(const BoardDefinition& board);
BoardDefinition board_from_json(const std::string& text, const std::string& source_name);

// Kalibr's target YAML. 'aprilgrid' (tagCols, tagRows, tagSize, tagSpacing = gap / tag size):
// Kalibr's print (2-bit tag borders, corner squares, ids from the bottom-left); ratio 1 maps to
// the default lattice, m/k (k <= kMaxAprilGridSteps, e.g. Kalibr's default 0.3 = 3/10) to a
// finer lattice of pitch tag/k whose points between tags are always missing. 'checkerboard'
// (targetCols x targetRows inner corners, rowSpacingMeters = colSpacingMeters): a chessboard of
// (targetCols+1) x (targetRows+1) squares. Throws IoError / ParseError / InvalidArgument.
BoardDefinition import_kalibr_target(const std::string& yaml_path);
// The same, refusing any target_type but 'aprilgrid' (ParseError).
BoardDefinition import_kalibr_aprilgrid(const std::string& yaml_path);

// Lattice points in the board frame (z = 0), row-major, width_n * height_n of them.
std::vector<Eigen::Vector3d> board_points_m(const BoardDefinition& board);

// Aprilgrid: for tag `id`, the lattice indices of its 4 corners in AprilTag's corner order
// (the order of TagDetection::corners_px), or {-1,-1,-1,-1} when the id is not on the board.
std::array<int, 4> aprilgrid_corner_indices(const BoardDefinition& board, int id);
int board_tag_count(const BoardDefinition& board);  // tags/markers on the board
// A chessboard with cols % 2 == rows % 2 looks the same turned half round: the printed pattern
// cannot tell its lattice order from the reversed one (detection picks one by a stated rule).
bool board_half_turn_symmetric(const BoardDefinition& board);

// A raster of the printed page, 255 = white, 0 = black; pixel (c, r) covers board
// [origin_x + c/ppm, origin_x + (c+1)/ppm) x [origin_y + r/ppm, ...). The origin is a whole
// number of pixels from the lattice origin, so every lattice point lies on a pixel boundary.
struct BoardRaster {
  int width = 0;
  int height = 0;
  double px_per_m = 0.0;
  double origin_x_m = 0.0;  // board-frame x of the raster's left edge
  double origin_y_m = 0.0;  // board-frame y of the raster's top edge
  std::vector<unsigned char> pixels;  // 0 or 255, row-major
};
// px_per_m <= 0: the coarsest exact raster (one pixel per tag bit / square, where possible).
BoardRaster board_raster(const BoardDefinition& board, double px_per_m = 0.0);
// Physical extent of the printed page (pattern + margins), metres.
Eigen::Vector2d board_page_size_m(const BoardDefinition& board);

// Print-ready output: DIR/board.svg (mm units, exact scale), DIR/board.png (dpi given),
// DIR/board.json. Creates DIR. Throws IoError.
struct BoardFiles {
  std::string svg, png, json;
};
BoardFiles write_board_files(const BoardDefinition& board, const std::string& dir, double dpi = 300);
std::string board_svg(const BoardDefinition& board);

}  // namespace skyshade::calib
