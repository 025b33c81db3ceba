// Radiance sky vectors: writer and strict reader (radiance_skyvec.hpp). Hand-written: the format
// is Radiance's header (lines up to a blank one) and whitespace-separated numbers; Debian ships
// Radiance's programs but no library to read or write it (docs/DEPENDENCIES.md).
#include "skyshade/base/write_file.hpp"
#include "skyshade/luminance/radiance_skyvec.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <numbers>
#include <sstream>
#include <string_view>
#include <vector>

#include "skyshade/error.hpp"

namespace skyshade::luminance {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kRadianceEfficacy_lm_W = 179;  // Radiance's WHTEFFICACY
constexpr double kSunNeighbourCos = 0.866;      // genskyvec: patches within 30 deg of the sun
constexpr int kSunPatches = 3;                  // genskyvec: the sun shared among 3 patches
constexpr std::size_t kMaxFileBytes = 64u << 20;

// RGB -> XYZ of an RGB space given by its primaries' and white's chromaticities (x, y).
Eigen::Matrix3d rgb_to_xyz(const double (&xy)[4][2]) {
  auto column = [](double x, double y) { return Eigen::Vector3d(x / y, 1, (1 - x - y) / y); };
  Eigen::Matrix3d P;
  for (int i = 0; i < 3; ++i) P.col(i) = column(xy[i][0], xy[i][1]);
  const Eigen::Vector3d S = P.partialPivLu().solve(column(xy[3][0], xy[3][1]));
  return P * S.asDiagonal();
}

// Rec. 709 / sRGB (D65) and Radiance's color.h (its "nominal CRT primaries", white 0.3333).
constexpr double kRec709[4][2] = {{0.640, 0.330}, {0.300, 0.600}, {0.150, 0.060}, {0.3127, 0.3290}};
constexpr double kRadiance[4][2] = {{0.640, 0.330}, {0.290, 0.600}, {0.150, 0.060}, {0.3333, 0.3333}};

const Eigen::Matrix3d& rec709_to_radiance() {
  static const Eigen::Matrix3d m = rgb_to_xyz(kRadiance).inverse() * rgb_to_xyz(kRec709) / kRadianceEfficacy_lm_W;
  return m;
}
const Eigen::Matrix3d& radiance_to_rec709() {
  static const Eigen::Matrix3d m = rec709_to_radiance().inverse();
  return m;
}

const Eigen::Vector3d kRec709Y(0.2126, 0.7152, 0.0722);  // as measure_sky computes S

std::string g17(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}
std::string g9(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}
std::string triple(const Eigen::Vector3d& v, std::string (*f)(double)) { return f(v.x()) + " " + f(v.y()) + " " + f(v.z()); }

void radiance_dome_of(const Sky& sky) {
  const Dome dome = Dome::from_spec(sky.dome_spec);
  if (dome.kind() != DomeKind::kRadiance)
    throw InvalidArgument("a Radiance sky vector needs a Radiance dome (tregenza or reinhart:MF), not " + sky.dome_spec);
  if (dome.size() != sky.cells())
    throw InvalidArgument("the sky has " + std::to_string(sky.cells()) + " cells but " + sky.dome_spec + " has " +
                          std::to_string(dome.size()));
}

double horizontal_illuminance_lux(const Sky& sky) {
  if (sky.horizontal_illuminance_lux) return *sky.horizontal_illuminance_lux;
  double e = 0;
  for (std::size_t i = 0; i < sky.cells(); ++i) e += sky.S[i] * std::max(0.0, sky.cell_dir_enu[i].z());
  if (sky.sun.visible) e += sky.sun.illuminance_lux * std::max(0.0, sky.sun.dir_enu.z());
  return e;
}

double sun_solid_angle_sr(const RadianceSkyvecOptions& o) {
  const double r = 0.5 * o.sun_diameter_deg * kPi / 180;
  return 2 * kPi * (1 - std::cos(r));
}

// genskyvec's share of the sun: the 3 patch centres nearest the sun within 30 deg, weights
// 1 / (angle + 0.02) normalised; each patch's radiance grows by share * E / its solid angle.
void add_sun_to_patches(const Sky& sky, std::vector<Eigen::Vector3d>& mean_rec709) {
  std::vector<std::pair<double, std::size_t>> near;
  for (std::size_t i = 0; i < sky.cells(); ++i) {
    const double dot = sky.cell_dir_enu[i].dot(sky.sun.dir_enu);
    if (dot > kSunNeighbourCos) near.emplace_back(std::acos(std::min(1.0, dot)), i);
  }
  if (near.empty()) throw InvalidArgument("the sun has no patch centre within 30 deg (below the horizon?)");
  std::sort(near.begin(), near.end());
  near.resize(std::min<std::size_t>(near.size(), kSunPatches));
  double total = 0;
  for (const auto& [angle, i] : near) total += 1 / (angle + 0.02);
  for (const auto& [angle, i] : near) {
    const double share = (1 / (angle + 0.02)) / total;
    mean_rec709[i] += Eigen::Vector3d::Constant(share * sky.sun.illuminance_lux / sky.cell_solid_angle_sr[i]);
  }
}

}  // namespace

