#include "skyshade/runtime/shadow_plane.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <set>

#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {
constexpr double kAxisTolerance = 1e-9;
constexpr int kMaxTexelsPerSide = 16384;
constexpr std::size_t kMaxNameBytes = 128;

// Well-formed UTF-8 (no overlongs, surrogates or code points past U+10FFFF).
bool valid_utf8(const std::string& s) {
  for (std::size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    std::size_t n = 0;
    std::uint32_t cp = 0;
    if (c < 0x80) n = 1, cp = c;
    else if ((c >> 5) == 0x6) n = 2, cp = c & 0x1F;
    else if ((c >> 4) == 0xE) n = 3, cp = c & 0x0F;
    else if ((c >> 3) == 0x1E) n = 4, cp = c & 0x07;
    else return false;
    if (i + n > s.size()) return false;
    for (std::size_t k = 1; k < n; ++k) {
      const auto d = static_cast<unsigned char>(s[i + k]);
      if ((d >> 6) != 0x2) return false;
      cp = (cp << 6) | (d & 0x3F);
    }
    static constexpr std::uint32_t kMin[5] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < kMin[n] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += n;
  }
  return true;
}
}  // namespace

void ShadowPlane::validate() const {
  const std::string what = "shadow plane '" + name + "': ";
  if (!origin_enu.allFinite()) throw InvalidArgument(what + "origin_enu is not finite");
  if (!u_axis.allFinite() || std::abs(u_axis.norm() - 1) > kAxisTolerance)
    throw InvalidArgument(what + "u_axis must be a unit vector, |u| = " + format_value(u_axis.norm()));
  if (!v_axis.allFinite() || std::abs(v_axis.norm() - 1) > kAxisTolerance)
    throw InvalidArgument(what + "v_axis must be a unit vector, |v| = " + format_value(v_axis.norm()));
  if (std::abs(u_axis.dot(v_axis)) > kAxisTolerance)
    throw InvalidArgument(what + "u_axis and v_axis must be orthogonal, u.v = " +
                          format_value(u_axis.dot(v_axis)));
  if (!(origin_enu.norm() <= kMaxOriginDistance_m))
    throw InvalidArgument(what + "origin_enu is " + format_value(origin_enu.norm()) +
                          " m from the ENU origin (at most " + format_value(kMaxOriginDistance_m) + ")");
  for (int k = 0; k < 2; ++k)
    if (!(std::isfinite(size_m[k]) && size_m[k] > 0))
      throw InvalidArgument(what + "size_m must be positive, got " + format_value(size_m[k]));
  if (!(texel_m >= kMinTexel_m && texel_m <= kMaxTexel_m))
    throw InvalidArgument(what + "texel_m must be in [" + format_value(kMinTexel_m) + ", " +
                          format_value(kMaxTexel_m) + "] m, got " + format_value(texel_m));
  for (int k = 0; k < 2; ++k) {
    const double texels = std::ceil(size_m[k] / texel_m);
    if (texels > kMaxTexelsPerSide)
      throw InvalidArgument(what + "size_m / texel_m gives " + format_value(texels) +
                            " texels a side (at most 16384)");
  }
  if (columns() < 1 || rows() < 1)
    throw InvalidArgument(what + "texel_m " + format_value(texel_m) + " gives no texel on a plane of " +
                          format_value(size_m.x()) + " x " + format_value(size_m.y()) + " m");
  if (static_cast<long long>(columns()) * rows() > kMaxTexels)
    throw InvalidArgument(what + std::to_string(columns()) + " x " + std::to_string(rows()) +
                          " texels (at most " + std::to_string(kMaxTexels) + " in all)");
}

void validate_plane_name(const std::string& name) {
  if (name.empty()) throw InvalidArgument("a shadowing plane has no name");
  const std::string what = "plane name '" + name + "'";
  if (name.size() > kMaxNameBytes)
    throw InvalidArgument(what + " is longer than " + std::to_string(kMaxNameBytes) + " bytes");
  if (name == "." || name == "..") throw InvalidArgument(what + " is not usable as a file name");
  for (const char c : name)
    if (c == '/' || c == '\\' || static_cast<unsigned char>(c) < 0x20 || c == 0x7F)
      throw InvalidArgument(what + " is not usable as a file name (a '/', '\\' or control character)");
  if (!valid_utf8(name)) throw InvalidArgument(what + " is not valid UTF-8");
}

void validate_planes(const std::vector<ShadowPlane>& planes, const Eigen::AlignedBox3d& model_box_enu) {
  std::set<std::string> names;
  for (const ShadowPlane& p : planes) {
    validate_plane_name(p.name);
    p.validate();
    if (!names.insert(p.name).second) throw InvalidArgument("duplicate plane name '" + p.name + "'");
    if (model_box_enu.isEmpty()) continue;
    // The plane's rectangle lies within its half-diagonal of its centre.
    const Eigen::Vector3d centre = p.origin_enu + 0.5 * (p.size_m.x() * p.u_axis + p.size_m.y() * p.v_axis);
    const double distance = std::max(0.0, model_box_enu.exteriorDistance(centre) - 0.5 * p.size_m.norm());
    if (!(distance <= ShadowPlane::kMaxModelDistance_m))
      throw InvalidArgument("shadow plane '" + p.name + "' is " + format_value(distance) +
                            " m from the model (at most " + format_value(ShadowPlane::kMaxModelDistance_m) + ")");
  }
}

int ShadowPlane::columns() const { return static_cast<int>(std::ceil(size_m.x() / texel_m - 1e-9)); }
int ShadowPlane::rows() const { return static_cast<int>(std::ceil(size_m.y() / texel_m - 1e-9)); }
Eigen::Vector3d ShadowPlane::normal() const { return u_axis.cross(v_axis); }

Eigen::Vector3d ShadowPlane::texel_centre_enu(int column, int row) const {
  return origin_enu + (column + 0.5) * texel_m * u_axis + (row + 0.5) * texel_m * v_axis;
}

Eigen::Vector2d ShadowPlane::texel_coordinates(const Eigen::Vector3d& p_enu) const {
  const Eigen::Vector3d d = p_enu - origin_enu;
  return {d.dot(u_axis) / texel_m, d.dot(v_axis) / texel_m};
}

}  // namespace skyshade::runtime
