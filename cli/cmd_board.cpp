// skyshade board: a print-ready board (SVG at exact scale, PNG, definition JSON).
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/board.hpp"

namespace skyshade::cli {
int run_board(const Argv& argv) {
  const Args args(argv,
                  {"layout", "cols", "rows", "tag-size-mm", "gap-mm", "square-mm", "marker-mm", "family",
                   "first-id", "margin-mm", "dpi", "out", "kalibr"},
                  {"json"});
  args.allow_positionals(0);
  calib::BoardDefinition b;
  if (auto k = args.value("kalibr")) {
    if (args.value("layout")) throw UsageError("--kalibr and --layout exclude each other");
    b = calib::import_kalibr_target(*k);
  } else {
    b.layout = calib::board_layout_from_string(args.value("layout").value_or("aprilgrid"));
    b.family = args.value("family").value_or(b.family);
    if (b.layout == calib::BoardLayout::kAprilGrid) {
      b.cols = args.int_or("cols", 6, 1, 1000000);
      b.rows = args.int_or("rows", 6, 1, 1000000);
      b.tag_size_m = args.number_or("tag-size-mm", 30, Range::positive()) / 1000;
      b.gap_m = args.number_or("gap-mm", b.tag_size_m * 1000, Range::positive()) / 1000;  // default: gap = tag size
      b.margin_m = args.number_or("margin-mm", 10, Range::non_negative()) / 1000;
    } else {
      b.cols = args.int_or("cols", b.layout == calib::BoardLayout::kCharuco ? 7 : 8, 1, 1000000);
      b.rows = args.int_or("rows", 5, 1, 1000000);
      b.square_size_m = args.number_or("square-mm", 40, Range::positive()) / 1000;
      b.tag_size_m = args.number_or("marker-mm", 30, Range::positive()) / 1000;
      b.margin_m = args.number_or("margin-mm", 10, Range::non_negative()) / 1000;
    }
    b.first_id = args.int_or("first-id", 0, 0, 1000000);
  }
  const double dpi = args.number_or("dpi", 300, Range::between(10, 10000));
  const calib::BoardFiles f = calib::write_board_files(b, args.required("out"), dpi);
  const calib::BoardDefinition fb = calib::finalize_board(b);
  const Eigen::Vector2d page = calib::board_page_size_m(fb);
  if (args.flag("json")) {
    nlohmann::ordered_json j = nlohmann::ordered_json::parse(calib::board_to_json(fb));
    j["files"] = {{"svg", f.svg}, {"png", f.png}, {"json", f.json}};
    j["page_mm"] = {page.x() * 1000, page.y() * 1000};
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("layout            %s (%s) %d x %d\n", calib::to_string(fb.layout), fb.family.c_str(), fb.cols, fb.rows);
  std::printf("lattice           %d x %d points, spacing %.6g mm\n", fb.width_n, fb.height_n, fb.spacing_m * 1000);
  std::printf("page              %.6g x %.6g mm (print the SVG at 100 %%, no scaling)\n", page.x() * 1000, page.y() * 1000);
  std::printf("wrote             %s\n                  %s\n                  %s\n", f.svg.c_str(), f.png.c_str(), f.json.c_str());
  return 0;
}

}  // namespace skyshade::cli
