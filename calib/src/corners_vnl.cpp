#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/corners_vnl.hpp"

#include <cerrno>
#include <cctype>
#include <cmath>
#include <limits>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr std::size_t kMaxWarningsPerKind = 5;

std::vector<std::string_view> split_ws(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r') ++i;
    if (i > start) out.push_back(line.substr(start, i - start));
  }
  return out;
}

// Parses a whole field as a decimal number (base::parse_decimal: no "0x10", no blanks). "nan"
// and "inf" are accepted here: the caller handles them as non-finite points, not syntax errors.
bool parse_double(std::string_view field, double* value) {
  std::string lower(field);
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (!lower.empty() && (lower[0] == '+' || lower[0] == '-')) lower.erase(0, 1);
  if (lower == "nan" || lower == "inf" || lower == "infinity") {
    *value = lower == "nan" ? std::numeric_limits<double>::quiet_NaN() : std::numeric_limits<double>::infinity();
    if (field[0] == '-') *value = -*value;
    return true;
  }
  try {
    *value = base::parse_decimal(field, "");
    return true;
  } catch (const ParseError&) {
    return false;
  }
}

std::string where(const std::string& source, std::size_t line_number) {
  return source + ":" + std::to_string(line_number);
}

struct Block {
  std::string image;
  std::size_t first_line = 0;
  std::vector<Eigen::Vector3d> points;
};

}  // namespace

void CornersVnlReadOptions::validate() const {
  if (points_per_view < 0)
    throw InvalidArgument("corners.vnl: points_per_view must be >= 0, got " +
                          std::to_string(points_per_view));
  if (imager_width_px < 0 || imager_height_px < 0)
    throw InvalidArgument("corners.vnl: imager size must be >= 0, got " +
                          std::to_string(imager_width_px) + " x " + std::to_string(imager_height_px));
  if (!std::isfinite(out_of_image_margin_px) || out_of_image_margin_px < 0)
    throw InvalidArgument("corners.vnl: out_of_image_margin_px must be finite and >= 0, got " +
                          format_value(out_of_image_margin_px));
}

namespace {
// A comment line. The legend '# filename x y level|weight' (possibly '#filename') sets what the
// 4th column means (`weights`) unless options.column is explicit; any other comment is skipped.
void read_comment(const std::vector<std::string_view>& fields, std::string_view line, const std::string& at,
                  const CornersVnlReadOptions& options, bool& legend_seen, bool& weights, CornersVnl& out) {
  std::vector<std::string_view> words;
  for (auto f : fields) {
    if (f == "#") continue;
    words.push_back(f[0] == '#' ? f.substr(1) : f);
  }
  // A comment that starts like a legend is one, and must be whole: a garbled legend read
  // as a comment would silently change what the 4th column means (issue 28).
  if (!words.empty() && words[0] == "filename") {
    const bool well_formed = (words.size() == 3 || words.size() == 4) && words[1] == "x" && words[2] == "y" &&
                             (words.size() == 3 || words[3] == "level" || words[3] == "weight");
    if (!well_formed)
      throw ParseError(at + ": malformed legend '" + std::string(line) +
                       "'; expected '# filename x y [level|weight]'");
    if (legend_seen) throw ParseError(at + ": a second legend");
    if (out.nrows > 0)
      throw ParseError(at + ": the legend comes after " + std::to_string(out.nrows) +
                       " rows; it must come first");
    legend_seen = true;
    if (words.size() == 4) {
      const bool legend_weights = words[3] == "weight";
      // An explicit column wins, as in mrcal-calibrate-cameras; a disagreement is said.
      if (options.column == VnlColumn::kAuto) weights = legend_weights;
      else if (legend_weights != weights)
        out.warnings.push_back(at + ": the legend says the 4th column is '" +
                               std::string(words[3]) + "'; read as " +
                               (weights ? "weights" : "decimation levels") + " as asked");
    }
  }
}

}  // namespace

