#pragma once
// The site frame: local ENU (x east, y north, z up, metres) about a WGS84 origin, through
// GeographicLib::LocalCartesian. Heights are ellipsoidal (WGS84) unless a geoid dataset is
// installed: Debian ships none, so orthometric heights are refused with a clear message.
#include <memory>
#include <string>

#include <Eigen/Core>

namespace skyshade::calib {

struct Geodetic {
  double latitude_deg = 0;   // [-90, 90]
  double longitude_deg = 0;  // [-180, 180]
  double height_m = 0;       // above the WGS84 ellipsoid
};

enum class HeightDatum {
  kEllipsoidal,  // WGS84 ellipsoid (what GNSS receivers measure)
  kOrthometric,  // above the geoid (mean sea level): needs a GeographicLib geoid dataset
};

struct SiteFrameOptions {
  HeightDatum datum = HeightDatum::kEllipsoidal;
  std::string geoid_name = "egm96-5";  // GeographicLib dataset, with kOrthometric
  std::string geoid_path;              // empty: GeographicLib's default search path
};

class SiteFrame {
 public:
  // origin height in the datum of options. Throws InvalidArgument (bad coordinates) or
  // IoError (orthometric heights without the geoid dataset).
  explicit SiteFrame(const Geodetic& origin, const SiteFrameOptions& options = {});
  SiteFrame(SiteFrame&&) noexcept;
  SiteFrame& operator=(SiteFrame&&) noexcept;
  ~SiteFrame();

  // Geodetic point (height in the frame's datum) -> ENU metres.
  Eigen::Vector3d enu_from_geodetic(const Geodetic& point) const;
  // ENU metres -> geodetic (height in the frame's datum).
  Geodetic geodetic_from_enu(const Eigen::Vector3d& p_enu) const;
  // Rotation taking ENU vectors to ECEF vectors at the origin.
  Eigen::Matrix3d R_ecef_enu() const;
  const Geodetic& origin() const;
  HeightDatum datum() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Throws InvalidArgument when lat/lon/height are out of range or not finite.
void validate_geodetic(const Geodetic& point, const std::string& what);

}  // namespace skyshade::calib
