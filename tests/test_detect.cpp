// Tag and board detection against known truth: AprilTag's own reference images and synthetic
// boards rendered through a 200-degree fisheye; stress cases.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "apriltag_reference.hpp"
#include "detect_views.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/sim/board_render.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

[[maybe_unused]] std::string tmp_dir() {
  const auto d = std::filesystem::temp_directory_path() / ("skyshade_test_detect_" + std::to_string(::getpid()));
  std::filesystem::create_directories(d);
  return d.string();
}

// ---- AprilTag's own test images (references at decimate 1, refine_edges 0, its convention) ----
using test::read_apriltag_reference;

TEST(Detect, AprilTagReferenceImages) {
  const std::string dir = test::external_dir() + "/apriltag-test-images";
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << dir << " missing";
  int images = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    if (e.path().extension() != ".jpg") continue;
    ++images;
    const GrayImage im = load_gray_image(e.path().string());
    DetectOptions o;
    o.refine = CornerRefine::kNone;
    o.min_decision_margin = 0;
    o.max_hamming = 2;
    const auto tags = detect_tags(im, "tag36h11", o);
    auto ref = read_apriltag_reference(e.path().parent_path().string() + "/" + e.path().stem().string() + ".txt");
    ASSERT_FALSE(ref.empty());
    EXPECT_EQ(tags.size(), ref.size()) << e.path();
    // Match each reference tag (ids repeat) to the detection nearest in corners.
    double worst = 0;
    for (const auto& r : ref) {
      double best = 1e30;
      for (const auto& t : tags) {
        if (t.id != r.id) continue;
        double m = 0;
        for (std::size_t k = 0; k < 4; ++k)  // both in the project's convention
          m = std::max(m, (t.corners_px[k] - r.corners_px[k]).norm());
        best = std::min(best, m);
      }
      worst = std::max(worst, best);
      EXPECT_LT(best, 0.15) << e.path() << " tag " << r.id;
    }
    std::printf("%s: %zu tags, worst corner %.4f px from the reference\n", e.path().filename().c_str(),
                tags.size(), worst);
  }
  EXPECT_EQ(images, 3);
}

// ---- Synthetic aprilgrid through the 200-degree fisheye ----
struct Errors {
  std::vector<double> e;
  int missing = 0, truth = 0;
  double quantile(double q) const {
    std::vector<double> s = e;
    std::sort(s.begin(), s.end());
    if (s.empty()) return std::nan("");
    return s[std::min(s.size() - 1, static_cast<std::size_t>(q * static_cast<double>(s.size() - 1) + 0.5))];
  }
};

void accumulate(const GridObservation& g, const RenderedView& v, Errors& err) {
  ASSERT_EQ(g.points.size(), v.truth_px.size());
  for (std::size_t i = 0; i < g.points.size(); ++i) {
    if (v.truth_px[i].z() < 0) {
      EXPECT_LT(g.points[i].z(), 0) << "a point outside the view was reported";
      continue;
    }
    ++err.truth;
    if (g.points[i].z() < 0) {
      ++err.missing;
      continue;
    }
    err.e.push_back((g.points[i].head<2>() - v.truth_px[i].head<2>()).norm());
  }
}

BoardDefinition small_grid() {
  BoardDefinition b;
  b.cols = 5;
  b.rows = 4;
  b.tag_size_m = 0.04;
  b.gap_m = 0.04;
  b.margin_m = 0.02;
  return finalize_board(b);
}

TEST(Detect, FisheyeAprilGridEdgeFitReachesTheGoal) {
  const CameraModel model = CameraModel::load(test::fixtures_dir() + "/camera-models/fisheye200-splined.cameramodel");
  const BoardDefinition b = small_grid();
  Errors raw, fit;
  int view = 0;
  // Out to 90 deg off the axis (the 200-degree lens's edge is at 100 deg).
  const std::vector<std::pair<double, double>> where = {{0, 20}, {40, 200}, {65, 20}, {80, 200}, {90, 110}};
  for (const auto& [off, az] : where) {
    {
      const auto rt = test::board_pose(b, off, az, 0.55, 25, 10 + az / 10);
      RenderOptions ro;
      ro.seed = static_cast<unsigned>(++view);
      const RenderedView v = render_board_view(b, model, rt, ro);
      DetectOptions o;
      o.refine = CornerRefine::kNone;
      accumulate(detect_board(v.image, b, o), v, raw);
      o.refine = CornerRefine::kEdgeFit;
      accumulate(detect_board(v.image, b, o), v, fit);
    }
  }
  std::printf("raw: %zu pts median %.4f p99 %.4f | edgefit: %zu pts (missing %d of %d) median %.4f p99 %.4f\n",
              raw.e.size(), raw.quantile(0.5), raw.quantile(0.99), fit.e.size(), fit.missing, fit.truth,
              fit.quantile(0.5), fit.quantile(0.99));
  EXPECT_GT(fit.e.size(), 0.8 * fit.truth);
  EXPECT_LE(fit.quantile(0.5), 0.05);
  EXPECT_LE(fit.quantile(0.99), 0.25);
  EXPECT_LT(fit.quantile(0.5), raw.quantile(0.5));
}


