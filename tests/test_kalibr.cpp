// Kalibr's AprilGrid as Kalibr prints it (2-bit tag borders, corner squares, tagSpacing 0.3) and
// Kalibr's checkerboard: the YAML import, the printed pattern, detection on renders with exact
// truth and on the real D435i photographs against the yac library's detections
// (../shared/external/kalibr-aprilgrid-d435i, docs/DETECTION.md "Kalibr AprilGrid").
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <unistd.h>

#include <gtest/gtest.h>

#include "detect_views.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/board_pattern.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "skyshade/sim/board_render.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
namespace {

std::string tmp_dir() {
  const auto d = std::filesystem::temp_directory_path() / ("skyshade_test_kalibr_" + std::to_string(::getpid()));
  std::filesystem::create_directories(d);
  return d.string();
}

std::string write_file(const std::string& name, const std::string& text) {
  const std::string p = tmp_dir() + "/" + name;
  std::ofstream(p) << text;
  return p;
}

std::string data_dir() { return test::external_dir() + "/kalibr-aprilgrid-d435i"; }

BoardDefinition kalibr_board() {
  return import_kalibr_target(write_file("grid03.yaml",
                                         "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\n"
                                         "tagSize: 0.088\ntagSpacing: 0.3\n"));
}

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5))];
}

// ---- yac's detections (the reference) in our lattice order ----
// yac's board frame: origin at tag 0's bottom-left corner, y UP; ours: top-left lattice point,
// y down. col = p_x / spacing, row = height_n - 1 - p_y / spacing.
std::map<int, Eigen::Vector2d> read_yac(const std::string& csv, const BoardDefinition& b) {
  std::ifstream f(csv);
  std::map<int, Eigen::Vector2d> out;
  std::string line;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    for (char& c : line)
      if (c == ',') c = ' ';
    std::istringstream s(line);
    double v[12];
    for (double& x : v) s >> x;
    if (!s) continue;
    const double col = v[7] / b.spacing_m, rfb = v[8] / b.spacing_m;
    EXPECT_NEAR(col, std::round(col), 1e-6) << csv;
    EXPECT_NEAR(rfb, std::round(rfb), 1e-6) << csv;
    const int idx = (b.height_n - 1 - static_cast<int>(std::lround(rfb))) * b.width_n + static_cast<int>(std::lround(col));
    // The same point from yac's tag id and corner index (AprilTag's order on both sides).
    EXPECT_EQ(aprilgrid_corner_indices(b, static_cast<int>(v[10]))[static_cast<std::size_t>(v[11])], idx) << csv;
    out[idx] = {v[5], v[6]};
  }
  return out;
}

std::vector<std::string> frames() {
  std::vector<std::string> out;
  const std::string dir = data_dir() + "/cam0/data";
  if (!std::filesystem::is_directory(dir)) return out;
  for (const auto& e : std::filesystem::directory_iterator(dir))
    if (e.path().extension() == ".jpg") out.push_back(e.path().stem().string());
  std::sort(out.begin(), out.end());
  return out;
}

TEST(KalibrBoard, AprilGridSpacing03IsAFineLatticeWithKalibrsPrint) {
  const BoardDefinition b = kalibr_board();
  EXPECT_EQ(b.width_n, 76);  // 5 * (10 + 3) + 10 + 1: pitch tag / 10
  EXPECT_EQ(b.height_n, 76);
  EXPECT_NEAR(b.spacing_m, 0.0088, 1e-15);
  EXPECT_EQ(b.border_bits, 2);
  EXPECT_TRUE(b.corner_squares);
  EXPECT_TRUE(b.ids_from_bottom);
  // Tag 0 at the bottom-left: its bottom-left corner is the lattice's bottom-left point.
  EXPECT_EQ(aprilgrid_corner_indices(b, 0)[0], 75 * 76);
  EXPECT_EQ(aprilgrid_corner_indices(b, 35)[2], 75);  // top-right of the top-right tag
  // The definition file keeps the variant, so detection uses the right family.
  const BoardDefinition r = board_from_json(board_to_json(b), "round trip");
  EXPECT_EQ(r.border_bits, 2);
  EXPECT_TRUE(r.corner_squares);
  EXPECT_EQ(r.width_n, 76);
  // The printed pattern: 10-bit tags with a 2-bit border, black squares at every gap crossing.
  const BoardPattern p(b);
  const double bit = 0.0088, gap = 0.0264;
  EXPECT_EQ(p.value(0.5 * bit, 0.5 * bit), 0);        // outer border bit
  EXPECT_EQ(p.value(1.5 * bit, 1.5 * bit), 0);        // second border bit
  EXPECT_EQ(p.value(0.088 + 0.5 * gap, 0.5 * bit), 1);   // gap beside a tag
  EXPECT_EQ(p.value(0.088 + 0.5 * gap, 0.088 + 0.5 * gap), 0);  // inner corner square
  EXPECT_EQ(p.value(-0.5 * gap, -0.5 * gap), 0);      // outer corner square
  EXPECT_EQ(p.value(-0.5 * gap, 0.5 * bit), 1);       // margin beside the outer tag
  EXPECT_EQ(p.bits(0).border_cells, 10);
  const BoardFiles f = write_board_files(b, tmp_dir() + "/print", 50);
  std::ifstream svg(f.svg);
  std::stringstream ss;
  ss << svg.rdbuf();
  const std::string text = ss.str();
  EXPECT_NE(text.find("width=\"748mm\""), std::string::npos);  // 6 * 88 + 5 * 26.4 + 2 * 44
}

