#pragma once
// Occlusion queries against a triangle mesh (Embree 3). The RTCDevice and RTCScene live in one
// RAII owner each (src/ray_caster.cpp); this header does not expose Embree.
#include <cstddef>
#include <cstdint>
#include <memory>

#include <Eigen/Core>

#include "skyshade/runtime/mesh.hpp"

namespace skyshade::runtime {

class RayCaster {
 public:
  // The mesh is in the frame rays are given in (ENU). An empty mesh is valid: nothing occludes.
  explicit RayCaster(const Mesh& mesh_enu);
  ~RayCaster();
  RayCaster(RayCaster&&) noexcept;
  RayCaster& operator=(RayCaster&&) noexcept;

  bool empty() const;
  std::size_t triangles() const;
  // Offset (m) to lift ray origins off a receiving surface: scale-aware, 2^-17 of the larger
  // of the scene's extent and its distance from the origin (float precision of its
  // coordinates), at least 1e-6 m.
  double ray_offset_m() const;

  // One ray: true when [origin + tnear d, origin + tfar d] hits a triangle.
  bool occluded(const Eigen::Vector3f& origin, const Eigen::Vector3f& dir, float tnear = 0,
                float tfar = 1e30f) const;
  // n rays at once (packets of 16 inside); ox..dz are n-element arrays, hit[k] = 1 or 0.
  void occluded_batch(std::size_t n, const float* ox, const float* oy, const float* oz, const float* dx,
                      const float* dy, const float* dz, float tnear, std::uint8_t* hit) const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Sets flush-to-zero and denormals-are-zero on the calling thread (Embree's advice: denormals
// slow traversal by orders of magnitude). Call at the start of every tracing thread.
void set_flush_denormals();

}  // namespace skyshade::runtime
