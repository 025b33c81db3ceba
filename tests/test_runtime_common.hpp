#pragma once
// Small scenes shared by the runtime tests: a box over a ground plane.
#include <string>

#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/scene.hpp"

namespace skyshade::runtime::test {

inline ShadowPlane ground_plane(double half_m, double texel_m, const std::string& name = "ground") {
  ShadowPlane p;
  p.name = name;
  p.origin_enu = {-half_m, -half_m, 0};
  p.size_m = {2 * half_m, 2 * half_m};
  p.texel_m = texel_m;
  return p;
}

// A box [lo, hi] over a square ground plane centred on the origin.
inline Scene box_scene(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double half_m, double texel_m) {
  Scene s;
  s.model = box_mesh(lo, hi);
  s.planes.push_back(ground_plane(half_m, texel_m));
  return s;
}

inline SkyFrame dark_sky(const luminance::Dome& dome) {
  SkyFrame f;
  f.dome_spec = dome.spec();
  f.S_rgb.assign(dome.size(), {0, 0, 0});
  return f;
}

}  // namespace skyshade::runtime::test
