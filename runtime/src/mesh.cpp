#include "skyshade/base/resource_limits.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/runtime/mesh.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <limits>
#include <sstream>

#include <Eigen/Geometry>

#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/gltf_mesh.hpp"

namespace skyshade::runtime {
namespace {

std::string where(const std::string& name, std::size_t line) { return name + ":" + std::to_string(line) + ": "; }

std::string_view next_token(std::string_view& s) {
  std::size_t b = 0;
  while (b < s.size() && (s[b] == ' ' || s[b] == '\t' || s[b] == '\r')) ++b;
  std::size_t e = b;
  while (e < s.size() && s[e] != ' ' && s[e] != '\t' && s[e] != '\r') ++e;
  const std::string_view t = s.substr(b, e - b);
  s.remove_prefix(e);
  return t;
}

double parse_double(std::string_view t, const std::string& at) {
  // from_chars for double is in libstdc++ 11+; it refuses "inf"/"nan" spelled out only when
  // they are not a valid number, so we check finiteness after.
  double v = 0;
  const auto r = std::from_chars(t.data(), t.data() + t.size(), v);
  if (r.ec != std::errc() || r.ptr != t.data() + t.size())
    throw ParseError(at + "bad number '" + std::string(t) + "'");
  if (!std::isfinite(v)) throw ParseError(at + "non-finite vertex coordinate '" + std::string(t) + "'");
  return v;
}

}  // namespace

Eigen::Vector3f Mesh::albedo(std::size_t t, float fallback) const {
  if (albedo_rgb.empty() || albedo_rgb[t].minCoeff() < 0) return Eigen::Vector3f::Constant(fallback);
  return albedo_rgb[t];
}

void Mesh::append(const Mesh& other) {
  const auto base = static_cast<std::uint32_t>(vertices.size());
  if (has_albedo() || other.has_albedo()) {
    albedo_rgb.resize(triangles.size(), kAlbedoUnset);
    if (other.has_albedo())
      albedo_rgb.insert(albedo_rgb.end(), other.albedo_rgb.begin(), other.albedo_rgb.end());
    else
      albedo_rgb.resize(triangles.size() + other.triangles.size(), kAlbedoUnset);
  }
  vertices.insert(vertices.end(), other.vertices.begin(), other.vertices.end());
  for (const auto& t : other.triangles) triangles.push_back({t[0] + base, t[1] + base, t[2] + base});
}

std::size_t drop_degenerate(Mesh& m) {
  Eigen::Vector3d lo, hi;
  m.bounds(lo, hi);
  const double extent = m.empty() ? 0 : (hi - lo).norm();
  const double min_area = 1e-12 * extent * extent;
  std::size_t kept = 0;
  for (std::size_t k = 0; k < m.triangles.size(); ++k) {
    const auto& t = m.triangles[k];
    const Eigen::Vector3d a = m.vertices[t[0]].cast<double>(), b = m.vertices[t[1]].cast<double>(),
                          c = m.vertices[t[2]].cast<double>();
    if (0.5 * (b - a).cross(c - a).norm() <= min_area) continue;
    m.triangles[kept] = t;
    if (m.has_albedo()) m.albedo_rgb[kept] = m.albedo_rgb[k];
    ++kept;
  }
  const std::size_t dropped = m.triangles.size() - kept;
  m.triangles.resize(kept);
  if (m.has_albedo()) m.albedo_rgb.resize(kept);
  return dropped;
}

void Mesh::bounds(Eigen::Vector3d& min, Eigen::Vector3d& max) const {
  min.setConstant(std::numeric_limits<double>::infinity());
  max.setConstant(-std::numeric_limits<double>::infinity());
  for (const auto& t : triangles)
    for (const auto i : t) {
      const Eigen::Vector3d p = vertices[i].cast<double>();
      min = min.cwiseMin(p);
      max = max.cwiseMax(p);
    }
}

Mesh parse_obj(std::string_view text, const std::string& name, ObjStats* stats) {
  const std::uint64_t max_triangles = resource_limits().max_triangles;
  Mesh m;
  MeshStats st;
  st.format = "obj";
  std::size_t line_no = 0;
  std::vector<long> idx;
  // OBJ is text: a NUL byte means a binary file given as a model (issue 28), not lines to skip.
  if (const std::size_t nul = text.find('\0'); nul != std::string_view::npos)
    throw ParseError(name + ": a NUL byte at offset " + std::to_string(nul) + ": not an OBJ text file");
  while (!text.empty()) {
    const std::size_t nl = text.find('\n');
    std::string_view line = text.substr(0, nl);
    text.remove_prefix(nl == std::string_view::npos ? text.size() : nl + 1);
    ++line_no;
    if (const auto hash = line.find('#'); hash != std::string_view::npos) line = line.substr(0, hash);
    const std::string_view kw = next_token(line);
    if (kw.empty()) continue;
    const std::string at = where(name, line_no);
    if (kw == "v") {
      Eigen::Vector3d p;
      for (int k = 0; k < 3; ++k) {
        const std::string_view t = next_token(line);
        if (t.empty()) throw ParseError(at + "vertex needs 3 coordinates");
        p[k] = parse_double(t, at);
      }
      // One more number is the homogeneous w; three or four more are vertex colours (a common
      // extension), ignored.
      std::vector<std::string_view> extra;
      for (std::string_view t = next_token(line); !t.empty(); t = next_token(line)) extra.push_back(t);
      if (extra.size() == 1) {
        const double wv = parse_double(extra[0], at);
        if (wv == 0) throw ParseError(at + "vertex w = 0");
        p /= wv;
      } else if (extra.size() == 2 || extra.size() > 4) {
        throw ParseError(at + "vertex with " + std::to_string(3 + extra.size()) + " numbers (3, 4, 6 or 7 expected)");
      }
      if (p.cwiseAbs().maxCoeff() > 1e30) throw ParseError(at + "vertex coordinate beyond 1e30");
      m.vertices.push_back(p.cast<float>());
    } else if (kw == "f") {
      ++st.faces;
      idx.clear();
      for (std::string_view t = next_token(line); !t.empty(); t = next_token(line)) {
        const std::string_view vi = t.substr(0, t.find('/'));
        long v = 0;
        const auto r = std::from_chars(vi.data(), vi.data() + vi.size(), v);
        if (r.ec != std::errc() || r.ptr != vi.data() + vi.size() || v == 0)
          throw ParseError(at + "bad face index '" + std::string(t) + "'");
        const long n = static_cast<long>(m.vertices.size());
        const long resolved = v > 0 ? v - 1 : n + v;  // negative: relative to the last vertex
        if (resolved < 0 || resolved >= n)
          throw ParseError(at + "face index " + std::to_string(v) + " out of range (" + std::to_string(n) +
                           " vertices so far)");
        idx.push_back(resolved);
      }
      if (idx.size() < 3) throw ParseError(at + "face with " + std::to_string(idx.size()) + " vertices");
      if (m.triangles.size() + idx.size() - 2 > max_triangles)
        throw LimitExceeded("max_triangles", at + "more than " + std::to_string(max_triangles) + " triangles");
      for (std::size_t k = 1; k + 1 < idx.size(); ++k) {
        m.triangles.push_back({static_cast<std::uint32_t>(idx[0]), static_cast<std::uint32_t>(idx[k]),
                               static_cast<std::uint32_t>(idx[k + 1])});
      }
    } else {
      ++st.lines_ignored;
    }
  }
  st.degenerate_dropped = drop_degenerate(m);
  st.triangles = m.triangles.size();
  if (stats) *stats = st;
  return m;
}

Mesh read_obj(const std::string& path, ObjStats* stats) {
  // 4 GB of text is ~50 M triangles, beyond the glTF reader's default triangle cap.
  return parse_obj(read_regular_file(path, 4ull << 30, "OBJ file"), path, stats);
}

Mesh read_model(const std::string& path, MeshStats* stats) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (ext == ".obj") return read_obj(path, stats);
  if (ext == ".gltf" || ext == ".glb") return read_gltf(path, GltfOptions{}, stats);
  throw InvalidArgument("model '" + path + "': unknown format '" + ext + "' (known: .obj, .gltf, .glb)");
}

