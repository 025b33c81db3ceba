// glTF 2.0 -> Mesh through tinygltf (Debian's libtinygltf.so; docs/RUNTIME.md "Models").
// tinygltf parses the JSON, decodes data URIs and the GLB container and reads external files
// through our callbacks; everything it leaves unchecked (accessor and view ranges, indices,
// node references, the tree, finiteness) is checked here before a byte is used.
#include "skyshade/runtime/gltf_mesh.hpp"

#include <tiny_gltf.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <optional>
#include <vector>

#include <Eigen/Geometry>

#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {

namespace fs = std::filesystem;

// What the callbacks tinygltf calls need, and what they found.
struct LoadContext {
  fs::path root;                       // the model's folder, canonical: no URI may leave it
  std::uint64_t budget_bytes = 0;      // left for external files
  std::uint64_t max_texture_pixels = 0;
  std::string refusal;                 // first URI refused (escaping the folder, unreadable)
  std::map<int, Eigen::Vector3d> image_mean;  // image index -> mean linear RGB (decoded ones only)
};

// ---- tinygltf's file system: no path expansion, nothing outside the model's folder, a budget.

bool inside(const fs::path& root, const fs::path& p) {
  const auto r = std::mismatch(root.begin(), root.end(), p.begin(), p.end());
  return r.first == root.end();
}

bool fs_exists(const std::string& path, void* user) {
  auto& ctx = *static_cast<LoadContext*>(user);
  // tinygltf tries the model's folder, then "./URI" (the working directory): never the latter.
  if (path.rfind("./", 0) == 0) return false;
  std::error_code ec;
  const fs::path canonical = fs::weakly_canonical(fs::absolute(path, ec), ec);
  if (ec) return false;
  if (!inside(ctx.root, canonical)) {
    if (ctx.refusal.empty())
      ctx.refusal = "URI '" + path + "' resolves to '" + canonical.string() + "', outside the model's folder '" +
                    ctx.root.string() + "'";
    return false;
  }
  return fs::is_regular_file(canonical, ec);
}

std::string fs_expand(const std::string& path, void*) { return path; }  // no ~, no $VAR, no wordexp

bool fs_read(std::vector<unsigned char>* out, std::string* err, const std::string& path, void* user) {
  auto& ctx = *static_cast<LoadContext*>(user);
  try {
    *out = read_regular_file<std::vector<std::uint8_t>>(path, ctx.budget_bytes, "glTF buffer or image");
    ctx.budget_bytes -= out->size();
    return true;
  } catch (const Error& e) {
    if (ctx.refusal.empty()) ctx.refusal = e.what();
    if (err) *err = e.what();
    return false;
  }
}

bool fs_write(std::string* err, const std::string&, const std::vector<unsigned char>&, void*) {
  if (err) *err = "skyshade never writes through tinygltf";
  return false;
}

// ---- base colour textures: PNG or JPEG (glTF 2.0's two), size read from the header before
// stb_image decodes, then folded into their mean.

std::uint32_t be32(const unsigned char* p) {
  return (std::uint32_t{p[0]} << 24) | (std::uint32_t{p[1]} << 16) | (std::uint32_t{p[2]} << 8) | p[3];
}

// Width and height from a PNG's IHDR or a JPEG's first SOF marker; nullopt for anything else.
std::optional<std::array<std::uint32_t, 2>> image_size(const unsigned char* b, std::size_t n) {
  static const unsigned char kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (n >= 24 && std::memcmp(b, kPng, 8) == 0 && std::memcmp(b + 12, "IHDR", 4) == 0)
    return std::array<std::uint32_t, 2>{be32(b + 16), be32(b + 20)};
  if (n < 4 || b[0] != 0xFF || b[1] != 0xD8) return std::nullopt;
  std::size_t i = 2;
  while (i + 4 <= n) {
    if (b[i] != 0xFF) return std::nullopt;
    const unsigned char m = b[i + 1];
    if (m == 0xFF) { ++i; continue; }                                   // fill byte
    if (m == 0x01 || (m >= 0xD0 && m <= 0xD8)) { i += 2; continue; }    // markers without length
    const std::size_t len = (std::size_t{b[i + 2]} << 8) | b[i + 3];
    const bool sof = m >= 0xC0 && m <= 0xCF && m != 0xC4 && m != 0xC8 && m != 0xCC;
    if (sof) {
      if (i + 9 > n) return std::nullopt;
      return std::array<std::uint32_t, 2>{(std::uint32_t{b[i + 7]} << 8) | b[i + 8], (std::uint32_t{b[i + 5]} << 8) | b[i + 6]};
    }
    if (len < 2) return std::nullopt;
    i += 2 + len;
  }
  return std::nullopt;
}

