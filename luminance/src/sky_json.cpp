// The sky value (sky.hpp): from a measurement, validated, and as skyshade-sky JSON.
#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>
#include <utility>

#include <nlohmann/json.hpp>

#include "skyshade/base/write_file.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/sky.hpp"

namespace skyshade::luminance {
namespace {

using nlohmann::json;
using nlohmann::ordered_json;

const Eigen::Vector3d kRec709Y(0.2126, 0.7152, 0.0722);  // as measure_sky computes S

bool unit(const Eigen::Vector3d& v) { return v.allFinite() && std::abs(v.norm() - 1) <= 1e-6; }
bool lux(double v) { return std::isfinite(v) && v >= 0 && v <= 1e30; }
std::string at(const std::string& field, std::size_t i) { return field + "[" + std::to_string(i) + "]"; }

std::string readable_versions() {
  return kSkyFormatVersion == 1 ? "format_version 1"
                                : "format_version 1 to " + std::to_string(kSkyFormatVersion);
}

ordered_json vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// Adds extra's members to into; objects merge member by member; a member of into is never replaced.
void merge_extra(ordered_json& into, const ordered_json& extra, const std::string& path) {
  for (auto it = extra.begin(); it != extra.end(); ++it) {
    const std::string field = path.empty() ? it.key() : path + "." + it.key();
    const auto found = into.find(it.key());
    if (found == into.end())
      into[it.key()] = it.value();
    else if (found->is_object() && it->is_object())
      merge_extra(*found, *it, field);
    else
      throw InvalidArgument("sky JSON: the extra member \"" + field + "\" would replace the format's own");
  }
}

// The reader's checks; every message starts with the file's name and names the field.
struct Reader {
  std::string name;