void RadianceSkyvecOptions::validate() const {
  if (!(std::isfinite(ground_reflectance) && ground_reflectance >= 0 && ground_reflectance <= 1))
    throw InvalidArgument("ground reflectance " + format_value(ground_reflectance) + " is not in [0, 1]");
  if (ground_radiance_rgb && !(ground_radiance_rgb->allFinite() && ground_radiance_rgb->minCoeff() >= 0))
    throw InvalidArgument("ground radiance (" + triple(*ground_radiance_rgb, g9) + ") must be finite and >= 0");
  if (!(std::isfinite(sun_diameter_deg) && sun_diameter_deg > 0 && sun_diameter_deg <= 10))
    throw InvalidArgument("sun diameter " + format_value(sun_diameter_deg) + " deg is not in (0, 10]");
  if (provenance.find_first_of("\r\n") != std::string::npos)
    throw InvalidArgument("the provenance line of a sky vector may not hold a line break");
}

Eigen::Vector3d radiance_rgb_from_rec709(const Eigen::Vector3d& c) { return rec709_to_radiance() * c; }
Eigen::Vector3d rec709_from_radiance_rgb(const Eigen::Vector3d& c) { return radiance_to_rec709() * c; }

std::string format_radiance_skyvec(const Sky& sky, const RadianceSkyvecOptions& o) {
  sky.validate();
  o.validate();
  radiance_dome_of(sky);  // refuses a dome that is not Radiance's
  const std::size_t n = sky.cells();
  std::vector<Eigen::Vector3d> mean(n);  // Rec. 709 cd/m^2
  std::size_t unseen = 0;
  for (std::size_t i = 0; i < n; ++i) {
    mean[i] = sky.S_rgb[i] / sky.cell_solid_angle_sr[i];
    unseen += !sky.coverage.empty() && !(sky.coverage[i] > 0);
  }
  const bool sun_in_patches = o.sun == RadianceSunMode::kInPatches && sky.sun.visible && sky.sun.illuminance_lux > 0;
  if (sun_in_patches) add_sun_to_patches(sky, mean);
  const Eigen::Vector3d ground = o.ground_radiance_rgb.value_or(
      Eigen::Vector3d::Constant(o.ground_reflectance * horizontal_illuminance_lux(sky) / kPi));

  std::ostringstream h;
  h << "#?RADIANCE\n";
  if (!o.provenance.empty()) h << o.provenance << "\n";
  h << "skyshade sky vector: mean radiance per patch, W/sr/m^2 Radiance RGB; row 0 the ground, rows 1.. "
    << sky.dome_spec << "'s patches in Radiance's order\n";
  h << "SKYSHADE_DOME=" << sky.dome_spec << "\n";
  if (!sky.sun.visible || !(sky.sun.illuminance_lux > 0)) {
    h << "SKYSHADE_SUN=none\n";
  } else if (sun_in_patches) {
    h << "SKYSHADE_SUN=in-patches\n";  // as genskyvec: nothing to add
  } else {
    const double omega = sun_solid_angle_sr(o);
    h << "SKYSHADE_SUN=separate\n";
    h << "SKYSHADE_SUN_DIRECTION=" << triple(sky.sun.dir_enu, g17) << "\n";
    h << "SKYSHADE_SUN_SOLID_ANGLE_SR=" << g17(omega) << "\n";
    h << "SKYSHADE_SUN_RADIANCE=" << triple(radiance_rgb_from_rec709(Eigen::Vector3d::Constant(sky.sun.illuminance_lux / omega)), g17)
      << "\n";
  }
  if (o.ground_radiance_rgb) {
    h << "SKYSHADE_GROUND=given\n";
  } else {
    h << "SKYSHADE_GROUND=reflectance " << g9(o.ground_reflectance) << " x horizontal illuminance / pi\n";
  }
  h << "SKYSHADE_UNSEEN_PATCHES=" << unseen << "\n";
  h << "NROWS=" << n + 1 << "\nNCOLS=1\nNCOMP=3\nFORMAT=ascii\n\n";
  h << triple(radiance_rgb_from_rec709(ground), g9) << "\n";
  for (std::size_t i = 0; i < n; ++i) h << triple(radiance_rgb_from_rec709(mean[i]), g9) << "\n";
  return h.str();
}

