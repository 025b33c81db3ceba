// skyshade calibrate: corners (mrcal's corners.vnl, or images + a board definition) -> a
// .cameramodel through the mrcal solve, with a report directory and a verdict.
#include <glob.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/calib_report.hpp"
#include "skyshade/calib/calibrate.hpp"
#include "skyshade/calib/corners_vnl.hpp"
#include "skyshade/calib/cross_validate.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

std::vector<std::string> expand_glob(const std::string& pattern) {
  glob_t g{};
  const int rc = ::glob(pattern.c_str(), 0, nullptr, &g);
  std::vector<std::string> out;
  if (rc == 0)
    for (std::size_t i = 0; i < g.gl_pathc; ++i) out.emplace_back(g.gl_pathv[i]);
  globfree(&g);
  if (out.empty()) throw IoError("no image matches '" + pattern + "'");
  return out;
}

// args.hpp takes one value per option: '--imagersize W H' is folded into '--imagersize W,H' here
// ('--imagersize WxH' and 'W,H' are accepted as they are).
Argv fold_imagersize(const Argv& in) {
  Argv out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (in[i] == "--imagersize" && i + 2 < in.size() && !in[i + 1].empty() && in[i + 2].rfind("--", 0) != 0 &&
        in[i + 1].find_first_of("x,") == std::string::npos) {
      out.push_back(in[i]);
      out.push_back(in[i + 1] + "," + in[i + 2]);
      i += 2;
      continue;
    }
    out.push_back(in[i]);
  }
  return out;
}

// MODEL.cameramodel -> MODEL.halfN.cameramodel (the cross-validation's models, beside the model).
std::string half_model_path(const std::string& out, int half) {
  const std::string ext = ".cameramodel";
  const bool has_ext = out.size() > ext.size() && out.compare(out.size() - ext.size(), ext.size(), ext) == 0;
  return (has_ext ? out.substr(0, out.size() - ext.size()) : out) + ".half" + std::to_string(half) + ext;
}

int parse_positive_int(const std::string& text, const std::string& what) {
  return static_cast<int>(parse_integer(text, what, 1, 1000000));
}

}  // namespace

