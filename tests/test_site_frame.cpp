#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>

#include "skyshade/calib/site_frame.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

const Geodetic kAsuka{34.4700, 135.8100, 140.0};

TEST(SiteFrame, OriginIsZeroAndAxesAreEastNorthUp) {
  const SiteFrame site(kAsuka);
  EXPECT_LT(site.enu_from_geodetic(kAsuka).norm(), 1e-9);
  const Eigen::Vector3d north = site.enu_from_geodetic({kAsuka.latitude_deg + 1e-4, kAsuka.longitude_deg, kAsuka.height_m});
  EXPECT_NEAR(north.y(), 11.0934, 2e-3);  // metres per 1e-4 deg of latitude at 34.47 N
  EXPECT_NEAR(north.x(), 0, 1e-9);
  const Eigen::Vector3d east = site.enu_from_geodetic({kAsuka.latitude_deg, kAsuka.longitude_deg + 1e-4, kAsuka.height_m});
  EXPECT_NEAR(east.x(), 9.1865, 2e-3);
  EXPECT_NEAR(east.y(), 0, 1e-5);  // meridian convergence over 9 m
  const Eigen::Vector3d up = site.enu_from_geodetic({kAsuka.latitude_deg, kAsuka.longitude_deg, kAsuka.height_m + 100});
  EXPECT_NEAR(up.z(), 100, 1e-9);
}

TEST(SiteFrame, RoundTripsWithinTheSite) {
  const SiteFrame site(kAsuka);
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(1234.5, -987.25, 12.5), Eigen::Vector3d(-8000, 9000, -50),
                                  Eigen::Vector3d(0.001, 0.002, 0.003)}) {
    const Geodetic g = site.geodetic_from_enu(p);
    EXPECT_LT((site.enu_from_geodetic(g) - p).norm(), 1e-8);
  }
}

TEST(SiteFrame, RotationToEcef) {
  const SiteFrame site(kAsuka);
  const Eigen::Matrix3d R = site.R_ecef_enu();
  EXPECT_LT((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  EXPECT_NEAR(R.determinant(), 1, 1e-12);
  const double lat = kAsuka.latitude_deg * M_PI / 180, lon = kAsuka.longitude_deg * M_PI / 180;
  const Eigen::Vector3d up(std::cos(lat) * std::cos(lon), std::cos(lat) * std::sin(lon), std::sin(lat));
  EXPECT_LT((R.col(2) - up).norm(), 1e-12);
}

TEST(SiteFrame, OrthometricHeightsNeedAGeoid) {
  SiteFrameOptions options;
  options.datum = HeightDatum::kOrthometric;
  const bool have_geoid = std::filesystem::exists("/usr/share/GeographicLib/geoids/egm96-5.pgm") ||
                          std::filesystem::exists("/usr/local/share/GeographicLib/geoids/egm96-5.pgm");
  if (have_geoid) {
    EXPECT_NO_THROW(SiteFrame(kAsuka, options));
    return;
  }
  try {
    SiteFrame site(kAsuka, options);
    ADD_FAILURE() << "orthometric heights accepted without a geoid";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("egm96-5"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("ellipsoidal"), std::string::npos) << e.what();
  }
}

TEST(SiteFrame, RefusesBadCoordinates) {
  EXPECT_THROW(SiteFrame({91, 0, 0}), InvalidArgument);
  EXPECT_THROW(SiteFrame({0, 200, 0}), InvalidArgument);
  EXPECT_THROW(SiteFrame({NAN, 0, 0}), InvalidArgument);
  const SiteFrame site(kAsuka);
  EXPECT_THROW(site.enu_from_geodetic({0, INFINITY, 0}), InvalidArgument);
  EXPECT_THROW(site.geodetic_from_enu({NAN, 0, 0}), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::calib
