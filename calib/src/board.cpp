// Boards: definition file, lattice, printed pattern (SVG at exact scale, PNG). docs/DETECTION.md.
#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/board.hpp"

#include <apriltag.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/aruco.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "apriltag_family.hpp"
#include "skyshade/base/parse_number.hpp"
#include "skyshade/calib/board_pattern.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

using detail::AprilTagFamily;

// apriltag_to_image's result: image_u8_destroy is not exported by Debian's 3.3 build, so free
// the two allocations it made (struct and buffer) ourselves.
struct ImageU8Deleter {
  void operator()(image_u8_t* im) const {
    if (im) {
      std::free(im->buf);
      std::free(im);
    }
  }
};

bool near_integer(double v, double tol = 1e-6) { return std::abs(v - std::round(v)) < tol; }

void check_positive(double v, const char* name) {
  if (!std::isfinite(v) || v <= 0)
    throw InvalidArgument(std::string("board ") + name + " must be finite and > 0, got " +
                          format_value(v));
}

}  // namespace

AprilGridSteps aprilgrid_steps(const BoardDefinition& board) {
  const double r = board.gap_m / board.tag_size_m;
  // Beyond this the lattice could never fit kMaxLatticePoints (and m would overflow an int).
  if (!(r > 0 && r <= static_cast<double>(kMaxLatticePoints)))
    throw InvalidArgument("aprilgrid gap / tag size = " + format_value(r) + " is out of range (0, " +
                          std::to_string(kMaxLatticePoints) + "]");
  // The coarsest lattice holding every tag corner: pitch tag / k with gap = m pitches.
  for (int k = 1; k <= kMaxAprilGridSteps; ++k) {
    if (!near_integer(r * k, 1e-6 * std::max(1.0, r * k)) || std::round(r * k) < 1) continue;
    const int m = static_cast<int>(std::round(r * k));
    // In double: cols up to 1000 times k + m up to 2.5e7 would overflow a 64-bit product.
    const double width_n = static_cast<double>(board.cols - 1) * (k + m) + k + 1;
    const double height_n = static_cast<double>(board.rows - 1) * (k + m) + k + 1;
    if (width_n * height_n > static_cast<double>(kMaxLatticePoints))
      throw InvalidArgument("aprilgrid gap / tag size = " + format_value(r) + " (" + std::to_string(m) + "/" +
                            std::to_string(k) + ") needs a lattice of " + format_value(width_n) + " x " +
                            format_value(height_n) + " points, more than " + std::to_string(kMaxLatticePoints) +
                            " (memory and solve time grow with the lattice: docs/DETECTION.md)");
    return {k, m};
  }
  throw InvalidArgument(
      "aprilgrid gap / tag size = " + format_value(r) +
      ": its tag corners are on no lattice of pitch tag / k for k <= " + std::to_string(kMaxAprilGridSteps) +
      " (mrcal needs one grid with one spacing; the lattice points between tags are left missing). "
      "Use a ratio with at most two decimals, e.g. Kalibr's 0.3 or 1.0");
}

int family_code_count(const std::string& family) {
  const AprilTagFamily f(family);
  return static_cast<int>(f->ncodes);
}

TagBits apriltag_bits(const std::string& family, int id, int border_bits) {
  const AprilTagFamily f(family, border_bits);
  if (id < 0 || id >= static_cast<int>(f->ncodes))
    throw InvalidArgument("tag id " + std::to_string(id) + " is not in " + family + " (0.." +
                          std::to_string(f->ncodes - 1) + ")");
  std::unique_ptr<image_u8_t, ImageU8Deleter> im(apriltag_to_image(f.get(), id));
  TagBits out;
  out.n = im->width;
  out.border_offset = (f->total_width - f->width_at_border) / 2;
  out.border_cells = f->width_at_border;
  out.bits.resize(static_cast<std::size_t>(out.n) * out.n);
  for (int y = 0; y < out.n; ++y)
    for (int x = 0; x < out.n; ++x)
      out.bits[static_cast<std::size_t>(y) * out.n + x] = im->buf[y * im->stride + x] ? 1 : 0;
  return out;
}