  [[noreturn]] void malformed(const std::string& field, const std::string& what) const {
    throw ParseError(name + ": " + field + " " + what);
  }
  const json& member(const json& object, const char* key, const std::string& field) const {
    const auto it = object.find(key);
    if (it == object.end()) malformed(field, "is missing");
    return *it;
  }
  const json* optional(const json& object, const char* key) const {
    const auto it = object.find(key);
    return it == object.end() ? nullptr : &*it;
  }
  double number(const json& v, const std::string& field) const {
    if (!v.is_number()) malformed(field, std::string("must be a number, got ") + v.type_name());
    const double d = v.get<double>();
    if (!std::isfinite(d)) throw InvalidArgument(name + ": " + field + " = " + format_value(d) + " is not finite");
    return d;
  }
  bool boolean(const json& v, const std::string& field) const {
    if (!v.is_boolean()) malformed(field, std::string("must be true or false, got ") + v.type_name());
    return v.get<bool>();
  }
  const json& array(const json& v, const std::string& field) const {
    if (!v.is_array()) malformed(field, std::string("must be an array, got ") + v.type_name());
    return v;
  }
  const json& array(const json& v, std::size_t n, const std::string& field, const char* entries = "numbers") const {
    if (!v.is_array() || v.size() != n)
      malformed(field, "must be an array of " + std::to_string(n) + " " + entries + ", got " +
                           (v.is_array() ? std::to_string(v.size()) + " entries" : std::string(v.type_name())));
    return v;
  }
  Eigen::Vector3d vec3(const json& v, const std::string& field) const {
    array(v, 3, field);
    return {number(v[0], at(field, 0)), number(v[1], at(field, 1)), number(v[2], at(field, 2))};
  }
  // One entry per cell (n), or, with n = 0, any length.
  void same_length(const json& v, std::size_t n, const std::string& field) const {
    if (v.size() != n)
      malformed(field, "has " + std::to_string(v.size()) + " entries but S_rgb has " + std::to_string(n));
  }
};

Sky parse(const json& j, const Reader& r) {
  if (!j.is_object()) r.malformed("the file", std::string("must be a JSON object, got ") + j.type_name());
  const json& format = r.member(j, "format", "format");
  if (!format.is_string() || format.get<std::string>() != kSkyFormat)
    r.malformed("format", std::string("must be \"") + kSkyFormat + "\", got " + format.dump().substr(0, 60));
  const json& version = r.member(j, "format_version", "format_version");
  if (!version.is_number_integer()) r.malformed("format_version", std::string("must be an integer, got ") + version.dump().substr(0, 60));
  const long long v = version.get<long long>();
  if (v > kSkyFormatVersion)
    r.malformed("format_version", std::to_string(v) + " is newer than this skyshade reads (it reads " +
                                      readable_versions() + ")");
  if (v < 1) r.malformed("format_version", std::to_string(v) + " is not a version (this skyshade reads " + readable_versions() + ")");

  Sky s;
  const json& dome = r.member(j, "dome", "dome");
  if (!dome.is_string()) r.malformed("dome", std::string("must be a dome spec string, got ") + dome.type_name());
  s.dome_spec = dome.get<std::string>();

  const json& S_rgb = r.array(r.member(j, "S_rgb", "S_rgb"), "S_rgb");
  const std::size_t n = S_rgb.size();
  for (std::size_t i = 0; i < n; ++i) s.S_rgb.push_back(r.vec3(S_rgb[i], at("S_rgb", i)));

  if (const json* cells = r.optional(j, "cells")) {
    r.array(*cells, "cells");
    r.same_length(*cells, n, "cells");
    for (std::size_t i = 0; i < n; ++i) {
      const json& c = (*cells)[i];
      const std::string field = at("cells", i);
      if (!c.is_object()) r.malformed(field, std::string("must be an object {\"dir_enu\", \"solid_angle_sr\"}, got ") + c.type_name());
      s.cell_dir_enu.push_back(r.vec3(r.member(c, "dir_enu", field + ".dir_enu"), field + ".dir_enu"));
      s.cell_solid_angle_sr.push_back(r.number(r.member(c, "solid_angle_sr", field + ".solid_angle_sr"), field + ".solid_angle_sr"));
    }
  } else {
    const Dome d = [&] {
      try {
        return Dome::from_spec(s.dome_spec);
      } catch (const Error& e) {
        throw InvalidArgument(r.name + ": dome: " + e.what());
      }
    }();
    if (d.size() != n)
      r.malformed("S_rgb", "has " + std::to_string(n) + " entries but dome " + s.dome_spec + " has " +
                               std::to_string(d.size()) + " cells (and there is no \"cells\")");
    for (const DomeCell& c : d.cells()) s.cell_dir_enu.push_back(c.dir_enu), s.cell_solid_angle_sr.push_back(c.solid_angle_sr);
  }

  if (const json* S = r.optional(j, "S")) {
    r.array(*S, "S");
    r.same_length(*S, n, "S");
    for (std::size_t i = 0; i < n; ++i) s.S.push_back(r.number((*S)[i], at("S", i)));
  } else {
    for (const auto& c : s.S_rgb) s.S.push_back(c.dot(kRec709Y));
  }
  if (const json* coverage = r.optional(j, "coverage")) {
    r.array(*coverage, "coverage");
    r.same_length(*coverage, n, "coverage");
    for (std::size_t i = 0; i < n; ++i) s.coverage.push_back(r.number((*coverage)[i], at("coverage", i)));
  }

  const json& sun = r.member(j, "sun", "sun");
  if (!sun.is_object()) r.malformed("sun", std::string("must be an object, got ") + sun.type_name());
  s.sun.visible = r.boolean(r.member(sun, "visible", "sun.visible"), "sun.visible");
  if (s.sun.visible) {
    s.sun.dir_enu = r.vec3(r.member(sun, "dir_enu", "sun.dir_enu"), "sun.dir_enu");
    s.sun.illuminance_lux = r.number(r.member(sun, "illuminance", "sun.illuminance"), "sun.illuminance");
  } else {
    // Not used; type-checked when given (the luminance output writes null).
    if (const json* d = r.optional(sun, "dir_enu"); d && !d->is_null()) r.vec3(*d, "sun.dir_enu");
    if (const json* e = r.optional(sun, "illuminance")) s.sun.illuminance_lux = r.number(*e, "sun.illuminance");
  }
  if (const json* b = r.optional(sun, "clipped")) s.sun.clipped = r.boolean(*b, "sun.clipped");
  if (const json* b = r.optional(sun, "estimated")) s.sun.estimated = r.boolean(*b, "sun.estimated");
  if (const json* c = r.optional(sun, "centroid_px"); c && !c->is_null()) {
    r.array(*c, 2, "sun.centroid_px");
    s.sun.centroid_px = Eigen::Vector2d(r.number((*c)[0], "sun.centroid_px[0]"), r.number((*c)[1], "sun.centroid_px[1]"));
  }
  if (const json* e = r.optional(sun, "exclusion_radius_deg"))
    s.sun.exclusion_radius_deg = r.number(*e, "sun.exclusion_radius_deg");
  if (const json* p = r.optional(sun, "pixels")) {
    if (!p->is_number_unsigned()) r.malformed("sun.pixels", "must be a count (an integer >= 0), got " + p->dump().substr(0, 60));
    s.sun.pixels = p->get<std::size_t>();
  }

  if (const json* sh = r.optional(j, "sh9")) {
    r.array(*sh, 9, "sh9", "[r, g, b]");
    for (std::size_t k = 0; k < 9; ++k) s.sh9[k] = r.vec3((*sh)[k], at("sh9", k));
  } else {
    s.sh9_projected = true;
  }
  if (const json* e = r.optional(j, "horizontal_illuminance_lux"))
    s.horizontal_illuminance_lux = r.number(*e, "horizontal_illuminance_lux");
  if (const json* e = r.optional(j, "horizontal_illuminance_sky_lux"))
    s.horizontal_illuminance_sky_lux = r.number(*e, "horizontal_illuminance_sky_lux");

  try {
    s.validate();
  } catch (const InvalidArgument& e) {
    throw InvalidArgument(r.name + ": " + e.what());
  }
  // Without "sh9": the cells as point lights (after validate: the directions are unit).
  if (s.sh9_projected) s.sh9 = sh9_project_points(s.cell_dir_enu, s.S_rgb);
  return s;
}

}  // namespace

void Sky::validate() const {
  if (dome_spec.empty()) throw InvalidArgument("dome: the dome spec is empty");
  const std::size_t n = S_rgb.size();
  auto length = [n](std::size_t size, const char* field) {
    if (size != n)
      throw InvalidArgument(std::string(field) + " has " + std::to_string(size) + " entries but S_rgb has " + std::to_string(n));
  };
  length(cell_dir_enu.size(), "cells (dir_enu)");
  length(cell_solid_angle_sr.size(), "cells (solid_angle_sr)");
  length(S.size(), "S");
  if (!coverage.empty()) length(coverage.size(), "coverage");
  for (std::size_t i = 0; i < n; ++i) {
    for (int c = 0; c < 3; ++c)
      if (!lux(S_rgb[i][c]))
        throw InvalidArgument(at(at("S_rgb", i), static_cast<std::size_t>(c)) + " = " + format_value(S_rgb[i][c]) +
                              " (must be finite, >= 0 and <= 1e30)");
    if (!lux(S[i])) throw InvalidArgument(at("S", i) + " = " + format_value(S[i]) + " (must be finite, >= 0 and <= 1e30)");
    if (!unit(cell_dir_enu[i]))
      throw InvalidArgument(at("cells", i) + ".dir_enu is not a unit vector (|d| = " + format_value(cell_dir_enu[i].norm()) + ")");
    if (!(std::isfinite(cell_solid_angle_sr[i]) && cell_solid_angle_sr[i] >= 0))
      throw InvalidArgument(at("cells", i) + ".solid_angle_sr = " + format_value(cell_solid_angle_sr[i]) + " (must be finite and >= 0)");
    // The seen solid angle over the cell's: pixel footprints can overshoot a cell by a hair (1.001).
    if (!coverage.empty() && !(std::isfinite(coverage[i]) && coverage[i] >= 0))
      throw InvalidArgument(at("coverage", i) + " = " + format_value(coverage[i]) + " (must be finite and >= 0)");
  }
  if (!lux(sun.illuminance_lux))
    throw InvalidArgument("sun.illuminance = " + format_value(sun.illuminance_lux) + " (must be finite, >= 0 and <= 1e30)");
  if (sun.visible && !unit(sun.dir_enu))
    throw InvalidArgument("sun.dir_enu must be a unit vector, |d| = " + format_value(sun.dir_enu.norm()));
  if (sun.centroid_px && !sun.centroid_px->allFinite()) throw InvalidArgument("sun.centroid_px is not finite");
  if (!(std::isfinite(sun.exclusion_radius_deg) && sun.exclusion_radius_deg >= 0))
    throw InvalidArgument("sun.exclusion_radius_deg = " + format_value(sun.exclusion_radius_deg) + " (must be finite and >= 0)");
  for (std::size_t k = 0; k < 9; ++k)
    if (!sh9[k].allFinite()) throw InvalidArgument(at("sh9", k) + " is not finite");
  for (const auto& [e, field] : {std::pair{&horizontal_illuminance_lux, "horizontal_illuminance_lux"},
                                 std::pair{&horizontal_illuminance_sky_lux, "horizontal_illuminance_sky_lux"}})
    if (*e && !std::isfinite(**e)) throw InvalidArgument(std::string(field) + " is not finite");
}

Sky sky_of(const SkyMeasurement& m, const Dome& dome) {
  const std::size_t n = dome.size();
  if (m.S_rgb.size() != n || (!m.coverage.empty() && m.coverage.size() != n))
    throw InvalidArgument("sky measurement: " + std::to_string(m.S_rgb.size()) + " cells of S_rgb for dome " + dome.spec() +
                          " (" + std::to_string(n) + " cells)");
  Sky s;
  s.dome_spec = dome.spec();
  s.cell_dir_enu.reserve(n), s.cell_solid_angle_sr.reserve(n), s.S_rgb.reserve(n), s.S.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    s.cell_dir_enu.push_back(dome.cell(i).dir_enu);
    s.cell_solid_angle_sr.push_back(dome.cell(i).solid_angle_sr);
    const Eigen::Vector3d& c = m.S_rgb[i];
    if (!c.allFinite())
      throw InvalidArgument("sky measurement: S of cell " + std::to_string(i) + " is not finite (" + format_value(c.x()) +
                            ", " + format_value(c.y()) + ", " + format_value(c.z()) + ")");
    // Noise can leave a dark cell a hair below zero; the sky's S is non-negative. S is computed
    // as measure_sky computes it (the same expression: the same bits where nothing was clamped).
    s.S_rgb.push_back(c.cwiseMax(0.0));
    s.S.push_back(s.S_rgb.back().dot(kRec709Y));
  }
  s.coverage = m.coverage;
  s.sun.visible = m.sun.visible;
  if (m.sun.visible) {
    s.sun.dir_enu = m.sun.dir_enu.normalized();
    s.sun.illuminance_lux = std::max(0.0, m.sun.illuminance_lux);
    s.sun.centroid_px = m.sun.centroid_px;
  }
  s.sun.clipped = m.sun.clipped;
  s.sun.estimated = m.sun.estimated;
  s.sun.exclusion_radius_deg = m.sun.exclusion_radius_deg;
  s.sun.pixels = m.sun.pixels;
  s.sh9 = m.sh9;
  s.horizontal_illuminance_lux = m.horizontal_illuminance_lux;
  s.horizontal_illuminance_sky_lux = m.horizontal_illuminance_sky_lux;
  s.validate();
  return s;
}