CameraModel pinhole() {
  return CameraModel::from_parameters("LENSMODEL_PINHOLE", {600, 600, 399.5, 299.5}, 800, 600);
}

GridObservation detect_with(const GrayImage& im, const BoardDefinition& b, CornerRefine r) {
  DetectOptions o;
  o.refine = r;
  return detect_board(im, b, o);
}

TEST(Detect, CharucoAndChessboardSaddles) {
  const CameraModel fisheye = CameraModel::load(test::fixtures_dir() + "/camera-models/fisheye200-splined.cameramodel");
  const CameraModel pin = pinhole();
  BoardDefinition ch;
  ch.layout = BoardLayout::kCharuco;
  ch.cols = 7;
  ch.rows = 5;
  ch.square_size_m = 0.04;
  ch.tag_size_m = 0.03;
  ch = finalize_board(ch);
  BoardDefinition cb;
  cb.layout = BoardLayout::kChessboard;
  cb.cols = 8;
  cb.rows = 5;
  cb.square_size_m = 0.04;
  cb = finalize_board(cb);
  for (const BoardDefinition* b : {&ch, &cb}) {
    Errors pin_err, fish_err;
    int seed = 0;
    for (double tilt : {0.0, 30.0}) {
      RenderOptions ro;
      ro.seed = static_cast<unsigned>(++seed);
      const RenderedView v = render_board_view(*b, pin, test::board_pose(*b, 8, 30, 0.6, tilt, 5), ro);
      accumulate(detect_with(v.image, *b, CornerRefine::kEdgeFit), v, pin_err);
      if (tilt == 0) continue;  // one fisheye view each keeps the test short
      const RenderedView f = render_board_view(*b, fisheye, test::board_pose(*b, 50, 30 + tilt, 0.4, tilt, 5), ro);
      accumulate(detect_with(f.image, *b, CornerRefine::kEdgeFit), f, fish_err);
    }
    std::printf("%s: pinhole %zu/%d median %.4f p99 %.4f | fisheye %zu/%d median %.4f p99 %.4f\n", to_string(b->layout),
                pin_err.e.size(), pin_err.truth, pin_err.quantile(0.5), pin_err.quantile(0.99), fish_err.e.size(),
                fish_err.truth, fish_err.quantile(0.5), fish_err.quantile(0.99));
    EXPECT_GT(pin_err.e.size(), 0.9 * pin_err.truth);
    EXPECT_LE(pin_err.quantile(0.5), 0.08);
    EXPECT_LE(pin_err.quantile(0.99), 0.25);
    EXPECT_GT(fish_err.e.size(), 0.5 * fish_err.truth);
    EXPECT_LE(fish_err.quantile(0.5), 0.1);
    EXPECT_LE(fish_err.quantile(0.99), 0.4);
  }
}

// A PNG whose header says w x h but holds no pixel data: decoding it would fail, so a refusal
// naming the size proves the size was read from the header first.
void write_png_header(const std::string& path, std::uint32_t w, std::uint32_t h) {
  std::string b = "\x89PNG\r\n\x1a\n";
  b += std::string("\0\0\0\x0dIHDR", 8);
  for (const std::uint32_t v : {w, h})
    for (int k = 3; k >= 0; --k) b += static_cast<char>((v >> (8 * k)) & 0xFF);
  b += std::string("\x08\0\0\0\0\0\0\0\0", 9);
  std::ofstream(path, std::ios::binary) << b;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "no error";
}

TEST(Detect, RefusesHugeImagesFromTheirHeader) {
  const std::string dir = tmp_dir();
  write_png_header(dir + "/huge.png", 30000, 30000);
  std::string m = error_of([&] { load_gray_image(dir + "/huge.png"); });
  EXPECT_NE(m.find("30000 x 30000 px"), std::string::npos) << m;
  EXPECT_NE(m.find("more than the limit of 100000000 pixels"), std::string::npos) << m;
  // A JPEG header (SOI, an APP0 segment, SOF0 of 40000 x 20000) without a scan.
  const std::string jpeg("\xff\xd8\xff\xe0\x00\x04" "ab" "\xff\xc0\x00\x0b\x08\x4e\x20\x9c\x40\x01\x01\x11\x00", 21);
  std::ofstream(dir + "/huge.jpg", std::ios::binary) << jpeg;
  m = error_of([&] { load_gray_image(dir + "/huge.jpg"); });
  EXPECT_NE(m.find("40000 x 20000 px"), std::string::npos) << m;
  // Real small images in each probed format load, and a lower cap refuses them.
  GrayImage im;
  im.width = 40, im.height = 30;
  im.pixels.assign(1200, 128);
  for (const std::string ext : {"png", "jpg", "bmp", "tif", "pgm"}) {
    const std::string path = dir + "/small." + ext;
    save_gray_image(im, path);
    const GrayImage back = load_gray_image(path);
    EXPECT_EQ(back.width, 40) << ext;
    EXPECT_EQ(back.height, 30) << ext;
    m = error_of([&] { load_gray_image(path, 1000); });
    EXPECT_NE(m.find("40 x 30 px"), std::string::npos) << ext << ": " << m;
  }
}

