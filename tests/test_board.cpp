// Boards: lattice geometry, definition file round trip, Kalibr import, print files.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "skyshade/calib/board.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

std::string tmp_dir() {
  const auto d = std::filesystem::temp_directory_path() / ("skyshade_test_board_" + std::to_string(::getpid()));
  std::filesystem::create_directories(d);
  return d.string();
}
std::string write_file(const std::string& name, const std::string& text) {
  const std::string p = tmp_dir() + "/" + name;
  std::ofstream(p) << text;
  return p;
}

TEST(Board, DefaultAprilGridIsOneUniformLatticeOfTagCorners) {
  BoardDefinition b;  // 6 x 6 tags, 30 mm, gap 30 mm
  b = finalize_board(b);
  EXPECT_EQ(b.width_n, 12);
  EXPECT_EQ(b.height_n, 12);
  EXPECT_DOUBLE_EQ(b.spacing_m, 0.03);
  const auto p = board_points_m(b);
  ASSERT_EQ(p.size(), 144u);
  EXPECT_EQ(p[0], Eigen::Vector3d(0, 0, 0));
  EXPECT_NEAR(p[13].x(), 0.03, 1e-15);  // row 1, col 1
  EXPECT_NEAR(p[13].y(), 0.03, 1e-15);
  EXPECT_NEAR(p[143].x(), 11 * 0.03, 1e-15);
  // Every tag's corners from the tag formula x = (c/2)(1+r)s + (c%2)s land on their lattice points
  // and every lattice point is a corner of exactly one tag.
  std::vector<int> used(p.size(), 0);
  for (int id = 0; id < 36; ++id) {
    const auto idx = aprilgrid_corner_indices(b, id);
    const int tc = id % 6, tr = id / 6;
    const double s = 0.03, pitch = 0.06;
    // AprilTag's order: bottom-left, bottom-right, top-right, top-left.
    const Eigen::Vector3d expect[4] = {{tc * pitch, tr * pitch + s, 0}, {tc * pitch + s, tr * pitch + s, 0},
                                       {tc * pitch + s, tr * pitch, 0}, {tc * pitch, tr * pitch, 0}};
    for (int k = 0; k < 4; ++k) {
      ASSERT_GE(idx[k], 0);
      EXPECT_NEAR((p[idx[k]] - expect[k]).norm(), 0, 1e-15) << "id " << id << " corner " << k;
      ++used[idx[k]];
    }
  }
  for (int u : used) EXPECT_EQ(u, 1);
  EXPECT_EQ(aprilgrid_corner_indices(b, 36)[0], -1);
  EXPECT_EQ(aprilgrid_corner_indices(b, -1)[0], -1);
}

TEST(Board, FinerLatticeForGapHalfTheTagAndRefusalOtherwise) {
  BoardDefinition b;
  b.cols = 3;
  b.rows = 2;
  b.tag_size_m = 0.04;
  b.gap_m = 0.02;  // r = 1/2: spacing s/2, points between tags missing
  b = finalize_board(b);
  EXPECT_DOUBLE_EQ(b.spacing_m, 0.02);
  EXPECT_EQ(b.width_n, 2 * 3 + 3 - 1 + 1);  // (cols-1)*(k+m) + k + 1 = 2*3 + 3
  const auto idx = aprilgrid_corner_indices(b, 1);  // tag (1, 0): left col 3, right col 5
  EXPECT_EQ(idx[3], 3);
  EXPECT_EQ(idx[2], 5);
  EXPECT_EQ(idx[1], 2 * b.width_n + 5);
  b.gap_m = 0.3 * 0.04;  // Kalibr's default ratio 3/10: pitch tag / 10
  b = finalize_board(b);
  EXPECT_DOUBLE_EQ(b.spacing_m, 0.004);
  EXPECT_EQ(b.width_n, 2 * 13 + 11);
  b.gap_m = 0.333 * 0.04;  // 333/1000: no lattice of pitch tag / k with k <= 100
  EXPECT_THROW(finalize_board(b), InvalidArgument);
}

