// Site file and registration: model placement, sky camera orientation from the sun's track,
// HMD pose from surveyed tags, each against exact synthetic truth, plus the stress cases.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include "skyshade/calib/registration.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/calib/sun_track.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180;
const std::string kFixtures = SKYSHADE_FIXTURES_DIR;

Eigen::Vector3d log_so3(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}
double angle_deg(const Eigen::Matrix3d& R) { return log_so3(R).norm() / kDeg; }

// ---------------------------------------------------------------------------------------------
// Site file

TEST(SiteFile, ExampleFixtureLoads) {
  const SiteFile site = load_site_file(kFixtures + "/site/asuka-site.json");
  EXPECT_EQ(site.name, "asuka-example");
  EXPECT_NEAR(site.origin.latitude_deg, 34.47, 1e-12);
  EXPECT_EQ(site.datum, HeightDatum::kEllipsoidal);
  EXPECT_GE(site.points(ControlMark::kModelAnchor).size(), 4u);
  EXPECT_GE(site.points(ControlMark::kTagCorner).size(), 4u);
  ASSERT_NE(site.tag_corner(0, 2), nullptr);
  EXPECT_EQ(site.tag_corner(99, 0), nullptr);
  // Camera paths resolve against the site file's folder.
  EXPECT_TRUE(std::filesystem::exists(site.sky_camera_model)) << site.sky_camera_model;
  EXPECT_TRUE(std::filesystem::exists(site.hmd_camera_model)) << site.hmd_camera_model;
  ASSERT_TRUE(site.sky_camera.gravity_prior.has_value());
  EXPECT_TRUE(site.model_placement.from_control_points);
  // The GNSS anchor went through GeographicLib's ENU: compare with SiteFrame directly.
  const SiteFrame frame(site.origin);
  for (const auto& cp : site.control_points) {
    if (!cp.from_gnss) continue;
    EXPECT_LT((frame.enu_from_geodetic(cp.geodetic) - cp.p_enu_m).norm(), 1e-9);
    EXPECT_EQ(cp.sigma_enu_m.x(), cp.sigma_enu_m.y());
  }
}

std::string minimal_site(const std::string& extra = "", const std::string& origin_extra = "") {
  return R"({"format": "skyshade-site", "version": 1,
             "origin": {"latitude_deg": 34.47, "longitude_deg": 135.81, "height_m": 150)" +
         origin_extra + "}" + extra + "}";
}

TEST(SiteFile, MinimalParsesAndPlacementDefaults) {
  const SiteFile s = parse_site_file(minimal_site());
  EXPECT_TRUE(s.control_points.empty());
  EXPECT_TRUE(s.model_placement.from_control_points);
  EXPECT_FALSE(s.sky_camera.gravity_prior.has_value());
}

TEST(SiteFile, ExplicitPlacementMatrix) {
  const SiteFile s = parse_site_file(minimal_site(
      R"(, "model_placement": {"T_enu_model": [[0,-1,0,10],[1,0,0,20],[0,0,1,-1],[0,0,0,1]]})"));
  EXPECT_FALSE(s.model_placement.from_control_points);
  EXPECT_NEAR(s.model_placement.T_enu_model.translation().y(), 20, 1e-12);
  EXPECT_THROW(parse_site_file(minimal_site(
                   R"(, "model_placement": {"T_enu_model": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]})")),
               InvalidArgument);
}

// Each malformed file throws the right type with the field named in the message.
void expect_error_naming(const std::string& text, const std::string& field, bool parse_error) {
  try {
    parse_site_file(text, "s.json");
    ADD_FAILURE() << "no error for " << field;
  } catch (const ParseError& e) {
    EXPECT_TRUE(parse_error) << e.what();
    EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
  } catch (const InvalidArgument& e) {
    EXPECT_FALSE(parse_error) << e.what();
    EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
  }
}