int run_calibrate(const Argv& raw) {
  const auto t0 = std::chrono::steady_clock::now();
  const Args args(fold_imagersize(raw),
                  {"corners", "images", "board", "lensmodel", "imagersize", "object-spacing",
                   "object-width-n", "object-height-n", "focal", "fov", "out", "report",
                   "max-rms", "uncertainty-range", "observed-pixel-uncertainty", "threads", "solver"},
                  {"json", "corners-cache-has-weights", "no-outlier-rejection", "no-warp",
                   "no-uncertainty", "accept-bad", "quiet", "verbose-solver", "cross-validate"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  const bool json = args.flag("json");
  const bool quiet = args.flag("quiet");
  calib::CalibrateOptions o;
  o.lensmodel = args.required("lensmodel");
  calib::validate_lensmodel_name(o.lensmodel);  // before minutes of detection; mrcal aborts outside its domain
  const std::string out = args.required("out");

  std::vector<calib::ViewCorners> views;
  const bool have_corners = args.value("corners").has_value(), have_images = args.value("images").has_value();
  if (have_corners == have_images) throw UsageError("give exactly one of --corners FILE.vnl or --images 'GLOB'");
  std::string order_rule;  // a symmetric chessboard: how each view's order was fixed (in the report)
  if (have_corners) {
    const auto size = args.value("imagersize");
    if (!size) throw UsageError("--corners needs --imagersize W H");
    std::string text = *size;
    for (auto& c : text)
      if (c == 'x') c = ',';
    const std::size_t comma = text.find(',');
    if (comma == std::string::npos || text.find(',', comma + 1) != std::string::npos)
      throw UsageError("--imagersize takes W H, got '" + *size + "'");
    o.imager_width_px = parse_positive_int(text.substr(0, comma), "--imagersize W");
    o.imager_height_px = parse_positive_int(text.substr(comma + 1), "--imagersize H");
    o.object_spacing_m = args.number("object-spacing", Range::positive());
    o.object_width_n = parse_positive_int(args.required("object-width-n"), "--object-width-n");
    o.object_height_n = args.value("object-height-n")
                            ? parse_positive_int(*args.value("object-height-n"), "--object-height-n")
                            : o.object_width_n;
    calib::CornersVnlReadOptions ro;
    if (args.flag("corners-cache-has-weights")) ro.column = calib::VnlColumn::kWeight;
    ro.points_per_view = o.object_width_n * o.object_height_n;
    ro.imager_width_px = o.imager_width_px;
    ro.imager_height_px = o.imager_height_px;
    const auto corners = calib::read_corners_vnl(args.required("corners"), ro);
    for (const auto& w : corners.warnings) std::cerr << "skyshade calibrate: " << w << "\n";
    views = corners.views;
  } else {
    const calib::BoardDefinition board = calib::load_board(args.required("board"));
    if (calib::board_half_turn_symmetric(board)) order_rule = calib::kSymmetricOrderRule;
    const auto paths = expand_glob(args.required("images"));
    calib::DetectOptions d;
    if (args.value("threads")) d.threads = parse_positive_int(*args.value("threads"), "--threads");
    const auto obs = calib::detect_board_images(paths, board, d, [&](std::size_t done, std::size_t total) {
      if (!quiet) std::fprintf(stderr, "\rdetecting %zu/%zu", done, total);
    });
    if (!quiet) std::fprintf(stderr, "\n");
    for (const auto& g : obs) {
      calib::ViewCorners v{g.image, g.points};
      if (g.npoints() == 0) v.points.clear();
      views.push_back(std::move(v));
    }
    const calib::GrayImage first = calib::load_gray_image(paths.front());
    o.imager_width_px = first.width;
    o.imager_height_px = first.height;
    o.object_width_n = board.width_n;
    o.object_height_n = board.height_n;
    o.object_spacing_m = board.spacing_m;
  }
  // 0 means "estimate it" in the options; given on the command line, each must be positive.
  o.focal_px = args.number_or("focal", 0, Range::positive());
  o.seed_fov_deg = args.number_or("fov", 0, Range::positive());
  o.max_rms_px = args.number_or("max-rms", o.max_rms_px, Range::positive());
  o.uncertainty_range_m = args.number_or("uncertainty-range", 0, Range::positive());
  o.observed_pixel_uncertainty_px = args.number_or("observed-pixel-uncertainty", 0, Range::positive());
  o.outlier_rejection = !args.flag("no-outlier-rejection");
  o.optimize_warp = !args.flag("no-warp");
  o.compute_uncertainty = !args.flag("no-uncertainty");
  o.verbose_solver = args.flag("verbose-solver");
  if (const auto solver_arg = args.value("solver")) {
    const std::string& solver = *solver_arg;
    if (solver == "skyshade")
      o.solver = calib::CalibrateSolver::kSkyshade;
    else if (solver == "mrcal")
      o.solver = calib::CalibrateSolver::kMrcal;
    else
      throw UsageError("--solver must be skyshade or mrcal, got '" + solver + "'");
  }

  const auto progress = [&](const std::string& stage, double f) {
    if (!quiet) std::fprintf(stderr, "[%3.0f%%] %s\n", 100 * f, stage.c_str());
  };
  auto result = calib::calibrate(views, o, progress);
  if (!order_rule.empty()) result.notes.push_back(order_rule);
  if (args.flag("cross-validate")) {
    // Each half solved alone, its model (with optimization_inputs) beside the model for
    // mrcal-show-projection-diff.
    auto run = calib::cross_validate(views, o, {}, progress);
    for (int h = 0; h < 2; ++h) {
      const std::string path = half_model_path(out, h + 1);
      run.halves[static_cast<std::size_t>(h)].model->save(path);
      run.summary.halves[static_cast<std::size_t>(h)].model_path = path;
    }
    result.cross_validation = std::move(run.summary);
  }
  calib::ReportOptions ro;
  ro.title = "Calibration of " + (have_corners ? *args.value("corners") : *args.value("images"));
  ro.model_path = out;
  const calib::Verdict verdict = calib::calibration_verdict(result, ro);
  const bool write_model = result.ok || args.flag("accept-bad");
  if (write_model) result.model->save(out);
  if (const auto dir = args.value("report")) calib::write_calibration_report(result, *dir, ro);

  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("verdict: %s\n", verdict.headline.c_str());
  for (const auto& f : verdict.findings) std::printf("  - %s\n", f.c_str());
  for (const auto& s : verdict.next_steps) std::printf("  next: %s\n", s.c_str());
  std::printf("RMS %.4f px (per coordinate), worst %.3f px, %d of %d points rejected, %d of %zu views, %.2f s\n",
              result.rms_px, result.worst_px, result.noutliers, result.nobservations, result.nviews_used,
              result.views.size(), wall_s);
  std::printf(write_model ? "wrote %s\n" : "NOT written: %s (the solve failed its quality gate; --accept-bad "
                                           "writes it anyway)\n",
              out.c_str());
  if (json) {
    auto j = nlohmann::json::parse(calib::calibration_json(result, ro));
    j["wall_s"] = wall_s;
    j["model_written"] = write_model;
    j["model"] = out;
    j.erase("views");
    if (j["uncertainty"].is_object()) j["uncertainty"].erase("grid");  // report.json has the grids
    if (j.contains("cross_validation")) j["cross_validation"].erase("grid");
    std::printf("%s\n", json_text(j).c_str());
  }
  return write_model ? (result.ok ? 0 : 1) : 1;
}

}  // namespace skyshade::cli
