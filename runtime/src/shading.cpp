#include "skyshade/runtime/shading.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <string>

#include <Eigen/Dense>

#include "skyshade/error.hpp"
#include "skyshade/runtime/ray_caster.hpp"

namespace skyshade::runtime {

namespace {
constexpr double kPi = std::numbers::pi;
bool finite_nonneg(const Eigen::Vector3d& v) { return v.allFinite() && v.minCoeff() >= 0; }
bool unit(const Eigen::Vector3d& v) { return v.allFinite() && std::abs(v.norm() - 1) <= 1e-6; }
}  // namespace

std::string_view to_string(ShadingMethod m) {
  switch (m) {
    case ShadingMethod::kSunSH9: return "sun+sh9";
    case ShadingMethod::kSH9: return "sh9";
    case ShadingMethod::kSixLightsLsq: return "six-lsq";
    case ShadingMethod::kSixLightsNaive: return "six-naive";
  }
  return "?";
}

ShadingMethod shading_method_from_string(std::string_view s) {
  for (ShadingMethod m : {ShadingMethod::kSunSH9, ShadingMethod::kSH9, ShadingMethod::kSixLightsLsq,
                          ShadingMethod::kSixLightsNaive})
    if (s == to_string(m)) return m;
  throw InvalidArgument("shading method must be sun+sh9, sh9, six-lsq or six-naive, got '" + std::string(s) + "'");
}

void SkyLighting::validate() const {
  for (std::size_t k = 0; k < 9; ++k)
    if (!sh9_sky[k].allFinite()) throw InvalidArgument("sh9[" + std::to_string(k) + "] is not finite");
  if (!finite_nonneg(sun_rgb_lux))
    throw InvalidArgument("sun illuminance must be finite and >= 0, got " + format_value(sun_rgb_lux.minCoeff()));
  if (sun_visible && !unit(sun_dir_enu)) throw InvalidArgument("sun direction is not a unit vector");
  if (cell_dir_enu.size() != cell_S_rgb.size())
    throw InvalidArgument("cells: " + std::to_string(cell_dir_enu.size()) + " directions but " +
                          std::to_string(cell_S_rgb.size()) + " S_rgb");
  for (std::size_t i = 0; i < cell_dir_enu.size(); ++i) {
    if (!unit(cell_dir_enu[i])) throw InvalidArgument("cell " + std::to_string(i) + " direction is not a unit vector");
    if (!finite_nonneg(cell_S_rgb[i]))
      throw InvalidArgument("cell " + std::to_string(i) + " S_rgb must be finite and >= 0, got " +
                            format_value(cell_S_rgb[i].minCoeff()) + " (min)");
  }
}

SkyLighting SkyLighting::from(const luminance::Sky& sky) {
  SkyLighting l;
  l.sh9_sky = sky.sh9;
  l.sun_visible = sky.sun.visible && sky.sun.illuminance_lux > 0;
  l.sun_dir_enu = sky.sun.dir_enu;
  if (l.sun_visible) l.sun_rgb_lux = Eigen::Vector3d::Constant(sky.sun.illuminance_lux);
  l.cell_dir_enu = sky.cell_dir_enu;
  l.cell_S_rgb = sky.S_rgb;
  l.validate();
  return l;
}

Eigen::Vector3d SkyLighting::cells_irradiance(const Eigen::Vector3d& n, bool with_sun) const {
  Eigen::Vector3d e = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < cell_dir_enu.size(); ++i) e += std::max(0.0, n.dot(cell_dir_enu[i])) * cell_S_rgb[i];
  if (with_sun && sun_visible) e += std::max(0.0, n.dot(sun_dir_enu)) * sun_rgb_lux;
  return e;
}

const std::array<Eigen::Vector3d, 6>& SixLights::axes() {
  static const std::array<Eigen::Vector3d, 6> a = {Eigen::Vector3d(1, 0, 0), Eigen::Vector3d(-1, 0, 0),
                                                   Eigen::Vector3d(0, 1, 0), Eigen::Vector3d(0, -1, 0),
                                                   Eigen::Vector3d(0, 0, 1), Eigen::Vector3d(0, 0, -1)};
  return a;
}

