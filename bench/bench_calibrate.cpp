// Calibration solve: skyshade's mrcal C solve (own seeding, staging) on the real fisheye set
// (external/mrcal-figueroa, 186 views x 10x10 corners, 6016x4016, weights in the file) against
// mrcal-calibrate-cameras (the peer, --with-peer: same file, same lens model, run in this process
// tree) and against mrcal's published model of the same data (splined-0.cameramodel); then a
// time-vs-error table over lens models on synthetic data with exact truth.
//
// usage: bench_calibrate [--with-peer] [--no-figueroa] [--no-synthetic] [EXTERNAL_DIR]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "../tests/test_calibrate_synthetic.hpp"
#include "bench_common.hpp"
#include "skyshade/calib/calibrate.hpp"
#include "skyshade/calib/corners_vnl.hpp"

using namespace skyshade;
using namespace skyshade::calib;

namespace {

// Grid-wide projection difference of two models of the same camera, as mrcal-show-projection-diff
// does it: fit the implied rotation on the central region, then compare everywhere both are valid.
synthetic::ModelDifference diff_models(const CameraModel& a, const CameraModel& b,
                                       const std::vector<ViewCorners>& observed) {
  return synthetic::model_difference(a, b, observed, 60, true);
}

void print_diff(const char* what, const synthetic::ModelDifference& d) {
  std::printf("  %-46s median %.3f px, p95 %.3f px, max %.3f px (%d grid cells with corners)\n", what,
              d.median_px, d.p95_px, d.max_px, d.npoints);
}

const char* kFigueroaModel = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170";

int figueroa(const std::string& ext, bool with_peer) {
  // Absolute: the peer runs in its own directory.
  const std::string vnl = std::filesystem::absolute(ext + "/mrcal-figueroa/cam0-corners.vnl").string();
  const CornersVnl corners = read_corners_vnl(vnl);
  CalibrateOptions o;
  o.lensmodel = kFigueroaModel;
  o.imager_width_px = 6016;
  o.imager_height_px = 4016;
  o.object_width_n = 10;
  o.object_spacing_m = 0.077;  // the figueroa set's optimization_inputs
  o.focal_px = 1641;
  std::printf("figueroa cam0: %zu views x %d corners, %s\n", corners.views.size(), corners.points_per_view,
              kFigueroaModel);
  auto run = [&](CalibrateSolver solver, const char* label) {
    o.solver = solver;
    const CalibrationResult r = calibrate(corners.views, o);
    std::printf("  %s: RMS %.4f px (mrcal's statistic %.4f), worst %.2f px, %d of %d points rejected (%.1f %%), "
                "wall %.2f s (uncertainty %.2f s), ok=%d\n",
                label, r.rms_px, r.stages.back().rms_px, r.worst_px, r.noutliers, r.nobservations,
                100.0 * r.noutliers / r.nobservations, r.wall_s, r.uncertainty.wall_s, r.ok ? 1 : 0);
    for (const auto& s : r.stages)
      std::printf("    stage %-28s %-8s RMS %8.4f px  outliers %5d  %6.2f s%s\n", s.name.substr(0, 28).c_str(),
                  s.solver.c_str(), s.rms_px, s.noutliers, s.wall_s,
                  s.iterations >= 0 ? (" (" + std::to_string(s.iterations) + " steps, " + std::to_string(s.passes) +
                                       " passes)").c_str()
                                    : "");
    std::printf("  projection uncertainty at infinity: centre %.3f px, corners %.3f px, worst %.3f px\n",
                r.uncertainty.centre_px, r.uncertainty.corners_px, r.uncertainty.worst_px);
    return r;
  };
  const CalibrationResult r = run(CalibrateSolver::kSkyshade, "skyshade (own LM, the default)");
  const CalibrationResult rm = run(CalibrateSolver::kMrcal, "skyshade staging, final stage by mrcal_optimize");
  std::printf("  time ratio own LM / mrcal_optimize: %.3f\n", r.wall_s / rm.wall_s);
  print_diff("own LM vs mrcal_optimize (same staging):", diff_models(*rm.model, *r.model, corners.views));
  const CameraModel published = CameraModel::load(ext + "/mrcal-figueroa/splined-0.cameramodel");
  print_diff("vs mrcal's published splined-0.cameramodel:", diff_models(published, *r.model, corners.views));
  if (with_peer) {
    const std::string dir = "/tmp/bench_calibrate_peer";
    const std::string cmd = "rm -rf " + dir + " && mkdir -p " + dir + " && cd " + dir +
                            " && mrcal-calibrate-cameras --corners-cache " + vnl +
                            " --corners-cache-has-weights --lensmodel " + kFigueroaModel +
                            " --focal 1641 --object-spacing 0.077 --object-width-n 10 --imagersize 6016 4016"
                            " --outdir " + dir + " 'frame*-cam0.jpg' > " + dir + "/out.txt 2> " + dir + "/err.txt";
    const double t0 = bench::now_s();
    const int rc = std::system(cmd.c_str());
    const double peer_s = bench::now_s() - t0;
    std::ifstream in(dir + "/out.txt");
    std::stringstream ss;
    ss << in.rdbuf();
    std::printf("  peer mrcal-calibrate-cameras: rc %d, wall %.1f s (skyshade/peer time ratio %.3f)\n", rc, peer_s,
                r.wall_s / peer_s);
    std::string line;
    while (std::getline(ss, line))
      if (line.find("Noutliers") != std::string::npos || line.find("Worst") != std::string::npos)
        std::printf("    peer: %s\n", line.c_str());
    // Its full-precision statistic goes to stderr ("## RMS error: ..."), the last one is the final.
    std::ifstream err(dir + "/err.txt");
    std::string last_rms;
    while (std::getline(err, line))
      if (line.rfind("## RMS error:", 0) == 0) last_rms = line.substr(13);
    std::printf("    peer: final RMS (mrcal's statistic) %s px, against skyshade's %.4f px\n", last_rms.c_str(),
                r.stages.back().rms_px);
    try {
      const CameraModel peer = CameraModel::load(dir + "/camera-0.cameramodel");
      print_diff("peer vs skyshade:", diff_models(peer, *r.model, corners.views));
      print_diff("peer vs published:", diff_models(published, peer, corners.views));
    } catch (const std::exception& e) {
      std::printf("  peer model unreadable: %s\n", e.what());
    }
  }
  return 0;
}

void synthetic_table(const std::string& fixtures) {
  const CameraModel truth = CameraModel::load(fixtures + "/camera-models/fisheye200-splined.cameramodel");
  synthetic::SceneOptions so;
  so.nviews = 60;
  so.max_off_axis_deg = 95;
  const auto scene = synthetic::make_scene(truth, so);
  std::printf("\nsynthetic: truth %s (2048x2048, 200 deg), %zu views of a 10x10 board, noise 0.3 px\n",
              truth.lensmodel_name().c_str(), scene.views.size());
  std::printf("%-62s %8s %8s %10s %10s %9s  %s\n", "solved lens model", "wall s", "RMS px", "err med", "err p95",
              "outliers", "quality gate");
  for (const char* model : {"LENSMODEL_STEREOGRAPHIC", "LENSMODEL_OPENCV8",
                            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=10_Ny=10_fov_x_deg=200",
                            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=16_fov_x_deg=200",
                            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=24_Ny=24_fov_x_deg=200"}) {
    CalibrateOptions o;
    o.lensmodel = model;
    o.imager_width_px = truth.width_px();
    o.imager_height_px = truth.height_px();
    o.object_width_n = so.width_n;
    o.object_spacing_m = so.spacing_m;
    o.seed_fov_deg = 200;
    o.compute_uncertainty = false;
    try {
      const CalibrationResult r = calibrate(scene.views, o);
      const auto d = synthetic::model_difference(truth, *r.model, scene.views, 40, true);
      std::printf("%-62s %8.2f %8.3f %10.3f %10.3f %9d  %s\n", model, r.wall_s, r.rms_px, d.median_px, d.p95_px,
                  r.noutliers, r.ok ? "ok" : ("refused: " + (r.problems.empty() ? std::string("?") : r.problems.front())).c_str());
    } catch (const std::exception& e) {
      std::printf("%-62s refused: %s\n", model, e.what());
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::string ext = "../shared/external";
  if (argc > 1 && argv[argc - 1][0] != '-') ext = argv[argc - 1];
  try {
    if (!bench::has_flag(argc, argv, "--no-figueroa")) figueroa(ext, bench::has_flag(argc, argv, "--with-peer"));
    if (!bench::has_flag(argc, argv, "--no-synthetic")) synthetic_table("fixtures");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_calibrate: %s\n", e.what());
    return 1;
  }
  return 0;
}