TEST(KalibrBoard, RealAprilGridYamlImports) {
  const std::string yaml = data_dir() + "/aprilgrid.yaml";
  if (!std::filesystem::exists(yaml)) GTEST_SKIP() << "no " << yaml;
  const BoardDefinition b = import_kalibr_target(yaml);
  EXPECT_EQ(b.width_n, 76);
  EXPECT_EQ(b.border_bits, 2);
}

TEST(KalibrBoard, CheckerboardYaml) {
  const BoardDefinition b = import_kalibr_target(write_file(
      "cb.yaml", "target_type: 'checkerboard' #gridtype\ntargetCols: 6\ntargetRows: 7\n"
                 "rowSpacingMeters: 0.06\ncolSpacingMeters: 0.06\n"));
  EXPECT_EQ(b.layout, BoardLayout::kChessboard);
  EXPECT_EQ(b.cols, 7);  // squares
  EXPECT_EQ(b.rows, 8);
  EXPECT_EQ(b.width_n, 6);  // inner corners, as Kalibr counts them
  EXPECT_EQ(b.height_n, 7);
  EXPECT_DOUBLE_EQ(b.spacing_m, 0.06);
  EXPECT_THROW(import_kalibr_aprilgrid(write_file("cb2.yaml", "target_type: 'checkerboard'\n")), ParseError);
}

TEST(KalibrBoard, HostileValuesAreRefusedNamingThem) {
  const std::string grid = "target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\n";
  const std::string cb = "target_type: checkerboard\ntargetCols: 6\ntargetRows: 7\n";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {grid + "tagSpacing: nan\n", "nan"},
      {grid + "tagSpacing: -0.3\n", "-0.3"},
      {grid + "tagSpacing: 0\n", "0"},
      {grid + "tagSpacing: 1e308\n", "1e308"},
      {grid + "tagSpacing: 0.333\n", "0.333"},     // no lattice of pitch tag / k, k <= 100
      {grid + "tagSpacing: 0.29\n", "0.29"},       // 29/100: a lattice of 746 x 746 points
      {"target_type: aprilgrid\ntagCols: 6.5\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n", "6.5"},
      {"target_type: aprilgrid\ntagCols: 0\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n", "0"},
      {"target_type: aprilgrid\ntagCols: 1e9\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n", "1e9"},
      {"target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: -1\ntagSpacing: 0.3\n", "-1"},
      {"target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: inf\ntagSpacing: 0.3\n", "inf"},
      {"target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSpacing: 0.3\n", "tagSize"},
      {cb + "rowSpacingMeters: 0.06\ncolSpacingMeters: 0.05\n", "0.05"},
      {cb + "rowSpacingMeters: 0\ncolSpacingMeters: 0\n", "0"},
      {"target_type: checkerboard\ntargetCols: -3\ntargetRows: 7\nrowSpacingMeters: 0.06\ncolSpacingMeters: 0.06\n", "-3"},
      {"target_type: circlegrid\n", "circlegrid"},
      {"just text\n", "just text"},
  };
  int n = 0;
  for (const auto& [text, value] : cases) {
    const std::string path = write_file("hostile" + std::to_string(n++) + ".yaml", text);
    try {
      import_kalibr_target(path);
      ADD_FAILURE() << "accepted:\n" << text;
    } catch (const Error& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(value), std::string::npos) << what;
      EXPECT_NE(what.find(path), std::string::npos) << what;
    }
  }
  // Definition files: the variant fields are checked too.
  BoardDefinition b = kalibr_board();
  b.border_bits = 3;
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  b = kalibr_board();
  b.margin_m = 0.01;  // less than the gap: the outer squares would leave the page
  EXPECT_THROW(finalize_board(b), InvalidArgument);
  std::string json = board_to_json(kalibr_board());
  json.replace(json.find("\"border_bits\": 2"), 16, "\"border_bits\": 2.5");
  EXPECT_THROW(board_from_json(json, "hand-edited.json"), Error);
}