double srgb_to_linear(double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); }

// Decodes (when PNG/JPEG and within the pixel cap) and stores the mean linear colour.
void average_image(LoadContext& ctx, int index, const unsigned char* bytes, std::size_t size) {
  const auto wh = image_size(bytes, size);
  if (!wh || (*wh)[0] == 0 || (*wh)[1] == 0 || std::uint64_t{(*wh)[0]} * (*wh)[1] > ctx.max_texture_pixels ||
      size > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    return;
  }
  tinygltf::Image img;
  std::string err, warn;
  if (!tinygltf::LoadImageData(&img, index, &err, &warn, 0, 0, bytes, static_cast<int>(size), nullptr) ||
      img.width <= 0 || img.height <= 0 || img.component < 3 || (img.bits != 8 && img.bits != 16)) {
    return;
  }
  const std::size_t px = static_cast<std::size_t>(img.width) * static_cast<std::size_t>(img.height);
  const std::size_t comp = static_cast<std::size_t>(img.component), bpc = static_cast<std::size_t>(img.bits / 8);
  if (img.image.size() < px * comp * bpc) {
    return;
  }
  std::vector<double> lut(img.bits == 8 ? 256 : 65536);
  for (std::size_t v = 0; v < lut.size(); ++v) lut[v] = srgb_to_linear(static_cast<double>(v) / static_cast<double>(lut.size() - 1));
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (std::size_t p = 0; p < px; ++p)
    for (std::size_t c = 0; c < 3; ++c) {
      const unsigned char* q = &img.image[(p * comp + c) * bpc];
      std::uint16_t v = q[0];
      if (bpc == 2) std::memcpy(&v, q, 2);  // stb_image's 16-bit samples: host order
      sum[static_cast<Eigen::Index>(c)] += lut[v];
    }
  ctx.image_mean[index] = sum / static_cast<double>(px);
}

bool image_loader(tinygltf::Image* image, const int index, std::string*, std::string*, int, int,
                  const unsigned char* bytes, int size, void* user) {
  // Images in a bufferView reach us before any range is checked (tinygltf passes
  // &data[byteOffset] with the view's length unchecked): those are decoded after the load,
  // once their view is known to lie inside its buffer. URI images come from memory tinygltf
  // decoded or a file we read: safe now.
  auto& ctx = *static_cast<LoadContext*>(user);
  if (image->bufferView < 0 && bytes && size > 0) average_image(ctx, index, bytes, static_cast<std::size_t>(size));
  return true;
}

// ---- the GLB container: checked here because tinygltf 2.7.0 lets the BIN chunk end up to 8
// bytes past the file (it compares the chunk's length, not its end, with the total).

void check_glb(const std::vector<std::uint8_t>& b, const std::string& path) {
  const auto le32 = [&](std::size_t at) {
    return std::uint32_t{b[at]} | (std::uint32_t{b[at + 1]} << 8) | (std::uint32_t{b[at + 2]} << 16) |
           (std::uint32_t{b[at + 3]} << 24);
  };
  if (b.size() < 20) throw ParseError(path + ": GLB shorter than its 20-byte header");
  if (le32(4) != 2) throw ParseError(path + ": GLB version " + std::to_string(le32(4)) + " (this build reads 2)");
  if (le32(8) != b.size())
    throw ParseError(path + ": GLB header says " + std::to_string(le32(8)) + " bytes, the file has " + std::to_string(b.size()) +
                     " (truncated or padded)");
  std::uint64_t at = 12;
  for (int chunk = 0; at < b.size(); ++chunk) {
    if (at + 8 > b.size()) throw ParseError(path + ": GLB chunk " + std::to_string(chunk) + " header beyond the file");
    const std::uint64_t len = le32(static_cast<std::size_t>(at));
    if (at + 8 + len > b.size())
      throw ParseError(path + ": GLB chunk " + std::to_string(chunk) + " claims " + std::to_string(len) + " bytes, " +
                       std::to_string(b.size() - at - 8) + " remain in the file");
    at += 8 + len;
  }
}