Eigen::Vector3d SixLights::irradiance(const Eigen::Vector3d& n) const {
  Eigen::Vector3d e = Eigen::Vector3d::Zero();
  for (std::size_t k = 0; k < 6; ++k) e += std::max(0.0, n.dot(axes()[k])) * intensity_rgb[k];
  return e;
}

std::vector<Eigen::Vector3d> fibonacci_sphere(int n) {
  if (n < 1) throw InvalidArgument("fibonacci_sphere: n must be >= 1, got " + std::to_string(n));
  std::vector<Eigen::Vector3d> v;
  v.reserve(static_cast<std::size_t>(n));
  const double golden = kPi * (3 - std::sqrt(5.0));
  for (int k = 0; k < n; ++k) {
    const double z = 1 - (2 * k + 1.0) / n, r = std::sqrt(std::max(0.0, 1 - z * z)), phi = golden * k;
    v.emplace_back(r * std::cos(phi), r * std::sin(phi), z);
  }
  return v;
}

SixLights fit_six_lights_naive(const SkyLighting& light) {
  light.validate();
  SixLights s;
  for (std::size_t k = 0; k < 6; ++k) s.intensity_rgb[k] = light.cells_irradiance(SixLights::axes()[k], true);
  return s;
}

SixLights fit_six_lights_lsq(const SkyLighting& light, int normals) {
  light.validate();
  if (normals < 6 || normals > 10000000) throw InvalidArgument("lsq normals must be in [6, 1e7], got " + std::to_string(normals));
  const std::vector<Eigen::Vector3d> ns = fibonacci_sphere(normals);
  // Normal equations G x = b; the target is scaled by its largest value so S of 1e9 and of 1
  // solve the same (well-conditioned) system.
  Eigen::Matrix<double, 6, 6> G = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 3> b = Eigen::Matrix<double, 6, 3>::Zero();
  std::vector<Eigen::Vector3d> target(ns.size());
  double scale = 0;
  for (std::size_t k = 0; k < ns.size(); ++k) {
    target[k] = light.cells_irradiance(ns[k], true);
    scale = std::max(scale, target[k].maxCoeff());
  }
  SixLights out;
  if (!(scale > 0)) return out;  // night: all zero
  for (std::size_t k = 0; k < ns.size(); ++k) {
    Eigen::Matrix<double, 6, 1> a;
    for (int j = 0; j < 6; ++j) a[j] = std::max(0.0, ns[k].dot(SixLights::axes()[static_cast<std::size_t>(j)]));
    G += a * a.transpose();
    b += a * (target[k] / scale).transpose();
  }
  for (int c = 0; c < 3; ++c) {
    // NNLS: the optimum is the unconstrained LS on its support; try all 63 supports, keep the
    // feasible one with the least residual (residual up to the constant y'y: x'Gx - 2 x'b).
    double best = 0;  // empty support: x = 0
    Eigen::Matrix<double, 6, 1> best_x = Eigen::Matrix<double, 6, 1>::Zero();
    for (unsigned mask = 1; mask < 64; ++mask) {
      std::array<int, 6> idx{};
      int m = 0;
      for (int j = 0; j < 6; ++j)
        if (mask & (1u << j)) idx[static_cast<std::size_t>(m++)] = j;
      Eigen::MatrixXd Gs(m, m);
      Eigen::VectorXd bs(m);
      for (int r = 0; r < m; ++r) {
        bs[r] = b(idx[static_cast<std::size_t>(r)], c);
        for (int q = 0; q < m; ++q) Gs(r, q) = G(idx[static_cast<std::size_t>(r)], idx[static_cast<std::size_t>(q)]);
      }
      const Eigen::VectorXd xs = Gs.ldlt().solve(bs);
      if (!xs.allFinite() || xs.minCoeff() < 0) continue;
      const double res = xs.dot(Gs * xs) - 2 * xs.dot(bs);
      if (res < best) {
        best = res;
        best_x.setZero();
        for (int r = 0; r < m; ++r) best_x[idx[static_cast<std::size_t>(r)]] = xs[r];
      }
    }
    for (std::size_t j = 0; j < 6; ++j) out.intensity_rgb[j][c] = best_x[static_cast<int>(j)] * scale;
  }
  return out;
}

void ShadingOptions::validate() const {
  if (lsq_normals < 6 || lsq_normals > 10000000)
    throw InvalidArgument("lsq_normals must be in [6, 1e7], got " + std::to_string(lsq_normals));
}

