#include <gtest/gtest.h>

#include <cmath>

#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

// Reda & Andreas (2004), Table A5.1: the published test vector.
SunOptions spa_test_options() {
  SunOptions o;
  o.latitude_deg = 39.742476;
  o.longitude_deg = -105.1786;
  o.height_m = 1830.14;
  o.pressure_mbar = 820;
  o.temperature_c = 11;
  o.delta_t_s = 67;
  o.refraction_at_horizon_deg = 0.5667;
  o.surface_slope_deg = 30;
  o.surface_azimuth_rotation_deg = -10;
  return o;
}

TEST(Spa, ReproducesThePublishedTestVector) {
  const double jd = julian_day_ut(parse_iso8601("2003-10-17T12:30:30-07:00"));
  const SunPosition s = sun_position(jd, spa_test_options());
  // Each to the precision the paper prints.
  EXPECT_NEAR(s.julian_day, 2452930.312847, 5e-7);
  EXPECT_NEAR(s.heliocentric_longitude_deg, 24.0182616917, 5e-6);
  EXPECT_NEAR(s.heliocentric_latitude_deg, -0.0001011219, 5e-11);
  EXPECT_NEAR(s.earth_sun_distance_au, 0.9965422974, 5e-11);
  EXPECT_NEAR(s.nutation_longitude_deg, -0.00399840, 5e-9);
  EXPECT_NEAR(s.nutation_obliquity_deg, 0.00166657, 5e-9);
  EXPECT_NEAR(s.true_obliquity_deg, 23.440465, 5e-7);
  EXPECT_NEAR(s.zenith_deg, 50.111622, 5e-7);
  EXPECT_NEAR(s.azimuth_deg, 194.340241, 5e-7);
  EXPECT_NEAR(s.incidence_deg, 25.18700, 5e-6);
  EXPECT_TRUE(s.refraction_applied);
  EXPECT_GT(s.zenith_true_deg, s.zenith_deg) << "refraction lifts the sun";
}

TEST(Spa, DirectionIsTheUnitVectorOfAzimuthAndElevation) {
  const SunPosition s = sun_position(julian_day_ut(parse_iso8601("2003-10-17T12:30:30-07:00")), spa_test_options());
  EXPECT_NEAR(s.dir_enu.norm(), 1, 1e-15);
  EXPECT_NEAR(std::asin(s.dir_enu.z()) * 180 / M_PI, 90 - s.zenith_deg, 1e-9);
  double az = std::atan2(s.dir_enu.x(), s.dir_enu.y()) * 180 / M_PI;
  if (az < 0) az += 360;
  EXPECT_NEAR(az, s.azimuth_deg, 1e-9);
  // Azimuth from north, clockwise: 194 deg is just west of south.
  EXPECT_LT(s.dir_enu.y(), 0);
  EXPECT_LT(s.dir_enu.x(), 0);
}

TEST(Spa, WholeYearRange) {
  SunOptions o;
  o.latitude_deg = 34.47;
  o.longitude_deg = 135.81;
  for (int year : {-2000, -1000, 0, 1000, 1582, 2026, 4000, 6000}) {
    SCOPED_TRACE(year);
    CivilTime t;
    t.year = year, t.month = 6, t.day = 21, t.hour = 3;
    const SunPosition s = sun_position(julian_day_ut(t), o);
    EXPECT_TRUE(std::isfinite(s.zenith_deg) && std::isfinite(s.azimuth_deg));
    EXPECT_GE(s.azimuth_deg, 0);
    EXPECT_LT(s.azimuth_deg, 360);
    EXPECT_LT(std::abs(s.declination_deg), 24.5);
  }
  CivilTime before;
  before.year = -2001, before.month = 12, before.day = 31, before.hour = 23;
  EXPECT_THROW(sun_position(julian_day_ut(before), o), InvalidArgument);
  CivilTime after;
  after.year = 6001, after.month = 1, after.day = 1;
  EXPECT_THROW(sun_position(julian_day_ut(after), o), InvalidArgument);
  EXPECT_THROW(sun_position(NAN, o), InvalidArgument);
}

TEST(Spa, SolsticeNoonAtAsuka) {
  SunOptions o;
  o.latitude_deg = 34.47;
  o.longitude_deg = 135.81;
  o.delta_t_s = 69;
  const double jd0 = julian_day_ut(parse_iso8601("2026-06-21T00:00:00+09:00"));
  double best = -90;
  for (int minute = 0; minute < 24 * 60; ++minute)
    best = std::max(best, sun_position(jd0 + minute / 1440.0, o).zenith_true_deg * -1 + 90);
  // Noon elevation = 90 - latitude + declination (23.44 deg at the June solstice).
  EXPECT_NEAR(best, 90 - 34.47 + 23.44, 0.05);
}

TEST(Spa, Poles) {
  for (double lat : {90.0, -90.0}) {
    SunOptions o;
    o.latitude_deg = lat;
    const SunPosition s = sun_position(julian_day_ut(parse_iso8601("2026-06-21T12:00:00Z")), o);
    ASSERT_TRUE(std::isfinite(s.azimuth_deg));
    // At a pole the elevation is the declination (sign by hemisphere), up to parallax.
    EXPECT_NEAR(90 - s.zenith_true_deg, lat > 0 ? s.declination_deg : -s.declination_deg, 0.01);
  }
}

