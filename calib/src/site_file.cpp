#include "skyshade/calib/site_file.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>

#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

using nlohmann::json;

// A JSON value with the path that names it in messages ("control_points[2].enu_m").
struct Node {
  const json& j;
  std::string path;
  const std::string& file;

  [[noreturn]] void parse_error(const std::string& what) const {
    throw ParseError(file + ": " + path + ": " + what);
  }
  [[noreturn]] void invalid(const std::string& what) const {
    throw InvalidArgument(file + ": " + path + ": " + what);
  }
  Node at(const std::string& key) const {
    if (!j.is_object()) parse_error("expected an object");
    const auto it = j.find(key);
    if (it == j.end()) parse_error("missing field '" + key + "'");
    return {*it, path.empty() ? key : path + "." + key, file};
  }
  std::optional<Node> find(const std::string& key) const {
    if (!j.is_object()) parse_error("expected an object");
    const auto it = j.find(key);
    if (it == j.end() || it->is_null()) return std::nullopt;
    return Node{*it, path.empty() ? key : path + "." + key, file};
  }
  Node index(std::size_t i) const { return {j[i], path + "[" + std::to_string(i) + "]", file}; }
  // Unknown keys are refused so a typo is not silently ignored ("comment" and "_..." allowed).
  void only_keys(std::initializer_list<const char*> keys) const {
    if (!j.is_object()) parse_error("expected an object");
    for (auto it = j.begin(); it != j.end(); ++it) {
      const std::string& k = it.key();
      if (k == "comment" || (!k.empty() && k[0] == '_')) continue;
      bool known = false;
      for (const char* allowed : keys) known = known || k == allowed;
      if (!known) {
        std::string list;
        for (const char* allowed : keys) list += std::string(list.empty() ? "" : ", ") + allowed;
        parse_error("unknown field '" + k + "' (expected: " + list + ")");
      }
    }
  }
  double number() const {
    if (!j.is_number()) parse_error("expected a number, got " + j.dump());
    const double v = j.get<double>();
    if (!std::isfinite(v)) invalid("not finite");
    return v;
  }
  double positive() const {
    const double v = number();
    if (!(v > 0)) invalid("must be > 0, got " + format_value(v));
    return v;
  }
  int integer() const {
    if (!j.is_number_integer()) parse_error("expected an integer, got " + j.dump());
    // get<int>() would wrap 2^40 to 0 (issue 28): out of range is refused.
    if (!j.is_number_unsigned() && j.get<std::int64_t>() < std::numeric_limits<int>::min()) parse_error("out of range: " + j.dump());
    if (j.is_number_unsigned() ? j.get<std::uint64_t>() > static_cast<std::uint64_t>(std::numeric_limits<int>::max())
                               : j.get<std::int64_t>() > std::numeric_limits<int>::max())
      parse_error("out of range: " + j.dump());
    return j.get<int>();
  }
  bool boolean() const {
    if (!j.is_boolean()) parse_error("expected true or false, got " + j.dump());
    return j.get<bool>();
  }
  std::string string() const {
    if (!j.is_string()) parse_error("expected a string, got " + j.dump());
    return j.get<std::string>();
  }
  std::vector<double> numbers(std::size_t n) const {
    if (!j.is_array() || j.size() != n) parse_error("expected " + std::to_string(n) + " numbers");
    std::vector<double> v(n);
    for (std::size_t i = 0; i < n; ++i) v[i] = index(i).number();
    return v;
  }
  Eigen::Vector3d vec3() const {
    const auto v = numbers(3);
    return {v[0], v[1], v[2]};
  }
};

Geodetic read_geodetic(const Node& n) {
  Geodetic g;
  g.latitude_deg = n.at("latitude_deg").number();
  g.longitude_deg = n.at("longitude_deg").number();
  g.height_m = n.at("height_m").number();
  if (std::abs(g.latitude_deg) > 90) n.at("latitude_deg").invalid("out of [-90, 90]: " + format_value(g.latitude_deg));
  if (std::abs(g.longitude_deg) > 180)
    n.at("longitude_deg").invalid("out of [-180, 180]: " + format_value(g.longitude_deg));
  if (std::abs(g.height_m) > 1e5) n.at("height_m").invalid("out of [-1e5, 1e5] m: " + format_value(g.height_m));
  return g;
}

Eigen::Vector3d read_sigma3(const Node& n) {
  // A scalar (same on every axis) or [sE, sN, sU].
  Eigen::Vector3d s;
  if (n.j.is_number()) s.setConstant(n.number());
  else s = n.vec3();
  for (int k = 0; k < 3; ++k)
    if (!(s[k] > 0)) n.invalid("sigmas must be > 0, got " + format_value(s[k]));
  return s;
}