void write_radiance_skyvec(const std::string& path, const Sky& sky, const RadianceSkyvecOptions& options) {
  write_file_replacing(path, format_radiance_skyvec(sky, options), "Radiance sky vector");
}

std::string format_radiance_sun(const Sky& sky, const RadianceSkyvecOptions& o) {
  o.validate();
  if (!sky.sun.visible || !(sky.sun.illuminance_lux > 0)) throw InvalidArgument("the sky has no visible sun to write");
  const Eigen::Vector3d L = radiance_rgb_from_rec709(Eigen::Vector3d::Constant(sky.sun.illuminance_lux / sun_solid_angle_sr(o)));
  std::ostringstream s;
  s << "# the measured sun (skyshade): direct normal illuminance " << g9(sky.sun.illuminance_lux) << " lux\n";
  s << "void light solar\n0\n0\n3 " << triple(L, g9) << "\n\n";
  s << "solar source sun\n0\n0\n4 " << triple(sky.sun.dir_enu, g17) << " " << g9(o.sun_diameter_deg) << "\n";
  return s.str();
}

// ---- Reader ---------------------------------------------------------------------------------

namespace {

struct Header {
  std::map<std::string, std::string> keys;  // KEY=value lines
};

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

// Header lines up to the first empty one; `pos` is left at the data.
Header read_header(const std::string& text, std::size_t& pos, const std::string& name) {
  Header h;
  bool first = true;
  for (;;) {
    const std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) throw ParseError(name + ": the header does not end (no blank line before the data)");
    const std::string_view line = trim(std::string_view(text).substr(pos, end - pos));
    pos = end + 1;
    if (first) {
      if (line != "#?RADIANCE") throw ParseError(name + ": not a Radiance file (the first line must be #?RADIANCE)");
      first = false;
      continue;
    }
    if (line.empty()) return h;
    const std::size_t eq = line.find('=');
    if (eq == std::string_view::npos || eq == 0) continue;  // an informational line
    const std::string key(trim(line.substr(0, eq)));
    if (key.find(' ') != std::string::npos) continue;  // text with an '=' in it, not a variable
    // A key this reader interprets may not be given twice (which one would be meant?); other
    // tools' keys may repeat (headers accumulate along a pipeline): the first is kept.
    const bool read_here = key == "NROWS" || key == "NCOLS" || key == "NCOMP" || key == "FORMAT" || key.rfind("SKYSHADE_", 0) == 0;
    if (!h.keys.emplace(key, std::string(trim(line.substr(eq + 1)))).second && read_here)
      throw ParseError(name + ": header key " + key + " is given twice");
  }
}

double parse_double(std::string_view token, const std::string& what) {
  double v = 0;
  const auto [end, error] = std::from_chars(token.data(), token.data() + token.size(), v);
  if (error == std::errc::result_out_of_range) throw InvalidArgument(what + " = " + std::string(token) + " is out of range");
  if (error != std::errc() || end != token.data() + token.size()) throw ParseError(what + ": '" + std::string(token) + "' is not a number");
  if (!std::isfinite(v)) throw InvalidArgument(what + " = " + std::string(token) + " is not finite");
  return v;
}

