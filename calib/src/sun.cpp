#include "skyshade/calib/sun.hpp"

#include <cmath>
#include <numbers>
#include <span>

#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"
#include "spa_tables.hpp"

namespace skyshade::calib {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kSunRadius_deg = 0.26667;
// Julian days (UT) of -2000-01-01T00:00Z and 6001-01-01T00:00Z, proleptic Gregorian.
const double kFirstJulianDay = 2440587.5 + static_cast<double>(days_from_civil(-2000, 1, 1));
const double kLastJulianDay = 2440587.5 + static_cast<double>(days_from_civil(6001, 1, 1));

double rad(double deg) { return deg * kPi / 180.0; }
double deg(double r) { return r * 180.0 / kPi; }
double wrap360(double degrees) {
  double limited = std::fmod(degrees, 360.0);
  if (limited < 0) limited += 360.0;
  return limited;
}

double sum_terms(std::span<const spa::EarthTerm> terms, double jme) {
  double sum = 0;
  for (const auto& t : terms) sum += t.a * std::cos(t.b + t.c * jme);
  return sum;
}

// Sum_i (Sum over series i) * JME^i / 1e8, in radians.
double earth_value(std::initializer_list<std::span<const spa::EarthTerm>> series, double jme) {
  double sum = 0, power = 1;
  for (const auto& s : series) {
    sum += sum_terms(s, jme) * power;
    power *= jme;
  }
  return sum / 1e8;
}

double polynomial3(double a, double b, double c, double d, double x) {
  return ((a * x + b) * x + c) * x + d;
}

void require(bool ok, const std::string& what, double value) {
  if (!ok) throw InvalidArgument("sun: " + what + " out of range: " + format_value(value));
}

}  // namespace

void SunOptions::validate() const {
  require(std::isfinite(latitude_deg) && std::abs(latitude_deg) <= 90, "latitude_deg [-90, 90]",
          latitude_deg);
  require(std::isfinite(longitude_deg) && std::abs(longitude_deg) <= 180,
          "longitude_deg [-180, 180]", longitude_deg);
  require(std::isfinite(height_m) && height_m >= -6500000 && height_m <= 1e8,
          "height_m [-6500000, 1e8]", height_m);
  require(std::isfinite(pressure_mbar) && pressure_mbar >= 0 && pressure_mbar <= 5000,
          "pressure_mbar [0, 5000]", pressure_mbar);
  require(std::isfinite(temperature_c) && temperature_c > -273 && temperature_c <= 6000,
          "temperature_c (-273, 6000]", temperature_c);
  require(std::isnan(delta_t_s) || std::abs(delta_t_s) <= 8000, "delta_t_s [-8000, 8000]",
          delta_t_s);
  require(std::isfinite(refraction_at_horizon_deg) && std::abs(refraction_at_horizon_deg) <= 5,
          "refraction_at_horizon_deg [-5, 5]", refraction_at_horizon_deg);
  require(std::isfinite(surface_slope_deg) && std::abs(surface_slope_deg) <= 360,
          "surface_slope_deg [-360, 360]", surface_slope_deg);
  require(std::isfinite(surface_azimuth_rotation_deg) &&
              std::abs(surface_azimuth_rotation_deg) <= 360,
          "surface_azimuth_rotation_deg [-360, 360]", surface_azimuth_rotation_deg);
}