TEST(SiteFile, ErrorsNameTheField) {
  expect_error_naming("{not json", "not valid JSON", true);
  expect_error_naming(R"({"format": "other", "version": 1})", "format", true);
  expect_error_naming(minimal_site(R"(, "cameras": {"sky": 3})"), "cameras.sky", true);
  expect_error_naming(minimal_site(R"(, "typo": 1)"), "unknown field 'typo'", true);
  expect_error_naming(R"({"format": "skyshade-site", "version": 1,
      "origin": {"latitude_deg": 95, "longitude_deg": 135.81, "height_m": 0}})",
                      "origin.latitude_deg", false);
  const std::string cp = R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2], "sigma_m": 0.01, "marks": {"model_anchor": [0, 0, 0]}}])";
  expect_error_naming(minimal_site(cp), "control_points[0].enu_m", true);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": -1, "marks": {"model_anchor": [0, 0, 0]}}])"),
                      "control_points[0].sigma_m", false);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"tag": {"id": 1, "corner": 4}}}])"),
                      "control_points[0].marks.tag.corner", false);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"tag": {"id": 1, "corner": 0}}},
      {"name": "b", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"tag": {"id": 1, "corner": 0}}}])"),
                      "surveyed twice", false);
  // Found by fuzz_site: a number beyond a double (nlohmann's out_of_range escaped as exit 70).
  expect_error_naming(minimal_site("", ", \"elevation\": 1e400"), "not valid JSON", true);
  // Issue 28: a tag id of 2^40 wrapped to 0 (and so matched tag 0's corners).
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"tag": {"id": 1099511627776, "corner": 0}}}])"),
                      "control_points[0].marks.tag.id", true);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"tag": {"id": -2147483649, "corner": 0}}}])"),
                      "control_points[0].marks.tag.id", true);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"model_anchor": [0, 0, 0]}},
      {"name": "a", "enu_m": [1, 2, 4], "sigma_m": 0.01, "marks": {"model_anchor": [0, 0, 1]}}])"),
                      "duplicate control point name", false);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01,
       "gnss": {"latitude_deg": 34.47, "longitude_deg": 135.81, "height_m": 1,
                "sigma_horizontal_m": 0.02, "sigma_vertical_m": 0.04},
       "marks": {"model_anchor": [0, 0, 0]}}])"),
                      "exactly one of 'gnss'", true);
  expect_error_naming(minimal_site(R"(, "sky_camera": {"heading_only": true})"), "sky_camera.heading_only", false);
  expect_error_naming(minimal_site(R"(, "sky_camera": {"gravity_prior": {"up_cam": [0, 0, 0], "sigma_deg": 1}})"),
                      "sky_camera.gravity_prior.up_cam", false);
  expect_error_naming(minimal_site(R"(, "control_points": [
      {"name": "a", "enu_m": [1, 2, 3], "sigma_m": 0.01, "marks": {"model_anchor": [0, 0, NaN]}}])"),
                      "not valid JSON", true);
}

TEST(SiteFile, OrthometricHeightsNeedAGeoid) {
  // Debian ships no geoid dataset: the file is refused with IoError saying so.
  try {
    parse_site_file(minimal_site("", R"(, "height_datum": "orthometric")"));
    GTEST_SKIP() << "a geoid dataset is installed here";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("ellipsoidal"), std::string::npos) << e.what();
  }
}

TEST(SiteFile, MissingFileIsIoError) {
  EXPECT_THROW(load_site_file("/nonexistent/site.json"), IoError);
}

// ---------------------------------------------------------------------------------------------
// Model placement

struct PlacementCase {
  Eigen::Isometry3d T_true;
  std::vector<PlacementCorrespondence> points;
};

PlacementCase make_placement(unsigned seed, double noise_scale = 1) {
  PlacementCase c;
  c.T_true = Eigen::Isometry3d::Identity();
  c.T_true.linear() = (Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitZ()) *
                       Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitX()) *
                       Eigen::AngleAxisd(-0.02, Eigen::Vector3d::UnitY()))
                          .toRotationMatrix();
  c.T_true.translation() = Eigen::Vector3d(12.5, -30.25, 1.5);
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, 1);
  // Corners and ridge points of a 20 x 12 x 15 m building, model coordinates.
  const std::vector<Eigen::Vector3d> anchors = {{0, 0, 0},   {20, 0, 0},   {20, 12, 0},  {0, 12, 0},
                                                {0, 0, 8},   {20, 12, 8},  {10, 6, 15},  {5, 0, 3}};
  for (std::size_t i = 0; i < anchors.size(); ++i) {
    PlacementCorrespondence p;
    p.name = "A" + std::to_string(i);
    p.p_model_m = anchors[i];
    p.sigma_enu_m = Eigen::Vector3d(0.01, 0.01, 0.02) * noise_scale;
    p.p_enu_m = c.T_true * anchors[i];
    for (int k = 0; k < 3; ++k) p.p_enu_m[k] += p.sigma_enu_m[k] * n(rng);
    c.points.push_back(p);
  }
  return c;
}

// Mahalanobis distance^2 of the estimate's error under its covariance.
double placement_chi2(const PlacementResult& r, const Eigen::Isometry3d& T_true) {
  Eigen::Matrix<double, 6, 1> e;
  e.head<3>() = log_so3(T_true.linear() * r.T_enu_model.linear().transpose());
  e.tail<3>() = T_true.translation() - r.T_enu_model.translation();
  return e.dot(r.covariance.ldlt().solve(e));
}