TEST(Detect, RefusesImagesTooSmallForATag) {
  // libapriltag 3.3 crashed (SIGSEGV) on images 1 or 2 pixels tall, in --tags and --board modes.
  const std::string dir = tmp_dir();
  for (const auto& [w, h] : {std::pair{1, 1}, std::pair{100, 2}, std::pair{2, 100}, std::pair{7, 100}}) {
    GrayImage im;
    im.width = w, im.height = h;
    im.pixels.assign(static_cast<std::size_t>(w) * h, 200);
    EXPECT_THROW(detect_tags(im, "tag36h11"), InvalidArgument) << w << "x" << h;
    EXPECT_THROW(detect_board(im, small_grid()), InvalidArgument) << w << "x" << h;
    const std::string path = dir + "/tiny.png";
    save_gray_image(im, path);
    const std::string m = error_of([&] { detect_board_images({path}, small_grid()); });
    EXPECT_NE(m.find(path), std::string::npos) << m;
    EXPECT_NE(m.find("too small"), std::string::npos) << m;
  }
}

TEST(Detect, StressUnreadableImages) {
  const std::string dir = tmp_dir();
  EXPECT_THROW(load_gray_image(dir + "/missing.png"), IoError);
  EXPECT_THROW(load_gray_image(dir), IoError);  // a directory
  std::ofstream(dir + "/empty.png").close();
  EXPECT_THROW(load_gray_image(dir + "/empty.png"), ParseError);
  std::ofstream(dir + "/corrupt.png") << "\x89PNG\r\n\x1a\n this is not the rest of a png";
  EXPECT_THROW(load_gray_image(dir + "/corrupt.png"), ParseError);
  std::ofstream(dir + "/text.jpg") << "hello";
  EXPECT_THROW(load_gray_image(dir + "/text.jpg"), ParseError);
  // Through detect_board_images: the bad file is named.
  const BoardDefinition b = small_grid();
  try {
    detect_board_images({dir + "/corrupt.png"}, b, {});
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("corrupt.png"), std::string::npos);
  }
  EXPECT_THROW(detect_board(GrayImage{}, b, {}), InvalidArgument);
  EXPECT_THROW(detect_tags(GrayImage{3, 3, {1, 2}}, "tag36h11", {}), InvalidArgument);
  EXPECT_THROW(detect_tags(GrayImage{3, 3, std::vector<std::uint8_t>(9)}, "tag99", {}), InvalidArgument);
  DetectOptions bad;
  bad.quad_decimate = std::nan("");
  EXPECT_THROW(bad.validate(), InvalidArgument);
}

TEST(Detect, BlackAndFlatImagesGiveNoPoints) {
  const BoardDefinition b = small_grid();
  for (std::uint8_t v : {std::uint8_t{0}, std::uint8_t{128}, std::uint8_t{255}}) {
    GrayImage im{640, 480, std::vector<std::uint8_t>(640 * 480, v)};
    const GridObservation g = detect_board(im, b, {});
    EXPECT_EQ(g.points.size(), static_cast<std::size_t>(b.width_n * b.height_n));
    EXPECT_EQ(g.npoints(), 0);
    EXPECT_TRUE(detect_tags(im, "tag36h11", {}).empty());
  }
}

TEST(Detect, TagsCutByTheImageEdgeGiveNoBadPoints) {
  const BoardDefinition b = small_grid();
  const CameraModel pin = pinhole();
  // The board centre well to the right: its right tags leave the image.
  const RenderedView v = render_board_view(b, pin, test::board_pose(b, 18, 0, 0.5, 15, 3), {});
  int outside = 0;
  for (const auto& t : v.truth_px) outside += t.z() < 0;
  ASSERT_GT(outside, 4) << "the pose must cut the board";
  Errors err;
  accumulate(detect_with(v.image, b, CornerRefine::kEdgeFit), v, err);
  ASSERT_GT(err.e.size(), 20u);
  EXPECT_LE(err.quantile(1.0), 0.4);  // near the edge, but never a wrong point
}

