#pragma once
// Shared by test_pose_tracker and bench_pose_track: the demo site (sim/demo_site.hpp) seen by
// the demo's HMD camera walking past its tags at a video frame rate, head scanning, with exact
// truth per frame; optionally a stretch where the head turns away (no tag in view) and frames
// where one tag is hidden (an occluder). Each frame gets what a real camera adds: read and photon
// noise, then JPEG (OpenCV's encoder).
#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include <Eigen/Geometry>
#include <opencv2/imgcodecs.hpp>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/sim/demo_site.hpp"
#include "skyshade/sim/site_sim.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::test {

struct WalkOptions {
  int first = 0;                 // frames first .. frames - 1 are rendered (each alike whatever first is)
  int frames = 60;
  double fps = 30;
  double speed_m_s = 1.2;
  double scan_deg = 12;          // head yaw amplitude (0.2 Hz)
  int look_away_from = -1;       // first frame of the head turned away (-1: never)
  int look_away_frames = 0;      // frames turned away (a turn_s turn each way at its ends)
  double turn_s = 0.8;           // 235 deg/s at its fastest for 120 deg
  double look_away_deg = 120;    // how far it turns
  int hide_tag = -1;             // a tag left out of the render (occluded) ...
  int hide_from = 0, hide_frames = 0;  // ... over these frames
  int supersample = 1;
  double read_noise = 2.0;       // grey levels
  int jpeg_quality = 85;         // 0: no JPEG
  unsigned seed = 1;
};

struct WalkFrame {
  std::vector<std::uint8_t> jpeg;  // or empty with rgb set (jpeg_quality 0)
  runtime::RgbImage rgb;
  Eigen::Isometry3d T_enu_hmd = Eigen::Isometry3d::Identity();
};

inline Eigen::Isometry3d walk_pose(const WalkOptions& o, int i) {
  const double t = i / o.fps;
  const Eigen::Vector3d eye(10 - o.speed_m_s * t, -34 + 0.3 * std::sin(0.8 * t), 1.7 + 0.03 * std::sin(2 * M_PI * 1.8 * t));
  double yaw = o.scan_deg * M_PI / 180 * std::sin(2 * M_PI * 0.2 * t);
  if (o.look_away_from >= 0) {
    const double ramp = o.turn_s * o.fps;  // frames of each turn
    const double a = o.look_away_from - ramp, b = o.look_away_from + o.look_away_frames;
    const double s = std::clamp(std::min((i - a) / ramp, (b + ramp - i) / ramp), 0.0, 1.0);
    yaw += o.look_away_deg * M_PI / 180 * (0.5 - 0.5 * std::cos(M_PI * s));
  }
  const Eigen::Vector3d ahead = Eigen::Vector3d(-4, 0, 5.5) - eye;
  return sim::look_at(eye, eye + Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * ahead);
}

inline sim::SkyScene walk_sky() {
  sim::SkyScene s;
  s.cie_type = 12;
  s.sun_dir_enu = Eigen::Vector3d(0.64, -0.04, 0.76).normalized();
  return s;
}

inline std::vector<calib::SurveyedCorner> survey_of(const sim::SiteLook& look) {
  std::vector<calib::SurveyedCorner> out;
  for (const sim::GroundTag& t : look.tags) {
    const auto c = sim::ground_tag_corners_enu(t);
    for (int k = 0; k < 4; ++k) out.push_back({t.id, k, c[static_cast<std::size_t>(k)]});
  }
  return out;
}

// Read noise and photon noise per channel, then the JPEG round trip.
inline void degrade_rgb(runtime::RgbImage& im, double read_noise, int quality, unsigned seed, std::vector<std::uint8_t>* jpeg) {
  std::mt19937 rng(seed * 7919u + 13u);
  std::normal_distribution<double> n01(0.0, 1.0);
  for (auto& p : im.rgb) {
    const double sigma = std::sqrt(read_noise * read_noise + p / 4.0);
    p = static_cast<std::uint8_t>(std::clamp(std::lround(p + sigma * n01(rng)), 0L, 255L));
  }
  if (quality <= 0) return;
  const cv::Mat m(im.height, im.width, CV_8UC3, im.rgb.data());  // RGB order: JPEG keeps it as it is
  cv::imencode(".jpg", m, *jpeg, {cv::IMWRITE_JPEG_QUALITY, quality});
}

inline runtime::RgbImage decode_rgb(const WalkFrame& f) {
  if (f.jpeg.empty()) return f.rgb;
  const cv::Mat d = cv::imdecode(f.jpeg, cv::IMREAD_COLOR);  // the channels as encoded
  runtime::RgbImage out;
  out.width = d.cols, out.height = d.rows;
  out.rgb.assign(d.data, d.data + d.total() * 3);
  return out;
}

inline std::vector<WalkFrame> render_walk(const calib::CameraModel& hmd, const WalkOptions& o) {
  const sim::DemoSite site = sim::demo_site();
  const sim::SiteRenderer renderer(hmd, o.supersample);
  const sim::SkyEvaluator sky(walk_sky());
  const double white = sim::sky_irradiance(sky, Eigen::Vector3d::UnitZ(), 1024).mean();
  std::vector<WalkFrame> out(static_cast<std::size_t>(std::max(0, o.frames - o.first)));
  for (int i = o.first; i < o.frames; ++i) {
    WalkFrame& f = out[static_cast<std::size_t>(i - o.first)];
    f.T_enu_hmd = walk_pose(o, i);
    sim::SiteLook look = site.look;
    if (i >= o.hide_from && i < o.hide_from + o.hide_frames)
      look.tags.erase(std::remove_if(look.tags.begin(), look.tags.end(), [&](const sim::GroundTag& t) { return t.id == o.hide_tag; }),
                      look.tags.end());
    f.rgb = renderer.render(f.T_enu_hmd, look, sky, white);
    degrade_rgb(f.rgb, o.read_noise, o.jpeg_quality, o.seed * 1000u + static_cast<unsigned>(i), &f.jpeg);
    if (!f.jpeg.empty()) f.rgb = {};
  }
  return out;
}

}  // namespace skyshade::test
