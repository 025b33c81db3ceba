#pragma once
// Shading of the virtual model from one sky frame (docs/RUNTIME.md "Shading"): irradiance
// (lux per channel) on a surface of normal n at point p.
//   kSunSH9 (default): the sun as a directional light at its true direction, shadowed by
//     ray casts against the model (self-shadowing), plus Ramamoorthi & Hanrahan's (2001)
//     9-term SH irradiance of the sky without the sun.
//   kSH9: the sun folded into the SH9 (no shadows): what SH9 alone costs on a clear day.
//   kSixLightsLsq / kSixLightsNaive: the paper's six directional lights along +-E, +-N, +-U,
//     sun and sky folded in; intensities by non-negative least squares over the sphere of
//     normals, or naively the irradiance on a surface facing each axis (no shadows).
// SH9 = luminance's one basis (luminance/sh9.hpp, docs/LUMINANCE.md): real SH l <= 2 in ENU, order
// Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22 of (x, y, z), coefficients = integral of L * Y_k.
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/sh9.hpp"
#include "skyshade/luminance/sky.hpp"
#include "skyshade/runtime/mesh.hpp"

namespace skyshade::runtime {

class RayCaster;

// The basis, its projection and its irradiance are luminance's (the one SH9 of the project).
using luminance::sh9_basis;
using luminance::sh9_irradiance;
using luminance::zero_sh9;

enum class ShadingMethod { kSunSH9, kSH9, kSixLightsLsq, kSixLightsNaive };
std::string_view to_string(ShadingMethod method);
ShadingMethod shading_method_from_string(std::string_view name);  // InvalidArgument

// The light of one frame, in the forms the methods need.
struct SkyLighting {
  std::array<Eigen::Vector3d, 9> sh9_sky = zero_sh9();  // sky without the sun
  bool sun_visible = false;
  Eigen::Vector3d sun_dir_enu = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d sun_rgb_lux = Eigen::Vector3d::Zero();  // direct normal illuminance per channel
  std::vector<Eigen::Vector3d> cell_dir_enu;              // the dome's cells as point lights
  std::vector<Eigen::Vector3d> cell_S_rgb;                // lux per channel
  // InvalidArgument: non-finite or negative values, non-unit directions, size mismatch.
  void validate() const;
  // The luminance module's sky (SH9, the sun, the cells); validated.
  static SkyLighting from(const luminance::Sky& sky);
  // Reference irradiance of the cells as point lights (+ the sun when with_sun), unshadowed.
  Eigen::Vector3d cells_irradiance(const Eigen::Vector3d& n, bool with_sun) const;
};

// Six directional lights along +E, -E, +N, -N, +U, -U (the paper's virtual lights); each
// intensity is the illuminance it gives a surface facing it.
struct SixLights {
  static const std::array<Eigen::Vector3d, 6>& axes();
  std::array<Eigen::Vector3d, 6> intensity_rgb = [] {
    std::array<Eigen::Vector3d, 6> a;
    for (auto& v : a) v.setZero();
    return a;
  }();
  Eigen::Vector3d irradiance(const Eigen::Vector3d& n) const;
};
// Naive: intensity k = irradiance of sky + sun (cells) on a surface facing axis k.
SixLights fit_six_lights_naive(const SkyLighting& light);
// Non-negative least squares of sum_k I_k max(0, n.a_k) against the cells' irradiance (sky +
// sun) over `normals` Fibonacci-distributed normals, per channel; exact NNLS by trying every
// support (2^6 subsets) of the 6 x 6 normal equations.
SixLights fit_six_lights_lsq(const SkyLighting& light, int normals = 4096);

// Fibonacci points on the unit sphere (n >= 1): near-uniform normals for fits and benchmarks.
std::vector<Eigen::Vector3d> fibonacci_sphere(int n);

struct ShadingOptions {
  ShadingMethod method = ShadingMethod::kSunSH9;
  bool sun_shadows = true;  // kSunSH9: ray-cast self-shadowing (needs a RayCaster)
  int lsq_normals = 4096;   // kSixLightsLsq
  bool clamp_negative = true;  // SH9 ringing below 0 facing away from the sky -> 0
  void validate() const;       // InvalidArgument
};

struct ShadingStats {
  std::size_t points = 0, degenerate = 0;  // degenerate: zero / non-finite normal -> irradiance 0
  std::size_t sun_rays = 0, sun_shadowed = 0;
  double ms_fit = 0, ms_shade = 0;
};

class Shader {
 public:
  // Validates both; fits the six lights once for those methods.
  Shader(const SkyLighting& light, const ShadingOptions& options = {});
  const ShadingOptions& options() const { return options_; }
  const SixLights& six_lights() const { return six_; }
  double ms_fit() const { return ms_fit_; }

  // Unshadowed irradiance (lux per channel) on a surface of normal n (need not be unit).
  // Zero-length or non-finite n: 0.
  Eigen::Vector3d irradiance(const Eigen::Vector3d& n) const;
  // Points with normals (ENU): out[k] = irradiance, the sun's term dropped where the ray from
  // points[k] (lifted along the normal) toward the sun hits `occluders` (may be null: no
  // shadows). Never NaN: degenerate normals give 0 and are counted.
  void shade(const std::vector<Eigen::Vector3f>& points, const std::vector<Eigen::Vector3f>& normals,
             const RayCaster* occluders, std::vector<Eigen::Vector3f>* out_rgb, ShadingStats* stats = nullptr) const;

 private:
  SkyLighting light_;
  ShadingOptions options_;
  SixLights six_{};
  std::array<Eigen::Vector3d, 9> sh_all_ = zero_sh9();  // kSH9: sky + sun
  double ms_fit_ = 0;
};

// The model un-shared into 3 corners per triangle (flat normals), each corner shaded at a
// point pulled 1e-3 of the way toward the triangle's centroid (so the sun's ray does not start
// on an edge it shares with a neighbour). Zero-area triangles keep their corners, shaded 0.
struct ShadedMesh {
  std::vector<Eigen::Vector3f> positions;       // ENU, 3 per triangle
  std::vector<Eigen::Vector3f> normals;         // unit face normal per corner (0 if degenerate)
  std::vector<Eigen::Vector3f> irradiance_rgb;  // lux per corner
  ShadingStats stats;
};
ShadedMesh shade_mesh(const Mesh& mesh_enu, const Shader& shader, const RayCaster* occluders);

// The display value per corner: albedo x irradiance / white_lux, per channel, with each
// triangle's own albedo (Mesh::albedo_rgb: a glTF material's base colour) and default_albedo
// (grey, [0, 1]) where it has none. white_lux = 0 gives black. InvalidArgument on sizes that
// disagree or values out of range.
std::vector<Eigen::Vector3f> display_colours(const ShadedMesh& shaded, const Mesh& mesh, double default_albedo, double white_lux);

}  // namespace skyshade::runtime
