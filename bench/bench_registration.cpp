// Registration: error against time on synthetic data with exact truth, beside the naive method.
//  1. Sky camera heading from a sun track (SPA at Asuka, Nara) vs track length and noise;
//     naive: the heading from one sun sighting, assuming the camera level (SPA azimuth minus
//     the sighting's azimuth in the camera).
//  2. HMD pose from surveyed tags through a wide OPENCV8 lens: ours (unit-vector seed, Ceres
//     refinement through the mrcal model) vs OpenCV solvePnP on a pinhole approximation
//     (K only) and vs OpenCV solvePnP given the exact OPENCV8 distortion (the fair peer).
// Usage: bench_registration [--quick]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "bench_common.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/calib/time.hpp"

using namespace skyshade;
using namespace skyshade::calib;

namespace {

constexpr double kDeg = M_PI / 180;

Eigen::Matrix3d sky_camera(double heading_deg, double tilt_deg, double tilt_axis_az_deg) {
  const double h = heading_deg * kDeg;
  const Eigen::Vector3d top(std::sin(h), std::cos(h), 0), z(0, 0, 1);
  const Eigen::Vector3d y = -top, x = y.cross(z);
  Eigen::Matrix3d R;
  R << x, y, z;
  return Eigen::AngleAxisd(tilt_deg * kDeg, enu_from_azimuth_elevation(tilt_axis_az_deg, 0)).toRotationMatrix() * R;
}

double wrap(double d) { return std::remainder(d, 360.0); }

void bench_heading(bool quick) {
  SkyOrientationOptions o;
  o.sun.latitude_deg = 34.47;
  o.sun.longitude_deg = 135.81;
  o.sun.height_m = 100;
  o.sun.delta_t_s = 69;
  o.max_heading_sigma_deg = 10;  // report, don't refuse, here
  o.min_track_span_deg = 0;
  const int trials = quick ? 5 : 30;
  // 2026-06-21 09:00 JST = 00:00 UTC.
  const std::int64_t t0 = days_from_civil(2026, 6, 21) * 86400LL * 1000000000LL;
  std::printf("\n== Sky camera heading from the sun's track (Asuka, 2026-06-21 09:00 JST, one sighting / 10 s,\n"
              "   camera tilted 0.8 deg, %d trials; naive = one sighting, camera assumed level) ==\n",
              trials);
  std::printf("%8s %9s %6s | %12s %12s %10s | %14s | %8s | %16s\n", "minutes", "noise_deg", "n", "rms_err_deg",
              "mean_sigma", "solve_ms", "naive_rms_deg", "ratio", "prior0.05_rms_deg");
  const Eigen::Matrix3d R_true = sky_camera(37.25, 0.8, 120);
  const double truth = heading_of(R_true);
  for (double minutes : {5.0, 10.0, 30.0, 60.0}) {
    for (double noise : {0.02, 0.05, 0.1}) {
      double se = 0, ss = 0, st = 0, sn = 0, sp = 0;
      std::size_t n = 0;
      for (int t = 0; t < trials; ++t) {
        std::mt19937 rng(static_cast<unsigned>(1000 * minutes + 17 * t + 100000 * noise));
        std::normal_distribution<double> g(0, 1), g_(0, 1);
        std::vector<SunSighting> track;
        for (double s = 0; s <= minutes * 60 + 1e-9; s += 10) {
          SunSighting x;
          x.wall_ns = t0 + static_cast<std::int64_t>(s * 1e9);
          const Eigen::Vector3d sun = sun_position(julian_day_from_unix_ns(x.wall_ns), o.sun).dir_enu;
          Eigen::Vector3d v = R_true.transpose() * sun;
          const Eigen::Vector3d e1 = v.unitOrthogonal(), e2 = v.cross(e1);
          x.dir_cam = (v + noise * kDeg * (g(rng) * e1 + g(rng) * e2)).normalized();
          x.sigma_deg = noise;
          track.push_back(x);
        }
        n = track.size();
        const double a = bench::now_s();
        const SkyOrientationResult r = estimate_sky_orientation(track, o);
        st += bench::now_s() - a;
        se += std::pow(wrap(r.heading_deg - truth), 2);
        // The same track with a level / IMU prior of 0.05 deg (its own error drawn too).
        SkyOrientationOptions op = o;
        GravityPrior prior;
        const Eigen::Vector3d up_cam = R_true.transpose() * Eigen::Vector3d::UnitZ();
        const Eigen::Vector3d u1 = up_cam.unitOrthogonal(), u2 = up_cam.cross(u1);
        prior.up_cam = (up_cam + 0.05 * kDeg * (g_(rng) * u1 + g_(rng) * u2)).normalized();
        prior.sigma_deg = 0.05;
        op.gravity_prior = prior;
        sp += std::pow(wrap(estimate_sky_orientation(track, op).heading_deg - truth), 2);
        ss += r.heading_sigma_deg;
        // Naive: the middle sighting, camera assumed level: heading = sun azimuth - the
        // sighting's azimuth in the camera (top edge = 0, x = -90 for a camera looking up).
        const SunSighting& m = track[track.size() / 2];
        const double sun_az = sun_position(julian_day_from_unix_ns(m.wall_ns), o.sun).azimuth_deg;
        const double cam_az = std::atan2(-m.dir_cam.x(), -m.dir_cam.y()) / kDeg;
        sn += std::pow(wrap(sun_az - cam_az - truth), 2);
      }
      const double rms = std::sqrt(se / trials), naive = std::sqrt(sn / trials);
      std::printf("%8.0f %9.2f %6zu | %12.5f %12.5f %10.3f | %14.4f | %7.1fx | %16.5f\n", minutes, noise, n, rms,
                  ss / trials, 1e3 * st / trials, naive, naive / rms, std::sqrt(sp / trials));
    }
  }
}

struct Scene {
  std::vector<SurveyedCorner> survey;
  std::vector<TagObservation> tags;
  Eigen::Isometry3d T_enu_cam;
};

Scene make_scene(const CameraModel& model, double noise_px, unsigned seed) {
  Scene s;
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, 0, 1, 0, -1, 0;
  s.T_enu_cam = Eigen::Isometry3d::Identity();
  s.T_enu_cam.linear() = Eigen::AngleAxisd(0.15, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
                         Eigen::AngleAxisd(-0.1, Eigen::Vector3d::UnitX()).toRotationMatrix() * R;
  s.T_enu_cam.translation() = Eigen::Vector3d(2, -6, 1.6);
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, 1);
  int id = 0;
  auto add_tag = [&](const Eigen::Vector3d& c, const Eigen::Vector3d& u, const Eigen::Vector3d& v) {
    const std::array<Eigen::Vector3d, 4> k = {c - 0.2 * u - 0.2 * v, c + 0.2 * u - 0.2 * v, c + 0.2 * u + 0.2 * v,
                                              c - 0.2 * u + 0.2 * v};
    TagObservation o;
    o.tag_id = id;
    bool ok = true;
    for (std::size_t i = 0; i < 4; ++i) {
      std::vector<PointStatus> st;
      const auto q = model.project({s.T_enu_cam.inverse() * k[i]}, &st);
      ok = ok && st[0] == PointStatus::kOk;
      o.corners_px[i] = q[0] + noise_px * Eigen::Vector2d(n(rng), n(rng));
      s.survey.push_back({id, static_cast<int>(i), k[i]});
    }
    if (ok) s.tags.push_back(o);
    ++id;
  };
  for (int i = -2; i <= 2; ++i)
    for (int j = 0; j < 2; ++j) add_tag({2 + 1.5 * i, 0, 0.8 + 1.2 * j}, {1, 0, 0}, {0, 0, 1});
  for (int j = 0; j < 3; ++j) add_tag({-1.5, -3 + 1.2 * j, 1.2}, {0, 1, 0}, {0, 0, 1});
  for (int i = 0; i < 3; ++i) add_tag({1 + 1.2 * i, -3, 0}, {1, 0, 0}, {0, 1, 0});
  return s;
}

struct PoseError {
  double pos_m = 0, rot_deg = 0, time_s = 0;
};

void accumulate(PoseError& e, const Eigen::Isometry3d& T, const Eigen::Isometry3d& truth, double t) {
  e.pos_m += (T.translation() - truth.translation()).squaredNorm();
  const Eigen::AngleAxisd aa(T.linear() * truth.linear().transpose());
  e.rot_deg += std::pow(aa.angle() / kDeg, 2);
  e.time_s += t;
}

Eigen::Isometry3d opencv_pnp(const Scene& s, const cv::Mat& K, const cv::Mat& dist) {
  std::vector<cv::Point3d> obj;
  std::vector<cv::Point2d> img;
  for (const auto& t : s.tags)
    for (int k = 0; k < 4; ++k) {
      for (const auto& c : s.survey)
        if (c.tag_id == t.tag_id && c.corner == k) obj.emplace_back(c.p_enu_m.x(), c.p_enu_m.y(), c.p_enu_m.z());
      img.emplace_back(t.corners_px[static_cast<std::size_t>(k)].x(), t.corners_px[static_cast<std::size_t>(k)].y());
    }
  cv::Mat rvec, tvec;
  cv::solvePnP(obj, img, K, dist, rvec, tvec, false, cv::SOLVEPNP_ITERATIVE);
  cv::Mat Rm;
  cv::Rodrigues(rvec, Rm);
  Eigen::Matrix3d R_cam_enu;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R_cam_enu(r, c) = Rm.at<double>(r, c);
  const Eigen::Vector3d t(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R_cam_enu.transpose();
  T.translation() = -(R_cam_enu.transpose() * t);
  return T;
}

void bench_pnp(bool quick) {
  const CameraModel model =
      CameraModel::load(std::string(SKYSHADE_FIXTURES_DIR) + "/camera-models/figueroa-opencv8.cameramodel");
  const auto& in = model.intrinsics();
  const cv::Mat K = (cv::Mat_<double>(3, 3) << in[0], 0, in[2], 0, in[1], in[3], 0, 0, 1);
  // OPENCV8 = k1 k2 p1 p2 k3 k4 k5 k6, OpenCV's own order.
  const cv::Mat dist8 = (cv::Mat_<double>(1, 8) << in[4], in[5], in[6], in[7], in[8], in[9], in[10], in[11]);
  const int trials = quick ? 5 : 30;
  std::printf("\n== HMD pose from %s tags (%s, %dx%d), 0.4 m tags 3-9 m away, %d trials ==\n", "surveyed",
              model.lensmodel_name().c_str(), model.width_px(), model.height_px(), trials);
  std::printf("%6s | %-40s | %12s %12s %10s\n", "noise", "method", "pos_rms_mm", "rot_rms_deg", "ms");
  for (double noise : {0.0, 0.3, 1.0}) {
    PoseError ours, seed, cv_pin, cv_8;
    std::size_t corners = 0;
    for (int t = 0; t < trials; ++t) {
      const Scene s = make_scene(model, noise, 500 + static_cast<unsigned>(t));
      corners = 4 * s.tags.size();
      double a = bench::now_s();
      HmdPoseOptions ho;  // the corner sigma the data has (a wrong one makes good corners outliers)
      ho.corner_sigma_px = std::max(noise, 0.05);
      const HmdPoseResult r = estimate_hmd_pose(model, s.tags, s.survey, ho);
      accumulate(ours, r.T_enu_hmd, s.T_enu_cam, bench::now_s() - a);
      accumulate(seed, r.T_enu_hmd_seed, s.T_enu_cam, 0);
      a = bench::now_s();
      const Eigen::Isometry3d Tp = opencv_pnp(s, K, cv::Mat());
      accumulate(cv_pin, Tp, s.T_enu_cam, bench::now_s() - a);
      a = bench::now_s();
      const Eigen::Isometry3d T8 = opencv_pnp(s, K, dist8);
      accumulate(cv_8, T8, s.T_enu_cam, bench::now_s() - a);
    }
    auto row = [&](const char* name, const PoseError& e) {
      std::printf("%6.2f | %-40s | %12.4f %12.5f %10.3f\n", noise, name, 1e3 * std::sqrt(e.pos_m / trials),
                  std::sqrt(e.rot_deg / trials), 1e3 * e.time_s / trials);
    };
    std::printf("%6.2f | (%zu corners)\n", noise, corners);
    row("ours: bearing seed + Ceres through mrcal", ours);
    row("  of which the closed-form seed alone", seed);
    row("OpenCV solvePnP, pinhole approximation", cv_pin);
    row("OpenCV solvePnP, exact OPENCV8 distortion", cv_8);
  }
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = bench::has_flag(argc, argv, "--quick");
  bench_heading(quick);
  bench_pnp(quick);
  return 0;
}
