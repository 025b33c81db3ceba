#pragma once
// Triangle meshes for the bake and the render: an OBJ reader (v/f only), glTF 2.0 through
// tinygltf (runtime/gltf_mesh.hpp), and a procedural test building.
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include <Eigen/Core>
#include <vector>

namespace skyshade::runtime {

// A triangle's albedo where the file gives none: the renderer's default (--albedo, 0.6) applies.
inline const Eigen::Vector3f kAlbedoUnset{-1.0f, -1.0f, -1.0f};

struct Mesh {
  std::vector<Eigen::Vector3f> vertices;               // metres, in the mesh's own frame
  std::vector<std::array<std::uint32_t, 3>> triangles;  // indices into vertices
  // Empty (no materials: every triangle takes the renderer's default), or one linear RGB albedo
  // in [0, 1] per triangle, kAlbedoUnset (negative) where that triangle's file gave none.
  std::vector<Eigen::Vector3f> albedo_rgb;
  bool empty() const { return triangles.empty(); }
  bool has_albedo() const { return !albedo_rgb.empty(); }
  // Triangle t's albedo, `fallback` where unset.
  Eigen::Vector3f albedo(std::size_t t, float fallback) const;
  // Appends another mesh (indices shifted; albedo kept, unset where one side had none).
  void append(const Mesh& other);
  // Axis-aligned bounds of the vertices used by triangles; empty mesh -> min > max.
  void bounds(Eigen::Vector3d& min, Eigen::Vector3d& max) const;
};

// What a model reader found (OBJ, glTF or procedural).
struct MeshStats {
  std::string format;                       // "obj", "gltf", "glb", "procedural"
  std::size_t faces = 0;                    // OBJ: f lines
  std::size_t triangles = 0;                // kept after triangulation and the degenerate drop
  std::size_t degenerate_dropped = 0;       // zero-area triangles (area <= 1e-12 of bbox^2)
  std::size_t lines_ignored = 0;            // OBJ: vt, vn, o, g, s, usemtl, mtllib, l, ...
  std::size_t primitives = 0;               // glTF: primitive instances drawn (per node)
  std::size_t nodes = 0;                    // glTF: nodes of the scene visited
  std::size_t materials = 0;                // glTF: materials in the file
  std::size_t textures_averaged = 0;        // glTF: base colour textures folded in as their mean
  std::size_t textures_ignored = 0;         // glTF: base colour textures not decodable: factor only
  int scene = -1;                           // glTF: the scene read (its default, else 0)
};
using ObjStats = MeshStats;

// Drops zero-area triangles (area <= 1e-12 x bbox diagonal^2, so millimetre and kilometre
// models are treated alike; they cast no shadow and some BVH builders dislike them) and their
// albedo; returns how many.
std::size_t drop_degenerate(Mesh& mesh);

// Parses Wavefront OBJ text: 'v x y z [w]' and 'f a b c ...' (a, a/t, a/t/n, a//n; negative
// indices count back from the last vertex read), polygons fan-triangulated, '#' comments.
// `name` appears in messages ("file:line: ..."). Throws ParseError on a non-finite or
// malformed vertex, an index out of range, a face with fewer than 3 vertices.
Mesh parse_obj(std::string_view text, const std::string& name, ObjStats* stats = nullptr);
// Reads a file (IoError when it cannot be read) and parses it.
Mesh read_obj(const std::string& path, ObjStats* stats = nullptr);
// Any model file by its extension (case-insensitive): .obj (read_obj), .gltf and .glb
// (read_gltf, runtime/gltf_mesh.hpp); InvalidArgument naming the file for anything else.
Mesh read_model(const std::string& path, MeshStats* stats = nullptr);
// Writes v/f lines (for tests and inspection). Throws IoError.
void write_obj(const std::string& path, const Mesh& mesh);

// Transforms every vertex: p_a = T_a_b * p_b (4x4 affine); albedo kept.
Mesh transformed(const Mesh& mesh, const Eigen::Matrix4d& T_a_b);

// An axis-aligned closed box (12 triangles, outward normals).
Mesh box_mesh(const Eigen::Vector3d& min, const Eigen::Vector3d& max);

// A test building without files: a pagoda of `storeys` stacked boxes with overhanging roof
// slabs and `columns` x `columns` pillars under the first roof; origin at the centre of its
// footprint on the ground, z up, metres. About 12 * (2 * storeys + columns^2 + 1) triangles
// before the subdivision of each face into `subdivision`^2 quads (2 triangles each).
struct PagodaOptions {
  int storeys = 5;
  double base_width_m = 12;
  double storey_height_m = 3.5;
  int columns = 4;
  int subdivision = 4;  // per face, to make a few thousand triangles
  void validate() const;
};
Mesh procedural_pagoda(const PagodaOptions& options = {});

}  // namespace skyshade::runtime
