// skyshade detect: AprilTags in one image (JSON), or a board in many images -> corners.vnl.
#include <glob.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/corners_vnl.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

std::vector<std::string> expand_glob(const std::string& pattern) {
  glob_t g{};
  const int rc = ::glob(pattern.c_str(), 0, nullptr, &g);
  std::unique_ptr<glob_t, void (*)(glob_t*)> guard(&g, globfree);
  if (rc == GLOB_NOMATCH) throw IoError("no image matches '" + pattern + "'");
  if (rc != 0) throw IoError("cannot expand '" + pattern + "'");
  std::vector<std::string> out(g.gl_pathv, g.gl_pathv + g.gl_pathc);
  std::sort(out.begin(), out.end());
  return out;
}

calib::DetectOptions options(const Args& args) {
  calib::DetectOptions o;
  if (auto r = args.value("refine")) o.refine = calib::corner_refine_from_string(*r);
  o.threads = args.threads_or("threads", 0);
  o.quad_decimate = args.number_or("decimate", 1, Range::between(1, 64));
  o.validate();
  return o;
}

int detect_tags_cmd(const Args& args) {
  const std::string family = args.required("tags");
  const std::string path = args.positional(0, "IMAGE");
  const calib::DetectOptions o = options(args);
  const calib::GrayImage im = calib::load_gray_image(path, o.max_image_pixels);
  const auto tags = calib::detect_tags(im, family, o);
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["image"] = path;
    j["family"] = family;
    j["width"] = im.width;
    j["height"] = im.height;
    j["pixel_convention"] = "(0,0) = centre of the top-left pixel";
    nlohmann::ordered_json d = nlohmann::ordered_json::array();
    for (const auto& t : tags) {
      nlohmann::ordered_json c = nlohmann::ordered_json::array();
      for (const auto& p : t.corners_px) c.push_back({p.x(), p.y()});
      d.push_back({{"id", t.id}, {"corners", c}, {"decision_margin", t.decision_margin}, {"hamming", t.hamming}});
    }
    j["detections"] = d;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("%zu tags (%s) in %s; corners in AprilTag's order, (0,0) = centre of the top-left pixel\n",
              tags.size(), family.c_str(), path.c_str());
  for (const auto& t : tags) {
    std::printf("id %4d", t.id);
    for (const auto& p : t.corners_px) std::printf("  (%.4f %.4f)", p.x(), p.y());
    std::printf("\n");
  }
  return 0;
}

int detect_board_cmd(const Args& args) {
  const calib::BoardDefinition board = calib::load_board(args.required("board"));
  const std::vector<std::string> paths = expand_glob(args.required("images"));
  const std::string out = args.required("out");
  const calib::DetectOptions o = options(args);
  calib::DetectProgress progress;
  if (!args.flag("quiet")) {
    progress = [](std::size_t done, std::size_t total) {
      const int width = 40, filled = static_cast<int>(width * done / std::max<std::size_t>(1, total));
      std::fprintf(stderr, "\rdetect [%s%s] %zu/%zu", std::string(static_cast<std::size_t>(filled), '#').c_str(),
                   std::string(static_cast<std::size_t>(width - filled), '.').c_str(), done, total);
      if (done == total) std::fprintf(stderr, "\n");
    };
  }
  const auto obs = calib::detect_board_images(paths, board, o, progress);
  std::vector<calib::ViewCorners> views;
  std::size_t npoints = 0, nviews = 0;
  nlohmann::ordered_json per = nlohmann::ordered_json::array();
  for (const auto& g : obs) {
    calib::ViewCorners v{g.image, {}};
    const int n = g.npoints();
    if (n > 0) {
      v.points = g.points;
      ++nviews;
      npoints += static_cast<std::size_t>(n);
    }
    views.push_back(std::move(v));
    per.push_back({{"image", g.image}, {"points", n}, {"tags", g.tags_found}, {"rejected", g.tags_rejected},
                   {"mirrored", g.mirrored}, {"notes", g.notes}});
    if (!g.detector.empty()) per.back()["detector"] = g.detector;
    if (!g.order.empty()) per.back()["order"] = g.order;
  }
  calib::write_corners_vnl(out, views, true);
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["corners"] = out;
    j["images"] = paths.size();
    j["images_with_board"] = nviews;
    j["points"] = npoints;
    j["grid"] = {board.width_n, board.height_n};
    j["refine"] = calib::to_string(o.refine);
    if (board.layout == calib::BoardLayout::kChessboard)
      j["order_rule"] = calib::board_half_turn_symmetric(board) ? calib::kSymmetricOrderRule : calib::kPatternOrderRule;
    j["per_image"] = per;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  if (calib::board_half_turn_symmetric(board)) std::printf("order             %s\n", calib::kSymmetricOrderRule);
  std::printf("images            %zu (board seen in %zu)\npoints            %zu of %zu x %d\nwrote             %s\n",
              paths.size(), nviews, npoints, paths.size(), board.width_n * board.height_n, out.c_str());
  return 0;
}

}  // namespace

int run_detect(const Argv& argv) {
  const Args args(argv, {"tags", "board", "images", "out", "refine", "threads", "decimate"}, {"json", "quiet"});
  if (args.value("tags") && args.value("board")) throw UsageError("--tags and --board exclude each other");
  args.allow_positionals(args.value("tags") ? 1 : 0);  // --tags FAMILY IMAGE; --board takes --images
  if (args.value("tags")) return detect_tags_cmd(args);
  if (args.value("board")) return detect_board_cmd(args);
  throw UsageError("give --tags FAMILY IMAGE or --board BOARD.json --images GLOB --out corners.vnl");
}

}  // namespace skyshade::cli
