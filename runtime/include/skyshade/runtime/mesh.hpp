#pragma once
// Triangle meshes for the bake: an OBJ reader (v/f only) and a procedural test building.
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include <Eigen/Core>
#include <vector>

namespace skyshade::runtime {

struct Mesh {
  std::vector<Eigen::Vector3f> vertices;               // metres, in the mesh's own frame
  std::vector<std::array<std::uint32_t, 3>> triangles;  // indices into vertices
  bool empty() const { return triangles.empty(); }
  // Appends another mesh (indices shifted).
  void append(const Mesh& other);
  // Axis-aligned bounds of the vertices used by triangles; empty mesh -> min > max.
  void bounds(Eigen::Vector3d& min, Eigen::Vector3d& max) const;
};

struct ObjStats {
  std::size_t faces = 0;                    // f lines
  std::size_t triangles = 0;                // kept after fan triangulation
  std::size_t degenerate_dropped = 0;       // zero-area triangles (area <= 1e-12 of bbox^2)
  std::size_t lines_ignored = 0;            // vt, vn, o, g, s, usemtl, mtllib, l, ...
};

// Parses Wavefront OBJ text: 'v x y z [w]' and 'f a b c ...' (a, a/t, a/t/n, a//n; negative
// indices count back from the last vertex read), polygons fan-triangulated, '#' comments.
// `name` appears in messages ("file:line: ..."). Throws ParseError on a non-finite or
// malformed vertex, an index out of range, a face with fewer than 3 vertices.
Mesh parse_obj(std::string_view text, const std::string& name, ObjStats* stats = nullptr);
// Reads a file (IoError when it cannot be read) and parses it.
Mesh read_obj(const std::string& path, ObjStats* stats = nullptr);
// Writes v/f lines (for tests and inspection). Throws IoError.
void write_obj(const std::string& path, const Mesh& mesh);

// Transforms every vertex: p_a = T_a_b * p_b (4x4 affine).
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