TagBits aruco_bits(const std::string& family, int id) {
  int dict_id = 0;
  if (family == "tag36h11")
    dict_id = cv::aruco::DICT_APRILTAG_36h11;
  else if (family == "tag25h9")
    dict_id = cv::aruco::DICT_APRILTAG_25h9;
  else if (family == "tag16h5")
    dict_id = cv::aruco::DICT_APRILTAG_16h5;
  else
    throw InvalidArgument("unknown marker family '" + family + "' for ChArUco");
  cv::Ptr<cv::aruco::Dictionary> dict = cv::aruco::getPredefinedDictionary(dict_id);
  if (id < 0 || id >= dict->bytesList.rows)
    throw InvalidArgument("marker id " + std::to_string(id) + " is not in " + family);
  const int n = dict->markerSize + 2;
  cv::Mat img;
  cv::aruco::drawMarker(dict, id, n, img, 1);
  TagBits out;
  out.n = n;
  out.border_offset = 0;
  out.border_cells = n;
  out.bits.resize(static_cast<std::size_t>(n) * n);
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x)
      out.bits[static_cast<std::size_t>(y) * n + x] = img.at<unsigned char>(y, x) > 127 ? 1 : 0;
  return out;
}

BoardPattern::BoardPattern(const BoardDefinition& board) : board_(finalize_board(board)) {
  const BoardDefinition& b = board_;
  if (b.layout == BoardLayout::kAprilGrid) {
    pitch_m_ = b.tag_size_m + b.gap_m;
    x0_ = -b.margin_m;
    y0_ = -b.margin_m;
    x1_ = b.cols * b.tag_size_m + (b.cols - 1) * b.gap_m + b.margin_m;
    y1_ = b.rows * b.tag_size_m + (b.rows - 1) * b.gap_m + b.margin_m;
    for (int i = 0; i < b.cols * b.rows; ++i) bits_.push_back(apriltag_bits(b.family, b.first_id + i, b.border_bits));
  } else {
    const double sq = b.square_size_m;
    x0_ = -sq - b.margin_m;
    y0_ = -sq - b.margin_m;
    x1_ = (b.cols - 1) * sq + b.margin_m;
    y1_ = (b.rows - 1) * sq + b.margin_m;
    if (b.layout == BoardLayout::kCharuco) {
      // OpenCV's CharucoBoard::create order: row-major, markers in the squares with x+y odd.
      for (int y = 0; y < b.rows; ++y)
        for (int x = 0; x < b.cols; ++x)
          if ((x + y) % 2 == 1) markers_.emplace_back(x, y);
      for (std::size_t i = 0; i < markers_.size(); ++i)
        bits_.push_back(aruco_bits(b.family, b.first_id + static_cast<int>(i)));
    }
  }
}

