#pragma once
// The scene file (docs/RUNTIME.md): the virtual model and where it stands, the shadowing
// planes, and optional proxy geometry of the real site that already blocks the sky.
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::runtime {

struct Scene {
  Mesh model;                      // in the model frame
  Eigen::Matrix4d T_enu_model = Eigen::Matrix4d::Identity();
  std::vector<ShadowPlane> planes;
  Mesh proxy_enu;                  // real geometry, already in ENU; may be empty
  std::string model_source;        // "path.obj", "path.gltf", "path.glb" or "procedural:pagoda", for the record
  MeshStats model_stats, proxy_stats;

  Mesh model_enu() const { return transformed(model, T_enu_model); }
  // Throws InvalidArgument: no planes, a bad plane, duplicate plane names, T not affine.
  void validate() const;
};

// The axis-aligned bounds of the mesh's triangles; empty for an empty mesh.
Eigen::AlignedBox3d bounding_box(const Mesh& mesh);

// Reads a scene file; relative paths in it are relative to the file's folder.
// IoError (unreadable), ParseError (bad JSON, wrong format, a field of the wrong type),
// InvalidArgument (values out of range).
Scene read_scene(const std::string& path);
// From JSON text; `base_dir` resolves relative paths, `name` appears in messages.
Scene parse_scene(const std::string& json_text, const std::string& base_dir, const std::string& name);

// Rodrigues vector (rad) + translation (m) -> 4x4 (docs/CONVENTIONS.md 'rt').
Eigen::Matrix4d matrix_from_rt(const Eigen::Vector3d& r, const Eigen::Vector3d& t);

}  // namespace skyshade::runtime
