#pragma once
// Shared by test_detect_refine and bench_refine: tag lattice boards rendered through a 200-degree
// stereographic fisheye and a strongly distorted OPENCV8 lens, with what real frames add to the
// renderer's blur: photon (signal-dependent) and read noise, JPEG, vignetting, grazing views.
// Truth is exact (render_board_view); the imperfections are applied to its 8-bit image.
#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "detect_views.hpp"
#include "skyshade/calib/board.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/sim/board_render.hpp"

namespace skyshade::test {

// 200 deg stereographic (r = 2 f tan(theta / 2)): the field's edge at the image's inscribed circle.
inline calib::CameraModel stereographic200() {
  const double f = 768 / (2 * std::tan(50.0 * M_PI / 180));
  return calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, 767.5, 767.5}, 1536, 1536);
}

// A wide lens whose rational OPENCV8 distortion compresses the field to ~170 deg on the diagonal
// (the radial scale at the image corner is ~1/4 of the centre's), plus some tangential terms.
inline calib::CameraModel opencv8_strong() {
  return calib::CameraModel::from_parameters(
      "LENSMODEL_OPENCV8", {450, 452, 801.3, 597.8, 0.12, 0.004, 5e-4, -3e-4, 0.0, 0.55, 0.02, 0.0}, 1600, 1200);
}

// 6 x 5 tag36h11, gap = tag size (one lattice of pitch 4 cm).
inline calib::BoardDefinition lattice_board() {
  calib::BoardDefinition b;
  b.cols = 6;
  b.rows = 5;
  b.tag_size_m = 0.04;
  b.gap_m = 0.04;
  b.margin_m = 0.02;
  return calib::finalize_board(b);
}

struct Imperfections {
  double blur_sigma_px = 0.9;
  double read_noise = 2.0;       // grey levels
  double photons_per_level = 4;  // photon noise: variance = level / photons_per_level
  double vignetting = 0.4;
  int jpeg_quality = 85;         // 0 = no JPEG
};

// Photon + read noise, then a JPEG round trip (OpenCV's encoder, as a camera or a user would).
inline void degrade(calib::GrayImage& im, const Imperfections& q, unsigned seed) {
  std::mt19937 rng(seed * 7919u + 13u);
  std::normal_distribution<double> n01(0.0, 1.0);
  for (auto& p : im.pixels) {
    const double v = p;
    const double sigma = std::sqrt(q.read_noise * q.read_noise + std::max(0.0, v) / q.photons_per_level);
    p = static_cast<std::uint8_t>(std::clamp(std::lround(v + sigma * n01(rng)), 0L, 255L));
  }
  if (q.jpeg_quality <= 0) return;
  const cv::Mat m(im.height, im.width, CV_8UC1, im.pixels.data());
  std::vector<std::uint8_t> buf;
  cv::imencode(".jpg", m, buf, {cv::IMWRITE_JPEG_QUALITY, q.jpeg_quality});
  const cv::Mat d = cv::imdecode(buf, cv::IMREAD_GRAYSCALE);
  std::copy(d.data, d.data + im.pixels.size(), im.pixels.begin());
}

struct Pose {
  double off_axis_deg, azimuth_deg, distance_m, tilt_deg, roll_deg;
};

// Views of the lattice board: on and far off the axis, and grazing (tilt 70-80 deg).
inline std::vector<Pose> fisheye_poses() {
  return {{0, 0, 0.34, 20, 5},   {35, 60, 0.32, 40, 20},  {60, 150, 0.30, 30, 40}, {78, 230, 0.28, 25, 60},
          {5, 90, 0.36, 70, 10}, {30, 300, 0.32, 75, 80}, {50, 100, 0.30, 72, 30}, {20, 200, 0.40, 80, 0}};
}
inline std::vector<Pose> opencv8_poses() {
  return {{0, 0, 0.30, 15, 5},   {30, 40, 0.28, 35, 20},  {50, 160, 0.26, 30, 40}, {60, 250, 0.25, 20, 70},
          {5, 80, 0.30, 70, 10}, {25, 320, 0.28, 75, 60}, {40, 110, 0.27, 72, 30}, {10, 210, 0.32, 80, 0}};
}

struct Scene {
  std::string lens;
  int pose = 0;
  sim::RenderedView view;
};

// One rendered, degraded view; the imperfections vary with the seed (blur 0.6-1.3 px, read
// noise 1.5-3.5, JPEG quality 70-95).
inline Scene make_scene(const calib::BoardDefinition& b, const calib::CameraModel& model, const std::string& lens,
                        int pose_index, const Pose& p, unsigned seed) {
  std::mt19937 rng(seed * 104729u + static_cast<unsigned>(pose_index) * 31u);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  Imperfections q;
  q.blur_sigma_px = 0.6 + 0.7 * u01(rng);
  q.read_noise = 1.5 + 2.0 * u01(rng);
  q.jpeg_quality = 70 + static_cast<int>(25 * u01(rng));
  sim::RenderOptions ro;
  ro.blur_sigma_px = q.blur_sigma_px;
  ro.noise_sigma = 0;
  ro.vignetting = q.vignetting;
  ro.seed = seed;
  const double jitter = 6 * (u01(rng) - 0.5);  // a few degrees so seeds differ in geometry too
  Scene s{lens, pose_index,
          sim::render_board_view(b, model,
                                 board_pose(b, p.off_axis_deg, p.azimuth_deg + 5 * jitter, p.distance_m,
                                            std::max(0.0, p.tilt_deg + jitter), p.roll_deg + 3 * jitter),
                                 ro)};
  degrade(s.view.image, q, seed * 17u + static_cast<unsigned>(pose_index));
  return s;
}

}  // namespace skyshade::test