// ---- JSON nesting: tinygltf converts `extras` and `extensions` into its Value recursively, so
// 10^5 nested brackets overflow the stack (SEGV); real files nest a handful deep.

constexpr int kMaxJsonDepth = 128;

void check_json_depth(const std::uint8_t* p, std::size_t n, const std::string& path) {
  int depth = 0;
  bool in_string = false;
  for (std::size_t k = 0; k < n; ++k) {
    const std::uint8_t c = p[k];
    if (in_string) {
      if (c == '\\') ++k;  // the escaped character, whatever it is
      else if (c == '"') in_string = false;
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > kMaxJsonDepth)
        throw ParseError(path + ": JSON nested deeper than " + std::to_string(kMaxJsonDepth) + " levels (at byte " + std::to_string(k) + ")");
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
}

// ---- accessors: every range checked against the buffer tinygltf filled.

int component_bytes(int type) {
  switch (type) {
    case TINYGLTF_COMPONENT_TYPE_BYTE:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: return 1;
    case TINYGLTF_COMPONENT_TYPE_SHORT:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: return 2;
    case TINYGLTF_COMPONENT_TYPE_INT:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT:
    case TINYGLTF_COMPONENT_TYPE_FLOAT: return 4;
    default: return 0;
  }
}

std::string component_name(int type) {
  switch (type) {
    case TINYGLTF_COMPONENT_TYPE_BYTE: return "BYTE";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: return "UNSIGNED_BYTE";
    case TINYGLTF_COMPONENT_TYPE_SHORT: return "SHORT";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: return "UNSIGNED_SHORT";
    case TINYGLTF_COMPONENT_TYPE_INT: return "INT";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: return "UNSIGNED_INT";
    case TINYGLTF_COMPONENT_TYPE_FLOAT: return "FLOAT";
    default: return "component type " + std::to_string(type);
  }
}

std::string mode_name(int mode) {
  switch (mode) {
    case TINYGLTF_MODE_POINTS: return "POINTS";
    case TINYGLTF_MODE_LINE: return "LINES";
    case TINYGLTF_MODE_LINE_LOOP: return "LINE_LOOP";
    case TINYGLTF_MODE_LINE_STRIP: return "LINE_STRIP";
    case TINYGLTF_MODE_TRIANGLES: return "TRIANGLES";
    case TINYGLTF_MODE_TRIANGLE_STRIP: return "TRIANGLE_STRIP";
    case TINYGLTF_MODE_TRIANGLE_FAN: return "TRIANGLE_FAN";
    default: return "mode " + std::to_string(mode);
  }
}

// An accessor's elements as (pointer to the first, stride), every element inside its view and
// its buffer.
struct View {
  const unsigned char* first = nullptr;
  std::size_t stride = 0, count = 0;
};

View accessor_view(const tinygltf::Model& m, int index, int components, const std::string& at) {
  if (index < 0 || static_cast<std::size_t>(index) >= m.accessors.size())
    throw ParseError(at + "accessor " + std::to_string(index) + " does not exist (" + std::to_string(m.accessors.size()) + ")");
  const tinygltf::Accessor& a = m.accessors[static_cast<std::size_t>(index)];
  const std::string name = at + "accessor " + std::to_string(index) + ": ";
  if (a.sparse.isSparse) throw ParseError(name + "sparse accessors are not supported");
  if (a.bufferView < 0 || static_cast<std::size_t>(a.bufferView) >= m.bufferViews.size())
    throw ParseError(name + "bufferView " + std::to_string(a.bufferView) + " does not exist");
  const tinygltf::BufferView& bv = m.bufferViews[static_cast<std::size_t>(a.bufferView)];
  if (bv.buffer < 0 || static_cast<std::size_t>(bv.buffer) >= m.buffers.size())
    throw ParseError(name + "buffer " + std::to_string(bv.buffer) + " does not exist");
  const std::vector<unsigned char>& data = m.buffers[static_cast<std::size_t>(bv.buffer)].data;
  const std::uint64_t elem = static_cast<std::uint64_t>(component_bytes(a.componentType)) * static_cast<std::uint64_t>(components);
  const std::uint64_t stride = bv.byteStride ? bv.byteStride : elem;
  if (stride < elem) throw ParseError(name + "byteStride " + std::to_string(stride) + " below the element's " + std::to_string(elem) + " bytes");
  if (bv.byteOffset > data.size() || bv.byteLength > data.size() - bv.byteOffset)
    throw ParseError(name + "bufferView " + std::to_string(a.bufferView) + " (offset " + std::to_string(bv.byteOffset) + ", " +
                     std::to_string(bv.byteLength) + " bytes) beyond its buffer's " + std::to_string(data.size()) + " bytes");
  // count <= 2^32 keeps the products below in 64 bits (stride <= 252).
  if (a.count == 0 || a.count > (std::uint64_t{1} << 32) || a.byteOffset > bv.byteLength ||
      (a.count - 1) * stride + elem > bv.byteLength - a.byteOffset)
    throw ParseError(name + std::to_string(a.count) + " elements of " + std::to_string(elem) + " bytes every " +
                     std::to_string(stride) + " from offset " + std::to_string(a.byteOffset) + " do not fit its bufferView's " +
                     std::to_string(bv.byteLength) + " bytes");
  return {data.data() + bv.byteOffset + a.byteOffset, static_cast<std::size_t>(stride), static_cast<std::size_t>(a.count)};
}

// ---- the node tree of the scene: world transforms, each node reached once.

Eigen::Matrix4d local_matrix(const tinygltf::Node& n, const std::string& at) {
  Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
  if (!n.matrix.empty()) {
    if (n.matrix.size() != 16) throw ParseError(at + "matrix of " + std::to_string(n.matrix.size()) + " numbers (16 expected)");
    for (int k = 0; k < 16; ++k) M(k % 4, k / 4) = n.matrix[static_cast<std::size_t>(k)];  // column-major
  } else {
    Eigen::Vector3d t = Eigen::Vector3d::Zero(), s = Eigen::Vector3d::Ones();
    Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
    if (!n.translation.empty()) {
      if (n.translation.size() != 3) throw ParseError(at + "translation must have 3 numbers");
      t = {n.translation[0], n.translation[1], n.translation[2]};
    }
    if (!n.scale.empty()) {
      if (n.scale.size() != 3) throw ParseError(at + "scale must have 3 numbers");
      s = {n.scale[0], n.scale[1], n.scale[2]};
    }
    if (!n.rotation.empty()) {
      if (n.rotation.size() != 4) throw ParseError(at + "rotation must be a quaternion (x, y, z, w)");
      q = Eigen::Quaterniond(n.rotation[3], n.rotation[0], n.rotation[1], n.rotation[2]);
      // glTF asks for unit quaternions; exporters round, so a little off is normalised.
      if (!(std::abs(q.norm() - 1) < 1e-3)) throw ParseError(at + "rotation quaternion of norm " + format_value(q.norm()) + " (1 expected)");
      q.normalize();
    }
    M.topLeftCorner<3, 3>() = q.toRotationMatrix() * s.asDiagonal();
    M.topRightCorner<3, 1>() = t;
  }
  if (!M.allFinite()) throw ParseError(at + "non-finite transform");
  if ((M.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9) throw ParseError(at + "matrix is not affine (last row 0 0 0 1)");
  return M;
}

struct Instance {
  int mesh = -1;
  Eigen::Matrix4d T_model_node;  // into the model frame (T_model_gltf included)
};

std::vector<Instance> scene_instances(const tinygltf::Model& m, int scene, const std::string& at, std::size_t* nodes) {
  std::vector<char> reached(m.nodes.size(), 0);
  std::vector<Instance> out;
  std::vector<std::pair<int, Eigen::Matrix4d>> stack;  // iterative: a 10^6-deep chain must not overflow the stack
  const auto push = [&](int node, const Eigen::Matrix4d& parent, const std::string& from) {
    if (node < 0 || static_cast<std::size_t>(node) >= m.nodes.size())
      throw ParseError(at + from + " names node " + std::to_string(node) + ", which does not exist (" + std::to_string(m.nodes.size()) + ")");
    if (reached[static_cast<std::size_t>(node)])
      throw ParseError(at + from + " names node " + std::to_string(node) +
                       " a second time (a cycle, or a node with two parents: glTF nodes form a tree)");
    reached[static_cast<std::size_t>(node)] = 1;
    const std::string where = at + "node " + std::to_string(node) + ": ";
    stack.emplace_back(node, parent * local_matrix(m.nodes[static_cast<std::size_t>(node)], where));
  };
  for (int root : m.scenes[static_cast<std::size_t>(scene)].nodes) push(root, T_model_gltf(), "scene " + std::to_string(scene));
  while (!stack.empty()) {
    const auto [node, T] = stack.back();
    stack.pop_back();
    ++*nodes;
    const tinygltf::Node& n = m.nodes[static_cast<std::size_t>(node)];
    if (n.mesh >= 0) {
      if (static_cast<std::size_t>(n.mesh) >= m.meshes.size())
        throw ParseError(at + "node " + std::to_string(node) + " names mesh " + std::to_string(n.mesh) + ", which does not exist");
      out.push_back({n.mesh, T});
    }
    for (int child : n.children) push(child, T, "node " + std::to_string(node));
  }
  return out;
}

// ---- primitives.

// How many vertex references (indices, else positions) and positions a primitive has.
std::array<std::uint64_t, 2> primitive_counts(const tinygltf::Model& m, const tinygltf::Primitive& p, const std::string& at) {
  const auto pos = p.attributes.find("POSITION");
  if (pos == p.attributes.end()) throw ParseError(at + "no POSITION attribute");
  const auto check = [&](int acc) {
    if (acc < 0 || static_cast<std::size_t>(acc) >= m.accessors.size())
      throw ParseError(at + "accessor " + std::to_string(acc) + " does not exist (" + std::to_string(m.accessors.size()) + ")");
  };
  check(pos->second);
  if (p.indices >= 0) check(p.indices);
  const std::uint64_t positions = m.accessors[static_cast<std::size_t>(pos->second)].count;
  return {p.indices >= 0 ? m.accessors[static_cast<std::size_t>(p.indices)].count : positions, positions};
}

std::uint64_t triangles_of(int mode, std::uint64_t refs, const std::string& at) {
  switch (mode) {
    case TINYGLTF_MODE_TRIANGLES:
      if (refs % 3) throw ParseError(at + "TRIANGLES with " + std::to_string(refs) + " vertices (not a multiple of 3)");
      return refs / 3;
    case TINYGLTF_MODE_TRIANGLE_STRIP:
    case TINYGLTF_MODE_TRIANGLE_FAN: return refs >= 3 ? refs - 2 : 0;
    default: throw ParseError(at + "mode " + mode_name(mode) + " is not drawn (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN are)");
  }
}

std::vector<std::uint32_t> read_indices(const tinygltf::Model& m, const tinygltf::Primitive& p, std::size_t vertices,
                                        const std::string& at) {
  std::vector<std::uint32_t> idx;
  if (p.indices < 0) {
    idx.resize(vertices);
    for (std::size_t k = 0; k < vertices; ++k) idx[k] = static_cast<std::uint32_t>(k);
    return idx;
  }
  const tinygltf::Accessor& a = m.accessors[static_cast<std::size_t>(p.indices)];
  const std::string name = at + "indices (accessor " + std::to_string(p.indices) + "): ";
  if (a.type != TINYGLTF_TYPE_SCALAR) throw ParseError(name + "not SCALAR");
  const int bytes = component_bytes(a.componentType);
  if (a.componentType != TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE && a.componentType != TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT &&
      a.componentType != TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT)
    throw ParseError(name + component_name(a.componentType) + " (UNSIGNED_BYTE, _SHORT or _INT expected)");
  const View v = accessor_view(m, p.indices, 1, at);
  idx.resize(v.count);
  for (std::size_t k = 0; k < v.count; ++k) {
    const unsigned char* q = v.first + k * v.stride;
    std::uint32_t i = 0;
    if (bytes == 1) i = q[0];
    if (bytes == 2) { std::uint16_t s; std::memcpy(&s, q, 2); i = s; }   // little-endian host (x86-64, ARM64)
    if (bytes == 4) std::memcpy(&i, q, 4);
    if (i >= vertices)
      throw ParseError(name + "index " + std::to_string(i) + " at " + std::to_string(k) + " beyond the " + std::to_string(vertices) + " vertices");
    idx[k] = i;
  }
  return idx;
}

std::vector<Eigen::Vector3f> read_positions(const tinygltf::Model& m, int accessor, const Eigen::Matrix4d& T, const std::string& at) {
  const tinygltf::Accessor& a = m.accessors.at(static_cast<std::size_t>(accessor));
  const std::string name = at + "POSITION (accessor " + std::to_string(accessor) + "): ";
  if (a.type != TINYGLTF_TYPE_VEC3) throw ParseError(name + "not VEC3");
  if (a.componentType != TINYGLTF_COMPONENT_TYPE_FLOAT || a.normalized)
    throw ParseError(name + (a.normalized ? "normalized " : "") + component_name(a.componentType) +
                     " (quantized positions, KHR_mesh_quantization, are not supported: FLOAT expected)");
  const View v = accessor_view(m, accessor, 3, at);
  std::vector<Eigen::Vector3f> out(v.count);
  const Eigen::Affine3d A(T);
  for (std::size_t k = 0; k < v.count; ++k) {
    float f[3];
    std::memcpy(f, v.first + k * v.stride, sizeof f);
    const Eigen::Vector3d p(f[0], f[1], f[2]);
    if (!p.allFinite()) throw ParseError(name + "non-finite vertex " + std::to_string(k));
    const Eigen::Vector3d q = A * p;
    if (!(q.cwiseAbs().maxCoeff() <= 1e30)) throw ParseError(name + "vertex " + std::to_string(k) + " beyond 1e30 m after the node transforms");
    out[k] = q.cast<float>();
  }
  return out;
}

// The material's base colour as linear RGB albedo; kAlbedoUnset without a material.
Eigen::Vector3f material_albedo(const tinygltf::Model& m, int material, const LoadContext& ctx, MeshStats& st,
                                const std::string& at) {
  if (material < 0) return kAlbedoUnset;
  if (static_cast<std::size_t>(material) >= m.materials.size())
    throw ParseError(at + "material " + std::to_string(material) + " does not exist (" + std::to_string(m.materials.size()) + ")");
  const tinygltf::PbrMetallicRoughness& pbr = m.materials[static_cast<std::size_t>(material)].pbrMetallicRoughness;
  const std::string name = at + "material " + std::to_string(material) + ": ";
  if (pbr.baseColorFactor.size() != 4) throw ParseError(name + "baseColorFactor must have 4 numbers");
  Eigen::Vector3d c(pbr.baseColorFactor[0], pbr.baseColorFactor[1], pbr.baseColorFactor[2]);
  if (!(c.minCoeff() >= 0 && c.maxCoeff() <= 1)) throw ParseError(name + "baseColorFactor outside [0, 1]");
  const int tex = pbr.baseColorTexture.index;
  if (tex >= 0) {
    const int source = static_cast<std::size_t>(tex) < m.textures.size() ? m.textures[static_cast<std::size_t>(tex)].source : -1;
    const auto mean = ctx.image_mean.find(source);
    if (mean != ctx.image_mean.end()) {
      c = c.cwiseProduct(mean->second);
      ++st.textures_averaged;
    } else {
      ++st.textures_ignored;
    }
  }
  return c.cast<float>();
}

// One primitive of one node instance appended to the mesh.
void append_primitive(const tinygltf::Model& m, const tinygltf::Primitive& p, const Eigen::Matrix4d& T, const LoadContext& ctx,
                      Mesh& out, MeshStats& st, const std::string& at) {
  const int pos = p.attributes.at("POSITION");
  const std::vector<Eigen::Vector3f> verts = read_positions(m, pos, T, at);
  const std::vector<std::uint32_t> idx = read_indices(m, p, verts.size(), at);
  const Eigen::Vector3f albedo = material_albedo(m, p.material, ctx, st, at);
  const bool mirrored = T.topLeftCorner<3, 3>().determinant() < 0;  // glTF: a mirroring node flips the winding
  const auto base = static_cast<std::uint32_t>(out.vertices.size());
  out.vertices.insert(out.vertices.end(), verts.begin(), verts.end());
  const auto add = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c) {
    if (mirrored) std::swap(b, c);
    out.triangles.push_back({base + a, base + b, base + c});
    out.albedo_rgb.push_back(albedo);
  };
  const int mode = p.mode < 0 ? TINYGLTF_MODE_TRIANGLES : p.mode;
  if (mode == TINYGLTF_MODE_TRIANGLES)
    for (std::size_t k = 0; k + 2 < idx.size(); k += 3) add(idx[k], idx[k + 1], idx[k + 2]);
  else if (mode == TINYGLTF_MODE_TRIANGLE_STRIP)
    for (std::size_t k = 0; k + 2 < idx.size(); ++k)
      k % 2 ? add(idx[k + 1], idx[k], idx[k + 2]) : add(idx[k], idx[k + 1], idx[k + 2]);
  else
    for (std::size_t k = 1; k + 1 < idx.size(); ++k) add(idx[0], idx[k], idx[k + 1]);
  ++st.primitives;
}

// Loads the file into tinygltf's model: our file system, our image loader, our GLB check.
void load(const std::string& path, const GltfOptions& o, LoadContext& ctx, tinygltf::Model& model, MeshStats& st) {
  const auto bytes = read_regular_file<std::vector<std::uint8_t>>(path, o.max_file_bytes, "glTF model");
  std::error_code ec;
  ctx.root = fs::weakly_canonical(fs::absolute(path, ec).parent_path(), ec);
  if (ec) throw IoError("glTF model '" + path + "': cannot resolve its folder: " + ec.message());
  ctx.budget_bytes = o.max_file_bytes - bytes.size();
  ctx.max_texture_pixels = o.max_texture_pixels;
  tinygltf::TinyGLTF loader;
  loader.SetFsCallbacks({&fs_exists, &fs_expand, &fs_read, &fs_write, &ctx});
  loader.SetImageLoader(&image_loader, &ctx);
  std::string err, warn;
  const bool binary = bytes.size() >= 4 && std::memcmp(bytes.data(), "glTF", 4) == 0;
  st.format = binary ? "glb" : "gltf";
  bool ok = false;
  if (binary) {
    check_glb(bytes, path);
    std::uint32_t json_bytes = 0;
    std::memcpy(&json_bytes, bytes.data() + 12, 4);  // chunk 0, inside the file (check_glb)
    check_json_depth(bytes.data() + 20, json_bytes, path);
    ok = loader.LoadBinaryFromMemory(&model, &err, &warn, bytes.data(), static_cast<unsigned>(bytes.size()), ctx.root.string());
  } else {
    check_json_depth(bytes.data(), bytes.size(), path);
    ok = loader.LoadASCIIFromString(&model, &err, &warn, reinterpret_cast<const char*>(bytes.data()),
                                    static_cast<unsigned>(bytes.size()), ctx.root.string());
  }
  // A refused URI wins: tinygltf would only say "File not found".
  if (!ctx.refusal.empty()) throw IoError(path + ": " + ctx.refusal);
  while (!err.empty() && (err.back() == '\n' || err.back() == ' ')) err.pop_back();
  for (char& c : err)
    if (c == '\n') c = ';';
  if (!ok && err.find("File not found") != std::string::npos) throw IoError(path + ": " + err);
  if (!ok) throw ParseError(path + ": not a readable glTF 2.0 file: " + (err.empty() ? "tinygltf gave no reason" : err));
  if (!model.extensionsRequired.empty()) {
    std::string names;
    for (const auto& e : model.extensionsRequired) names += (names.empty() ? "" : ", ") + e;
    throw ParseError(path + ": requires the extension(s) " + names + ", which this build does not read");
  }
}

// Images inside bufferViews, decoded now that their view is checked (see image_loader).
void average_view_images(const tinygltf::Model& m, LoadContext& ctx) {
  for (std::size_t k = 0; k < m.images.size(); ++k) {
    const tinygltf::Image& img = m.images[k];
    if (img.bufferView < 0) continue;
    const tinygltf::BufferView& bv = m.bufferViews.at(static_cast<std::size_t>(img.bufferView));  // index checked by tinygltf
    const std::vector<unsigned char>& data = m.buffers.at(static_cast<std::size_t>(bv.buffer)).data;
    if (bv.byteOffset > data.size() || bv.byteLength > data.size() - bv.byteOffset || bv.byteLength == 0) {
      continue;
    }
    average_image(ctx, static_cast<int>(k), data.data() + bv.byteOffset, bv.byteLength);
  }
}

}  // namespace