Eigen::Isometry3d read_transform(const Node& n) {
  // 4x4 nested rows, or 16 numbers row-major; the last row must be 0 0 0 1 and the rotation
  // orthonormal with determinant +1 (within 1e-6).
  Eigen::Matrix4d m;
  if (n.j.is_array() && n.j.size() == 4) {
    for (int r = 0; r < 4; ++r) {
      const auto row = n.index(r).numbers(4);
      for (int c = 0; c < 4; ++c) m(r, c) = row[c];
    }
  } else if (n.j.is_array() && n.j.size() == 16) {
    const auto v = n.numbers(16);
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) m(r, c) = v[4 * r + c];
  } else {
    n.parse_error("expected a 4x4 matrix (4 rows of 4 numbers, or 16 numbers row-major)");
  }
  if ((m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9) n.invalid("last row must be 0 0 0 1");
  const Eigen::Matrix3d R = m.topLeftCorner<3, 3>();
  if ((R * R.transpose() - Eigen::Matrix3d::Identity()).norm() > 1e-6 || R.determinant() < 0)
    n.invalid("the rotation part is not a rotation (orthonormal, det +1)");
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R;
  T.translation() = m.topRightCorner<3, 1>();
  return T;
}

std::string resolve(const std::string& base_dir, const std::string& p) {
  if (p.empty() || base_dir.empty() || std::filesystem::path(p).is_absolute()) return p;
  return (std::filesystem::path(base_dir) / p).lexically_normal().string();
}

}  // namespace

std::vector<const ControlPoint*> SiteFile::points(ControlMark mark) const {
  std::vector<const ControlPoint*> out;
  for (const auto& p : control_points)
    if (p.mark == mark) out.push_back(&p);
  return out;
}

const ControlPoint* SiteFile::tag_corner(int tag_id, int corner) const {
  for (const auto& p : control_points)
    if (p.mark == ControlMark::kTagCorner && p.tag_id == tag_id && p.corner == corner) return &p;
  return nullptr;
}