TEST(Board, ChessboardAndCharucoLattices) {
  BoardDefinition c;
  c.layout = BoardLayout::kChessboard;
  c.cols = 8;
  c.rows = 5;
  c.square_size_m = 0.025;
  c = finalize_board(c);
  EXPECT_EQ(c.width_n, 7);
  EXPECT_EQ(c.height_n, 4);
  EXPECT_DOUBLE_EQ(c.spacing_m, 0.025);
  c.rows = 6;  // 8 x 6: symmetric under a half turn, accepted (detection fixes each view's order)
  EXPECT_NO_THROW(finalize_board(c));
  EXPECT_TRUE(board_half_turn_symmetric(c));
  c.rows = 2;
  EXPECT_THROW(finalize_board(c), InvalidArgument);

  BoardDefinition ch;
  ch.layout = BoardLayout::kCharuco;
  ch.cols = 7;
  ch.rows = 5;
  ch.square_size_m = 0.04;
  ch.tag_size_m = 0.03;
  ch = finalize_board(ch);
  EXPECT_EQ(ch.width_n, 6);
  EXPECT_EQ(ch.height_n, 4);
  EXPECT_EQ(board_tag_count(ch), 17);
  ch.rows = 6;
  EXPECT_THROW(finalize_board(ch), InvalidArgument);  // even rows (OpenCV 4.6 layout change)
  ch.rows = 5;
  ch.tag_size_m = 0.05;
  EXPECT_THROW(finalize_board(ch), InvalidArgument);  // marker larger than the square
}

TEST(Board, InvalidValuesAreRefused) {
  BoardDefinition b;
  b.tag_size_m = std::nan("");
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  b = BoardDefinition{};
  b.cols = 0;
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  b = BoardDefinition{};
  b.family = "tag99h99";
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  b = BoardDefinition{};
  b.cols = 30;
  b.rows = 30;
  b.first_id = 0;  // 900 ids: 36h11 has 587
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  b = BoardDefinition{};
  b.margin_m = 0.001;  // less than one tag bit: no quiet zone
  EXPECT_THROW(finalize_board(b), InvalidArgument);
}

TEST(Board, DefinitionFileRoundTrip) {
  BoardDefinition b;
  b.cols = 4;
  b.rows = 3;
  b.tag_size_m = 0.0375;
  b.gap_m = 0.0375;
  b.first_id = 100;
  b.margin_m = 0.012;
  b.source = "test";
  const std::string path = tmp_dir() + "/b.json";
  save_board(b, path);
  const BoardDefinition r = load_board(path);
  EXPECT_EQ(r.layout, BoardLayout::kAprilGrid);
  EXPECT_EQ(r.cols, 4);
  EXPECT_EQ(r.rows, 3);
  EXPECT_EQ(r.first_id, 100);
  EXPECT_DOUBLE_EQ(r.tag_size_m, 0.0375);
  EXPECT_DOUBLE_EQ(r.margin_m, 0.012);
  EXPECT_EQ(r.width_n, 8);
  EXPECT_EQ(r.height_n, 6);
  EXPECT_EQ(r.source, "test");
  EXPECT_EQ(board_to_json(r), board_to_json(b));

  BoardDefinition c;
  c.layout = BoardLayout::kCharuco;
  c.cols = 5;
  c.rows = 3;
  save_board(c, path);
  const BoardDefinition rc = load_board(path);
  EXPECT_EQ(rc.layout, BoardLayout::kCharuco);
  EXPECT_DOUBLE_EQ(rc.square_size_m, c.square_size_m);
  EXPECT_DOUBLE_EQ(rc.tag_size_m, c.tag_size_m);
}

// `text` with every `from` replaced by `to` (plain text; at least one must be there).
std::string replace_all(std::string text, const std::string& from, const std::string& to) {
  EXPECT_NE(text.find(from), std::string::npos) << from << " in " << text;
  for (std::size_t at = text.find(from); at != std::string::npos; at = text.find(from, at + to.size()))
    text.replace(at, from.size(), to);
  return text;
}