int BoardPattern::value(double x, double y) const {
  if (!(x >= x0_ && x < x1_ && y >= y0_ && y < y1_)) return -1;
  const BoardDefinition& b = board_;
  if (b.layout == BoardLayout::kAprilGrid) {
    const int tc = static_cast<int>(std::floor(x / pitch_m_));
    const int tr = static_cast<int>(std::floor(y / pitch_m_));
    const double fx = x - tc * pitch_m_, fy = y - tr * pitch_m_;
    // Kalibr's squares: the gap crossings right/below of tag (tc, tr), tc and tr from -1.
    if (b.corner_squares && fx >= b.tag_size_m && fy >= b.tag_size_m && tc >= -1 && tr >= -1 && tc < b.cols &&
        tr < b.rows)
      return 0;
    if (tc < 0 || tr < 0 || tc >= b.cols || tr >= b.rows) return 1;
    if (fx >= b.tag_size_m || fy >= b.tag_size_m) return 1;
    const int row = b.ids_from_bottom ? b.rows - 1 - tr : tr;
    const TagBits& t = bits_[static_cast<std::size_t>(row * b.cols + tc)];
    const double cell = b.tag_size_m / t.border_cells;
    const int ix = std::min(t.border_cells - 1, static_cast<int>(std::floor(fx / cell))) + t.border_offset;
    const int iy = std::min(t.border_cells - 1, static_cast<int>(std::floor(fy / cell))) + t.border_offset;
    return t.bits[static_cast<std::size_t>(iy) * t.n + ix];
  }
  const double sq = b.square_size_m;
  // Square (sx, sy) of the chessboard; the lattice origin is the corner between squares 0 and 1.
  const double px = x + sq, py = y + sq;
  const int sx = static_cast<int>(std::floor(px / sq));
  const int sy = static_cast<int>(std::floor(py / sq));
  if (sx < 0 || sy < 0 || sx >= b.cols || sy >= b.rows) return 1;  // margin
  if ((sx + sy) % 2 == 0) return 0;                                    // black square
  if (b.layout == BoardLayout::kChessboard) return 1;
  // White square of a ChArUco board: the marker centred in it.
  const int index = (sy * b.cols + sx) / 2;  // markers_ order: every other square, row-major
  const double off = (sq - b.tag_size_m) / 2;
  const double fx = px - sx * sq - off, fy = py - sy * sq - off;
  if (fx < 0 || fy < 0 || fx >= b.tag_size_m || fy >= b.tag_size_m) return 1;
  const TagBits& t = bits_[static_cast<std::size_t>(index)];
  const double cell = b.tag_size_m / t.n;
  const int ix = std::min(t.n - 1, static_cast<int>(std::floor(fx / cell)));
  const int iy = std::min(t.n - 1, static_cast<int>(std::floor(fy / cell)));
  return t.bits[static_cast<std::size_t>(iy) * t.n + ix];
}

const char* to_string(BoardLayout layout) {
  switch (layout) {
    case BoardLayout::kAprilGrid: return "aprilgrid";
    case BoardLayout::kCharuco: return "charuco";
    case BoardLayout::kChessboard: return "chessboard";
  }
  return "?";
}

BoardLayout board_layout_from_string(const std::string& name) {
  if (name == "aprilgrid") return BoardLayout::kAprilGrid;
  if (name == "charuco") return BoardLayout::kCharuco;
  if (name == "chessboard") return BoardLayout::kChessboard;
  throw InvalidArgument("unknown board layout '" + name + "' (aprilgrid, charuco, chessboard)");
}

void BoardDefinition::validate() const {
  if (cols < 1 || rows < 1 || cols > 1000 || rows > 1000)
    throw InvalidArgument("board cols x rows must be 1..1000, got " + std::to_string(cols) + " x " +
                          std::to_string(rows));
  if (!std::isfinite(margin_m) || margin_m < 0)
    throw InvalidArgument("board margin_m must be >= 0, got " + format_value(margin_m));
  if (first_id < 0) throw InvalidArgument("board first_id must be >= 0, got " + std::to_string(first_id));
  switch (layout) {
    case BoardLayout::kAprilGrid: {
      check_positive(tag_size_m, "tag_size_m");
      check_positive(gap_m, "gap_m");
      (void)aprilgrid_steps(*this);
      const int n = family_code_count(family);
      if (first_id + cols * rows > n)
        throw InvalidArgument("aprilgrid needs ids " + std::to_string(first_id) + ".." +
                              std::to_string(first_id + cols * rows - 1) + " but " + family +
                              " has " + std::to_string(n));
      if (border_bits < 1 || border_bits > 2)
        throw InvalidArgument("aprilgrid border_bits must be 1 (AprilTag) or 2 (Kalibr), got " +
                              std::to_string(border_bits));
      if (margin_m < tag_size_m / 8 * (1 - 1e-9))
        throw InvalidArgument("aprilgrid margin_m " + format_value(margin_m) +
                              " is less than one tag bit (" + format_value(tag_size_m / 8) +
                              "): the outer tags need their white quiet zone");
      if (corner_squares && margin_m < gap_m * (1 - 1e-9))
        throw InvalidArgument("aprilgrid margin_m " + format_value(margin_m) + " is less than the gap " +
                              format_value(gap_m) + ": the outer corner squares would leave the page");
      break;
    }
    case BoardLayout::kCharuco: {
      check_positive(square_size_m, "square_size_m");
      check_positive(tag_size_m, "tag_size_m (marker size)");
      if (tag_size_m >= square_size_m)
        throw InvalidArgument("ChArUco marker size " + format_value(tag_size_m) +
                              " must be smaller than the square " + format_value(square_size_m));
      if (cols < 3 || rows < 3)
        throw InvalidArgument("ChArUco needs at least 3 x 3 squares");
      if (rows % 2 == 0)
        throw InvalidArgument("ChArUco rows = " + std::to_string(rows) +
                              ": use an odd row count (OpenCV 4.6 changed the layout of boards "
                              "with even rows; odd rows print and detect the same everywhere)");
      (void)aruco_bits(family, first_id + (cols * rows) / 2 - 1);
      break;
    }
    case BoardLayout::kChessboard:
      check_positive(square_size_m, "square_size_m");
      // Odd x odd and even x even boards are symmetric under a half turn (and odd x odd under
      // mirroring too): accepted, detection then fixes each view's order by a stated rule
      // (docs/DETECTION.md "Symmetric chessboards").
      if (cols < 3 || rows < 3)
        throw InvalidArgument("chessboard needs at least 3 x 3 squares, got " + std::to_string(cols) +
                              " x " + std::to_string(rows));
      break;
  }
}