// ---- Rendered Kalibr boards: exact truth ----
struct Match {
  std::vector<double> e;  // the refined corners (weight 1)
  int visible = 0;
  int weak = 0;           // diverged saddles kept at AprilTag's corner with a low weight
};

void match_truth(const GridObservation& g, const sim::RenderedView& v, const BoardDefinition& b, Match& m) {
  std::set<int> corners;
  for (int id = 0; id < board_tag_count(b); ++id)
    for (int idx : aprilgrid_corner_indices(b, id)) corners.insert(idx);
  for (std::size_t i = 0; i < g.points.size(); ++i) {
    if (!corners.count(static_cast<int>(i))) {
      EXPECT_LT(g.points[i].z(), 0) << "a point between tags was reported";
      continue;
    }
    if (v.truth_px[i].z() < 0) {
      EXPECT_LT(g.points[i].z(), 0) << "a point outside the view was reported";
      continue;
    }
    ++m.visible;
    if (g.points[i].z() >= 1) m.e.push_back((g.points[i].head<2>() - v.truth_px[i].head<2>()).norm());
    else if (g.points[i].z() >= 0) ++m.weak;
  }
}

TEST(KalibrDetect, RenderedBoardWithKnownTruth) {
  const BoardDefinition b = kalibr_board();
  const CameraModel cam = CameraModel::from_parameters("LENSMODEL_OPENCV4", {560, 560, 319.5, 239.5, -0.05, 0.02, 0, 0}, 640, 480);
  Match raw, saddle;
  // Tags of 25 to 45 px, as in the real frames, tilted up to 50 deg.
  const std::vector<std::array<double, 4>> poses = {{0, 0, 1.9, 10}, {12, 30, 2.2, 35}, {15, 200, 1.7, 50}, {8, 120, 1.5, 25}};
  unsigned seed = 1;
  for (const auto& p : poses) {
    sim::RenderOptions ro;
    ro.blur_sigma_px = 0.8;
    ro.noise_sigma = 2;
    ro.seed = seed++;
    const sim::RenderedView v = sim::render_board_view(b, cam, test::board_pose(b, p[0], p[1], p[2], p[3], 7), ro);
    DetectOptions o;
    o.refine = CornerRefine::kNone;
    match_truth(detect_board(v.image, b, o), v, b, raw);
    o.refine = CornerRefine::kEdgeFit;  // the default: saddles on a board with corner squares
    const std::size_t before = saddle.e.size();
    const int vis = saddle.visible;
    const GridObservation g = detect_board(v.image, b, o);
    match_truth(g, v, b, saddle);
    std::printf("pose %g %g %g %g: tags %d, corners %zu of %d\n", p[0], p[1], p[2], p[3], g.tags_found,
                saddle.e.size() - before, saddle.visible - vis);
  }
  ASSERT_GT(saddle.visible, 400);
  const double found = static_cast<double>(saddle.e.size()) / saddle.visible;
  std::printf("rendered Kalibr board: %zu of %d corners refined, %d weak (raw %zu); refined median %.3f / p99 %.3f / max %.3f px "
              "(raw %.3f / %.3f / %.3f)\n",
              saddle.e.size(), saddle.visible, saddle.weak, raw.e.size(), quantile(saddle.e, 0.5), quantile(saddle.e, 0.99),
              quantile(saddle.e, 1.0), quantile(raw.e, 0.5), quantile(raw.e, 0.99), quantile(raw.e, 1.0));
  EXPECT_GE(found, 0.9);  // per pose: all at 10 and 25 deg of tilt, 92 % at 35, 73 % at 50
  EXPECT_LE(quantile(saddle.e, 0.5), 0.1);
  EXPECT_LE(quantile(saddle.e, 1.0), 0.5);
  EXPECT_LT(quantile(saddle.e, 0.5), quantile(raw.e, 0.5));
}