SiteFile parse_site_file(std::string_view text, const std::string& source_name, const std::string& base_dir) {
  json j;
  try {
    j = json::parse(text.begin(), text.end());
  } catch (const json::exception& e) {  // parse_error, and out_of_range for a number like 1e400 (fuzz_site)
    throw ParseError(source_name + ": not valid JSON: " + e.what());
  }
  const Node root{j, "", source_name};
  root.only_keys({"format", "version", "name", "origin", "control_points", "cameras", "sky_camera",
                  "model_placement"});
  if (root.at("format").string() != "skyshade-site")
    root.at("format").parse_error("expected \"skyshade-site\", got " + root.at("format").j.dump());
  if (const int v = root.at("version").integer(); v != 1)
    root.at("version").parse_error("unsupported version " + std::to_string(v) + " (this build reads 1)");

  SiteFile site;
  site.source_path = source_name;
  if (auto n = root.find("name")) site.name = n->string();

  const Node origin = root.at("origin");
  origin.only_keys({"latitude_deg", "longitude_deg", "height_m", "height_datum"});
  site.origin = read_geodetic(origin);
  if (auto d = origin.find("height_datum")) {
    const std::string datum = d->string();
    if (datum == "orthometric") site.datum = HeightDatum::kOrthometric;
    else if (datum != "ellipsoidal") d->parse_error("expected \"ellipsoidal\" or \"orthometric\", got \"" + datum + "\"");
  }
  SiteFrameOptions frame_options;
  frame_options.datum = site.datum;
  const SiteFrame frame(site.origin, frame_options);  // IoError for orthometric without a geoid

  // Control points.
  std::set<std::string> names;
  std::set<std::pair<int, int>> corners;
  if (auto cps = root.find("control_points")) {
    if (!cps->j.is_array()) cps->parse_error("expected an array");
    for (std::size_t i = 0; i < cps->j.size(); ++i) {
      const Node n = cps->index(i);
      n.only_keys({"name", "gnss", "enu_m", "sigma_m", "marks"});
      ControlPoint cp;
      cp.name = n.at("name").string();
      if (cp.name.empty()) n.at("name").invalid("empty name");
      if (!names.insert(cp.name).second) n.at("name").invalid("duplicate control point name '" + cp.name + "'");
      const auto gnss = n.find("gnss");
      const auto enu = n.find("enu_m");
      if (gnss.has_value() == enu.has_value())
        n.parse_error("give exactly one of 'gnss' (WGS84) or 'enu_m' (total station, site ENU)");
      if (gnss) {
        gnss->only_keys({"latitude_deg", "longitude_deg", "height_m", "sigma_horizontal_m", "sigma_vertical_m"});
        cp.from_gnss = true;
        cp.geodetic = read_geodetic(*gnss);
        cp.p_enu_m = frame.enu_from_geodetic(cp.geodetic);
        const double sh = gnss->at("sigma_horizontal_m").positive();
        const double sv = gnss->at("sigma_vertical_m").positive();
        cp.sigma_enu_m = {sh, sh, sv};
        if (n.find("sigma_m")) n.at("sigma_m").parse_error("GNSS points give sigma_horizontal_m / sigma_vertical_m");
      } else {
        cp.p_enu_m = enu->vec3();
        if (cp.p_enu_m.norm() > 1e5) enu->invalid("more than 100 km from the origin");
        cp.sigma_enu_m = read_sigma3(n.at("sigma_m"));
      }
      const Node marks = n.at("marks");
      marks.only_keys({"tag", "model_anchor"});
      const auto tag = marks.find("tag");
      const auto anchor = marks.find("model_anchor");
      if (tag.has_value() == anchor.has_value()) marks.parse_error("give exactly one of 'tag' or 'model_anchor'");
      if (tag) {
        tag->only_keys({"id", "corner"});
        cp.mark = ControlMark::kTagCorner;
        cp.tag_id = tag->at("id").integer();
        cp.corner = tag->at("corner").integer();
        if (cp.tag_id < 0) tag->at("id").invalid("must be >= 0, got " + std::to_string(cp.tag_id));
        if (cp.corner < 0 || cp.corner > 3)
          tag->at("corner").invalid("must be 0..3, got " + std::to_string(cp.corner));
        if (!corners.insert({cp.tag_id, cp.corner}).second)
          tag->invalid("tag " + std::to_string(cp.tag_id) + " corner " + std::to_string(cp.corner) +
                       " is surveyed twice");
      } else {
        cp.mark = ControlMark::kModelAnchor;
        cp.p_model_m = anchor->vec3();
      }
      site.control_points.push_back(std::move(cp));
    }
  }

  if (auto cams = root.find("cameras")) {
    cams->only_keys({"sky", "hmd"});
    if (auto s = cams->find("sky")) site.sky_camera_model = resolve(base_dir, s->string());
    if (auto h = cams->find("hmd")) site.hmd_camera_model = resolve(base_dir, h->string());
  }

  if (auto sky = root.find("sky_camera")) {
    sky->only_keys({"gravity_prior", "heading_only", "heading_guess_deg"});
    if (auto g = sky->find("gravity_prior")) {
      g->only_keys({"up_cam", "sigma_deg"});
      GravityPrior prior;
      prior.up_cam = g->at("up_cam").vec3();
      if (!(prior.up_cam.norm() > 1e-9)) g->at("up_cam").invalid("zero vector");
      prior.up_cam.normalize();
      prior.sigma_deg = g->at("sigma_deg").positive();
      if (prior.sigma_deg > 90) g->at("sigma_deg").invalid("must be <= 90, got " + format_value(prior.sigma_deg));
      site.sky_camera.gravity_prior = prior;
    }
    if (auto h = sky->find("heading_only")) site.sky_camera.heading_only = h->boolean();
    if (site.sky_camera.heading_only && !site.sky_camera.gravity_prior)
      sky->at("heading_only").invalid("heading_only needs a gravity_prior (the tilt comes from it)");
    if (auto h = sky->find("heading_guess_deg")) site.sky_camera.heading_guess_deg = h->number();
  }

  if (auto mp = root.find("model_placement")) {
    mp->only_keys({"from", "estimate_scale", "T_enu_model"});
    const auto from = mp->find("from");
    const auto T = mp->find("T_enu_model");
    if (from.has_value() == T.has_value())
      mp->parse_error("give exactly one of \"from\": \"control_points\" or \"T_enu_model\"");
    if (from) {
      if (from->string() != "control_points")
        from->parse_error("expected \"control_points\", got " + from->j.dump());
      site.model_placement.from_control_points = true;
      if (auto s = mp->find("estimate_scale")) site.model_placement.estimate_scale = s->boolean();
    } else {
      site.model_placement.from_control_points = false;
      site.model_placement.T_enu_model = read_transform(*T);
      if (mp->find("estimate_scale")) mp->at("estimate_scale").parse_error("only with \"from\": \"control_points\"");
    }
  }
  return site;
}

SiteFile load_site_file(const std::string& path) {
  const std::string text = read_regular_file(path, 64u << 20, "site file");  // thousands of tags fit in 1 MB
  const std::string dir = std::filesystem::path(path).parent_path().string();
  return parse_site_file(text, path, dir.empty() ? "." : dir);
}

}  // namespace skyshade::calib
