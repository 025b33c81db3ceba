#include "skyshade/runtime/hmd_view.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {

double ms_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
}

std::vector<Eigen::Vector3f> corner_positions(const Mesh& m) {
  std::vector<Eigen::Vector3f> p;
  p.reserve(3 * m.triangles.size());
  for (const auto& t : m.triangles)
    for (std::uint32_t i : t) p.push_back(m.vertices.at(i));
  return p;
}

}  // namespace

void HmdViewOptions::validate() const {
  compositor.validate();
  shading.validate();
  detect.validate();
  pose.validate();
  tracking.validate();
  if (!(albedo >= 0 && albedo <= 1)) throw InvalidArgument("hmd view: albedo " + format_value(albedo) + " not in [0, 1]");
  if (plane_view_samples < 2 || plane_view_samples > 256)
    throw InvalidArgument("hmd view: plane_view_samples " + std::to_string(plane_view_samples) + " not in 2..256");
}

HmdView::HmdView(const calib::CameraModel& hmd, const Scene& scene, const std::vector<ShadowPlane>& planes,
                 std::vector<calib::SurveyedCorner> survey, const HmdViewOptions& options)
    : hmd_(hmd),
      options_(options),
      planes_(planes),
      survey_(std::move(survey)),
      tracker_(hmd, survey_, [&] {
        PoseTrackerOptions t;
        t.family = options.family, t.detect = options.detect, t.pose = options.pose, t.tracking = options.tracking;
        return t;
      }()),
      model_enu_(scene.model_enu()),
      caster_(model_enu_),
      compositor_((options.validate(), hmd), options.compositor) {
  if (survey_.empty()) throw InvalidArgument("hmd view: the site has no surveyed tag corners to find the HMD's pose from");
  compositor_.set_model(corner_positions(model_enu_));
  compositor_.set_planes(planes_);
  // One frame now, so the shaders' compilation (llvmpipe compiles at first use) is set-up time
  // and not the first frame's latency.
  RgbImage blank;
  blank.width = hmd_.width_px(), blank.height = hmd_.height_px();
  blank.rgb.assign(static_cast<std::size_t>(blank.width) * static_cast<std::size_t>(blank.height) * 3, 0);
  compositor_.render(Eigen::Matrix4d::Identity(), blank);
}

HmdView::~HmdView() = default;
HmdView::HmdView(HmdView&&) noexcept = default;

HmdPose HmdView::locate(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed) const {
  HmdPose out;
  auto t0 = std::chrono::steady_clock::now();
  std::vector<calib::TagDetection> found;
  try {
    found = calib::detect_tags(to_gray(frame), options_.family, options_.detect);
  } catch (const Error& e) {
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = std::string("tag detection refused the frame: ") + e.what();
    return out;
  }
  out.ms_detect = ms_since(t0);
  out.tags_detected = static_cast<int>(found.size());
  std::vector<calib::TagObservation> tags;
  for (const calib::TagDetection& d : found) {
    const bool surveyed = std::any_of(survey_.begin(), survey_.end(), [&](const calib::SurveyedCorner& s) { return s.tag_id == d.id; });
    if (!surveyed) continue;
    ++out.tags_surveyed;
    tags.push_back({d.id, d.corners_px});
  }
  t0 = std::chrono::steady_clock::now();
  if (tags.empty()) {
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = out.tags_detected ? "no surveyed tag in view (" + std::to_string(out.tags_detected) + " unknown)"
                                           : "no tag in view";
    return out;
  }
  try {
    const bool seed_ok = seed && seed->matrix().allFinite();
    out.result = calib::estimate_hmd_pose(hmd_, tags, survey_, options_.pose, seed_ok ? seed : std::nullopt);
  } catch (const Error& e) {
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = std::string("pose refused: ") + e.what();
  }
  out.ms_pose = ms_since(t0);
  out.source = out.ok() ? PoseSource::kFullFrame : PoseSource::kLost;
  return out;
}

std::vector<bool> HmdView::planes_in_view(const Eigen::Isometry3d& T_enu_hmd) const {
  const Eigen::Isometry3d T_hmd_enu = T_enu_hmd.inverse();
  const Eigen::Vector3d eye = T_enu_hmd.translation();
  const int n = options_.plane_view_samples;
  const double W = hmd_.width_px(), H = hmd_.height_px();
  std::vector<bool> visible(planes_.size(), false);
  for (std::size_t j = 0; j < planes_.size(); ++j) {
    const ShadowPlane& p = planes_[j];
    if ((eye - p.origin_enu).dot(p.normal()) <= 0) continue;  // seen from behind: no shadow to show
    std::vector<Eigen::Vector3d> pts;
    pts.reserve(static_cast<std::size_t>(n * n));
    for (int a = 0; a < n; ++a)
      for (int b = 0; b < n; ++b) {
        const Eigen::Vector3d q = p.origin_enu + p.u_axis * (p.size_m.x() * a / (n - 1)) + p.v_axis * (p.size_m.y() * b / (n - 1));
        pts.push_back(T_hmd_enu * q);
      }
    std::vector<calib::PointStatus> status;
    const std::vector<Eigen::Vector2d> q = hmd_.project(pts, &status);
    for (std::size_t k = 0; k < q.size() && !visible[j]; ++k)
      if (pts[k].z() > 0 && q[k].allFinite() && q[k].x() >= -0.5 && q[k].y() >= -0.5 && q[k].x() <= W - 0.5 && q[k].y() <= H - 0.5)
        visible[j] = true;
    if (visible[j]) continue;
    // A plane larger than the view (the camera close over it): the centre ray hits it.
    const Eigen::Vector3d d = T_enu_hmd.rotation() * Eigen::Vector3d::UnitZ();
    const double den = d.dot(p.normal());
    if (den < 0) {
      const double t = (p.origin_enu - eye).dot(p.normal()) / den;
      const Eigen::Vector3d h = eye + t * d - p.origin_enu;
      const double u = h.dot(p.u_axis), v = h.dot(p.v_axis);
      visible[j] = t > 0 && u >= 0 && v >= 0 && u <= p.size_m.x() && v <= p.size_m.y();
    }
  }
  return visible;
}

double HmdView::set_light(const SkyLighting& light, double white_lux) {
  const auto t0 = std::chrono::steady_clock::now();
  if (!(white_lux >= 0) || !std::isfinite(white_lux)) throw InvalidArgument("hmd view: white_lux " + format_value(white_lux));
  const Shader shader(light, options_.shading);
  const ShadedMesh shaded = shade_mesh(model_enu_, shader, &caster_);
  compositor_.set_model_colours(display_colours(shaded, model_enu_, options_.albedo, white_lux));
  shading_stats_ = shaded.stats;
  has_light_ = true;
  return ms_since(t0);
}

void HmdView::set_plane_alpha(std::size_t plane, const PlaneImage& alpha) { compositor_.set_plane_alpha(plane, alpha); }

RgbImage HmdView::render(const RgbImage& frame, const Eigen::Isometry3d& T_enu_hmd, CompositorTimings* timings) {
  return compositor_.render(T_enu_hmd.inverse().matrix(), frame, timings);
}

}  // namespace skyshade::runtime
