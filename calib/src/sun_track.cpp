#include "skyshade/calib/sun_track.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <sstream>

#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr double kDeg = std::numbers::pi / 180;

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r") - a + 1);
}

std::vector<std::string> split_csv(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream ss(line);
  std::string cell;
  while (std::getline(ss, cell, ',')) out.push_back(trim(cell));
  return out;
}

std::int64_t unix_ns_from_iso(const std::string& text) {
  const CivilTime t = parse_iso8601(text);
  const double whole = std::floor(t.second);
  const std::int64_t s = days_from_civil(t.year, t.month, t.day) * 86400 + t.hour * 3600 + t.minute * 60 +
                         static_cast<std::int64_t>(whole) - static_cast<std::int64_t>(t.utc_offset_min) * 60;
  // Nanoseconds since 1970 in 64 bits span 1677-09-21 .. 2262-04-11 (a year 2826 overflowed:
  // found by fuzz_sun_track).
  constexpr std::int64_t kMaxSeconds = std::numeric_limits<std::int64_t>::max() / 1000000000LL - 1;
  if (s > kMaxSeconds || s < -kMaxSeconds)
    throw InvalidArgument("'" + text + "' is outside the years a nanosecond clock holds (1678 to 2261)");
  return s * 1000000000LL + static_cast<std::int64_t>(std::llround((t.second - whole) * 1e9));
}

// Returns whether the header is the pixel form; throws on any other header.
bool read_header(const std::vector<std::string>& header, const std::string& line, const std::string& where,
                 const CameraModel* sky_model) {
  const std::vector<std::string> vec = {"wall_time_iso8601", "x_cam", "y_cam", "z_cam", "sigma_deg"};
  const std::vector<std::string> pix = {"wall_time_iso8601", "u_px", "v_px", "sigma_px"};
  const bool pixels = header == pix;
  if (!pixels && header != vec)
    throw ParseError(where + "expected the header 'wall_time_iso8601,x_cam,y_cam,z_cam,sigma_deg' or "
                             "'wall_time_iso8601,u_px,v_px,sigma_px', got '" + line + "'");
  if (pixels && !sky_model)
    throw InvalidArgument(where + "pixel sun centroids need the sky camera model (site file cameras.sky)");
  return pixels;
}

SunSighting read_row(const std::vector<std::string>& cells, const std::vector<std::string>& header, bool pixels,
                     const std::string& where, const CameraModel* sky_model) {
  SunSighting s;
  try {
    s.wall_ns = unix_ns_from_iso(cells[0]);
  } catch (const Error& e) {
    throw ParseError(where + "wall_time_iso8601: " + e.what());
  }
  std::vector<double> v;
  for (std::size_t k = 1; k < cells.size(); ++k) {
    if (cells[k] == "nan" || cells[k] == "NaN") {
      v.push_back(std::nan(""));
      continue;
    }
    v.push_back(base::parse_decimal(cells[k], where + header[k]));
  }
  // NaN marks a frame without a sun (flagged per sighting); a zero direction or a sigma <= 0
  // is a broken file, refused with its line (issue 28: such rows were dropped without a word).
  if (v.size() < 3) throw ParseError(where + "too few columns");  // the header has 4 or 5
  const double sigma = v[v.size() - 1];
  if (std::isfinite(sigma) && !(sigma > 0))
    throw ParseError(where + header.back() + " must be > 0, got " + format_value(sigma));
  if (!pixels) {
    s.dir_cam = {v[0], v[1], v[2]};
    if (s.dir_cam.allFinite() && !(s.dir_cam.norm() > 0))
      throw ParseError(where + "the direction (x_cam, y_cam, z_cam) is zero");
    s.sigma_deg = v[3];
    return s;
  }
  // The angle one pixel spans there, from two unprojections.
  const std::vector<Eigen::Vector2d> q = {{v[0], v[1]}, {v[0] + 1, v[1]}};
  std::vector<PointStatus> st;
  const auto d = sky_model->unproject(q, &st);
  if (has_value(st[0]) && has_value(st[1])) {
    s.dir_cam = d[0];
    s.sigma_deg = v[2] * std::acos(std::min(1.0, d[0].dot(d[1]))) / kDeg;
  } else {
    s.dir_cam = Eigen::Vector3d::Constant(std::nan(""));  // flagged not_finite
  }
  return s;
}

}  // namespace

std::vector<SunSighting> parse_sun_track(std::string_view text, const std::string& source,
                                         const CameraModel* sky_model) {
  std::istringstream in{std::string(text)};
  std::string line;
  std::vector<std::string> header;
  std::vector<SunSighting> out;
  long line_number = 0;
  bool pixels = false;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string t = trim(line);
    if (t.empty() || t[0] == '#') continue;
    const auto cells = split_csv(t);
    const std::string where = source + ":" + std::to_string(line_number) + ": ";
    if (header.empty()) {
      header = cells;
      pixels = read_header(header, t, where, sky_model);
      continue;
    }
    if (cells.size() != header.size())
      throw ParseError(where + "expected " + std::to_string(header.size()) + " columns, got " + std::to_string(cells.size()));
    out.push_back(read_row(cells, header, pixels, where, sky_model));
  }
  return out;
}

std::vector<SunSighting> read_sun_track(const std::string& path, const CameraModel* sky_model) {
  return parse_sun_track(read_regular_file(path, 256u << 20, "sun track"), path, sky_model);
}

}  // namespace skyshade::calib