BoardDefinition finalize_board(BoardDefinition b) {
  b.validate();
  if (b.layout == BoardLayout::kAprilGrid) {
    const AprilGridSteps s = aprilgrid_steps(b);
    b.spacing_m = b.tag_size_m / s.k;
    b.width_n = (b.cols - 1) * (s.k + s.m) + s.k + 1;
    b.height_n = (b.rows - 1) * (s.k + s.m) + s.k + 1;
  } else {
    b.spacing_m = b.square_size_m;
    b.width_n = b.cols - 1;
    b.height_n = b.rows - 1;
  }
  return b;
}

bool board_half_turn_symmetric(const BoardDefinition& board) {
  // Square (c, r) goes to (cols-1-c, rows-1-r) under a half turn; its colour parity changes by
  // cols + rows - 2. Tags (aprilgrid, ChArUco) carry ids, so those layouts never are.
  return board.layout == BoardLayout::kChessboard && board.cols % 2 == board.rows % 2;
}

int board_tag_count(const BoardDefinition& board) {
  switch (board.layout) {
    case BoardLayout::kAprilGrid: return board.cols * board.rows;
    case BoardLayout::kCharuco: return (board.cols * board.rows) / 2;
    case BoardLayout::kChessboard: return 0;
  }
  return 0;
}

std::vector<Eigen::Vector3d> board_points_m(const BoardDefinition& board) {
  const BoardDefinition b = finalize_board(board);
  std::vector<Eigen::Vector3d> p;
  p.reserve(static_cast<std::size_t>(b.width_n) * b.height_n);
  for (int r = 0; r < b.height_n; ++r)
    for (int c = 0; c < b.width_n; ++c) p.emplace_back(c * b.spacing_m, r * b.spacing_m, 0.0);
  return p;
}

std::array<int, 4> aprilgrid_corner_indices(const BoardDefinition& board, int id) {
  if (board.layout != BoardLayout::kAprilGrid)
    throw InvalidArgument("aprilgrid_corner_indices: the board is " + std::string(to_string(board.layout)));
  const int i = id - board.first_id;
  if (i < 0 || i >= board.cols * board.rows) return {-1, -1, -1, -1};
  const AprilGridSteps s = aprilgrid_steps(board);
  const int width_n = (board.cols - 1) * (s.k + s.m) + s.k + 1;
  const int tc = i % board.cols;
  const int tr = board.ids_from_bottom ? board.rows - 1 - i / board.cols : i / board.cols;
  const int left = tc * (s.k + s.m), right = left + s.k;
  const int top = tr * (s.k + s.m), bottom = top + s.k;
  // AprilTag's order: bottom-left, bottom-right, top-right, top-left (as printed, y down).
  return {bottom * width_n + left, bottom * width_n + right, top * width_n + right,
          top * width_n + left};
}

