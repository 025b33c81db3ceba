#pragma once
// glTF 2.0 models (.gltf with external or data-URI buffers, .glb) through Debian's tinygltf
// (docs/RUNTIME.md "Models"): the default scene's node tree (matrix or TRS per node), every
// mesh primitive of mode TRIANGLES (strips and fans converted; points and lines refused by
// name), and each material's base colour as the triangles' albedo. Hostile files (missing or
// escaping URIs, accessors beyond their buffers, indices beyond the vertices, non-finite values,
// node cycles, triangle bombs) are refused with the file and the reason.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <string>

#include <Eigen/Core>

#include "skyshade/base/resource_limits.hpp"
#include "skyshade/runtime/mesh.hpp"

namespace skyshade::runtime {

struct GltfOptions {
  // The .gltf/.glb and every file it loads (buffers, images), together.
  std::uint64_t max_file_bytes = std::min<std::uint64_t>(file_size_cap(std::uint64_t{1} << 30), 0xFFFFFFFFull);
  // Over every node instance of every primitive, counted from the accessors before anything is
  // read (a small file can instance one mesh 10^4 times).
  std::uint64_t max_triangles = resource_limits().max_triangles;
  // A base colour texture larger than this is not decoded (its factor alone is used, counted).
  std::uint64_t max_texture_pixels = std::uint64_t{1} << 25;
  void validate() const;  // InvalidArgument
};

// glTF's axes (y up, +z the model's front, metres) into the model frame (z up, like ENU):
// x -> x, y -> z, z -> -y. A model exported facing +z faces -y (south, under an identity
// T_enu_model); Blender's glTF importer uses the same mapping.
Eigen::Matrix4d T_model_gltf();

// Reads the file (by content: "glTF" magic = binary). Vertices in the model frame
// (T_model_gltf * the node's world transform * POSITION). albedo_rgb: the primitive's material's
// baseColorFactor (linear RGB) times its base colour texture's mean colour (sRGB decoded) when
// there is one; kAlbedoUnset for primitives without a material. IoError (unreadable, missing or
// too large files), ParseError (malformed content), InvalidArgument (over the limits).
Mesh read_gltf(const std::string& path, const GltfOptions& options = {}, MeshStats* stats = nullptr);

}  // namespace skyshade::runtime