CornersVnl parse_corners_vnl(std::string_view text, const CornersVnlReadOptions& options,
                             const std::string& source) {
  options.validate();
  CornersVnl out;
  bool legend_seen = false;
  bool weights = options.column == VnlColumn::kWeight;
  const bool check_imager = options.imager_width_px > 0 && options.imager_height_px > 0;
  const double xmin = -0.5 - options.out_of_image_margin_px;
  const double xmax = options.imager_width_px - 0.5 + options.out_of_image_margin_px;
  const double ymax = options.imager_height_px - 0.5 + options.out_of_image_margin_px;
  std::size_t nwarn_nonfinite = 0, nwarn_outside = 0;

  std::vector<Block> blocks;
  std::size_t line_number = 0;
  std::size_t pos = 0;
  while (pos <= text.size()) {
    std::size_t eol = text.find('\n', pos);
    if (eol == std::string_view::npos) eol = text.size();
    const std::string_view line = text.substr(pos, eol - pos);
    pos = eol + 1;
    ++line_number;
    if (line.find('\0') != std::string_view::npos)
      throw ParseError(where(source, line_number) + ": NUL byte in a corners.vnl line");
    const auto fields = split_ws(line);
    if (fields.empty()) continue;
    if (fields[0][0] == '#') {
      read_comment(fields, line, where(source, line_number), options, legend_seen, weights, out);
      continue;
    }
    if (fields.size() != 3 && fields.size() != 4)
      throw ParseError(where(source, line_number) + ": expected 'filename x y [level|weight]', got " +
                       std::to_string(fields.size()) + " fields in '" + std::string(line) + "'");
    ++out.nrows;
    const std::string image(fields[0]);
    if (blocks.empty() || blocks.back().image != image) {
      blocks.push_back(Block{image, line_number, {}});
    }
    Eigen::Vector3d p(-1.0, -1.0, -1.0);
    bool present = true;
    if (fields[1] == "-" || fields[2] == "-") {
      present = false;
    } else {
      double x = 0, y = 0;
      if (!parse_double(fields[1], &x) || !parse_double(fields[2], &y))
        throw ParseError(where(source, line_number) + ": x and y must be numbers or '-', got '" +
                         std::string(line) + "'");
      double w = 1.0;
      bool weight_ok = true;
      if (fields.size() == 4) {
        if (fields[3] == "-") {
          weight_ok = false;
        } else {
          double v = 0;
          if (!parse_double(fields[3], &v))
            throw ParseError(where(source, line_number) + ": the " +
                             std::string(weights ? "weight" : "level") +
                             " must be a number or '-', got '" + std::string(fields[3]) + "'");
          if (!std::isfinite(v)) {
            w = v;  // handled as non-finite below
          } else if (weights) {
            weight_ok = v > 0.0;
            w = v;
          } else {
            weight_ok = v >= 0.0;
            if (weight_ok && (v > 60 || v != std::floor(v)))
              throw ParseError(where(source, line_number) + ": decimation level " + format_value(v) +
                               " is not a whole number in [0, 60] (weight 2^-level)");
            // Only a level in range is converted (-1.7e33 cast to int was undefined: fuzz_corners_vnl).
            if (weight_ok) w = std::ldexp(1.0, -static_cast<int>(v));
          }
        }
      }
      if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(w)) {
        ++out.nnonfinite;
        if (nwarn_nonfinite++ < kMaxWarningsPerKind)
          out.warnings.push_back(where(source, line_number) + ": non-finite value in '" +
                                 std::string(line) + "': point ignored");
        present = false;
      } else if (!weight_ok || x < 0 || y < 0) {
        present = false;  // mrcal's skip markers
      } else if (check_imager && (x < xmin || x > xmax || y > ymax)) {
        ++out.nout_of_image;
        if (nwarn_outside++ < kMaxWarningsPerKind)
          out.warnings.push_back(where(source, line_number) + ": (" + format_value(x) + ", " +
                                 format_value(y) + ") is outside the " +
                                 std::to_string(options.imager_width_px) + "x" +
                                 std::to_string(options.imager_height_px) +
                                 " imager: point ignored");
        present = false;
      } else {
        p = Eigen::Vector3d(x, y, w);
      }
    }
    if (!present) p = Eigen::Vector3d(-1.0, -1.0, -1.0);
    blocks.back().points.push_back(p);
  }
  out.weights_column = weights;

  int expected = options.points_per_view;
  for (auto& b : blocks) {
    const bool undetected = b.points.size() == 1 && b.points[0].z() < 0;
    if (undetected) {
      out.views.push_back(ViewCorners{b.image, {}});
      ++out.nundetected_views;
      continue;
    }
    if (expected == 0) expected = static_cast<int>(b.points.size());
    if (static_cast<int>(b.points.size()) != expected)
      throw ParseError(where(source, b.first_line) + ": image '" + b.image + "' has " +
                       std::to_string(b.points.size()) + " rows; expected " +
                       std::to_string(expected) +
                       " (one per grid point; were its rows split, or is the grid size wrong?)");
    out.views.push_back(ViewCorners{b.image, std::move(b.points)});
  }
  std::size_t nbad = 0;
  for (const auto& v : out.views)
    for (const auto& p : v.points)
      if (p.z() < 0) ++nbad;
  const std::size_t nrefused = out.nnonfinite + out.nout_of_image;
  out.nmissing = nbad > nrefused ? nbad - nrefused : 0;
  out.points_per_view = expected;
  return out;
}

CornersVnl read_corners_vnl(const std::string& path, const CornersVnlReadOptions& options) {
  // mrcal's 186-view figueroa set is 0.8 MB; 1 GB is a thousand times that.
  return parse_corners_vnl(read_regular_file(path, 1ull << 30, "corners file"), options, path);
}

std::string format_corners_vnl(const std::vector<ViewCorners>& views, bool with_weights) {
  std::string out = with_weights ? "# filename x y weight\n" : "# filename x y level\n";
  char buf[128];
  for (const auto& v : views) {
    if (v.image.empty() || v.image.find_first_of(" \t\r\n#") != std::string::npos)
      throw InvalidArgument("corners.vnl: image name '" + v.image +
                            "' is empty or holds whitespace or '#'");
    if (v.points.empty()) {
      out += v.image + " - - -\n";
      continue;
    }
    for (const auto& p : v.points) {
      if (p.z() < 0) {
        out += v.image + " - - -\n";
        continue;
      }
      if (!std::isfinite(p.x()) || !std::isfinite(p.y()) || !std::isfinite(p.z()) || p.z() == 0)
        throw InvalidArgument("corners.vnl: point of '" + v.image + "' is not finite or has " +
                              "weight 0: (" + format_value(p.x()) + ", " + format_value(p.y()) +
                              ", " + format_value(p.z()) + ")");
      if (with_weights) {
        std::snprintf(buf, sizeof buf, " %.17g %.17g %.17g\n", p.x(), p.y(), p.z());
      } else {
        const long level = std::lround(-std::log2(p.z()));
        std::snprintf(buf, sizeof buf, " %.17g %.17g %ld\n", p.x(), p.y(), level < 0 ? 0L : level);
      }
      out += v.image;
      out += buf;
    }
  }
  return out;
}

void write_corners_vnl(const std::string& path, const std::vector<ViewCorners>& views,
                       bool with_weights) {
  const std::string text = format_corners_vnl(views, with_weights);
  write_file_replacing(path, text, "corners file");
}

}  // namespace skyshade::calib