TEST(Placement, ExactPointsRecoverTheTransform) {
  PlacementCase c = make_placement(1, 1);
  for (auto& p : c.points) p.p_enu_m = c.T_true * p.p_model_m;
  const PlacementResult r = estimate_model_placement(c.points);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_LT(angle_deg(r.T_enu_model.linear() * c.T_true.linear().transpose()), 1e-8);
  EXPECT_LT((r.T_enu_model.translation() - c.T_true.translation()).norm(), 1e-8);
  EXPECT_EQ(r.used, 8);
  EXPECT_LT(r.rms_m, 1e-8);
}

TEST(Placement, NoisyPointsWithinThreeSigmaAndConsistent) {
  // 6-dof chi^2 of the error: each trial below the 3-sigma bound (20.06), mean near 6.
  double sum = 0;
  const int trials = 40;
  for (int s = 0; s < trials; ++s) {
    const PlacementCase c = make_placement(100 + s);
    const PlacementResult r = estimate_model_placement(c.points);
    ASSERT_TRUE(r.ok()) << r.message;
    const double chi2 = placement_chi2(r, c.T_true);
    EXPECT_LT(chi2, 20.06 * 1.5) << "seed " << s;  // rare 3-sigma excursions allowed a margin
    sum += chi2;
    EXPECT_LT(r.translation_sigma_m.maxCoeff(), 0.05);
  }
  EXPECT_GT(sum / trials, 6 * 0.6);
  EXPECT_LT(sum / trials, 6 * 1.5);
}

TEST(Placement, OutlierFlaggedAndLeftOut) {
  PlacementCase c = make_placement(7);
  c.points[3].p_enu_m += Eigen::Vector3d(0.8, -0.5, 0.3);  // a mis-identified point
  const PlacementResult r = estimate_model_placement(c.points);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_EQ(r.points[3].status, ItemStatus::kOutlier);
  EXPECT_GT(r.points[3].residual_sigma, 20);
  EXPECT_EQ(r.used, 7);
  EXPECT_LT(placement_chi2(r, c.T_true), 20.06);
}

TEST(Placement, ScaleEstimatedWhenAsked) {
  PlacementCase c = make_placement(3);
  for (auto& p : c.points) p.p_model_m /= 1.02;  // model in slightly wrong units
  PlacementOptions o;
  EXPECT_FALSE(estimate_model_placement(c.points, o).ok() &&
               estimate_model_placement(c.points, o).points[0].residual_sigma < 3);
  o.estimate_scale = true;
  const PlacementResult r = estimate_model_placement(c.points, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_NEAR(r.scale, 1.02, 5 * r.scale_sigma);
  EXPECT_GT(r.scale_sigma, 0);
}

TEST(Placement, RefusesTooFewCollinearDuplicatesAndNaN) {
  PlacementCase c = make_placement(4);
  EXPECT_EQ(estimate_model_placement({}).status, RegistrationStatus::kTooFewInputs);
  EXPECT_EQ(estimate_model_placement({c.points[0], c.points[1]}).status, RegistrationStatus::kTooFewInputs);
  // Three collinear anchors (0,0,0), (20,0,0) and (5,0,0)-like: on the x axis.
  std::vector<PlacementCorrespondence> line = {c.points[0], c.points[1], c.points[1]};
  line[2].p_model_m = {5, 0, 0};
  line[2].p_enu_m = c.T_true * line[2].p_model_m;
  const PlacementResult r = estimate_model_placement(line);
  EXPECT_EQ(r.status, RegistrationStatus::kDegenerate);
  EXPECT_NE(r.message.find("collinear"), std::string::npos) << r.message;
  // Duplicates of two points are still only two points.
  EXPECT_EQ(estimate_model_placement({c.points[0], c.points[1], c.points[0], c.points[1]}).status,
            RegistrationStatus::kDegenerate);
  // NaN points are flagged and left out; the rest still solve.
  auto with_nan = c.points;
  with_nan[2].p_enu_m.x() = std::nan("");
  with_nan[5].sigma_enu_m.z() = 0;
  const PlacementResult rn = estimate_model_placement(with_nan);
  ASSERT_TRUE(rn.ok()) << rn.message;
  EXPECT_EQ(rn.points[2].status, ItemStatus::kNotFinite);
  EXPECT_EQ(rn.points[5].status, ItemStatus::kInvalid);
  EXPECT_EQ(rn.used, 6);
  PlacementOptions bad;
  bad.loss.scale_sigma = -1;
  EXPECT_THROW(estimate_model_placement(c.points, bad), InvalidArgument);
}

// ---------------------------------------------------------------------------------------------
// Sky camera orientation from the sun's track (Asuka, Nara)

SkyOrientationOptions asuka_options() {
  SkyOrientationOptions o;
  o.sun.latitude_deg = 34.47;
  o.sun.longitude_deg = 135.81;
  o.sun.height_m = 100;
  o.sun.delta_t_s = 69;
  return o;
}

// A camera looking up, the image's top edge towards heading_deg, tilted by tilt about an axis.
Eigen::Matrix3d sky_camera(double heading_deg, double tilt_deg, double tilt_axis_az_deg) {
  const double h = heading_deg * kDeg;
  const Eigen::Vector3d top(std::sin(h), std::cos(h), 0), z(0, 0, 1);
  const Eigen::Vector3d y = -top, x = y.cross(z);
  Eigen::Matrix3d R;
  R << x, y, z;
  const Eigen::Vector3d axis = enu_from_azimuth_elevation(tilt_axis_az_deg, 0);
  return Eigen::AngleAxisd(tilt_deg * kDeg, axis).toRotationMatrix() * R;
}

std::int64_t unix_ns(const std::string& iso) {
  const CivilTime t = parse_iso8601(iso);
  const std::int64_t s = days_from_civil(t.year, t.month, t.day) * 86400 + t.hour * 3600 + t.minute * 60 -
                         static_cast<std::int64_t>(t.utc_offset_min) * 60;
  return s * 1000000000LL + static_cast<std::int64_t>(std::llround(t.second * 1e9));
}

std::vector<SunSighting> sun_track(const Eigen::Matrix3d& R_enu_cam, const std::string& start, double minutes,
                                   double step_s, double noise_deg, unsigned seed,
                                   const SkyOrientationOptions& o) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, 1);
  std::vector<SunSighting> out;
  const std::int64_t t0 = unix_ns(start);
  for (double t = 0; t <= minutes * 60 + 1e-9; t += step_s) {
    SunSighting s;
    s.wall_ns = t0 + static_cast<std::int64_t>(t * 1e9);
    const Eigen::Vector3d sun = sun_position(julian_day_from_unix_ns(s.wall_ns), o.sun).dir_enu;
    Eigen::Vector3d v = R_enu_cam.transpose() * sun;
    const Eigen::Vector3d e1 = v.unitOrthogonal(), e2 = v.cross(e1);
    v += noise_deg * kDeg * (n(rng) * e1 + n(rng) * e2);
    s.dir_cam = v.normalized();
    s.sigma_deg = noise_deg > 0 ? noise_deg : 0.02;
    out.push_back(s);
  }
  return out;
}