Shader::Shader(const SkyLighting& light, const ShadingOptions& options) : light_(light), options_(options) {
  light_.validate();
  options_.validate();
  const auto t0 = std::chrono::steady_clock::now();
  switch (options_.method) {
    case ShadingMethod::kSixLightsLsq: six_ = fit_six_lights_lsq(light_, options_.lsq_normals); break;
    case ShadingMethod::kSixLightsNaive: six_ = fit_six_lights_naive(light_); break;
    case ShadingMethod::kSH9: {
      sh_all_ = light_.sh9_sky;  // the sun is a delta of integral E_sun: c_k += E_sun Y_k(s)
      if (light_.sun_visible) {
        const std::array<double, 9> y = sh9_basis(light_.sun_dir_enu);
        for (std::size_t k = 0; k < 9; ++k) sh_all_[k] += y[k] * light_.sun_rgb_lux;
      }
      break;
    }
    case ShadingMethod::kSunSH9: break;
  }
  ms_fit_ = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

Eigen::Vector3d Shader::irradiance(const Eigen::Vector3d& n_in) const {
  const double len = n_in.norm();
  if (!std::isfinite(len) || len <= 1e-30) return Eigen::Vector3d::Zero();
  const Eigen::Vector3d n = n_in / len;
  Eigen::Vector3d e;
  switch (options_.method) {
    case ShadingMethod::kSixLightsLsq:
    case ShadingMethod::kSixLightsNaive: return six_.irradiance(n);
    case ShadingMethod::kSH9: e = sh9_irradiance(sh_all_, n); break;
    case ShadingMethod::kSunSH9:
      e = sh9_irradiance(light_.sh9_sky, n);
      if (options_.clamp_negative) e = e.cwiseMax(0.0);
      if (light_.sun_visible) e += std::max(0.0, n.dot(light_.sun_dir_enu)) * light_.sun_rgb_lux;
      return e;
  }
  if (options_.clamp_negative) e = e.cwiseMax(0.0);
  return e;
}

void Shader::shade(const std::vector<Eigen::Vector3f>& points, const std::vector<Eigen::Vector3f>& normals,
                   const RayCaster* occluders, std::vector<Eigen::Vector3f>* out, ShadingStats* stats) const {
  if (points.size() != normals.size())
    throw InvalidArgument("shade: " + std::to_string(points.size()) + " points but " + std::to_string(normals.size()) +
                          " normals");
  const auto t0 = std::chrono::steady_clock::now();
  ShadingStats st;
  st.points = points.size();
  st.ms_fit = ms_fit_;
  out->assign(points.size(), Eigen::Vector3f::Zero());
  const bool shadows = options_.method == ShadingMethod::kSunSH9 && options_.sun_shadows && light_.sun_visible &&
                       occluders != nullptr && !occluders->empty();
  std::vector<std::size_t> lit;  // points facing the sun: their sun term waits for the ray
  std::vector<float> ox, oy, oz;
  const float lift = occluders ? static_cast<float>(4 * occluders->ray_offset_m()) : 0.0f;
  for (std::size_t k = 0; k < points.size(); ++k) {
    const Eigen::Vector3d n = normals[k].cast<double>();
    const double len = n.norm();
    if (!std::isfinite(len) || len <= 1e-30 || !points[k].allFinite()) {
      ++st.degenerate;
      continue;
    }
    Eigen::Vector3d e = irradiance(n);
    if (shadows) {
      const double cos_s = n.dot(light_.sun_dir_enu) / len;
      if (cos_s > 0) {
        e -= cos_s * light_.sun_rgb_lux;  // added back below if the ray is free
        lit.push_back(k);
        const Eigen::Vector3f o = points[k] + lift * (n / len).cast<float>();
        ox.push_back(o.x()), oy.push_back(o.y()), oz.push_back(o.z());
      }
    }
    (*out)[k] = e.cwiseMax(0.0).cast<float>();
  }
  if (!lit.empty()) {
    const Eigen::Vector3f s = light_.sun_dir_enu.cast<float>();
    std::vector<float> dx(lit.size(), s.x()), dy(lit.size(), s.y()), dz(lit.size(), s.z());
    std::vector<std::uint8_t> hit(lit.size());
    occluders->occluded_batch(lit.size(), ox.data(), oy.data(), oz.data(), dx.data(), dy.data(), dz.data(),
                              static_cast<float>(occluders->ray_offset_m()), hit.data());
    st.sun_rays = lit.size();
    for (std::size_t q = 0; q < lit.size(); ++q) {
      if (hit[q]) {
        ++st.sun_shadowed;
        continue;
      }
      const std::size_t k = lit[q];
      const Eigen::Vector3d n = normals[k].cast<double>().normalized();
      (*out)[k] += (std::max(0.0, n.dot(light_.sun_dir_enu)) * light_.sun_rgb_lux).cast<float>();
    }
  }
  st.ms_shade = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (stats) *stats = st;
}

ShadedMesh shade_mesh(const Mesh& mesh, const Shader& shader, const RayCaster* occluders) {
  ShadedMesh m;
  const std::size_t nt = mesh.triangles.size();
  m.positions.reserve(3 * nt);
  m.normals.reserve(3 * nt);
  std::vector<Eigen::Vector3f> at;  // shading points, pulled toward the centroid
  at.reserve(3 * nt);
  for (std::size_t t = 0; t < nt; ++t) {
    std::array<Eigen::Vector3f, 3> v;
    for (std::size_t c = 0; c < 3; ++c) {
      const std::uint32_t i = mesh.triangles[t][c];
      if (i >= mesh.vertices.size())
        throw InvalidArgument("shade_mesh: triangle " + std::to_string(t) + " index " + std::to_string(i) + " out of range");
      v[c] = mesh.vertices[i];
    }
    const Eigen::Vector3d cr = (v[1] - v[0]).cast<double>().cross((v[2] - v[0]).cast<double>());
    const double len = cr.norm();
    Eigen::Vector3f n = Eigen::Vector3f::Zero();
    if (std::isfinite(len) && len > 0) n = (cr / len).cast<float>();
    const Eigen::Vector3f centroid = (v[0] + v[1] + v[2]) / 3.0f;
    for (std::size_t c = 0; c < 3; ++c) {
      m.positions.push_back(v[c]);
      m.normals.push_back(n);
      at.push_back(v[c] + 1e-3f * (centroid - v[c]));
    }
  }
  shader.shade(at, m.normals, occluders, &m.irradiance_rgb, &m.stats);
  return m;
}

std::vector<Eigen::Vector3f> display_colours(const ShadedMesh& shaded, const Mesh& mesh, double default_albedo, double white_lux) {
  if (!(default_albedo >= 0 && default_albedo <= 1))
    throw InvalidArgument("display_colours: default albedo " + format_value(default_albedo) + " not in [0, 1]");
  if (!(white_lux >= 0) || !std::isfinite(white_lux)) throw InvalidArgument("display_colours: white_lux " + format_value(white_lux));
  if (shaded.irradiance_rgb.size() != 3 * mesh.triangles.size() || (mesh.has_albedo() && mesh.albedo_rgb.size() != mesh.triangles.size()))
    throw InvalidArgument("display_colours: " + std::to_string(shaded.irradiance_rgb.size()) + " shaded corners and " +
                          std::to_string(mesh.albedo_rgb.size()) + " albedos for " + std::to_string(mesh.triangles.size()) + " triangles");
  std::vector<Eigen::Vector3f> colour(shaded.irradiance_rgb.size(), Eigen::Vector3f::Zero());
  if (white_lux == 0) return colour;
  // albedo / white in double, then float: a mesh without albedos gives the very floats it gave
  // before per-triangle albedo existed (the demo's frames stay byte-identical).
  const float grey = static_cast<float>(default_albedo / white_lux);
  for (std::size_t t = 0; t < mesh.triangles.size(); ++t) {
    Eigen::Vector3f a = Eigen::Vector3f::Constant(grey);
    if (mesh.has_albedo() && mesh.albedo_rgb[t].minCoeff() >= 0) a = (mesh.albedo_rgb[t].cast<double>() / white_lux).cast<float>();
    for (std::size_t c = 0; c < 3; ++c) colour[3 * t + c] = shaded.irradiance_rgb[3 * t + c].cwiseProduct(a);
  }
  return colour;
}

}  // namespace skyshade::runtime