TEST(KalibrDetect, TheVariantDecodesAndTheErodedPassesFindTheQuads) {
  // One clean render, read three ways: the plain single pass with AprilTag's 1-bit tag36h11,
  // the plain pass with the 2-bit variant (the corner squares join the tags' black in
  // libapriltag's segmentation, so most quads are lost), and the variant with the eroded passes.
  const BoardDefinition b = kalibr_board();
  const CameraModel cam = CameraModel::from_parameters("LENSMODEL_PINHOLE", {560, 560, 319.5, 239.5}, 640, 480);
  const sim::RenderedView v = sim::render_board_view(b, cam, test::board_pose(b, 0, 0, 1.9, 10, 7), {});
  BoardDefinition plain = b;
  plain.corner_squares = false;  // detection then runs the single plain pass
  plain.border_bits = 1;
  EXPECT_EQ(detect_board(v.image, plain, {}).tags_found, 0);
  plain.border_bits = 2;
  const int one_pass = detect_board(v.image, plain, {}).tags_found;
  EXPECT_LT(one_pass, 24);  // measured 13 of 36
  EXPECT_EQ(detect_board(v.image, b, {}).tags_found, 36);
}

// ---- The real photographs ----
TEST(KalibrDetect, RealFramesDecode) {
  const auto ts = frames();
  if (ts.empty()) GTEST_SKIP() << "no " << data_dir();
  const BoardDefinition b = import_kalibr_target(data_dir() + "/aprilgrid.yaml");
  for (std::size_t k : {std::size_t{0}, std::size_t{1}, std::size_t{2}}) {
    const GrayImage im = load_gray_image(data_dir() + "/cam0/data/" + ts[k] + ".jpg");
    const std::vector<TagDetection> plain = detect_tags(im, "tag36h11", {});
    const GridObservation g = detect_board(im, b, {});
    EXPECT_LE(plain.size(), 1u) << ts[k];  // libapriltag's own tag36h11: the 1-bit border
    EXPECT_GE(g.tags_found, 30) << ts[k];  // of 36
    EXPECT_EQ(g.tags_rejected, 0) << ts[k];
    EXPECT_GE(g.npoints(), 110) << ts[k];
  }
}

TEST(KalibrDetect, RealFramesMatchYacOnAll30) {
  const auto ts = frames();
  if (ts.empty()) GTEST_SKIP() << "no " << data_dir();
  ASSERT_EQ(ts.size(), 30u);
  const BoardDefinition b = import_kalibr_target(data_dir() + "/aprilgrid.yaml");
  std::vector<std::string> paths;
  for (const auto& t : ts) paths.push_back(data_dir() + "/cam0/data/" + t + ".jpg");
  const std::vector<GridObservation> obs = detect_board_images(paths, b, {});
  const std::set<int> outer = {0, b.width_n - 1, b.width_n * (b.height_n - 1), b.width_n * b.height_n - 1};
  int ref = 0, found = 0, ref_inner = 0, found_inner = 0;
  std::vector<double> d, d_weak;  // to yac's corners: refined (weight 1), weak (AprilTag's corner)
  for (std::size_t k = 0; k < ts.size(); ++k) {
    const auto yac = read_yac(data_dir() + "/grid0/cam0/data/" + ts[k] + ".csv", b);
    ref += static_cast<int>(yac.size());
    for (const auto& [idx, px] : yac) {
      const bool inner = !outer.count(idx);
      ref_inner += inner;
      const Eigen::Vector3d& p = obs[k].points[static_cast<std::size_t>(idx)];
      if (p.z() < 0) continue;
      ++found;
      found_inner += inner;
      const double dist = (p.head<2>() - px).norm();
      (p.z() >= 1 ? d : d_weak).push_back(dist);
      // A wrong id would put the corner a tag pitch (>= 30 px here) away.
      EXPECT_LT(dist, 5.0) << ts[k] << " lattice point " << idx;
    }
  }
  std::printf("yac reference: %d of %d corners (%.1f %%), %d of %d (%.1f %%) without the 4 outer ones; "
              "refined %zu: median %.3f p99 %.3f max %.3f px; weak %zu: median %.3f max %.3f px\n",
              found, ref, 100.0 * found / ref, found_inner, ref_inner, 100.0 * found_inner / ref_inner, d.size(),
              quantile(d, 0.5), quantile(d, 0.99), quantile(d, 1.0), d_weak.size(), quantile(d_weak, 0.5),
              quantile(d_weak, 1.0));
  // The goal: >= 95 % of the other detector's corners, median distance <= 0.3 px. The
  // board's 4 outer corner squares carry its mounting screws: their saddles diverge and are kept
  // at AprilTag's corner with weight 1/16.
  EXPECT_GE(static_cast<double>(found) / ref, 0.95);
  EXPECT_GE(static_cast<double>(found_inner) / ref_inner, 0.95);
  EXPECT_LE(quantile(d, 0.5), 0.15);
  EXPECT_LE(quantile(d, 0.99), 0.8);
  std::vector<double> all = d;
  all.insert(all.end(), d_weak.begin(), d_weak.end());
  EXPECT_LE(quantile(all, 0.5), 0.3);
}

}  // namespace
}  // namespace skyshade::calib