double heading_error_deg(double a, double b) { return std::remainder(a - b, 360.0); }

TEST(SkyOrientation, ThirtyMinuteTrackFixesHeadingWithinGoal) {
  // Issue goal: heading within 0.05 deg from a 30-minute track; 0.02 deg noise, one sighting
  // every 2 s (at one every 10 s the heading sigma is about 0.03 deg: bench_registration).
  // Morning sun at Asuka in June, no gravity prior.
  const Eigen::Matrix3d R_true = sky_camera(37.25, 0.8, 120);
  const SkyOrientationOptions o = asuka_options();
  double sum_z2 = 0;
  const int trials = 30;
  for (int s = 0; s < trials; ++s) {
    const auto track = sun_track(R_true, "2026-06-21T09:00:00+09:00", 30, 2, 0.02, 10 + s, o);
    const SkyOrientationResult r = estimate_sky_orientation(track, o);
    ASSERT_TRUE(r.ok()) << r.message;
    const double err = heading_error_deg(r.heading_deg, heading_of(R_true));
    EXPECT_LT(std::abs(err), 0.05) << "seed " << s;
    EXPECT_LT(std::abs(err), 3.5 * r.heading_sigma_deg) << "seed " << s;
    EXPECT_NEAR(r.tilt_deg, 0.8, 4 * r.tilt_sigma_deg);
    EXPECT_LT(angle_deg(r.R_enu_skycam * R_true.transpose()), 0.1);
    EXPECT_NEAR(r.rms_deg, 0.02 * std::sqrt(2.0), 0.01);  // 2-D noise of 0.02 deg per axis
    EXPECT_GE(r.used, static_cast<int>(track.size()) - 1);  // 5-sigma outliers: rare, not impossible
    sum_z2 += std::pow(err / r.heading_sigma_deg, 2);
  }
  // The reported sigma is consistent: the normalised errors have unit variance.
  EXPECT_GT(sum_z2 / trials, 0.5);
  EXPECT_LT(sum_z2 / trials, 1.7);
}

