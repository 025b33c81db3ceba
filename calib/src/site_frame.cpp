#include "skyshade/calib/site_frame.hpp"

#include <cmath>
#include <optional>
#include <vector>

#include <GeographicLib/Geocentric.hpp>
#include <GeographicLib/Geoid.hpp>
#include <GeographicLib/LocalCartesian.hpp>

#include "skyshade/error.hpp"

namespace skyshade::calib {

void validate_geodetic(const Geodetic& p, const std::string& what) {
  if (!(std::isfinite(p.latitude_deg) && std::abs(p.latitude_deg) <= 90))
    throw InvalidArgument(what + ": latitude_deg out of [-90, 90]: " + format_value(p.latitude_deg));
  if (!(std::isfinite(p.longitude_deg) && std::abs(p.longitude_deg) <= 180))
    throw InvalidArgument(what + ": longitude_deg out of [-180, 180]: " +
                          format_value(p.longitude_deg));
  if (!(std::isfinite(p.height_m) && std::abs(p.height_m) <= 1e7))
    throw InvalidArgument(what + ": height_m out of [-1e7, 1e7]: " + format_value(p.height_m));
}

struct SiteFrame::Impl {
  Geodetic origin;
  HeightDatum datum;
  std::optional<GeographicLib::Geoid> geoid;
  GeographicLib::LocalCartesian local;

  double to_ellipsoidal(const Geodetic& p) const {
    return geoid ? p.height_m + (*geoid)(p.latitude_deg, p.longitude_deg) : p.height_m;
  }
  double from_ellipsoidal(double lat, double lon, double h) const {
    return geoid ? h - (*geoid)(lat, lon) : h;
  }
};

SiteFrame::SiteFrame(const Geodetic& origin, const SiteFrameOptions& options)
    : impl_(std::make_unique<Impl>()) {
  validate_geodetic(origin, "site origin");
  impl_->origin = origin;
  impl_->datum = options.datum;
  if (options.datum == HeightDatum::kOrthometric) {
    try {
      impl_->geoid.emplace(options.geoid_name, options.geoid_path);
    } catch (const GeographicLib::GeographicErr& e) {
      throw IoError("orthometric heights need the GeographicLib geoid dataset '" +
                    options.geoid_name + "', which is not installed (Debian ships no geoid data; " +
                    "GeographicLib says: " + e.what() +
                    "). Give ellipsoidal (WGS84) heights, as GNSS receivers report, or install "
                    "the dataset with geographiclib-get-geoids.");
    }
  }
  impl_->local.Reset(origin.latitude_deg, origin.longitude_deg, impl_->to_ellipsoidal(origin));
}

SiteFrame::SiteFrame(SiteFrame&&) noexcept = default;
SiteFrame& SiteFrame::operator=(SiteFrame&&) noexcept = default;
SiteFrame::~SiteFrame() = default;

Eigen::Vector3d SiteFrame::enu_from_geodetic(const Geodetic& p) const {
  validate_geodetic(p, "geodetic point");
  Eigen::Vector3d enu;
  impl_->local.Forward(p.latitude_deg, p.longitude_deg, impl_->to_ellipsoidal(p), enu.x(), enu.y(),
                       enu.z());
  return enu;
}

Geodetic SiteFrame::geodetic_from_enu(const Eigen::Vector3d& p) const {
  if (!p.allFinite() || p.norm() > 1e8)
    throw InvalidArgument("ENU point not finite or beyond 1e8 m: (" + format_value(p.x()) + ", " +
                          format_value(p.y()) + ", " + format_value(p.z()) + ")");
  Geodetic g;
  double h = 0;
  impl_->local.Reverse(p.x(), p.y(), p.z(), g.latitude_deg, g.longitude_deg, h);
  g.height_m = impl_->from_ellipsoidal(g.latitude_deg, g.longitude_deg, h);
  return g;
}

Eigen::Matrix3d SiteFrame::R_ecef_enu() const {
  // Geocentric::Forward's M maps a point's local ENU vectors to ECEF (row-major).
  std::vector<double> M(9);
  double x, y, z;
  GeographicLib::Geocentric::WGS84().Forward(impl_->origin.latitude_deg,
                                             impl_->origin.longitude_deg,
                                             impl_->to_ellipsoidal(impl_->origin), x, y, z, M);
  Eigen::Matrix3d R;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R(r, c) = M[3 * r + c];
  return R;
}

const Geodetic& SiteFrame::origin() const { return impl_->origin; }
HeightDatum SiteFrame::datum() const { return impl_->datum; }

}  // namespace skyshade::calib