std::string board_to_json(const BoardDefinition& board) {
  const BoardDefinition b = finalize_board(board);
  nlohmann::ordered_json j;
  j["format"] = "skyshade-board";
  j["version"] = 1;
  j["layout"] = to_string(b.layout);
  if (b.layout != BoardLayout::kChessboard) j["family"] = b.family;
  j["cols"] = b.cols;
  j["rows"] = b.rows;
  if (b.layout == BoardLayout::kAprilGrid) {
    j["tag_size_m"] = b.tag_size_m;
    j["gap_m"] = b.gap_m;
    j["ids_from_bottom"] = b.ids_from_bottom;
    j["border_bits"] = b.border_bits;
    j["corner_squares"] = b.corner_squares;
  } else {
    j["square_size_m"] = b.square_size_m;
    if (b.layout == BoardLayout::kCharuco) j["marker_size_m"] = b.tag_size_m;
  }
  if (b.layout != BoardLayout::kChessboard) j["first_id"] = b.first_id;
  j["margin_m"] = b.margin_m;
  if (!b.source.empty()) j["source"] = b.source;
  j["lattice"] = {{"width_n", b.width_n},
                  {"height_n", b.height_n},
                  {"spacing_m", b.spacing_m},
                  {"order", "row-major from the top-left point: index = row * width_n + col"}};
  return j.dump(2) + "\n";
}

BoardDefinition board_from_json(const std::string& text, const std::string& source_name) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(source_name + ": not JSON: " + e.what());
  }
  BoardDefinition b;
  try {
    if (!j.is_object() || j.value("format", "") != "skyshade-board")
      throw ParseError(source_name + ": not a skyshade board definition (format != skyshade-board)");
    if (base::json_integer<int>(j.at("version"), source_name + ": version") != 1)
      throw ParseError(source_name + ": unsupported board version " + j.at("version").dump());
    b.layout = board_layout_from_string(j.at("layout").get<std::string>());
    b.family = j.value("family", std::string("tag36h11"));
    b.cols = base::json_integer<int>(j.at("cols"), source_name + ": cols", 1, 100000);
    b.rows = base::json_integer<int>(j.at("rows"), source_name + ": rows", 1, 100000);
    if (b.layout == BoardLayout::kAprilGrid) {
      b.tag_size_m = j.at("tag_size_m").get<double>();
      b.gap_m = j.at("gap_m").get<double>();
      b.ids_from_bottom = j.value("ids_from_bottom", false);
      if (j.contains("border_bits"))
        b.border_bits = base::json_integer<int>(j["border_bits"], source_name + ": border_bits", 1, 2);
      b.corner_squares = j.value("corner_squares", false);
    } else {
      b.square_size_m = j.at("square_size_m").get<double>();
      if (b.layout == BoardLayout::kCharuco) b.tag_size_m = j.at("marker_size_m").get<double>();
    }
    if (j.contains("first_id")) b.first_id = base::json_integer<int>(j["first_id"], source_name + ": first_id", 0, 1000000);
    b.margin_m = j.value("margin_m", b.margin_m);
    b.source = j.value("source", std::string());
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(source_name + ": bad board definition: " + e.what());
  }
  try {
    b = finalize_board(b);
  } catch (const InvalidArgument& e) {
    throw InvalidArgument(source_name + ": " + e.what());
  }
  if (j.contains("lattice")) {
    const auto& l = j["lattice"];
    try {
      if (base::json_integer<int>(l.at("width_n"), source_name + ": lattice.width_n") != b.width_n ||
          base::json_integer<int>(l.at("height_n"), source_name + ": lattice.height_n") != b.height_n ||
          std::abs(l.at("spacing_m").get<double>() - b.spacing_m) > 1e-12 * std::max(1.0, b.spacing_m))
        throw ParseError(source_name + ": stored lattice " + l.dump() + " differs from the one the layout gives (" +
                         std::to_string(b.width_n) + " x " + std::to_string(b.height_n) + ", " +
                         format_value(b.spacing_m) + " m)");
    } catch (const nlohmann::json::exception& e) {
      throw ParseError(source_name + ": bad lattice: " + e.what());
    }
  }
  return b;
}