long long parse_count(const Header& h, const std::string& key, const std::string& name) {
  const auto it = h.keys.find(key);
  if (it == h.keys.end()) throw ParseError(name + ": the header has no " + key);
  long long v = 0;
  const std::string& s = it->second;
  const auto [end, error] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (error != std::errc() || end != s.data() + s.size() || v < 1)
    throw ParseError(name + ": " + key + "=" + s + " is not a positive integer");
  return v;
}

std::vector<std::string_view> split(std::string_view s) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && std::isspace(static_cast<unsigned char>(s[i]))) ++i;
    const std::size_t start = i;
    while (i < s.size() && !std::isspace(static_cast<unsigned char>(s[i]))) ++i;
    if (i > start) out.push_back(s.substr(start, i - start));
  }
  return out;
}

Eigen::Vector3d header_vector(const Header& h, const std::string& key, const std::string& name) {
  const auto it = h.keys.find(key);
  if (it == h.keys.end()) throw ParseError(name + ": SKYSHADE_SUN=separate but the header has no " + key);
  const auto tokens = split(it->second);
  if (tokens.size() != 3) throw ParseError(name + ": " + key + " must hold 3 numbers, got '" + it->second + "'");
  Eigen::Vector3d v;
  for (int k = 0; k < 3; ++k) v[k] = parse_double(tokens[static_cast<std::size_t>(k)], name + ": " + key);
  return v;
}

// The dome: SKYSHADE_DOME, else the Reinhart MF whose 144 MF^2 + 2 rows NROWS is.
Dome dome_of_header(const Header& h, long long rows, const std::string& name) {
  if (const auto it = h.keys.find("SKYSHADE_DOME"); it != h.keys.end()) {
    Dome dome = [&] {
      try {
        return Dome::from_spec(it->second);
      } catch (const InvalidArgument& e) {
        throw InvalidArgument(name + ": SKYSHADE_DOME: " + e.what());
      }
    }();
    if (dome.kind() != DomeKind::kRadiance) throw InvalidArgument(name + ": SKYSHADE_DOME=" + it->second + " is not a Radiance dome");
    if (static_cast<long long>(dome.size()) + 1 != rows)
      throw InvalidArgument(name + ": NROWS=" + std::to_string(rows) + " but " + dome.spec() + " has " +
                            std::to_string(dome.size() + 1) + " rows (its patches and the ground)");
    return dome;
  }
  for (int mf = 1; mf <= Dome::kMaxReinhart; ++mf)
    if (144LL * mf * mf + 2 == rows) return Dome::reinhart(mf);
  throw InvalidArgument(name + ": NROWS=" + std::to_string(rows) + " is no Reinhart sky (144 MF^2 + 2 rows: 146 for tregenza, " +
                        "578 for reinhart:2, 2306 for reinhart:4)");
}

void read_sun(const Header& h, Sky& s, const std::string& name) {
  const auto it = h.keys.find("SKYSHADE_SUN");
  if (it == h.keys.end() || it->second == "none" || it->second == "in-patches") return;
  if (it->second != "separate")
    throw ParseError(name + ": SKYSHADE_SUN=" + it->second + " (expected separate, in-patches or none)");
  const Eigen::Vector3d dir = header_vector(h, "SKYSHADE_SUN_DIRECTION", name);
  const Eigen::Vector3d L = header_vector(h, "SKYSHADE_SUN_RADIANCE", name);
  const auto omega_it = h.keys.find("SKYSHADE_SUN_SOLID_ANGLE_SR");
  if (omega_it == h.keys.end()) throw ParseError(name + ": SKYSHADE_SUN=separate but the header has no SKYSHADE_SUN_SOLID_ANGLE_SR");
  const double omega = parse_double(omega_it->second, name + ": SKYSHADE_SUN_SOLID_ANGLE_SR");
  if (!(omega > 0 && omega < 0.1)) throw InvalidArgument(name + ": SKYSHADE_SUN_SOLID_ANGLE_SR=" + omega_it->second + " is not in (0, 0.1)");
  if (!(std::abs(dir.norm() - 1) < 1e-6)) throw InvalidArgument(name + ": SKYSHADE_SUN_DIRECTION is not a unit vector");
  if (L.minCoeff() < 0) throw InvalidArgument(name + ": SKYSHADE_SUN_RADIANCE is negative");
  s.sun.visible = true;
  s.sun.dir_enu = dir.normalized();
  s.sun.illuminance_lux = std::max(0.0, rec709_from_radiance_rgb(L).dot(kRec709Y)) * omega;
}

}  // namespace

