#include "skyshade/runtime/scene.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "skyshade/error.hpp"
#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"

namespace skyshade::runtime {
namespace {

using nlohmann::json;

Eigen::Vector3d vec3(const json& j, const std::string& what) {
  if (!j.is_array() || j.size() != 3) throw ParseError(what + " must be an array of 3 numbers");
  Eigen::Vector3d v;
  for (int k = 0; k < 3; ++k) {
    if (!j[k].is_number()) throw ParseError(what + " must be an array of 3 numbers");
    v[k] = j[k].get<double>();
  }
  return v;
}

Mesh load_mesh(const std::string& source, const std::string& base_dir, MeshStats& stats) {
  if (source.rfind("procedural:", 0) == 0) {
    const std::string kind = source.substr(11);
    if (kind != "pagoda") throw InvalidArgument("unknown procedural model '" + kind + "' (known: pagoda)");
    Mesh m = procedural_pagoda();
    stats.format = "procedural";
    stats.triangles = m.triangles.size();
    return m;
  }
  const std::filesystem::path p(source);
  const std::string path = p.is_absolute() ? source : (std::filesystem::path(base_dir) / p).string();
  Mesh m = read_model(path, &stats);
  // Issue 28: an empty, comment-only or binary file baked a basis with no shadow at all.
  if (m.triangles.empty())
    throw InvalidArgument("model '" + path + "' has no triangles (" + std::to_string(stats.degenerate_dropped) +
                          " degenerate dropped): nothing would cast a shadow");
  return m;
}

}  // namespace

Eigen::Matrix4d matrix_from_rt(const Eigen::Vector3d& r, const Eigen::Vector3d& t) {
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  const double angle = r.norm();
  if (angle > 0) T.topLeftCorner<3, 3>() = Eigen::AngleAxisd(angle, r / angle).toRotationMatrix();
  T.topRightCorner<3, 1>() = t;
  return T;
}

Eigen::AlignedBox3d bounding_box(const Mesh& mesh) {
  Eigen::AlignedBox3d box;  // empty
  if (mesh.empty()) return box;
  Eigen::Vector3d min, max;
  mesh.bounds(min, max);
  if (min.allFinite() && max.allFinite() && (min.array() <= max.array()).all()) box.extend(min).extend(max);
  return box;
}

void Scene::validate() const {
  if (planes.empty()) throw InvalidArgument("scene has no shadowing planes");
  if (!T_enu_model.allFinite() || (T_enu_model.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-12 ||
      std::abs(T_enu_model.topLeftCorner<3, 3>().determinant()) < 1e-12)
    throw InvalidArgument("T_enu_model must be a finite invertible affine transform (last row 0 0 0 1)");
  // In double, before the float vertices of model_enu() overflow to inf (a translation of 1e300
  // m was reported by Embree as "non-finite vertices").
  if (!model.empty()) {
    Eigen::Vector3d lo, hi;
    model.bounds(lo, hi);
    double farthest_m = 0;
    for (int corner = 0; corner < 8; ++corner) {
      const Eigen::Vector3d p((corner & 1) ? hi.x() : lo.x(), (corner & 2) ? hi.y() : lo.y(), (corner & 4) ? hi.z() : lo.z());
      farthest_m = std::max(farthest_m, (T_enu_model.topLeftCorner<3, 3>() * p + T_enu_model.topRightCorner<3, 1>()).norm());
    }
    if (!(farthest_m <= ShadowPlane::kMaxOriginDistance_m))
      throw InvalidArgument("T_enu_model places the model up to " + format_value(farthest_m) +
                            " m from the ENU origin (at most " + format_value(ShadowPlane::kMaxOriginDistance_m) +
                            "): check its translation_m and scale");
  }
  validate_planes(planes, bounding_box(model_enu()));
}

Scene parse_scene(const std::string& text, const std::string& base_dir, const std::string& name) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    throw ParseError(name + ": not JSON: " + e.what());
  }
  const std::string at = name + ": ";
  try {
    if (j.value("format", std::string()) != "skyshade-scene")
      throw ParseError(at + "\"format\" must be \"skyshade-scene\"");
    // json_integer: nlohmann's value<int>() converted 1.3e78 to int (undefined; fuzz_scene).
    if (!j.contains("format_version") || base::json_integer<int>(j["format_version"], at + "format_version") != 1)
      throw ParseError(at + "unsupported format_version (this build reads 1)");
    Scene s;
    if (!j.contains("model") || !j["model"].is_string())
      throw ParseError(at + "\"model\" (a .obj, .gltf or .glb path, or \"procedural:pagoda\") is required");
    s.model_source = j["model"].get<std::string>();
    s.model = load_mesh(s.model_source, base_dir, s.model_stats);
    if (j.contains("T_enu_model")) {
      const json& t = j["T_enu_model"];
      if (t.is_array()) {
        if (t.size() != 16) throw ParseError(at + "T_enu_model as an array must hold 16 numbers (4x4 row-major)");
        for (int k = 0; k < 16; ++k) s.T_enu_model(k / 4, k % 4) = t[static_cast<std::size_t>(k)].get<double>();
      } else if (t.is_object()) {
        const Eigen::Vector3d r = t.contains("rotation_rt") ? vec3(t["rotation_rt"], at + "T_enu_model.rotation_rt")
                                                           : Eigen::Vector3d::Zero();
        const Eigen::Vector3d tr = t.contains("translation_m") ? vec3(t["translation_m"], at + "T_enu_model.translation_m")
                                                              : Eigen::Vector3d::Zero();
        const double scale = t.value("scale", 1.0);
        if (!(scale > 0 && std::isfinite(scale))) throw InvalidArgument(at + "T_enu_model.scale must be positive");
        s.T_enu_model = matrix_from_rt(r, tr);
        s.T_enu_model.topLeftCorner<3, 3>() *= scale;
      } else {
        throw ParseError(at + "T_enu_model must be 16 numbers or {rotation_rt, translation_m, scale}");
      }
    }
    if (!j.contains("planes") || !j["planes"].is_array()) throw ParseError(at + "\"planes\" (an array) is required");
    for (const json& pj : j["planes"]) {
      ShadowPlane p;
      p.name = pj.at("name").get<std::string>();
      p.origin_enu = vec3(pj.at("origin_enu"), at + "plane origin_enu");
      p.u_axis = vec3(pj.at("u_axis"), at + "plane u_axis");
      p.v_axis = vec3(pj.at("v_axis"), at + "plane v_axis");
      const json& sz = pj.at("size_m");
      if (!sz.is_array() || sz.size() != 2) throw ParseError(at + "plane size_m must be [w, h]");
      p.size_m = {sz[0].get<double>(), sz[1].get<double>()};
      p.texel_m = pj.at("texel_m").get<double>();
      s.planes.push_back(p);
    }
    if (j.contains("proxy")) {
      if (!j["proxy"].is_string()) throw ParseError(at + "\"proxy\" must be a path to a model (.obj, .gltf, .glb) in ENU");
      s.proxy_enu = load_mesh(j["proxy"].get<std::string>(), base_dir, s.proxy_stats);
    }
    s.validate();
    return s;
  } catch (const json::exception& e) {
    throw ParseError(at + e.what());
  }
}

Scene read_scene(const std::string& path) {
  constexpr std::uint64_t kMaxSceneBytes = 64u << 20;  // a scene is a page of JSON
  const std::string text = read_regular_file(path, kMaxSceneBytes, "scene file");
  return parse_scene(text, std::filesystem::path(path).parent_path().string(), path);
}

}  // namespace skyshade::runtime