namespace {
// Board definitions and Kalibr target YAMLs are a few hundred bytes; 1 MB is far beyond any.
std::string read_text(const std::string& path) { return read_regular_file(path, 1u << 20, "board file"); }
void write_text(const std::string& path, const std::string& text) { write_file_replacing(path, text, "board file"); }
}  // namespace

BoardDefinition load_board(const std::string& path) { return board_from_json(read_text(path), path); }

void save_board(const BoardDefinition& board, const std::string& path) {
  write_text(path, board_to_json(board));
}

namespace {

// Kalibr's target YAMLs are flat 'key: value' lines (comments after '#').
std::map<std::string, std::string> read_flat_yaml(const std::string& yaml_path) {
  const std::string text = read_text(yaml_path);
  std::map<std::string, std::string> kv;
  std::istringstream in(text);
  std::string line;
  int lineno = 0;
  const auto trim = [](const std::string& t) {
    const auto a = t.find_first_not_of(" \t\r'\"");
    const auto e = t.find_last_not_of(" \t\r'\"");
    return a == std::string::npos ? std::string() : t.substr(a, e - a + 1);
  };
  while (std::getline(in, line)) {
    ++lineno;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    const auto colon = line.find(':');
    if (colon == std::string::npos) {
      if (!trim(line).empty())
        throw ParseError(yaml_path + ":" + std::to_string(lineno) + ": expected 'key: value', got '" + line + "'");
      continue;
    }
    kv[trim(line.substr(0, colon))] = trim(line.substr(colon + 1));
  }
  return kv;
}

struct KalibrKeys {
  const std::string& path;
  const std::map<std::string, std::string>& kv;
  std::string text(const char* key) const {
    auto it = kv.find(key);
    if (it == kv.end() || it->second.empty()) throw ParseError(path + ": Kalibr target needs '" + key + "'");
    return it->second;
  }
  double number(const char* key) const { return base::parse_decimal(text(key), path + ": '" + key + "'"); }
  double positive(const char* key) const {
    const double v = number(key);
    if (!std::isfinite(v) || v <= 0) throw InvalidArgument(path + ": '" + key + "' must be finite and > 0, got " + text(key));
    return v;
  }
  int count(const char* key) const {
    const double v = number(key);
    if (!near_integer(v, 1e-12) || v < 1 || v > 1000)
      throw ParseError(path + ": '" + key + "' must be a whole number 1..1000, got " + text(key));
    return static_cast<int>(std::lround(v));
  }
};

BoardDefinition kalibr_aprilgrid(const KalibrKeys& k) {
  BoardDefinition b;
  b.layout = BoardLayout::kAprilGrid;
  b.cols = k.count("tagCols");
  b.rows = k.count("tagRows");
  b.tag_size_m = k.positive("tagSize");
  const double spacing = k.positive("tagSpacing");
  b.gap_m = spacing * b.tag_size_m;
  b.ids_from_bottom = true;  // Kalibr: tag 0 at the bottom-left, ids row by row upwards
  b.border_bits = 2;         // Kalibr prints a 2-bit black border
  b.corner_squares = true;   // and the squares at the gaps' crossings
  b.margin_m = b.gap_m + 0.2 * b.tag_size_m;  // the outer squares plus two bits of white
  b.source = "imported from Kalibr " + k.path;
  try {
    return finalize_board(b);
  } catch (const InvalidArgument& e) {
    throw InvalidArgument(k.path + ": tagSpacing " + k.text("tagSpacing") + ": " + e.what());
  }
}

BoardDefinition kalibr_checkerboard(const KalibrKeys& k) {
  BoardDefinition b;
  b.layout = BoardLayout::kChessboard;
  b.cols = k.count("targetCols") + 1;  // Kalibr counts inner corners
  b.rows = k.count("targetRows") + 1;
  const double row = k.positive("rowSpacingMeters"), col = k.positive("colSpacingMeters");
  if (std::abs(row - col) > 1e-9 * std::max(row, col))
    throw InvalidArgument(k.path + ": rowSpacingMeters " + k.text("rowSpacingMeters") + " differs from colSpacingMeters " +
                          k.text("colSpacingMeters") + ": the solver takes square cells only");
  b.square_size_m = col;
  b.margin_m = col / 2;
  b.source = "imported from Kalibr " + k.path;
  try {
    return finalize_board(b);
  } catch (const InvalidArgument& e) {
    throw InvalidArgument(k.path + ": " + e.what());
  }
}

}  // namespace