Sky parse_radiance_skyvec(const std::string& text, const std::string& name) {
  std::size_t pos = 0;
  const Header h = read_header(text, pos, name);
  const long long rows = parse_count(h, "NROWS", name), cols = parse_count(h, "NCOLS", name);
  const long long comps = parse_count(h, "NCOMP", name);
  if (cols != 1)
    throw InvalidArgument(name + ": NCOLS=" + std::to_string(cols) + ": a matrix of " + std::to_string(cols) +
                          " skies (time steps); one sky vector (NCOLS=1) is read");
  if (comps != 3) throw InvalidArgument(name + ": NCOMP=" + std::to_string(comps) + " (RGB sky vectors have NCOMP=3)");
  const auto format = h.keys.find("FORMAT");
  if (format == h.keys.end()) throw ParseError(name + ": the header has no FORMAT (ascii is read)");
  if (format->second != "ascii")
    throw InvalidArgument(name + ": FORMAT=" + format->second + " is not read; convert it to text (rmtxop -fa)");
  // The rows are checked before the dome is built (its lookup tables cost far more than a
  // truncated file's refusal should).
  const std::vector<std::string_view> tokens = split(std::string_view(text).substr(pos));
  const std::size_t expected = static_cast<std::size_t>(rows) * 3;
  if (tokens.size() < expected)
    throw ParseError(name + ": truncated: " + std::to_string(tokens.size() / 3) + " complete rows of NROWS=" + std::to_string(rows));
  if (tokens.size() > expected)
    throw ParseError(name + ": " + std::to_string(tokens.size() - expected) + " numbers after the last of NROWS=" + std::to_string(rows) + " rows");
  // Radiance ends every row with a newline: without one the last number may have been cut.
  if (text.back() != '\n') throw ParseError(name + ": truncated: the last row does not end with a newline");
  std::vector<Eigen::Vector3d> values(static_cast<std::size_t>(rows));
  for (std::size_t r = 0; r < values.size(); ++r) {
    for (int k = 0; k < 3; ++k) {
      const std::string what = name + ": row " + std::to_string(r) + (r == 0 ? " (ground)" : "") + " component " + std::to_string(k);
      const double v = parse_double(tokens[3 * r + static_cast<std::size_t>(k)], what);
      if (v < 0) throw InvalidArgument(what + " = " + std::string(tokens[3 * r + static_cast<std::size_t>(k)]) + " is negative");
      values[r][k] = v;
    }
  }
  const Dome dome = dome_of_header(h, rows, name);
  Sky s;
  s.dome_spec = dome.spec();
  for (std::size_t i = 0; i < dome.size(); ++i) {
    s.cell_dir_enu.push_back(dome.cell(i).dir_enu);
    s.cell_solid_angle_sr.push_back(dome.cell(i).solid_angle_sr);
    // Radiance's RGB may map to a hair below 0 in Rec. 709 for saturated colours: clamp.
    s.S_rgb.push_back((rec709_from_radiance_rgb(values[i + 1]) * dome.cell(i).solid_angle_sr).cwiseMax(0.0));
    s.S.push_back(s.S_rgb.back().dot(kRec709Y));
  }
  read_sun(h, s, name);
  s.sh9_projected = true;
  s.sh9 = sh9_project_points(s.cell_dir_enu, s.S_rgb);
  s.validate();
  return s;
}

Sky read_radiance_skyvec(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw IoError("cannot open sky vector '" + path + "'");
  std::string text;
  char buf[1 << 16];
  while (f.read(buf, sizeof buf) || f.gcount() > 0) {
    text.append(buf, static_cast<std::size_t>(f.gcount()));
    if (text.size() > kMaxFileBytes) throw InvalidArgument(path + ": over 64 MiB: no sky vector is that long");
  }
  if (f.bad()) throw IoError("error reading sky vector '" + path + "'");
  return parse_radiance_skyvec(text, path);
}

}  // namespace skyshade::luminance