TEST(Board, MalformedDefinitionFiles) {
  EXPECT_THROW(load_board(tmp_dir() + "/does-not-exist.json"), IoError);
  EXPECT_THROW(load_board(write_file("garbage.json", "{not json")), ParseError);
  EXPECT_THROW(load_board(write_file("other.json", R"({"format": "something"})")), ParseError);
  EXPECT_THROW(load_board(write_file("nocols.json", R"({"format": "skyshade-board", "version": 1, "layout": "aprilgrid"})")),
               ParseError);
  // A stored lattice that disagrees with the layout is refused (a hand-edited file).
  std::string text = board_to_json(BoardDefinition{});
  text = replace_all(text, "\"width_n\": 12", "\"width_n\": 11");
  EXPECT_THROW(load_board(write_file("lattice.json", text)), ParseError);
  text = board_to_json(BoardDefinition{});
  text = replace_all(text, "\"tag_size_m\": 0.03", "\"tag_size_m\": -1");
  EXPECT_THROW(load_board(write_file("neg.json", text)), InvalidArgument);
  // Issue 28: integers were truncated (cols 6.5 -> 6) or wrapped (a first id of 2^40 -> 0).
  for (const auto& [from, to] : std::vector<std::pair<std::string, std::string>>{
           {"\"cols\": 6", "\"cols\": 6.5"}, {"\"rows\": 6", "\"rows\": 1099511627776"},
           {"\"cols\": 6", "\"cols\": \"6\""}, {"\"first_id\": 0", "\"first_id\": 1099511627776"},
           {"\"first_id\": 0", "\"first_id\": -1"}, {"\"version\": 1", "\"version\": 1.5"}}) {
    text = board_to_json(BoardDefinition{});
    ASSERT_NE(text.find(from), std::string::npos) << from << " in " << text;
    text.replace(text.find(from), from.size(), to);
    SCOPED_TRACE(to);
    EXPECT_THROW(load_board(write_file("int.json", text)), ParseError);
  }
  text = board_to_json(BoardDefinition{});
  text.replace(text.find("\"cols\": 6"), 9, "\"cols\": 6.0");  // a writer's 6.0 is still 6
  EXPECT_EQ(load_board(write_file("six.json", text)).cols, 6);
  // A directory is named as one, not "not JSON".
  try {
    load_board(tmp_dir());
    ADD_FAILURE();
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("directory"), std::string::npos) << e.what();
  }
}

TEST(Board, KalibrAprilGridImport) {
  const std::string ok = write_file("kalibr.yaml",
                                    "target_type: 'aprilgrid' # grid type\n"
                                    "tagCols: 6               # number of apriltags\n"
                                    "tagRows: 4\n"
                                    "tagSize: 0.088           # size of apriltag, edge to edge [m]\n"
                                    "tagSpacing: 1.0          # ratio of space between tags to tagSize\n");
  const BoardDefinition b = import_kalibr_aprilgrid(ok);
  EXPECT_EQ(b.cols, 6);
  EXPECT_EQ(b.rows, 4);
  EXPECT_DOUBLE_EQ(b.tag_size_m, 0.088);
  EXPECT_DOUBLE_EQ(b.gap_m, 0.088);
  EXPECT_EQ(b.width_n, 12);
  EXPECT_EQ(b.height_n, 8);
  EXPECT_TRUE(b.ids_from_bottom);
  // Kalibr's tag 0 is at the bottom-left: its top-left corner is lattice row 6, col 0.
  EXPECT_EQ(aprilgrid_corner_indices(b, 0)[3], 6 * 12 + 0);
  EXPECT_EQ(aprilgrid_corner_indices(b, 23)[3], 0 * 12 + 10);

  const std::string r03 = write_file("kalibr03.yaml",
                                     "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n");
  EXPECT_EQ(import_kalibr_aprilgrid(r03).width_n, 76);  // Kalibr's default: tests/test_kalibr.cpp
  const std::string r3 = write_file("kalibr033.yaml",
                                    "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.333\n");
  try {
    import_kalibr_aprilgrid(r3);
    FAIL() << "tagSpacing 0.333 must be refused";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("tagSpacing 0.333"), std::string::npos) << e.what();
  }
  const std::string r05 = write_file("kalibr05.yaml",
                                     "target_type: aprilgrid\ntagCols: 2\ntagRows: 2\ntagSize: 0.04\ntagSpacing: 0.5\n");
  EXPECT_DOUBLE_EQ(import_kalibr_aprilgrid(r05).spacing_m, 0.02);
  EXPECT_THROW(import_kalibr_aprilgrid(write_file("cb.yaml", "target_type: 'checkerboard'\ntargetCols: 6\n")), ParseError);
  EXPECT_THROW(import_kalibr_aprilgrid(write_file("missing.yaml", "target_type: 'aprilgrid'\ntagCols: 6\n")), ParseError);
  EXPECT_THROW(import_kalibr_aprilgrid(write_file("nan.yaml",
                                                  "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: abc\ntagSpacing: 1\n")),
               ParseError);
  EXPECT_THROW(import_kalibr_aprilgrid(tmp_dir() + "/none.yaml"), IoError);
}