void write_obj(const std::string& path, const Mesh& mesh) {
  std::ostringstream f;
  f.precision(9);
  for (const auto& v : mesh.vertices) f << "v " << v.x() << ' ' << v.y() << ' ' << v.z() << '\n';
  for (const auto& t : mesh.triangles) f << "f " << t[0] + 1 << ' ' << t[1] + 1 << ' ' << t[2] + 1 << '\n';
  write_file_replacing(path, f.str(), "OBJ model");
}

Mesh transformed(const Mesh& mesh, const Eigen::Matrix4d& T_a_b) {
  Mesh out = mesh;
  const Eigen::Affine3d T(T_a_b);
  for (auto& v : out.vertices) v = (T * v.cast<double>()).cast<float>();
  return out;
}

namespace {
// One face of a box subdivided into s x s quads: corner o, edges e1, e2 (e1 x e2 outward).
void add_face(Mesh& m, const Eigen::Vector3d& o, const Eigen::Vector3d& e1, const Eigen::Vector3d& e2, int s) {
  const auto base = static_cast<std::uint32_t>(m.vertices.size());
  for (int j = 0; j <= s; ++j)
    for (int i = 0; i <= s; ++i)
      m.vertices.push_back((o + e1 * (double(i) / s) + e2 * (double(j) / s)).cast<float>());
  const auto at = [&](int i, int j) { return base + static_cast<std::uint32_t>(j * (s + 1) + i); };
  for (int j = 0; j < s; ++j)
    for (int i = 0; i < s; ++i) {
      m.triangles.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.triangles.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
}

Mesh subdivided_box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int s) {
  Mesh m;
  const Eigen::Vector3d d = hi - lo;
  const Eigen::Vector3d x(d.x(), 0, 0), y(0, d.y(), 0), z(0, 0, d.z());
  add_face(m, lo, y, x, s);          // bottom (-z)
  add_face(m, lo + z, x, y, s);      // top (+z)
  add_face(m, lo, x, z, s);          // -y
  add_face(m, lo + y, z, x, s);      // +y
  add_face(m, lo, z, y, s);          // -x
  add_face(m, lo + x, y, z, s);      // +x
  return m;
}
}  // namespace