void GltfOptions::validate() const {
  if (max_file_bytes == 0 || max_file_bytes > 0xFFFFFFFFull)
    throw InvalidArgument("glTF max_file_bytes must be in [1, 2^32 - 1] (tinygltf's limit), got " + std::to_string(max_file_bytes));
  if (max_triangles == 0 || max_triangles > 0xFFFFFFFFull / 3)
    throw InvalidArgument("glTF max_triangles must be in [1, 2^32 / 3], got " + std::to_string(max_triangles));
  if (max_texture_pixels == 0) throw InvalidArgument("glTF max_texture_pixels must be positive");
}

Eigen::Matrix4d T_model_gltf() {
  Eigen::Matrix4d T = Eigen::Matrix4d::Zero();
  T(0, 0) = 1;   // x -> x
  T(2, 1) = 1;   // y (up) -> z
  T(1, 2) = -1;  // z (front) -> -y
  T(3, 3) = 1;
  return T;
}

Mesh read_gltf(const std::string& path, const GltfOptions& o, MeshStats* stats) {
  o.validate();
  LoadContext ctx;
  tinygltf::Model model;
  MeshStats st;
  load(path, o, ctx, model, st);
  const std::string at = path + ": ";
  if (model.scenes.empty()) throw ParseError(at + "no scene (nothing to draw)");
  const int scene = model.defaultScene >= 0 ? model.defaultScene : 0;
  if (static_cast<std::size_t>(scene) >= model.scenes.size())
    throw ParseError(at + "default scene " + std::to_string(scene) + " does not exist (" + std::to_string(model.scenes.size()) + ")");
  st.scene = scene;
  st.materials = model.materials.size();
  const std::vector<Instance> instances = scene_instances(model, scene, at, &st.nodes);
  // The bomb check: every instance's triangles and vertices counted from the accessors, before
  // any is read (a triangle list never needs more than 3 vertices per triangle).
  std::uint64_t triangles = 0, vertices = 0;
  for (const Instance& in : instances) {
    const tinygltf::Mesh& mesh = model.meshes[static_cast<std::size_t>(in.mesh)];
    for (std::size_t k = 0; k < mesh.primitives.size(); ++k) {
      const std::string where = at + "mesh " + std::to_string(in.mesh) + " primitive " + std::to_string(k) + ": ";
      const tinygltf::Primitive& p = mesh.primitives[k];
      const auto [refs, positions] = primitive_counts(model, p, where);
      triangles += triangles_of(p.mode < 0 ? TINYGLTF_MODE_TRIANGLES : p.mode, refs, where);
      vertices += positions;
      if (triangles > o.max_triangles || vertices > 3 * o.max_triangles)
        throw LimitExceeded("max_triangles", at + "more than " + std::to_string(o.max_triangles) + " triangles (or 3 x as many vertices) over the scene's " +
                              std::to_string(instances.size()) + " mesh instances (the limit; refused before reading them)");
    }
  }
  average_view_images(model, ctx);
  Mesh out;
  out.triangles.reserve(static_cast<std::size_t>(triangles));
  out.albedo_rgb.reserve(static_cast<std::size_t>(triangles));
  for (const Instance& in : instances) {
    const tinygltf::Mesh& mesh = model.meshes[static_cast<std::size_t>(in.mesh)];
    for (std::size_t k = 0; k < mesh.primitives.size(); ++k)
      append_primitive(model, mesh.primitives[k], in.T_model_node, ctx, out, st,
                       at + "mesh " + std::to_string(in.mesh) + " primitive " + std::to_string(k) + ": ");
  }
  st.degenerate_dropped = drop_degenerate(out);
  st.triangles = out.triangles.size();
  if (stats) *stats = st;
  return out;
}

}  // namespace skyshade::runtime