BoardDefinition import_kalibr_target(const std::string& yaml_path) {
  const auto kv = read_flat_yaml(yaml_path);
  const KalibrKeys k{yaml_path, kv};
  const std::string type = k.text("target_type");
  if (type == "aprilgrid") return kalibr_aprilgrid(k);
  if (type == "checkerboard") return kalibr_checkerboard(k);
  throw ParseError(yaml_path + ": target_type '" + type + "' is not 'aprilgrid' or 'checkerboard'");
}

BoardDefinition import_kalibr_aprilgrid(const std::string& yaml_path) {
  const auto kv = read_flat_yaml(yaml_path);
  const KalibrKeys k{yaml_path, kv};
  const std::string type = k.text("target_type");
  if (type != "aprilgrid") throw ParseError(yaml_path + ": target_type '" + type + "' is not 'aprilgrid'");
  return kalibr_aprilgrid(k);
}

Eigen::Vector2d board_page_size_m(const BoardDefinition& board) {
  const BoardPattern p(board);
  return {p.page_x1_m() - p.page_x0_m(), p.page_y1_m() - p.page_y0_m()};
}

BoardRaster board_raster(const BoardDefinition& board, double px_per_m) {
  const BoardPattern p(board);
  const BoardDefinition& b = p.board();
  if (!(px_per_m > 0)) {
    // Coarsest raster on which the pattern is exact where possible: one pixel per tag bit
    // (aprilgrid) / per square (chessboard); ChArUco: 10 px per marker bit.
    if (b.layout == BoardLayout::kAprilGrid)
      px_per_m = p.bits(0).border_cells / b.tag_size_m;
    else if (b.layout == BoardLayout::kChessboard)
      px_per_m = 1.0 / b.square_size_m;
    else
      px_per_m = 10.0 * 8.0 / b.tag_size_m;
  }
  if (!std::isfinite(px_per_m)) throw InvalidArgument("board raster: bad px_per_m");
  BoardRaster r;
  r.px_per_m = px_per_m;
  // Whole pixels from the lattice origin to the page's edges, so lattice points (and, at the
  // default resolution, every bit edge) fall on pixel boundaries.
  r.origin_x_m = std::floor(p.page_x0_m() * px_per_m + 1e-6) / px_per_m;
  r.origin_y_m = std::floor(p.page_y0_m() * px_per_m + 1e-6) / px_per_m;
  const double w = (p.page_x1_m() - r.origin_x_m) * px_per_m;
  const double h = (p.page_y1_m() - r.origin_y_m) * px_per_m;
  if (w * h > 4e8) throw InvalidArgument("board raster of " + format_value(w) + " x " + format_value(h) + " px is too big");
  r.width = static_cast<int>(std::ceil(w - 1e-6));
  r.height = static_cast<int>(std::ceil(h - 1e-6));
  r.pixels.assign(static_cast<std::size_t>(r.width) * r.height, 255);
  for (int y = 0; y < r.height; ++y)
    for (int x = 0; x < r.width; ++x) {
      const int v = p.value(r.origin_x_m + (x + 0.5) / px_per_m, r.origin_y_m + (y + 0.5) / px_per_m);
      r.pixels[static_cast<std::size_t>(y) * r.width + x] = v == 0 ? 0 : 255;
    }
  return r;
}