TEST(Board, RasterIsExactAndDetectable) {
  BoardDefinition b;
  b.cols = 4;
  b.rows = 3;
  b = finalize_board(b);
  const BoardRaster r = board_raster(b);  // one pixel per tag bit
  // 4 tags * 8 bits + 3 gaps * 8 + 2 margins (10 mm = 2.67 bits -> 3 px)
  EXPECT_NEAR(r.px_per_m, 8 / 0.03, 1e-9);
  EXPECT_EQ(r.width, static_cast<int>(std::ceil((4 * 0.03 + 3 * 0.03 + 0.02) * r.px_per_m - 1e-6)));
  // The board's own PNG at 20 px per bit, detected: every tag, corners at their exact places.
  const BoardRaster big = board_raster(b, 20 * 8 / 0.03);
  GrayImage im{big.width, big.height, big.pixels};
  DetectOptions o;
  o.refine = CornerRefine::kNone;
  const GridObservation g = detect_board(im, b, o);
  EXPECT_EQ(g.tags_found, 12);
  EXPECT_EQ(g.npoints(), b.width_n * b.height_n);
  const auto pts = board_points_m(b);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    // Pixel centre convention: board x maps to (x - origin) * ppm - 0.5.
    const double ex = (pts[i].x() - big.origin_x_m) * big.px_per_m - 0.5;
    const double ey = (pts[i].y() - big.origin_y_m) * big.px_per_m - 0.5;
    EXPECT_NEAR(g.points[i].x(), ex, 0.05) << i;
    EXPECT_NEAR(g.points[i].y(), ey, 0.05) << i;
  }
}

TEST(Board, PrintFilesAtExactScale) {
  BoardDefinition b;
  b.cols = 3;
  b.rows = 2;
  const std::string dir = tmp_dir() + "/print";
  const BoardFiles f = write_board_files(b, dir, 150);
  ASSERT_TRUE(std::filesystem::exists(f.svg));
  ASSERT_TRUE(std::filesystem::exists(f.png));
  ASSERT_TRUE(std::filesystem::exists(f.json));
  std::stringstream svg;
  svg << std::ifstream(f.svg).rdbuf();
  // 3 tags of 30 mm + 2 gaps of 30 mm + 2 margins of 10 mm = 170 mm wide; 110 mm high.
  EXPECT_NE(svg.str().find("width=\"170mm\" height=\"110mm\" viewBox=\"0 0 170 110\""), std::string::npos)
      << svg.str().substr(0, 400);
  const GrayImage png = load_gray_image(f.png);
  EXPECT_NEAR(png.width, 0.170 * 150 / 0.0254, 2.0);  // whole pixels from the lattice origin
  EXPECT_EQ(load_board(f.json).width_n, 6);
  for (auto layout : {BoardLayout::kCharuco, BoardLayout::kChessboard}) {
    BoardDefinition c;
    c.layout = layout;
    c.cols = 5;
    c.rows = 4 + (layout == BoardLayout::kCharuco ? 1 : 0);
    if (layout == BoardLayout::kChessboard) c.rows = 4;
    EXPECT_NO_THROW(write_board_files(c, dir + "/" + to_string(layout), 100));
  }
}

}  // namespace
}  // namespace skyshade::calib
