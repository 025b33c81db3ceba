// Sun position: skyshade's SPA against the naive method many tools use (NOAA's spreadsheet
// algorithm, after Meeus' low-precision formulae), time per call and error.
// Truth: SPA's published test vector; over many random times and places, SPA itself
// (+-0.0003 deg stated uncertainty) is the reference for the naive method.
#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <random>

#include "bench_common.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"

using namespace skyshade;

namespace {

constexpr double kDeg = M_PI / 180;

// NOAA Solar Calculator (spreadsheet) algorithm; geometric (no refraction), UT input.
Eigen::Vector3d noaa_direction(double jd, double lat_deg, double lon_deg) {
  const double jc = (jd - 2451545.0) / 36525.0;
  const double L0 = std::fmod(280.46646 + jc * (36000.76983 + jc * 0.0003032), 360.0);
  const double M = 357.52911 + jc * (35999.05029 - 0.0001537 * jc);
  const double e = 0.016708634 - jc * (0.000042037 + 0.0000001267 * jc);
  const double C = std::sin(M * kDeg) * (1.914602 - jc * (0.004817 + 0.000014 * jc)) +
                   std::sin(2 * M * kDeg) * (0.019993 - 0.000101 * jc) + std::sin(3 * M * kDeg) * 0.000289;
  const double omega = 125.04 - 1934.136 * jc;
  const double lambda = L0 + C - 0.00569 - 0.00478 * std::sin(omega * kDeg);
  const double eps0 = 23 + (26 + (21.448 - jc * (46.815 + jc * (0.00059 - jc * 0.001813))) / 60) / 60;
  const double eps = eps0 + 0.00256 * std::cos(omega * kDeg);
  const double decl = std::asin(std::sin(eps * kDeg) * std::sin(lambda * kDeg));
  const double y = std::pow(std::tan(eps * kDeg / 2), 2);
  const double eot_min = 4 / kDeg *
                         (y * std::sin(2 * L0 * kDeg) - 2 * e * std::sin(M * kDeg) +
                          4 * e * y * std::sin(M * kDeg) * std::cos(2 * L0 * kDeg) -
                          0.5 * y * y * std::sin(4 * L0 * kDeg) - 1.25 * e * e * std::sin(2 * M * kDeg));
  const double day_fraction = jd + 0.5 - std::floor(jd + 0.5);
  const double tst_min = std::fmod(day_fraction * 1440 + eot_min + 4 * lon_deg, 1440.0);
  const double ha = (tst_min / 4 < 0 ? tst_min / 4 + 180 : tst_min / 4 - 180) * kDeg;
  const double lat = lat_deg * kDeg;
  // Direction in ENU from hour angle and declination.
  const Eigen::Vector3d d_eq(-std::cos(decl) * std::sin(ha), std::cos(decl) * std::cos(ha), std::sin(decl));
  // Rotate equatorial (x west-ish east, y meridian, z pole) into ENU about the east axis.
  return Eigen::Vector3d(d_eq.x(), -std::sin(lat) * d_eq.y() + std::cos(lat) * d_eq.z(),
                         std::cos(lat) * d_eq.y() + std::sin(lat) * d_eq.z())
      .normalized();
}

double angle_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) / kDeg;
}

}  // namespace

int main(int argc, char** argv) {
  const bool json = bench::has_flag(argc, argv, "--json");
  // 1. The published vector.
  calib::SunOptions vector_options;
  vector_options.latitude_deg = 39.742476;
  vector_options.longitude_deg = -105.1786;
  vector_options.height_m = 1830.14;
  vector_options.pressure_mbar = 820;
  vector_options.temperature_c = 11;
  vector_options.delta_t_s = 67;
  const double jd_vector = calib::julian_day_ut(calib::parse_iso8601("2003-10-17T12:30:30-07:00"));
  const calib::SunPosition spa_vector = calib::sun_position(jd_vector, vector_options);
  const double spa_vector_error_deg =
      std::max(std::abs(spa_vector.zenith_deg - 50.111622), std::abs(spa_vector.azimuth_deg - 194.340241));
  // NOAA without refraction against SPA's geometric direction at the vector.
  const double noaa_vector_error_deg =
      angle_deg(noaa_direction(jd_vector, vector_options.latitude_deg, vector_options.longitude_deg),
                spa_vector.dir_enu_true);

  // 2. Many random times (1950..2050) and places, sun above the horizon.
  std::mt19937_64 rng(2026);
  std::uniform_real_distribution<double> lat(-66, 66), lon(-180, 180), when(2433282.5, 2469807.5);
  struct Case { double jd; calib::SunOptions o; };
  std::vector<Case> cases;
  while (cases.size() < 20000) {
    Case c{when(rng), {}};
    c.o.latitude_deg = lat(rng);
    c.o.longitude_deg = lon(rng);
    c.o.delta_t_s = 0;  // compare in UT, as NOAA's algorithm does
    if (calib::sun_position(c.jd, c.o).dir_enu_true.z() > 0.05) cases.push_back(c);
  }
  std::vector<Eigen::Vector3d> spa_dirs(cases.size());
  double max_err = 0, sum_sq = 0;
  for (std::size_t i = 0; i < cases.size(); ++i) {
    spa_dirs[i] = calib::sun_position(cases[i].jd, cases[i].o).dir_enu_true;
    const double e = angle_deg(noaa_direction(cases[i].jd, cases[i].o.latitude_deg, cases[i].o.longitude_deg), spa_dirs[i]);
    max_err = std::max(max_err, e);
    sum_sq += e * e;
  }
  const double rms_err = std::sqrt(sum_sq / static_cast<double>(cases.size()));
  const double spa_s = bench::best_time_s([&] {
    for (const auto& c : cases) bench::keep(calib::sun_position(c.jd, c.o));
  });
  const double noaa_s = bench::best_time_s([&] {
    for (const auto& c : cases) bench::keep(noaa_direction(c.jd, c.o.latitude_deg, c.o.longitude_deg));
  });
  const double n = static_cast<double>(cases.size());
  if (json) {
    std::printf("{\"cases\":%zu,\"spa_ns_per_call\":%.1f,\"naive_ns_per_call\":%.1f,\"time_ratio\":%.2f,"
                "\"spa_vector_error_deg\":%.2e,\"naive_vector_error_deg\":%.4f,"
                "\"naive_rms_error_deg\":%.4f,\"naive_max_error_deg\":%.4f}\n",
                cases.size(), spa_s / n * 1e9, noaa_s / n * 1e9, spa_s / noaa_s, spa_vector_error_deg,
                noaa_vector_error_deg, rms_err, max_err);
    return 0;
  }
  std::printf("sun position: %zu random times 1950..2050, latitudes +-66, sun above 3 deg\n", cases.size());
  std::printf("%-28s %12s %10s %22s %18s\n", "method", "ns/call", "time x", "error at SPA vector", "error vs SPA");
  std::printf("%-28s %12.0f %10.2f %18.2e deg %18s\n", "skyshade SPA (Reda 2008)", spa_s / n * 1e9, spa_s / noaa_s,
              spa_vector_error_deg, "reference");
  std::printf("%-28s %12.0f %10.2f %18.4f deg   rms %.4f max %.4f deg\n", "naive: NOAA spreadsheet", noaa_s / n * 1e9,
              1.0, noaa_vector_error_deg, rms_err, max_err);
  return 0;
}