double estimate_delta_t_s(double y) {
  // Espenak & Meeus, "Five Millennium Canon of Solar Eclipses" (NASA TP-2006-214141).
  if (y >= 2005 && y < 2050) {
    const double t = y - 2000;
    return 62.92 + 0.32217 * t + 0.005589 * t * t;
  }
  if (y >= 1986 && y < 2005) {
    const double t = y - 2000;
    return 63.86 + t * (0.3345 + t * (-0.060374 + t * (0.0017275 + t * (0.000651814 +
                                                                         t * 0.00002373599))));
  }
  if (y >= 1961 && y < 1986) {
    const double t = y - 1975;
    return 45.45 + 1.067 * t - t * t / 260 - t * t * t / 718;
  }
  if (y >= 1941 && y < 1961) {
    const double t = y - 1950;
    return 29.07 + 0.407 * t - t * t / 233 + t * t * t / 2547;
  }
  if (y >= 1920 && y < 1941) {
    const double t = y - 1920;
    return 21.20 + 0.84493 * t - 0.076100 * t * t + 0.0020936 * t * t * t;
  }
  if (y >= 1900 && y < 1920) {
    const double t = y - 1900;
    return -2.79 + 1.494119 * t - 0.0598939 * t * t + 0.0061966 * t * t * t -
           0.000197 * t * t * t * t;
  }
  const double u = (y - 1820) / 100;
  if (y >= 2050 && y < 2150) return -20 + 32 * u * u - 0.5628 * (2150 - y);
  // The long-term parabola; clamp to SPA's accepted range.
  const double dt = -20 + 32 * u * u;
  return std::min(dt, 8000.0);
}

Eigen::Vector3d enu_from_azimuth_elevation(double azimuth_deg, double elevation_deg) {
  const double a = rad(azimuth_deg), e = rad(elevation_deg);
  return {std::sin(a) * std::cos(e), std::cos(a) * std::cos(e), std::sin(e)};
}

