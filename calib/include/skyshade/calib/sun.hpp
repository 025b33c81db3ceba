#pragma once
// The sun's topocentric position: the project's own implementation of NREL's Solar Position
// Algorithm (Reda & Andreas 2004, rev. 2008), stated uncertainty +-0.0003 deg for years
// -2000..6000. (libnova returns J2000 positions and is 0.37 deg off in 2026: not used.)
#include <limits>

#include <Eigen/Core>

namespace skyshade::calib {

struct SunOptions {
  double latitude_deg = 0;        // geodetic, [-90, 90], north positive
  double longitude_deg = 0;       // [-180, 180], east positive
  double height_m = 0;            // above the WGS84 ellipsoid, >= -6500000
  double pressure_mbar = 1010;    // annual mean local pressure, [0, 5000]
  double temperature_c = 10;      // annual mean local temperature, (-273, 6000]
  // TT - UT in seconds, |delta_t_s| <= 8000; NaN = estimate it (Espenak & Meeus polynomials,
  // a few seconds off at most in 1900..2050, i.e. <= 0.02 deg of azimuth).
  double delta_t_s = std::numeric_limits<double>::quiet_NaN();
  double refraction_at_horizon_deg = 0.5667;  // atmospheric refraction at sunrise, |.| <= 5
  double surface_slope_deg = 0;               // for the incidence angle, |.| <= 360
  double surface_azimuth_rotation_deg = 0;    // from south, for the incidence angle (SPA's)

  // Throws InvalidArgument naming the first bad field.
  void validate() const;
};

struct SunPosition {
  // Refraction applied (as SPA's published figures) where the sun is above the horizon.
  double zenith_deg = 0;
  double azimuth_deg = 0;          // from north, clockwise (eastward), [0, 360)
  double elevation_deg = 0;        // 90 - zenith_deg
  double zenith_true_deg = 0;      // geometric, no refraction
  double incidence_deg = 0;        // on the surface given by slope/azimuth rotation
  bool refraction_applied = false;
  Eigen::Vector3d dir_enu{0, 0, 1};       // unit vector towards the sun, refraction applied
  Eigen::Vector3d dir_enu_true{0, 0, 1};  // without refraction

  // Intermediate values (SPA's names), for verification.
  double julian_day = 0;
  double julian_ephemeris_day = 0;
  double delta_t_s = 0;                    // the value used
  double heliocentric_longitude_deg = 0;   // L
  double heliocentric_latitude_deg = 0;    // B
  double earth_sun_distance_au = 0;        // R
  double nutation_longitude_deg = 0;       // delta-psi
  double nutation_obliquity_deg = 0;       // delta-epsilon
  double true_obliquity_deg = 0;           // epsilon
  double right_ascension_deg = 0;          // geocentric alpha
  double declination_deg = 0;              // geocentric delta
  double topocentric_hour_angle_deg = 0;   // H'
};

// The sun at a Julian day (UT). Throws InvalidArgument for out-of-range input
// (time outside years -2000..6000 included).
SunPosition sun_position(double julian_day_ut, const SunOptions& options);

// Delta-T estimate (s) for a decimal year (Espenak & Meeus 2006 polynomials).
double estimate_delta_t_s(double decimal_year);

// ENU unit vector from azimuth (from north, clockwise) and elevation, both in degrees.
Eigen::Vector3d enu_from_azimuth_elevation(double azimuth_deg, double elevation_deg);

}  // namespace skyshade::calib