std::string format_sky_json(const Sky& sky, const std::string& extra_members_json) {
  sky.validate();
  ordered_json j;
  j["format"] = kSkyFormat;
  j["format_version"] = kSkyFormatVersion;
  j["dome"] = sky.dome_spec;
  j["unit"] = "S: integral of luminance over the cell, cd/m^2 * sr (= lux on a surface facing the cell)";
  ordered_json cells = ordered_json::array(), S_rgb = ordered_json::array();
  for (std::size_t i = 0; i < sky.cells(); ++i) {
    cells.push_back({{"dir_enu", vec(sky.cell_dir_enu[i])}, {"solid_angle_sr", sky.cell_solid_angle_sr[i]}});
    S_rgb.push_back(vec(sky.S_rgb[i]));
  }
  j["cells"] = std::move(cells);
  j["S"] = sky.S;
  j["S_rgb"] = std::move(S_rgb);
  if (!sky.coverage.empty()) j["coverage"] = sky.coverage;
  const SkySun& sun = sky.sun;
  j["sun"] = {{"visible", sun.visible},
              {"dir_enu", sun.visible ? vec(sun.dir_enu) : ordered_json(nullptr)},
              {"illuminance", sun.illuminance_lux},
              {"clipped", sun.clipped},
              {"estimated", sun.estimated},
              {"centroid_px", sun.centroid_px ? ordered_json{sun.centroid_px->x(), sun.centroid_px->y()} : ordered_json(nullptr)},
              {"exclusion_radius_deg", sun.exclusion_radius_deg},
              {"pixels", sun.pixels}};
  if (!sky.sh9_projected) {
    ordered_json sh = ordered_json::array();
    for (const auto& c : sky.sh9) sh.push_back(vec(c));
    j["sh9"] = std::move(sh);
    j["sh9_convention"] = "real SH l<=2, order Y00 Y1-1 Y10 Y11 Y2-2 Y2-1 Y20 Y21 Y22, ENU, sky without the sun, RGB";
  }
  if (sky.horizontal_illuminance_lux) j["horizontal_illuminance_lux"] = *sky.horizontal_illuminance_lux;
  if (sky.horizontal_illuminance_sky_lux) j["horizontal_illuminance_sky_lux"] = *sky.horizontal_illuminance_sky_lux;
  if (!extra_members_json.empty()) {
    ordered_json extra;
    try {
      extra = ordered_json::parse(extra_members_json);
    } catch (const ordered_json::exception& e) {
      throw InvalidArgument(std::string("sky JSON: the extra members are not JSON: ") + e.what());
    }
    if (!extra.is_object()) throw InvalidArgument("sky JSON: the extra members must be a JSON object");
    merge_extra(j, extra, "");
  }
  return j.dump(1) + "\n";
}

void write_sky_json(const std::string& path, const Sky& sky, const std::string& extra_members_json) {
  const std::string text = format_sky_json(sky, extra_members_json);
  write_file_replacing(path, text, "sky file");
}

Sky parse_sky_json(const std::string& text, const std::string& name) {
  const Reader r{name};
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    throw ParseError(name + ": not JSON: " + e.what());
  }
  return parse(j, r);
}

Sky read_sky_json(const std::string& path) {
  // geodesic:64 (41k cells) writes about 10 MB; 256 MB is far beyond any dome.
  return parse_sky_json(read_regular_file(path, 256u << 20, "sky file"), path);
}

}  // namespace skyshade::luminance