SunPosition sun_position(double jd, const SunOptions& o) {
  o.validate();
  if (!(std::isfinite(jd) && jd >= kFirstJulianDay && jd < kLastJulianDay)) {
    throw InvalidArgument("sun: time out of SPA's range (years -2000..6000): Julian day " +
                          format_value(jd));
  }
  SunPosition s;
  s.delta_t_s = std::isnan(o.delta_t_s) ? estimate_delta_t_s(decimal_year_from_julian_day(jd))
                                        : o.delta_t_s;
  s.julian_day = jd;
  const double jde = jd + s.delta_t_s / 86400.0;
  s.julian_ephemeris_day = jde;
  const double jc = (jd - 2451545.0) / 36525.0;
  const double jce = (jde - 2451545.0) / 36525.0;
  const double jme = jce / 10.0;

  // Heliocentric longitude, latitude, radius (A4.2).
  using std::span;
  const double L = wrap360(deg(earth_value(
      {span(spa::kL0), span(spa::kL1), span(spa::kL2), span(spa::kL3), span(spa::kL4), span(spa::kL5)},
      jme)));
  const double B = deg(earth_value({span(spa::kB0), span(spa::kB1)}, jme));
  const double R = earth_value(
      {span(spa::kR0), span(spa::kR1), span(spa::kR2), span(spa::kR3), span(spa::kR4)}, jme);
  s.heliocentric_longitude_deg = L;
  s.heliocentric_latitude_deg = B;
  s.earth_sun_distance_au = R;

  // Geocentric longitude and latitude.
  const double theta = wrap360(L + 180.0);
  const double beta = -B;

  // Nutation (A4.3).
  const double x[5] = {
      polynomial3(1.0 / 189474.0, -0.0019142, 445267.11148, 297.85036, jce),
      polynomial3(-1.0 / 300000.0, -0.0001603, 35999.05034, 357.52772, jce),
      polynomial3(1.0 / 56250.0, 0.0086972, 477198.867398, 134.96298, jce),
      polynomial3(1.0 / 327270.0, -0.0036825, 483202.017538, 93.27191, jce),
      polynomial3(1.0 / 450000.0, 0.0020708, -1934.136261, 125.04452, jce)};
  double dpsi = 0, deps = 0;
  for (const auto& t : spa::kNutation) {
    double arg = 0;
    for (int j = 0; j < 5; ++j) arg += x[j] * t.y[j];
    arg = rad(arg);
    dpsi += (t.a + t.b * jce) * std::sin(arg);
    deps += (t.c + t.d * jce) * std::cos(arg);
  }
  dpsi /= 36000000.0;
  deps /= 36000000.0;
  s.nutation_longitude_deg = dpsi;
  s.nutation_obliquity_deg = deps;

  // True obliquity of the ecliptic.
  const double u = jme / 10.0;
  const double eps0 =
      84381.448 +
      u * (-4680.93 +
           u * (-1.55 +
                u * (1999.25 +
                     u * (-51.38 + u * (-249.67 + u * (-39.05 + u * (7.12 + u * (27.87 + u * (5.79 + u * 2.45)))))))));
  const double epsilon = eps0 / 3600.0 + deps;
  s.true_obliquity_deg = epsilon;

  // Aberration, apparent sun longitude.
  const double dtau = -20.4898 / (3600.0 * R);
  const double lambda = theta + dpsi + dtau;

  // Apparent sidereal time at Greenwich.
  const double nu0 = wrap360(280.46061837 + 360.98564736629 * (jd - 2451545.0) +
                             jc * jc * (0.000387933 - jc / 38710000.0));
  const double nu = nu0 + dpsi * std::cos(rad(epsilon));

  // Geocentric right ascension and declination.
  const double lambda_r = rad(lambda), eps_r = rad(epsilon), beta_r = rad(beta);
  const double alpha = wrap360(deg(std::atan2(
      std::sin(lambda_r) * std::cos(eps_r) - std::tan(beta_r) * std::sin(eps_r), std::cos(lambda_r))));
  const double delta = deg(std::asin(std::sin(beta_r) * std::cos(eps_r) +
                                     std::cos(beta_r) * std::sin(eps_r) * std::sin(lambda_r)));
  s.right_ascension_deg = alpha;
  s.declination_deg = delta;

  // Observer local hour angle.
  const double H = wrap360(nu + o.longitude_deg - alpha);

  // Topocentric corrections (parallax).
  const double xi = rad(8.794 / (3600.0 * R));
  const double phi = rad(o.latitude_deg);
  const double u_r = std::atan(0.99664719 * std::tan(phi));
  const double xx = std::cos(u_r) + o.height_m / 6378140.0 * std::cos(phi);
  const double yy = 0.99664719 * std::sin(u_r) + o.height_m / 6378140.0 * std::sin(phi);
  const double H_r = rad(H), delta_r = rad(delta);
  const double denom = std::cos(delta_r) - xx * std::sin(xi) * std::cos(H_r);
  const double dalpha = std::atan2(-xx * std::sin(xi) * std::sin(H_r), denom);
  const double delta_prime = std::atan2((std::sin(delta_r) - yy * std::sin(xi)) * std::cos(dalpha), denom);
  const double H_prime = H_r - dalpha;
  s.topocentric_hour_angle_deg = wrap360(deg(H_prime));

  // Topocentric elevation without refraction, then refraction where the sun is up.
  const double e0 = deg(std::asin(std::sin(phi) * std::sin(delta_prime) +
                                  std::cos(phi) * std::cos(delta_prime) * std::cos(H_prime)));
  double de = 0;
  if (e0 >= -(kSunRadius_deg + o.refraction_at_horizon_deg)) {
    de = (o.pressure_mbar / 1010.0) * (283.0 / (273.0 + o.temperature_c)) * 1.02 /
         (60.0 * std::tan(rad(e0 + 10.3 / (e0 + 5.11))));
    s.refraction_applied = true;
  }
  const double e = e0 + de;
  s.zenith_true_deg = 90.0 - e0;
  s.zenith_deg = 90.0 - e;
  s.elevation_deg = e;

  // Azimuth: astronomers' (from south, westward) then navigators' (from north, eastward).
  const double gamma = deg(std::atan2(std::sin(H_prime), std::cos(H_prime) * std::sin(phi) -
                                                             std::tan(delta_prime) * std::cos(phi)));
  s.azimuth_deg = wrap360(gamma + 180.0);

  // Incidence on a surface of the given slope and azimuth rotation.
  const double omega = rad(o.surface_slope_deg), zen = rad(s.zenith_deg);
  s.incidence_deg = deg(std::acos(std::clamp(
      std::cos(zen) * std::cos(omega) +
          std::sin(omega) * std::sin(zen) * std::cos(rad(gamma - o.surface_azimuth_rotation_deg)),
      -1.0, 1.0)));

  s.dir_enu = enu_from_azimuth_elevation(s.azimuth_deg, e);
  s.dir_enu_true = enu_from_azimuth_elevation(s.azimuth_deg, e0);
  return s;
}

}  // namespace skyshade::calib
