// Detection: time per image against corner error (median, p99) on synthetic boards with exact
// truth, through a 200-degree fisheye and a pinhole lens: raw AprilTag 3.3, its refine_edges,
// decimate 2, cornerSubPix on tag corners (the naive method) and the project's curved-edge fit;
// ChArUco/chessboard saddles with and without refinement.
//   bench_detect [--quick]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "../tests/detect_views.hpp"
#include "bench_common.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/sim/board_render.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"

using namespace skyshade;
using namespace skyshade::calib;
using namespace skyshade::sim;

namespace {

struct View {
  RenderedView v;
};

struct Method {
  const char* name;
  CornerRefine refine;
  double decimate;
};

struct Result {
  std::vector<double> err;
  int truth = 0, found = 0;
  double time_s = 0;
  int images = 0;
};

Result run(const std::vector<View>& views, const BoardDefinition& b, const Method& m) {
  Result r;
  DetectOptions o;
  o.refine = m.refine;
  o.quad_decimate = m.decimate;
  for (const auto& view : views) {
    GridObservation g;
    const auto t0 = std::chrono::steady_clock::now();
    g = detect_board(view.v.image, b, o);
    r.time_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ++r.images;
    for (std::size_t i = 0; i < g.points.size(); ++i) {
      if (view.v.truth_px[i].z() < 0) continue;
      ++r.truth;
      if (g.points[i].z() < 0) continue;
      ++r.found;
      r.err.push_back((g.points[i].head<2>() - view.v.truth_px[i].head<2>()).norm());
    }
  }
  return r;
}

void table(const char* title, const std::vector<View>& views, const BoardDefinition& b,
           const std::vector<Method>& methods) {
  std::printf("\n%s (%zu images %dx%d, %d lattice points each)\n", title, views.size(),
              views.empty() ? 0 : views[0].v.image.width, views.empty() ? 0 : views[0].v.image.height,
              b.width_n * b.height_n);
  std::printf("| method | ms/image | found | median px | p99 px | max px | median vs raw |\n|---|---|---|---|---|---|---|\n");
  double raw_median = NAN;
  for (const auto& m : methods) {
    const Result r = run(views, b, m);
    const double med = bench::nearest_rank_quantile(r.err, 0.5);
    if (std::isnan(raw_median)) raw_median = med;
    std::printf("| %s | %.1f | %d/%d (%.1f %%) | %.4f | %.4f | %.4f | %.2fx |\n", m.name, 1e3 * r.time_s / r.images,
                r.found, r.truth, 100.0 * r.found / std::max(1, r.truth), med, bench::nearest_rank_quantile(r.err, 0.99),
                bench::nearest_rank_quantile(r.err, 1.0), med / raw_median);
    std::fflush(stdout);
  }
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = bench::has_flag(argc, argv, "--quick");
  const CameraModel fisheye = CameraModel::load(std::string(SKYSHADE_FIXTURES_DIR) + "/camera-models/fisheye200-splined.cameramodel");
  const CameraModel pinhole = CameraModel::from_parameters("LENSMODEL_PINHOLE", {1000, 1000, 799.5, 599.5}, 1600, 1200);

  BoardDefinition grid;
  grid.cols = 6;
  grid.rows = 5;
  grid.tag_size_m = 0.04;
  grid.gap_m = 0.04;
  grid.margin_m = 0.02;
  grid = finalize_board(grid);
  BoardDefinition charuco;
  charuco.layout = BoardLayout::kCharuco;
  charuco.cols = 9;
  charuco.rows = 7;
  charuco.square_size_m = 0.04;
  charuco.tag_size_m = 0.03;
  charuco = finalize_board(charuco);
  BoardDefinition chess;
  chess.layout = BoardLayout::kChessboard;
  chess.cols = 10;
  chess.rows = 7;
  chess.square_size_m = 0.04;
  chess = finalize_board(chess);

  // Poses: off-axis angles out to 95 deg (the fisheye's edge is at 100 deg), tilted 0-45 deg.
  auto make = [&](const BoardDefinition& b, const CameraModel& model, bool fish) {
    std::vector<View> views;
    const std::vector<double> offs = fish ? std::vector<double>{0, 30, 55, 70, 80, 88, 95}
                                          : std::vector<double>{0, 8, 15, 20};
    int seed = 0;
    for (double off : offs)
      for (double tilt : {10.0, 40.0}) {
        if (quick && tilt > 20) continue;
        RenderOptions ro;
        ro.seed = static_cast<unsigned>(++seed);
        const double dist = fish ? 0.6 : 0.9;
        views.push_back({render_board_view(b, model, test::board_pose(b, off, 37.0 * seed, dist, tilt, 7.0 * seed), ro)});
      }
    return views;
  };
  const std::vector<Method> tag_methods = {
      {"raw AprilTag 3.3 (decimate 1)", CornerRefine::kNone, 1},
      {"AprilTag refine_edges=1", CornerRefine::kAprilTagEdges, 1},
      {"AprilTag decimate=2", CornerRefine::kNone, 2},
      {"cornerSubPix on tag corners (naive)", CornerRefine::kCornerSubPix, 1},
      {"curved-edge fit (skyshade)", CornerRefine::kEdgeFit, 1},
  };
  const std::vector<Method> saddle_methods = {
      {"OpenCV only (interpolation / SB detector)", CornerRefine::kNone, 1},
      {"+ saddle cornerSubPix (skyshade)", CornerRefine::kEdgeFit, 1},
  };
  std::printf("bench_detect: render blur sigma 0.7 px, noise sigma 2, vignetting 0.3, 4x4 supersampling\n");
  table("Aprilgrid 6x5 tags (tag36h11), 200-degree fisheye (2048x2048)", make(grid, fisheye, true), grid, tag_methods);
  table("Aprilgrid 6x5 tags (tag36h11), pinhole 1600x1200", make(grid, pinhole, false), grid, tag_methods);
  table("ChArUco 9x7 (DICT_APRILTAG_36h11), 200-degree fisheye", make(charuco, fisheye, true), charuco, saddle_methods);
  table("ChArUco 9x7, pinhole", make(charuco, pinhole, false), charuco, saddle_methods);
  table("Chessboard 10x7, pinhole", make(chess, pinhole, false), chess, saddle_methods);
  return 0;
}