TEST(Spa, DateLineIsContinuous) {
  SunOptions east, west;
  east.latitude_deg = west.latitude_deg = -17.7;
  east.longitude_deg = 180;
  west.longitude_deg = -180;
  const double jd = julian_day_ut(parse_iso8601("2026-01-05T23:00:00Z"));
  const SunPosition a = sun_position(jd, east), b = sun_position(jd, west);
  EXPECT_NEAR(a.zenith_deg, b.zenith_deg, 1e-9);
  EXPECT_NEAR(a.azimuth_deg, b.azimuth_deg, 1e-9);
}

TEST(Spa, RefractionIsOffBelowTheHorizon) {
  SunOptions o;
  o.latitude_deg = 34.47;
  o.longitude_deg = 135.81;
  const SunPosition night = sun_position(julian_day_ut(parse_iso8601("2026-06-21T00:00:00+09:00")), o);
  EXPECT_FALSE(night.refraction_applied);
  EXPECT_DOUBLE_EQ(night.zenith_deg, night.zenith_true_deg);
  EXPECT_GT(night.zenith_deg, 90);
  EXPECT_LT(night.dir_enu.z(), 0);
}

TEST(Spa, RefusesOutOfRangeInputNamingTheValue) {
  const double jd = 2451545.0;
  auto expect_refused = [&](SunOptions o, const std::string& fragment) {
    try {
      sun_position(jd, o);
      ADD_FAILURE() << "accepted " << fragment;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  SunOptions o;
  o.latitude_deg = 91;
  expect_refused(o, "91");
  o = {};
  o.longitude_deg = -180.5;
  expect_refused(o, "-180.5");
  o = {};
  o.latitude_deg = NAN;
  expect_refused(o, "latitude");
  o = {};
  o.pressure_mbar = -1;
  expect_refused(o, "pressure");
  o = {};
  o.temperature_c = -300;
  expect_refused(o, "temperature");
  o = {};
  o.delta_t_s = 9000;
  expect_refused(o, "9000");
  o = {};
  o.height_m = -7e6;
  expect_refused(o, "height");
}

TEST(DeltaT, EstimateIsPlausible) {
  EXPECT_NEAR(estimate_delta_t_s(2003.8), 64.5, 1.0);  // observed 64.6 s
  EXPECT_NEAR(estimate_delta_t_s(1950.0), 29.1, 0.5);
  const double now = estimate_delta_t_s(2026.9);  // observed about 69 s, the polynomial says 75
  EXPECT_GT(now, 60);
  EXPECT_LT(now, 80);
  EXPECT_LE(estimate_delta_t_s(-2000), 8000);
}

TEST(Time, JulianDays) {
  EXPECT_DOUBLE_EQ(julian_day_ut(parse_iso8601("2000-01-01T12:00:00Z")), 2451545.0);
  EXPECT_DOUBLE_EQ(julian_day_ut(parse_iso8601("1970-01-01T00:00:00Z")), 2440587.5);
  EXPECT_DOUBLE_EQ(julian_day_ut(parse_iso8601("1582-10-15T00:00:00Z")), 2299160.5);
  EXPECT_DOUBLE_EQ(julian_day_from_unix_ns(0), 2440587.5);
  EXPECT_NEAR(julian_day_from_unix_ns(-86400LL * 1000000000LL), 2440586.5, 1e-12);
  EXPECT_NEAR(julian_day_from_unix_ns(1781000000LL * 1000000000LL),
              2440587.5 + 1781000000.0 / 86400, 1e-9);
  // Offsets move the instant, not the wall time.
  EXPECT_NEAR(julian_day_ut(parse_iso8601("2003-10-17T12:30:30-07:00")),
              julian_day_ut(parse_iso8601("2003-10-17T19:30:30Z")), 1e-12);
}

TEST(Time, ParsesIso8601Forms) {
  const CivilTime a = parse_iso8601("2026-12-12T16:29:51.25+09:30");
  EXPECT_EQ(a.year, 2026);
  EXPECT_EQ(a.month, 12);
  EXPECT_EQ(a.day, 12);
  EXPECT_EQ(a.hour, 16);
  EXPECT_EQ(a.minute, 29);
  EXPECT_DOUBLE_EQ(a.second, 51.25);
  EXPECT_EQ(a.utc_offset_min, 9 * 60 + 30);
  EXPECT_EQ(parse_iso8601("2026-12-12 16:29Z").utc_offset_min, 0);
  EXPECT_EQ(parse_iso8601("2026-12-12T16:29:00-0700").utc_offset_min, -420);
  EXPECT_EQ(parse_iso8601("2026-12-12T16:29:00+05").utc_offset_min, 300);
  EXPECT_EQ(parse_iso8601("-1999-03-01T00:00:00Z").year, -1999);
  EXPECT_EQ(parse_iso8601("+05000-03-01T00:00:00Z").year, 5000);
  EXPECT_EQ(parse_iso8601("2024-02-29T00:00:00Z").day, 29);
  EXPECT_NO_THROW(parse_iso8601("2026-06-30T24:00:00Z"));
}

TEST(Time, RefusesBadTimes) {
  for (const char* bad : {"2026-12-12T16:29:51", "2026-13-01T00:00Z", "2023-02-29T00:00Z", "2026-04-31T00:00Z",
                          "2026-12-12T25:00Z", "2026-12-12T16:60Z", "2026-12-12T16:29:51Zjunk", "26-12-12T00:00Z",
                          "2026-12-12", "", "2026-12-12T24:30Z", "2026-12-12T00:00+19:00", "1900-02-29T00:00Z"}) {
    SCOPED_TRACE(bad);
    EXPECT_THROW(parse_iso8601(bad), InvalidArgument);
  }
  try {
    parse_iso8601("2026-12-12T16:29:51");
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("offset"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace skyshade::calib
