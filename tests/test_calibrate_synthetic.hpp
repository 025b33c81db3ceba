#pragma once
// Synthetic board views with exact truth, for test_calibrate and bench_calibrate: a board placed
// at random poses in front of a known camera model, corners projected through it, Gaussian noise.
#include <algorithm>
#include <array>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "skyshade/calib/calibrate.hpp"
#include "skyshade/calib/camera_model.hpp"

namespace skyshade::calib::synthetic {

struct SceneOptions {
  int nviews = 40;
  int width_n = 10, height_n = 10;
  double spacing_m = 0.05;
  double range_min_m = 0.5, range_max_m = 1.5;
  double max_off_axis_deg = 85;   // board centres up to this far off the optical axis
  double max_tilt_deg = 40;       // board normal vs the ray to its centre
  double noise_px = 0.3;
  int min_points = 20;            // views with fewer visible points are regenerated
  unsigned seed = 1;
};

struct Scene {
  std::vector<ViewCorners> views;
  std::vector<std::array<double, 6>> rt_cam_board;  // truth
};

inline Scene make_scene(const CameraModel& truth, const SceneOptions& o) {
  std::mt19937 rng(o.seed);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const auto board = calibration_object_points(o.width_n, o.height_n, o.spacing_m);
  const Eigen::Vector3d centre_b((o.width_n - 1) * o.spacing_m / 2, (o.height_n - 1) * o.spacing_m / 2, 0);
  Scene scene;
  const double pi = 3.14159265358979323846;
  int tries = 0;
  while (static_cast<int>(scene.views.size()) < o.nviews && tries++ < 100 * o.nviews) {
    // Board centre direction: uniform in solid angle within the cone.
    const double cmin = std::cos(o.max_off_axis_deg * pi / 180);
    const double cz = 1 - uni(rng) * (1 - cmin);
    const double az = 2 * pi * uni(rng);
    const double sz = std::sqrt(std::max(0.0, 1 - cz * cz));
    const Eigen::Vector3d dir(sz * std::cos(az), sz * std::sin(az), cz);
    const double range = o.range_min_m + uni(rng) * (o.range_max_m - o.range_min_m);
    // Board z along the ray (front towards the camera), then tilted and rolled.
    const Eigen::Matrix3d R_face =
        Eigen::Quaterniond::FromTwoVectors(Eigen::Vector3d::UnitZ(), dir).toRotationMatrix();
    const double tilt = o.max_tilt_deg * pi / 180 * std::sqrt(uni(rng));
    const double tilt_az = 2 * pi * uni(rng);
    const double roll = (uni(rng) - 0.5) * pi / 3;
    const Eigen::Matrix3d R =
        R_face * Eigen::AngleAxisd(tilt, Eigen::Vector3d(std::cos(tilt_az), std::sin(tilt_az), 0)).toRotationMatrix() *
        Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    const Eigen::Vector3d t = dir * range - R * centre_b;
    std::vector<Eigen::Vector3d> pc;
    for (const auto& p : board) pc.push_back(R * p + t);
    std::vector<PointStatus> st;
    const auto q = truth.project(pc, &st);
    ViewCorners v;
    v.image = "synthetic-" + std::to_string(scene.views.size()) + ".png";
    int n = 0;
    for (std::size_t i = 0; i < q.size(); ++i) {
      if (st[i] == PointStatus::kOk) {
        const double x = q[i].x() + o.noise_px * gauss(rng), y = q[i].y() + o.noise_px * gauss(rng);
        if (x >= 0 && y >= 0 && x <= truth.width_px() - 0.5 && y <= truth.height_px() - 0.5) {
          v.points.emplace_back(x, y, 1.0);
          ++n;
          continue;
        }
      }
      v.points.emplace_back(-1, -1, -1);
    }
    if (n < o.min_points) continue;
    const Eigen::AngleAxisd aa(R);
    const Eigen::Vector3d r = aa.angle() * aa.axis();
    scene.rt_cam_board.push_back({r.x(), r.y(), r.z(), t.x(), t.y(), t.z()});
    scene.views.push_back(std::move(v));
  }
  return scene;
}

struct ModelDifference {
  double median_px = NAN, p95_px = NAN, max_px = NAN;
  int npoints = 0;
};

// Projection difference of `model` against `truth` at the pixels of the views' observed corners
// region: a grid of pixels, unprojected through truth, projected through model, compared; only
// grid cells that hold an observed corner count (where the data constrains the model). With
// fit_rotation, an implied rotation between the two camera frames is fitted first (mrcal's
// projection diff does the same).
inline ModelDifference model_difference(const CameraModel& truth, const CameraModel& model,
                                        const std::vector<ViewCorners>& observed, int grid_nx,
                                        bool fit_rotation) {
  const int W = truth.width_px(), H = truth.height_px();
  const int ny = std::max(2, static_cast<int>(std::lround(grid_nx * static_cast<double>(H) / W)));
  std::vector<char> seen(static_cast<std::size_t>(grid_nx) * ny, 0);
  for (const auto& v : observed)
    for (const auto& p : v.points) {
      if (p.z() < 0) continue;
      const int i = std::clamp(static_cast<int>((p.x() + 0.5) * grid_nx / W), 0, grid_nx - 1);
      const int j = std::clamp(static_cast<int>((p.y() + 0.5) * ny / H), 0, ny - 1);
      seen[static_cast<std::size_t>(j) * grid_nx + i] = 1;
    }
  std::vector<Eigen::Vector2d> q;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < grid_nx; ++i)
      if (seen[static_cast<std::size_t>(j) * grid_nx + i])
        q.emplace_back(-0.5 + (i + 0.5) * W / grid_nx, -0.5 + (j + 0.5) * H / ny);
  std::vector<PointStatus> s1, s2;
  const auto v_truth = truth.unproject(q, &s1);
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  if (fit_rotation) {
    const auto v_model = model.unproject(q, &s2);
    Eigen::Matrix3d M = Eigen::Matrix3d::Zero();
    for (std::size_t k = 0; k < q.size(); ++k)
      if (s1[k] == PointStatus::kOk && s2[k] == PointStatus::kOk) M += v_model[k] * v_truth[k].transpose();
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
    D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
    R = svd.matrixU() * D * svd.matrixV().transpose();
  }
  std::vector<Eigen::Vector3d> p;
  std::vector<Eigen::Vector2d> qk;
  for (std::size_t k = 0; k < q.size(); ++k)
    if (s1[k] == PointStatus::kOk) {
      p.push_back(R * v_truth[k]);
      qk.push_back(q[k]);
    }
  std::vector<PointStatus> s3;
  const auto q2 = model.project(p, &s3);
  std::vector<double> e;
  for (std::size_t k = 0; k < p.size(); ++k)
    if (has_value(s3[k])) e.push_back((q2[k] - qk[k]).norm());
  ModelDifference d;
  d.npoints = static_cast<int>(e.size());
  if (e.empty()) return d;
  std::sort(e.begin(), e.end());
  d.median_px = e[e.size() / 2];
  d.p95_px = e[std::min(e.size() - 1, static_cast<std::size_t>(0.95 * static_cast<double>(e.size())))];
  d.max_px = e.back();
  return d;
}

}  // namespace skyshade::calib::synthetic