std::string board_svg(const BoardDefinition& board) {
  const BoardPattern p(board);
  const BoardDefinition& b = p.board();
  const double mm = 1000.0;
  const double W = (p.page_x1_m() - p.page_x0_m()) * mm, H = (p.page_y1_m() - p.page_y0_m()) * mm;
  std::ostringstream s;
  s.precision(10);
  s << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
    << "<!-- skyshade board: " << to_string(b.layout) << " " << b.cols << " x " << b.rows
    << "; print at 100 % (no scaling): 1 user unit = 1 mm. Lattice " << b.width_n << " x "
    << b.height_n << ", spacing " << b.spacing_m * mm << " mm. -->\n"
    << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << W << "mm\" height=\"" << H
    << "mm\" viewBox=\"0 0 " << W << " " << H << "\" shape-rendering=\"crispEdges\">\n"
    << "<rect x=\"0\" y=\"0\" width=\"" << W << "\" height=\"" << H << "\" fill=\"#fff\"/>\n<g fill=\"#000\">\n";
  auto rect = [&](double x_m, double y_m, double w_m, double h_m) {
    s << "<rect x=\"" << (x_m - p.page_x0_m()) * mm << "\" y=\"" << (y_m - p.page_y0_m()) * mm
      << "\" width=\"" << w_m * mm << "\" height=\"" << h_m * mm << "\"/>\n";
  };
  // Black cells of a bit image placed at (x, y) with cell size c, merged into runs per row.
  auto bits = [&](const TagBits& t, double x, double y, double c) {
    for (int iy = 0; iy < t.n; ++iy) {
      int ix = 0;
      while (ix < t.n) {
        if (t.bits[static_cast<std::size_t>(iy) * t.n + ix]) { ++ix; continue; }
        int e = ix;
        while (e < t.n && !t.bits[static_cast<std::size_t>(iy) * t.n + e]) ++e;
        rect(x + ix * c, y + iy * c, (e - ix) * c, c);
        ix = e;
      }
    }
  };
  if (b.layout == BoardLayout::kAprilGrid) {
    const double pitch = b.tag_size_m + b.gap_m;
    for (int tr = 0; tr < b.rows; ++tr)
      for (int tc = 0; tc < b.cols; ++tc) {
        const int row = b.ids_from_bottom ? b.rows - 1 - tr : tr;
        const TagBits& t = p.bits(row * b.cols + tc);
        const double c = b.tag_size_m / t.border_cells;
        bits(t, tc * pitch - t.border_offset * c, tr * pitch - t.border_offset * c, c);
      }
    if (b.corner_squares)
      for (int tr = -1; tr < b.rows; ++tr)
        for (int tc = -1; tc < b.cols; ++tc) rect(tc * pitch + b.tag_size_m, tr * pitch + b.tag_size_m, b.gap_m, b.gap_m);
  } else {
    const double sq = b.square_size_m;
    for (int sy = 0; sy < b.rows; ++sy)
      for (int sx = 0; sx < b.cols; ++sx)
        if ((sx + sy) % 2 == 0) rect((sx - 1) * sq, (sy - 1) * sq, sq, sq);
    if (b.layout == BoardLayout::kCharuco) {
      const double off = (sq - b.tag_size_m) / 2;
      const auto& m = p.charuco_marker_squares();
      for (std::size_t i = 0; i < m.size(); ++i) {
        const TagBits& t = p.bits(static_cast<int>(i));
        bits(t, (m[i].first - 1) * sq + off, (m[i].second - 1) * sq + off, b.tag_size_m / t.n);
      }
    }
  }
  s << "</g>\n</svg>\n";
  return s.str();
}

BoardFiles write_board_files(const BoardDefinition& board, const std::string& dir, double dpi) {
  if (!(dpi > 0 && dpi <= 2400)) throw InvalidArgument("board dpi must be in (0, 2400], got " + format_value(dpi));
  const BoardDefinition b = finalize_board(board);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw IoError("cannot create '" + dir + "': " + ec.message());
  BoardFiles files{dir + "/board.svg", dir + "/board.png", dir + "/board.json"};
  write_text(files.svg, board_svg(b));
  const BoardRaster r = board_raster(b, dpi / 0.0254);
  cv::Mat img(r.height, r.width, CV_8UC1, const_cast<unsigned char*>(r.pixels.data()));
  const std::vector<int> params = {cv::IMWRITE_PNG_COMPRESSION, 9};
  bool ok = false;
  try {
    ok = cv::imwrite(files.png, img, params);
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + files.png + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + files.png + "'");
  save_board(b, files.json);
  return files;
}

}  // namespace skyshade::calib
