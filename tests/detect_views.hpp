#pragma once
// Shared by test_detect and bench_detect: board poses that put a board at a given angle off a
// camera's optical axis, facing the camera.
#include <array>
#include <cmath>

#include <Eigen/Geometry>

#include "skyshade/calib/board.hpp"

namespace skyshade::test {

// rt_cam_board for a board whose page centre sits at `off_axis_deg` from the optical axis
// (azimuth `azimuth_deg` around it), `distance_m` away, its normal tilted by `tilt_deg` from the
// line of sight and rotated `roll_deg` about it.
inline std::array<double, 6> board_pose(const calib::BoardDefinition& board, double off_axis_deg,
                                        double azimuth_deg, double distance_m, double tilt_deg,
                                        double roll_deg) {
  const double d2r = M_PI / 180;
  const Eigen::Vector3d d(std::sin(off_axis_deg * d2r) * std::cos(azimuth_deg * d2r),
                          std::sin(off_axis_deg * d2r) * std::sin(azimuth_deg * d2r),
                          std::cos(off_axis_deg * d2r));
  // Board z (into the board) along the line of sight, away from the camera, then tilted.
  Eigen::Vector3d helper = std::abs(d.y()) < 0.9 ? Eigen::Vector3d::UnitY() : Eigen::Vector3d::UnitX();
  Eigen::Vector3d x = helper.cross(d).normalized();
  Eigen::Vector3d y = d.cross(x);
  Eigen::Matrix3d R;
  R.col(0) = x;
  R.col(1) = y;
  R.col(2) = d;
  R = Eigen::AngleAxisd(roll_deg * d2r, d).toRotationMatrix() *
      Eigen::AngleAxisd(tilt_deg * d2r, x).toRotationMatrix() * R;
  const calib::BoardDefinition b = calib::finalize_board(board);
  const Eigen::Vector3d centre(0.5 * (b.width_n - 1) * b.spacing_m, 0.5 * (b.height_n - 1) * b.spacing_m, 0);
  const Eigen::Vector3d t = distance_m * d - R * centre;
  const Eigen::AngleAxisd aa(R);
  const Eigen::Vector3d r = aa.angle() * aa.axis();
  return {r.x(), r.y(), r.z(), t.x(), t.y(), t.z()};
}

}  // namespace skyshade::test