Mesh box_mesh(const Eigen::Vector3d& min, const Eigen::Vector3d& max) { return subdivided_box(min, max, 1); }

void PagodaOptions::validate() const {
  if (storeys < 1 || storeys > 64) throw InvalidArgument("pagoda storeys must be in [1, 64], got " + std::to_string(storeys));
  if (columns < 0 || columns > 16) throw InvalidArgument("pagoda columns must be in [0, 16], got " + std::to_string(columns));
  if (subdivision < 1 || subdivision > 64)
    throw InvalidArgument("pagoda subdivision must be in [1, 64], got " + std::to_string(subdivision));
  if (!(base_width_m > 0 && std::isfinite(base_width_m)))
    throw InvalidArgument("pagoda base_width_m must be positive, got " + format_value(base_width_m));
  if (!(storey_height_m > 0 && std::isfinite(storey_height_m)))
    throw InvalidArgument("pagoda storey_height_m must be positive, got " + format_value(storey_height_m));
}

Mesh procedural_pagoda(const PagodaOptions& o) {
  o.validate();
  Mesh m;
  const int s = o.subdivision;
  const double h = o.storey_height_m;
  // First storey: pillars under a roof slab, so light passes between them (a shadow with holes).
  const double w0 = o.base_width_m;
  const double pillar = 0.06 * w0;
  for (int i = 0; i < o.columns; ++i)
    for (int j = 0; j < o.columns; ++j) {
      const double step = o.columns > 1 ? (w0 - pillar) / (o.columns - 1) : 0;
      const double x = -w0 / 2 + pillar / 2 + i * step, y = -w0 / 2 + pillar / 2 + j * step;
      m.append(subdivided_box({x - pillar / 2, y - pillar / 2, 0}, {x + pillar / 2, y + pillar / 2, 0.8 * h}, s));
    }
  double z = 0.8 * h;
  for (int k = 0; k < o.storeys; ++k) {
    const double w = w0 * (1.0 - 0.6 * k / std::max(1, o.storeys));
    const double roof = 1.3 * w, slab = 0.15 * h;
    m.append(subdivided_box({-roof / 2, -roof / 2, z}, {roof / 2, roof / 2, z + slab}, s));  // overhanging roof
    z += slab;
    if (k + 1 < o.storeys) {
      const double body = 0.75 * w;
      m.append(subdivided_box({-body / 2, -body / 2, z}, {body / 2, body / 2, z + 0.85 * h}, s));
      z += 0.85 * h;
    }
  }
  // Spire.
  m.append(subdivided_box({-0.05 * w0, -0.05 * w0, z}, {0.05 * w0, 0.05 * w0, z + 1.5 * h}, s));
  return m;
}

}  // namespace skyshade::runtime