TEST(Detect, MirroredBoardIsNeverAWrongLattice) {
  const BoardDefinition b = small_grid();
  const RenderedView v = render_board_view(b, pinhole(), test::board_pose(b, 0, 0, 0.6, 10, 0), {});
  GrayImage m = v.image;
  for (int y = 0; y < m.height; ++y)
    std::reverse(m.pixels.begin() + static_cast<long>(y) * m.width, m.pixels.begin() + static_cast<long>(y + 1) * m.width);
  ASSERT_EQ(detect_with(v.image, b, CornerRefine::kEdgeFit).npoints(), b.width_n * b.height_n);
  const GridObservation g = detect_with(m, b, CornerRefine::kEdgeFit);
  EXPECT_TRUE(g.npoints() == 0 || g.mirrored) << g.npoints() << " points from a mirrored board";
  // A plain chessboard is its own mirror image (8 x 5 mirrored = turned half round), so a mirrored
  // view can only give a lattice a real board could give: right-handed, point 0 at the black
  // top-left square's corner.
  BoardDefinition cb;
  cb.layout = BoardLayout::kChessboard;
  cb.cols = 8;
  cb.rows = 5;
  cb.square_size_m = 0.04;
  const RenderedView c = render_board_view(cb, pinhole(), test::board_pose(cb, 0, 0, 0.6, 10, 0), {});
  GrayImage cm = c.image;
  for (int y = 0; y < cm.height; ++y)
    std::reverse(cm.pixels.begin() + static_cast<long>(y) * cm.width, cm.pixels.begin() + static_cast<long>(y + 1) * cm.width);
  EXPECT_GT(detect_with(c.image, cb, CornerRefine::kEdgeFit).npoints(), 0);
  const GridObservation gc = detect_with(cm, cb, CornerRefine::kEdgeFit);
  if (gc.npoints() > 0) {
    const int w = 7;
    const Eigen::Vector2d ux = gc.points[1].head<2>() - gc.points[0].head<2>();
    const Eigen::Vector2d uy = gc.points[w].head<2>() - gc.points[0].head<2>();
    EXPECT_GT(ux.x() * uy.y() - ux.y() * uy.x(), 0);
  }
}

TEST(Detect, DuplicatedIdsAreRefused) {
  const BoardDefinition b = small_grid();
  const RenderedView v = render_board_view(b, pinhole(), test::board_pose(b, 0, 0, 0.9, 0, 0), {});
  // Two copies of the board side by side: every id twice.
  GrayImage two{2 * v.image.width, v.image.height, {}};
  for (int y = 0; y < v.image.height; ++y)
    for (int k = 0; k < 2; ++k)
      two.pixels.insert(two.pixels.end(), v.image.pixels.begin() + static_cast<long>(y) * v.image.width,
                        v.image.pixels.begin() + static_cast<long>(y + 1) * v.image.width);
  const GridObservation g = detect_with(two, b, CornerRefine::kEdgeFit);
  EXPECT_EQ(g.npoints(), 0);
  EXPECT_EQ(g.tags_rejected, 2 * b.cols * b.rows);
  ASSERT_FALSE(g.notes.empty());
  EXPECT_NE(g.notes[0].find("duplicated"), std::string::npos);
}

TEST(Detect, ParallelOverImagesMatchesOneByOne) {
  const BoardDefinition b = small_grid();
  const std::string dir = tmp_dir();
  std::vector<std::string> paths;
  for (int i = 0; i < 4; ++i) {
    RenderOptions ro;
    ro.seed = static_cast<unsigned>(i + 1);
    const RenderedView v = render_board_view(b, pinhole(), test::board_pose(b, 5.0 * i, 40.0 * i, 0.6, 20, 0), ro);
    paths.push_back(dir + "/view" + std::to_string(i) + ".png");
    save_gray_image(v.image, paths.back());
  }
  DetectOptions o;
  o.threads = 3;
  std::size_t calls = 0, last = 0;
  const auto all = detect_board_images(paths, b, o, [&](std::size_t done, std::size_t total) {
    ++calls;
    last = done;
    EXPECT_EQ(total, paths.size());
  });
  EXPECT_EQ(calls, paths.size());
  EXPECT_EQ(last, paths.size());
  ASSERT_EQ(all.size(), paths.size());
  for (std::size_t i = 0; i < paths.size(); ++i) {
    EXPECT_EQ(all[i].image, paths[i]);
    const GridObservation one = detect_board(load_gray_image(paths[i]), b, o);
    ASSERT_EQ(one.points.size(), all[i].points.size());
    for (std::size_t k = 0; k < one.points.size(); ++k) EXPECT_EQ(one.points[k], all[i].points[k]);
    EXPECT_EQ(all[i].npoints(), b.width_n * b.height_n);
  }
}

}  // namespace
}  // namespace skyshade::calib