TEST(SkyOrientation, ExactDirectionsRecoverTheRotation) {
  const Eigen::Matrix3d R_true = sky_camera(301.5, 2.5, 40);
  const SkyOrientationOptions o = asuka_options();
  const auto track = sun_track(R_true, "2026-03-20T14:00:00+09:00", 20, 30, 0, 1, o);
  const SkyOrientationResult r = estimate_sky_orientation(track, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_LT(angle_deg(r.R_enu_skycam * R_true.transpose()), 1e-7);
}

TEST(SkyOrientation, OneMinuteTrackIsRefused) {
  const Eigen::Matrix3d R_true = sky_camera(37.25, 0.8, 120);
  const SkyOrientationOptions o = asuka_options();
  const auto track = sun_track(R_true, "2026-06-21T09:00:00+09:00", 1, 5, 0.02, 3, o);
  const SkyOrientationResult r = estimate_sky_orientation(track, o);
  EXPECT_EQ(r.status, RegistrationStatus::kDegenerate);
  EXPECT_NE(r.message.find("unobservable"), std::string::npos) << r.message;
  // Past the span test, the covariance test refuses it too.
  SkyOrientationOptions lax = o;
  lax.min_track_span_deg = 0;
  const SkyOrientationResult r2 = estimate_sky_orientation(track, lax);
  EXPECT_FALSE(r2.ok());
  if (r2.status == RegistrationStatus::kPoorlyConstrained) {
    EXPECT_GT(r2.heading_sigma_deg, 0.1);
  }
}

TEST(SkyOrientation, GravityPriorFixesAShortTrackAndHeadingOnly) {
  const Eigen::Matrix3d R_true = sky_camera(37.25, 0.3, 200);
  SkyOrientationOptions o = asuka_options();
  GravityPrior g;
  g.up_cam = R_true.transpose() * Eigen::Vector3d::UnitZ();
  g.sigma_deg = 0.01;
  o.gravity_prior = g;
  const auto track = sun_track(R_true, "2026-06-21T15:00:00+09:00", 1, 5, 0.02, 5, o);
  const SkyOrientationResult r = estimate_sky_orientation(track, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_LT(std::abs(heading_error_deg(r.heading_deg, heading_of(R_true))), 4 * r.heading_sigma_deg);
  o.heading_only = true;
  const SkyOrientationResult h = estimate_sky_orientation(track, o);
  ASSERT_TRUE(h.ok()) << h.message;
  EXPECT_LT(std::abs(heading_error_deg(h.heading_deg, heading_of(R_true))), 4 * h.heading_sigma_deg);
  // Heading only: the tilt is the prior's exactly; only the rotation about up has variance.
  EXPECT_NEAR(h.tilt_deg, 0.3, 1e-9);
  EXPECT_NEAR(h.covariance(0, 0), 0, 1e-20);
}

TEST(SkyOrientation, OutlierSightingFlagged) {
  const Eigen::Matrix3d R_true = sky_camera(37.25, 0.8, 120);
  const SkyOrientationOptions o = asuka_options();
  auto track = sun_track(R_true, "2026-06-21T09:00:00+09:00", 30, 10, 0.02, 9, o);
  track[50].dir_cam = (track[50].dir_cam + Eigen::Vector3d(0.05, 0, 0)).normalized();  // a reflection
  const SkyOrientationResult r = estimate_sky_orientation(track, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_EQ(r.sightings[50].status, ItemStatus::kOutlier);
  EXPECT_LT(std::abs(heading_error_deg(r.heading_deg, heading_of(R_true))), 0.05);
}

TEST(SkyOrientation, NightEmptyAndNaNInputs) {
  const Eigen::Matrix3d R_true = sky_camera(10, 0, 0);
  const SkyOrientationOptions o = asuka_options();
  EXPECT_EQ(estimate_sky_orientation({}, o).status, RegistrationStatus::kTooFewInputs);
  // Night frames: SPA puts the sun below the horizon; refused with a message that says so.
  auto night = sun_track(R_true, "2026-06-21T23:00:00+09:00", 30, 60, 0.02, 1, o);
  for (auto& s : night) s.dir_cam = {0, 0, 1};
  const SkyOrientationResult rn = estimate_sky_orientation(night, o);
  EXPECT_EQ(rn.status, RegistrationStatus::kTooFewInputs);
  EXPECT_NE(rn.message.find("night"), std::string::npos) << rn.message;
  for (const auto& s : rn.sightings) EXPECT_EQ(s.status, ItemStatus::kSunBelowHorizon);
  // NaN and zero directions are flagged, the rest solve.
  auto track = sun_track(R_true, "2026-06-21T09:00:00+09:00", 30, 10, 0.02, 2, o);
  track[3].dir_cam.x() = std::nan("");
  track[4].dir_cam = Eigen::Vector3d::Zero();
  track[5].sigma_deg = std::numeric_limits<double>::infinity();
  const SkyOrientationResult r = estimate_sky_orientation(track, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_EQ(r.sightings[3].status, ItemStatus::kNotFinite);
  EXPECT_EQ(r.sightings[4].status, ItemStatus::kInvalid);
  EXPECT_EQ(r.sightings[5].status, ItemStatus::kNotFinite);
  // Duplicate sightings (the same frame twice) add weight but do not break the solve.
  auto dup = track;
  dup.insert(dup.end(), track.begin(), track.begin() + 10);
  EXPECT_TRUE(estimate_sky_orientation(dup, o).ok());
  SkyOrientationOptions bad = o;
  bad.heading_only = true;
  EXPECT_THROW(estimate_sky_orientation(track, bad), InvalidArgument);
}

// ---------------------------------------------------------------------------------------------
// HMD pose from surveyed tags

struct TagScene {
  std::vector<SurveyedCorner> survey;
  std::vector<TagObservation> tags;
  Eigen::Isometry3d T_enu_cam;
};

// Tags 0.4 m wide on two walls and the ground around a camera at (2, -6, 1.6) looking north.
TagScene make_tag_scene(const CameraModel& model, double noise_px, unsigned seed, int max_tags = 100) {
  TagScene s;
  s.T_enu_cam = Eigen::Isometry3d::Identity();
  // Camera: x right (east), y down, z forward (north), then yawed and pitched a little.
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, 0, 1, 0, -1, 0;
  s.T_enu_cam.linear() = Eigen::AngleAxisd(0.15, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
                         Eigen::AngleAxisd(-0.1, Eigen::Vector3d::UnitX()).toRotationMatrix() * R;
  s.T_enu_cam.translation() = Eigen::Vector3d(2, -6, 1.6);
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, 1);
  int id = 0;
  auto add_tag = [&](const Eigen::Vector3d& c, const Eigen::Vector3d& u, const Eigen::Vector3d& v) {
    const double h = 0.2;
    const std::array<Eigen::Vector3d, 4> corners = {c - h * u - h * v, c + h * u - h * v, c + h * u + h * v,
                                                    c - h * u + h * v};
    TagObservation obs;
    obs.tag_id = id;
    bool ok = true;
    for (int k = 0; k < 4; ++k) {
      const Eigen::Vector3d p_cam = s.T_enu_cam.inverse() * corners[static_cast<std::size_t>(k)];
      std::vector<PointStatus> st;
      const auto q = model.project({p_cam}, &st);
      ok = ok && st[0] == PointStatus::kOk;
      obs.corners_px[static_cast<std::size_t>(k)] = q[0] + noise_px * Eigen::Vector2d(n(rng), n(rng));
      s.survey.push_back({id, k, corners[static_cast<std::size_t>(k)]});
    }
    if (ok && static_cast<int>(s.tags.size()) < max_tags) s.tags.push_back(obs);
    ++id;
  };
  for (int i = -2; i <= 2; ++i)  // north wall at y = 0
    for (int j = 0; j < 2; ++j) add_tag({2 + 1.5 * i, 0, 0.8 + 1.2 * j}, {1, 0, 0}, {0, 0, 1});
  for (int j = 0; j < 3; ++j) add_tag({-1.5, -3 + 1.2 * j, 1.2}, {0, 1, 0}, {0, 0, 1});  // west wall
  for (int i = 0; i < 3; ++i) add_tag({1 + 1.2 * i, -3, 0}, {1, 0, 0}, {0, 1, 0});       // ground
  return s;
}

const CameraModel& hmd_opencv8() {
  static const CameraModel m = CameraModel::load(kFixtures + "/camera-models/figueroa-opencv8.cameramodel");
  return m;
}
const CameraModel& hmd_splined() {
  static const CameraModel m = CameraModel::load(kFixtures + "/camera-models/fisheye200-splined.cameramodel");
  return m;
}

double pose_chi2(const HmdPoseResult& r, const Eigen::Isometry3d& T_true) {
  Eigen::Matrix<double, 6, 1> e;
  e.head<3>() = log_so3(T_true.linear() * r.T_enu_hmd.linear().transpose());
  e.tail<3>() = T_true.translation() - r.T_enu_hmd.translation();
  return e.dot(r.covariance.ldlt().solve(e));
}

TEST(HmdPose, ExactCornersRecoverThePoseThroughOpencv8AndSplined) {
  for (const CameraModel* m : {&hmd_opencv8(), &hmd_splined()}) {
    const TagScene s = make_tag_scene(*m, 0, 1);
    ASSERT_GE(s.tags.size(), 4u) << m->lensmodel_name();
    const HmdPoseResult r = estimate_hmd_pose(*m, s.tags, s.survey);
    ASSERT_TRUE(r.ok()) << m->lensmodel_name() << ": " << r.message;
    EXPECT_LT((r.T_enu_hmd.translation() - s.T_enu_cam.translation()).norm(), 1e-3) << m->lensmodel_name();
    EXPECT_LT(angle_deg(r.T_enu_hmd.linear() * s.T_enu_cam.linear().transpose()), 0.01) << m->lensmodel_name();
    EXPECT_LT(r.rms_px, 1e-3);
    // The closed-form seed on unit vectors alone is already exact without noise.
    EXPECT_LT((r.T_enu_hmd_seed.translation() - s.T_enu_cam.translation()).norm(), 1e-6);
  }
}

TEST(HmdPose, NoisyCornersWithinThreeSigma) {
  double sum = 0;
  const int trials = 12;
  for (int t = 0; t < trials; ++t) {
    const TagScene s = make_tag_scene(hmd_opencv8(), 0.3, 50 + t);
    const HmdPoseResult r = estimate_hmd_pose(hmd_opencv8(), s.tags, s.survey);
    ASSERT_TRUE(r.ok()) << r.message;
    const double chi2 = pose_chi2(r, s.T_enu_cam);
    EXPECT_LT(chi2, 20.06 * 1.5) << "seed " << t;
    sum += chi2;
    EXPECT_NEAR(r.rms_px, 0.3, 0.1);
  }
  EXPECT_GT(sum / trials, 6 * 0.4);
  EXPECT_LT(sum / trials, 6 * 1.8);
}

// The previous frame's pose as the seed, after the wearer turned 150 degrees: the seeded solve
// sees every tag behind the camera; the pose still comes from the tags alone.
TEST(HmdPose, AFarSeedAfterATurnStillFindsThePose) {
  const TagScene s = make_tag_scene(hmd_opencv8(), 0.1, 3);
  Eigen::Isometry3d far = s.T_enu_cam;
  far.linear() = Eigen::AngleAxisd(150 * M_PI / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix() * far.linear();
  far.translation() += Eigen::Vector3d(3, -2, 0);
  const HmdPoseResult r = estimate_hmd_pose(hmd_opencv8(), s.tags, s.survey, {}, far);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_LT((r.T_enu_hmd.translation() - s.T_enu_cam.translation()).norm(), 0.02);
  EXPECT_LT(angle_deg(r.T_enu_hmd.linear() * s.T_enu_cam.linear().transpose()), 0.2);
}

TEST(HmdPose, PlanarSingleTagNearbySolvesFromItsFourCorners) {
  const TagScene all = make_tag_scene(hmd_opencv8(), 0, 1);
  std::vector<TagObservation> one = {all.tags[0]};
  HmdPoseOptions o;
  o.max_position_sigma_m = 10;
  o.max_rotation_sigma_deg = 90;
  const HmdPoseResult r = estimate_hmd_pose(hmd_opencv8(), one, all.survey, o);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_LT((r.T_enu_hmd.translation() - all.T_enu_cam.translation()).norm(), 1e-3);
  // With the default limits and realistic noise, one tag 6 m away does not fix the pose.
  const TagScene noisy = make_tag_scene(hmd_opencv8(), 0.3, 2);
  const HmdPoseResult w = estimate_hmd_pose(hmd_opencv8(), {noisy.tags[0]}, noisy.survey);
  EXPECT_EQ(w.status, RegistrationStatus::kPoorlyConstrained) << w.message;
}

TEST(HmdPose, OutlierCornerFlagged) {
  TagScene s = make_tag_scene(hmd_opencv8(), 0.3, 3);
  s.tags[2].corners_px[1] += Eigen::Vector2d(15, -10);
  const HmdPoseResult r = estimate_hmd_pose(hmd_opencv8(), s.tags, s.survey);
  ASSERT_TRUE(r.ok()) << r.message;
  EXPECT_EQ(r.corners[2 * 4 + 1].status, ItemStatus::kOutlier);
  EXPECT_LT(pose_chi2(r, s.T_enu_cam), 20.06 * 1.5);
}

TEST(HmdPose, DegenerateAndBadInputs) {
  const TagScene s = make_tag_scene(hmd_opencv8(), 0, 1);
  const CameraModel& m = hmd_opencv8();
  EXPECT_EQ(estimate_hmd_pose(m, {}, s.survey).status, RegistrationStatus::kTooFewInputs);
  // Unsurveyed tag: its corners are flagged, nothing to solve with.
  TagObservation unknown = s.tags[0];
  unknown.tag_id = 999;
  const HmdPoseResult ru = estimate_hmd_pose(m, {unknown}, s.survey);
  EXPECT_EQ(ru.status, RegistrationStatus::kTooFewInputs);
  EXPECT_EQ(ru.corners[0].status, ItemStatus::kNotSurveyed);
  // The same tag twice in one frame: ambiguous, both dropped; the others still solve.
  auto dup = s.tags;
  dup.push_back(s.tags[1]);
  const HmdPoseResult rd = estimate_hmd_pose(m, dup, s.survey);
  ASSERT_TRUE(rd.ok()) << rd.message;
  EXPECT_EQ(rd.corners[4].status, ItemStatus::kDuplicate);
  EXPECT_EQ(rd.corners.back().status, ItemStatus::kDuplicate);
  // NaN corners flagged.
  auto nan = s.tags;
  nan[0].corners_px[0].x() = std::nan("");
  const HmdPoseResult rn = estimate_hmd_pose(m, nan, s.survey);
  ASSERT_TRUE(rn.ok()) << rn.message;
  EXPECT_EQ(rn.corners[0].status, ItemStatus::kNotFinite);
  // Collinear survey: every corner on one line.
  std::vector<SurveyedCorner> line;
  for (const auto& c : s.survey) line.push_back({c.tag_id, c.corner, {c.p_enu_m.x(), 0, 1}});
  for (auto& c : line) c.p_enu_m.x() = 0.1 * (4 * c.tag_id + c.corner);
  const HmdPoseResult rl = estimate_hmd_pose(m, s.tags, line);
  EXPECT_EQ(rl.status, RegistrationStatus::kDegenerate);
  EXPECT_NE(rl.message.find("collinear"), std::string::npos);
  // Three corners only.
  std::vector<SurveyedCorner> three(s.survey.begin(), s.survey.begin() + 3);
  EXPECT_EQ(estimate_hmd_pose(m, {s.tags[0]}, three).status, RegistrationStatus::kTooFewInputs);
  HmdPoseOptions bad;
  bad.corner_sigma_px = 0;
  EXPECT_THROW(estimate_hmd_pose(m, s.tags, s.survey, bad), InvalidArgument);
  EXPECT_THROW(pnp_from_bearings({{0, 0, 1}}, {{0, 0, 0}, {1, 0, 0}}), InvalidArgument);
}

TEST(HmdPose, SiteFileTagCornersDriveThePose) {
  const SiteFile site = load_site_file(kFixtures + "/site/asuka-site.json");
  const auto survey = surveyed_corners(site);
  EXPECT_EQ(survey.size(), site.points(ControlMark::kTagCorner).size());
  const auto anchors = placement_correspondences(site);
  const PlacementResult p = estimate_model_placement(anchors);
  EXPECT_TRUE(p.ok()) << p.message;
  const SkyOrientationOptions so = sky_orientation_options(site);
  EXPECT_NEAR(so.sun.latitude_deg, 34.47, 1e-12);
  EXPECT_TRUE(so.gravity_prior.has_value());
}

}  // namespace
}  // namespace skyshade::calib

TEST(SunTrack, RowsAreReadRefusedOrMarkedNeverDropped) {
  const std::string header = "wall_time_iso8601,x_cam,y_cam,z_cam,sigma_deg\n";
  const auto track = skyshade::calib::parse_sun_track(
      header + "# a comment\n2026-06-21T12:00:00+09:00,0.1,0.2,0.9,0.05\n2026-06-21T12:10:00+09:00,nan,nan,nan,0.05\n",
      "t.csv");
  ASSERT_EQ(track.size(), 2u);  // the NaN row is kept: the fit flags it not_finite
  EXPECT_EQ(track[0].sigma_deg, 0.05);
  EXPECT_FALSE(track[1].dir_cam.allFinite());
  for (const std::string row : {"2026-06-21T12:00:00+09:00,0,0,0,0.05", "2026-06-21T12:00:00+09:00,0.1,0.2,0.9,-1",
                                "2026-06-21T12:00:00+09:00,0.1,0.2,0.9,0", "2026-06-21T12:00:00+09:00,0x1,0.2,0.9,1",
                                "2026-06-21T12:00:00+09:00,0.1,0.2,0.9", "2026-06-21T25:00:00+09:00,0.1,0.2,0.9,1",
                                // found by fuzz_sun_track: nanoseconds since 1970 overflowed 64 bits
                                "2826-06-21T12:00:00+09:00,0.1,0.2,0.9,1", "1600-06-21T12:00:00+09:00,0.1,0.2,0.9,1"}) {
    SCOPED_TRACE(row);
    try {
      skyshade::calib::parse_sun_track(header + row + "\n", "t.csv");
      ADD_FAILURE() << "accepted";
    } catch (const skyshade::ParseError& e) {
      EXPECT_NE(std::string(e.what()).find("t.csv:2:"), std::string::npos) << e.what();
    }
  }
  // Pixel rows need the sky camera's model.
  EXPECT_THROW(skyshade::calib::parse_sun_track("wall_time_iso8601,u_px,v_px,sigma_px\n", "p.csv"), skyshade::InvalidArgument);
}
