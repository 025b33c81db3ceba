// The pose tracker (docs/SESSION.md "Pose tracking").
#include "skyshade/runtime/pose_tracker.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

// Rec. 601 luma of the pixels inside r (already inside the image), into g (the image's size).
void gray_rect(const RgbImage& rgb, const calib::PixelRect& r, calib::GrayImage& g) {
  const std::size_t w = static_cast<std::size_t>(rgb.width);
  for (int y = r.y0; y < r.y0 + r.height; ++y) {
    const std::uint8_t* c = &rgb.rgb[3 * (static_cast<std::size_t>(y) * w + static_cast<std::size_t>(r.x0))];
    std::uint8_t* o = &g.pixels[static_cast<std::size_t>(y) * w + static_cast<std::size_t>(r.x0)];
    for (int x = 0; x < r.width; ++x, c += 3) o[x] = static_cast<std::uint8_t>((299 * c[0] + 587 * c[1] + 114 * c[2] + 500) / 1000);
  }
}

bool finite(const Eigen::Isometry3d& T) { return T.matrix().allFinite(); }

calib::DetectOptions coarse_options(const PoseTrackerOptions& o) {
  calib::DetectOptions d = o.detect;
  d.quad_decimate = o.tracking.full_frame_decimate;
  d.refine = calib::CornerRefine::kNone;  // the fine pass refines
  return d;
}

// A window around a detected quad: its box grown by margin_px + fraction x its larger side.
calib::PixelRect window_around(const std::array<Eigen::Vector2d, 4>& q, double margin_px, double fraction) {
  Eigen::Vector2d lo = q[0], hi = q[0];
  for (const Eigen::Vector2d& c : q) lo = lo.cwiseMin(c), hi = hi.cwiseMax(c);
  const double m = margin_px + fraction * (hi - lo).maxCoeff();
  const auto clamp_int = [](double v) { return static_cast<int>(std::clamp(v, -1e6, 1e6)); };
  calib::PixelRect r;
  r.x0 = clamp_int(std::floor(lo.x() - m)), r.y0 = clamp_int(std::floor(lo.y() - m));
  r.width = clamp_int(std::ceil(hi.x() + m)) - r.x0 + 1, r.height = clamp_int(std::ceil(hi.y() + m)) - r.y0 + 1;
  return r;
}

}  // namespace

const char* to_string(PoseSource source) {
  switch (source) {
    case PoseSource::kTracked: return "tracked";
    case PoseSource::kFullFrame: return "full-frame";
    case PoseSource::kLost: return "lost";
  }
  return "?";
}

void TrackingOptions::validate() const {
  const auto bad = [](const std::string& what, double v, const std::string& range) {
    throw InvalidArgument("pose tracking: " + what + " " + format_value(v) + " not " + range);
  };
  if (full_frame_every < 1 || full_frame_every > 100000) bad("full_frame_every", full_frame_every, "in 1..100000");
  if (!(margin_px >= 0 && margin_px <= 1000)) bad("margin_px", margin_px, "in [0, 1000]");
  if (!(margin_fraction >= 0 && margin_fraction <= 10)) bad("margin_fraction", margin_fraction, "in [0, 10]");
  if (!(min_tag_side_px >= 0 && min_tag_side_px <= 10000)) bad("min_tag_side_px", min_tag_side_px, "in [0, 10000]");
  if (min_tags < 1 || min_tags > 1000) bad("min_tags", min_tags, "in 1..1000");
  if (min_corners < 4 || min_corners > 4000) bad("min_corners", min_corners, "in 4..4000");
  if (!(max_rms_px > 0 && max_rms_px <= 100)) bad("max_rms_px", max_rms_px, "in (0, 100]");
  if (!(lost_edge_px >= 0 && lost_edge_px <= 1000)) bad("lost_edge_px", lost_edge_px, "in [0, 1000]");
  if (!(full_frame_decimate >= 1 && full_frame_decimate <= 8)) bad("full_frame_decimate", full_frame_decimate, "in [1, 8]");
  if (periodic_bands < 1 || periodic_bands > 16) bad("periodic_bands", periodic_bands, "in 1..16");
  if (!(band_overlap_px >= 0 && band_overlap_px <= 10000)) bad("band_overlap_px", band_overlap_px, "in [0, 10000]");
  if (lost_search_every < 1 || lost_search_every > 1000) bad("lost_search_every", lost_search_every, "in 1..1000");
  if (!(max_predict_steps >= 1 && max_predict_steps <= 1000)) bad("max_predict_steps", max_predict_steps, "in [1, 1000]");
}

Eigen::Isometry3d extrapolate_pose(const Eigen::Isometry3d& a, std::int64_t t_a_ns, const Eigen::Isometry3d& b,
                                   std::int64_t t_b_ns, std::int64_t t_ns) {
  const Eigen::Isometry3d step = a.inverse() * b;
  double s = 1;
  if (t_a_ns >= 0 && t_b_ns > t_a_ns && t_ns >= 0)
    s = static_cast<double>(t_ns - t_b_ns) / static_cast<double>(t_b_ns - t_a_ns);
  Eigen::Isometry3d p;
  if (s == 1) {
    p = b * step;
  } else {
    const Eigen::AngleAxisd r(step.rotation());
    Eigen::Isometry3d scaled = Eigen::Isometry3d::Identity();
    scaled.linear() = Eigen::AngleAxisd(s * r.angle(), r.axis()).toRotationMatrix();
    scaled.translation() = s * step.translation();
    p = b * scaled;
  }
  p.linear() = Eigen::Quaterniond(p.rotation()).normalized().toRotationMatrix();
  return p;
}

void PoseTrackerOptions::validate() const {
  detect.validate();
  pose.validate();
  tracking.validate();
  if (family.empty()) throw InvalidArgument("pose tracking: empty tag family");
}

calib::GrayImage to_gray(const RgbImage& rgb) {
  calib::GrayImage g;
  g.width = rgb.width, g.height = rgb.height;
  const std::size_t n = static_cast<std::size_t>(std::max(0, rgb.width)) * static_cast<std::size_t>(std::max(0, rgb.height));
  if (rgb.width < 0 || rgb.height < 0 || rgb.rgb.size() != 3 * n)
    throw InvalidArgument("to_gray: " + std::to_string(rgb.rgb.size()) + " bytes for " + std::to_string(rgb.width) + "x" +
                          std::to_string(rgb.height) + " RGB");
  g.pixels.resize(n);
  if (n) gray_rect(rgb, {0, 0, rgb.width, rgb.height}, g);
  return g;
}

PoseTracker::PoseTracker(const calib::CameraModel& hmd, std::vector<calib::SurveyedCorner> survey,
                         const PoseTrackerOptions& options)
    : hmd_(hmd),
      options_((options.validate(), options)),
      survey_(std::move(survey)),
      detector_(options.family, options.detect),
      coarse_(options.family, coarse_options(options)) {
  if (survey_.empty()) throw InvalidArgument("pose tracking: the site has no surveyed tag corners to find the HMD's pose from");
  for (const calib::SurveyedCorner& s : survey_) {
    if (s.corner < 0 || s.corner > 3 || !s.p_enu_m.allFinite()) continue;  // the solve says why it is not used
    auto t = std::find_if(tags_.begin(), tags_.end(), [&](const Tag& x) { return x.id == s.tag_id; });
    if (t == tags_.end()) {
      Tag tag;  // corners zero until surveyed (`have`)
      tag.id = s.tag_id;
      t = tags_.insert(tags_.end(), tag);
    }
    t->corners_enu[static_cast<std::size_t>(s.corner)] = s.p_enu_m;
    t->have |= 1 << s.corner;
  }
  gray_.width = hmd_.width_px(), gray_.height = hmd_.height_px();
  gray_.pixels.assign(static_cast<std::size_t>(gray_.width) * static_cast<std::size_t>(gray_.height), 0);
}

PoseTracker::~PoseTracker() = default;
PoseTracker::PoseTracker(PoseTracker&&) noexcept = default;
PoseTracker& PoseTracker::operator=(PoseTracker&&) noexcept = default;

void PoseTracker::reset() {
  history_.clear();
  history_t_ns_.clear();
  used_last_.clear();
  since_full_ = 0;
  band_next_ = 0;
  lost_skip_ = 0;
}

// Constant velocity in the camera's own frame: the last step, scaled by the frames' times (one
// step when they are unknown), applied once more.
std::optional<Eigen::Isometry3d> PoseTracker::predicted_pose(std::int64_t t_ns) const {
  if (history_.empty()) return std::nullopt;
  if (history_.size() < 2 || !options_.tracking.constant_velocity) return history_.back();
  const std::int64_t ta = history_t_ns_[0], tb = history_t_ns_[1];
  if (t_ns >= 0 && ta >= 0 && tb > ta) {
    const double steps = static_cast<double>(t_ns - tb) / static_cast<double>(tb - ta);
    if (!(steps >= 0 && steps <= options_.tracking.max_predict_steps)) return history_.back();  // too old to extrapolate
  }
  return extrapolate_pose(history_[0], ta, history_[1], tb, t_ns);
}

std::vector<PoseTracker::Prediction> PoseTracker::predict(const Eigen::Isometry3d& T_enu_hmd) const {
  const Eigen::Isometry3d T_hmd_enu = T_enu_hmd.inverse();
  std::vector<Eigen::Vector3d> p_cam;
  p_cam.reserve(4 * tags_.size());
  for (const Tag& t : tags_)
    for (const Eigen::Vector3d& c : t.corners_enu) p_cam.push_back(T_hmd_enu * c);
  const std::vector<Eigen::Vector2d> q = hmd_.project(p_cam);
  const TrackingOptions& o = options_.tracking;
  const double W = hmd_.width_px(), H = hmd_.height_px();
  std::vector<Prediction> out;
  for (std::size_t i = 0; i < tags_.size(); ++i) {
    if (tags_[i].have != 0xf) continue;  // a partly surveyed tag: only the full frame's detection places it
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
    bool good = true;
    for (std::size_t k = 0; k < 4; ++k) {
      const Eigen::Vector2d& c = q[4 * i + k];
      good = good && p_cam[4 * i + k].z() > 0 && c.allFinite();
      lo = lo.cwiseMin(c), hi = hi.cwiseMax(c);
    }
    if (!good) continue;
    const double side = (hi - lo).maxCoeff();
    if (side < o.min_tag_side_px || hi.x() < 0 || hi.y() < 0 || lo.x() > W - 1 || lo.y() > H - 1) continue;
    Prediction p;
    p.tag = static_cast<int>(i);
    // Clamped in double first: a wild prediction may put the box anywhere; merge_windows clips it.
    p.window = window_around({q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]}, o.margin_px, o.margin_fraction);
    const double e = o.lost_edge_px;
    p.expected = std::find(used_last_.begin(), used_last_.end(), tags_[i].id) != used_last_.end() && lo.x() >= e &&
                 lo.y() >= e && hi.x() <= W - 1 - e && hi.y() <= H - 1 - e;
    out.push_back(p);
  }
  return out;
}

bool PoseTracker::frame_ok(const RgbImage& frame, HmdPose& out) const {
  const std::size_t n = static_cast<std::size_t>(hmd_.width_px()) * static_cast<std::size_t>(hmd_.height_px());
  if (frame.width == hmd_.width_px() && frame.height == hmd_.height_px() && frame.rgb.size() == 3 * n) return true;
  out.result.status = calib::RegistrationStatus::kTooFewInputs;
  out.result.message = "frame " + std::to_string(frame.width) + " x " + std::to_string(frame.height) + " px (" +
                       std::to_string(frame.rgb.size()) + " bytes) does not match the HMD camera's " +
                       std::to_string(hmd_.width_px()) + " x " + std::to_string(hmd_.height_px()) + " RGB";
  out.source = PoseSource::kLost;
  return false;
}

HmdPose PoseTracker::solve(const std::vector<calib::TagDetection>& found, const std::optional<Eigen::Isometry3d>& seed) const {
  HmdPose out;
  out.tags_detected = static_cast<int>(found.size());
  std::vector<calib::TagObservation> tags;
  for (const calib::TagDetection& d : found) {
    if (std::none_of(tags_.begin(), tags_.end(), [&](const Tag& t) { return t.id == d.id; })) continue;
    ++out.tags_surveyed;
    tags.push_back({d.id, d.corners_px});
  }
  if (tags.empty()) {
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = out.tags_detected ? "no surveyed tag in view (" + std::to_string(out.tags_detected) + " unknown)"
                                           : "no tag in view";
    return out;
  }
  const auto t0 = Clock::now();
  try {
    out.result = calib::estimate_hmd_pose(hmd_, tags, survey_, options_.pose, seed);
  } catch (const Error& e) {
    out.result = {};
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = std::string("pose refused: ") + e.what();
  }
  out.ms_pose = ms_since(t0);
  return out;
}

HmdPose PoseTracker::full_frame(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed, bool coarse,
                                const std::optional<Eigen::Isometry3d>& prediction) {
  const auto t0 = Clock::now();
  gray_rect(frame, {0, 0, frame.width, frame.height}, gray_);
  std::vector<calib::TagDetection> found;
  try {
    if (coarse && options_.tracking.full_frame_decimate > 1) {
      // Decimated corners are off by a pixel or two: small windows, then the fine pass.
      std::vector<calib::PixelRect> windows;
      for (const calib::TagDetection& d : coarse_.detect(gray_)) windows.push_back(window_around(d.corners_px, 8, 0.15));
      if (prediction)
        for (const Prediction& p : predict(*prediction)) windows.push_back(p.window);
      found = detector_.detect_in(gray_, windows);
    } else {
      found = detector_.detect(gray_);
    }
  } catch (const Error& e) {
    HmdPose out;
    out.result.status = calib::RegistrationStatus::kTooFewInputs;
    out.result.message = std::string("tag detection refused the frame: ") + e.what();
    return out;
  }
  const double ms_detect = ms_since(t0);
  HmdPose out = solve(found, seed && finite(*seed) ? seed : std::nullopt);
  out.ms_detect = ms_detect;
  out.source = out.ok() ? PoseSource::kFullFrame : PoseSource::kLost;
  return out;
}

// The periodic sweep's band: the coarse pass on its rows (grown by the overlap), a window around
// each surveyed tag it finds (the fine pass then detects it with the predicted ones).
std::vector<calib::PixelRect> PoseTracker::band_windows(const RgbImage& frame, int band) {
  const TrackingOptions& o = options_.tracking;
  const int overlap = static_cast<int>(std::ceil(o.band_overlap_px));
  const int y0 = std::max(0, band * frame.height / o.periodic_bands - overlap);
  const int y1 = std::min(frame.height, (band + 1) * frame.height / o.periodic_bands + overlap);
  const calib::PixelRect r{0, y0, frame.width, y1 - y0};
  gray_rect(frame, r, gray_);
  std::vector<calib::PixelRect> windows;
  try {
    for (const calib::TagDetection& d : coarse_.detect_in(gray_, {r}))
      if (std::any_of(tags_.begin(), tags_.end(), [&](const Tag& t) { return t.id == d.id; }))
        windows.push_back(window_around(d.corners_px, 8, 0.15));
  } catch (const Error&) {
    // The band refused (too small): the frame is tracked without it.
  }
  return windows;
}

HmdPose PoseTracker::tracked(const RgbImage& frame, const Eigen::Isometry3d& prediction, std::vector<calib::PixelRect> extra,
                             std::string& reason, Fallback& why) {
  const auto t0 = Clock::now();
  const std::vector<Prediction> pred = predict(prediction);
  std::vector<calib::PixelRect> windows = std::move(extra);
  for (const Prediction& p : pred) windows.push_back(p.window);
  windows = calib::merge_windows(std::move(windows), frame.width, frame.height);
  HmdPose out;
  out.windows = static_cast<int>(windows.size());
  if (windows.empty()) {
    why = Fallback::kTooFewTags, reason = "no surveyed tag predicted in view";
    return out;
  }
  // Grey only where detection and refinement look: the windows and a rim for the edge fit's
  // samples across a border that reaches a window's edge.
  std::vector<calib::PixelRect> padded;
  for (const calib::PixelRect& w : windows) {
    const int pad = 4 + std::max(w.width, w.height) / 8;
    padded.push_back({w.x0 - pad, w.y0 - pad, w.width + 2 * pad, w.height + 2 * pad});
  }
  for (const calib::PixelRect& r : calib::merge_windows(std::move(padded), frame.width, frame.height)) gray_rect(frame, r, gray_);
  std::vector<calib::TagDetection> found = detector_.detect_in(gray_, windows);
  const double ms_detect = ms_since(t0);
  for (const Prediction& p : pred) {
    const int id = tags_[static_cast<std::size_t>(p.tag)].id;
    if (p.expected && std::none_of(found.begin(), found.end(), [&](const calib::TagDetection& d) { return d.id == id; })) {
      why = Fallback::kTagLost, reason = "tag " + std::to_string(id) + " lost";
      return out;
    }
  }
  out = solve(found, prediction);
  out.ms_detect = ms_detect;
  out.windows = static_cast<int>(windows.size());
  const TrackingOptions& o = options_.tracking;
  if (out.tags_surveyed < o.min_tags)
    why = Fallback::kTooFewTags, reason = "too few tags in the windows (" + std::to_string(out.tags_surveyed) + " < " + std::to_string(o.min_tags) + ")";
  else if (!out.ok())
    why = Fallback::kPoorSolve, reason = "poor solve: " + out.result.message;
  else if (out.result.used < o.min_corners || !(out.result.rms_px <= o.max_rms_px))
    why = Fallback::kPoorSolve, reason = "poor solve: " + std::to_string(out.result.used) + " corners, RMS " + format_value(out.result.rms_px) + " px";
  out.source = PoseSource::kTracked;
  return out;
}

void PoseTracker::remember(const HmdPose& pose, std::int64_t t_ns) {
  history_.push_back(pose.result.T_enu_hmd);
  history_t_ns_.push_back(t_ns);
  if (history_.size() > 2) history_.erase(history_.begin()), history_t_ns_.erase(history_t_ns_.begin());
  used_last_.clear();
  for (const calib::CornerResult& c : pose.result.corners)
    if (c.status == calib::ItemStatus::kUsed && std::find(used_last_.begin(), used_last_.end(), c.tag_id) == used_last_.end())
      used_last_.push_back(c.tag_id);
}

// A lost frame let pass without a search (lost_search_every).
HmdPose PoseTracker::lost_unsearched() {
  HmdPose out;
  out.result.status = calib::RegistrationStatus::kTooFewInputs;
  out.result.message = "pose lost: the full frame is searched every " + std::to_string(options_.tracking.lost_search_every) +
                       " frames while lost (the next in " + std::to_string(lost_skip_ + 1) + ")";
  out.source = PoseSource::kLost;
  ++stats_.lost, ++stats_.lost_unsearched;
  return out;
}

HmdPose PoseTracker::track(const RgbImage& frame, std::int64_t t_ns) {
  const auto t0 = Clock::now();
  ++stats_.frames;
  HmdPose out;
  if (!frame_ok(frame, out)) {
    ++stats_.lost;
    reset();
    out.ms_total = ms_since(t0);
    return out;
  }
  if (lost_skip_ > 0) {
    --lost_skip_;
    out = lost_unsearched();
    out.ms_total = ms_since(t0);
    return out;
  }
  const TrackingOptions& o = options_.tracking;
  const std::optional<Eigen::Isometry3d> prediction = predicted_pose(t_ns);
  std::string reason;
  Fallback why = Fallback::kNone;
  bool sweep = false;  // the periodic search spread over bands, this frame one of them
  if (!o.enabled) why = Fallback::kDisabled, reason = "tracking disabled";
  else if (!prediction) why = Fallback::kNoHistory, reason = "no previous pose";
  else if (since_full_ + 1 >= o.full_frame_every && o.periodic_bands > 1) sweep = true;
  else if (since_full_ + 1 >= o.full_frame_every) why = Fallback::kPeriodic, reason = "periodic (every " + std::to_string(o.full_frame_every) + " frames)";
  if (why == Fallback::kNone) {
    const auto t_band = Clock::now();
    std::vector<calib::PixelRect> extra;
    if (sweep) extra = band_windows(frame, band_next_);
    const double ms_band = ms_since(t_band);
    HmdPose t = tracked(frame, *prediction, std::move(extra), reason, why);
    if (why == Fallback::kNone) {
      ++stats_.tracked, ++since_full_;
      if (sweep) {
        ++stats_.band_searches;
        t.band = band_next_;
        t.ms_detect += ms_band;
        if (++band_next_ >= o.periodic_bands) band_next_ = 0, since_full_ = 0;  // the sweep is done
      }
      remember(t, t_ns);
      t.ms_total = ms_since(t0);
      return t;
    }
  }
  switch (why) {
    case Fallback::kNoHistory: ++stats_.no_history; break;
    case Fallback::kPeriodic: ++stats_.periodic; break;
    case Fallback::kTagLost: ++stats_.tag_lost; break;
    case Fallback::kTooFewTags: ++stats_.too_few_tags; break;
    case Fallback::kPoorSolve: ++stats_.poor_solve; break;
    case Fallback::kDisabled: case Fallback::kNone: break;
  }
  out = full_frame(frame, history_.empty() ? std::nullopt : std::optional<Eigen::Isometry3d>(history_.back()), why != Fallback::kDisabled, prediction);
  out.fallback = reason;
  since_full_ = 0;
  band_next_ = 0;  // a full frame is a whole sweep
  if (out.ok()) {
    ++stats_.full_frame;
    remember(out, t_ns);
  } else {
    ++stats_.lost;
    reset();
    if (o.enabled) lost_skip_ = o.lost_search_every - 1;
  }
  out.ms_total = ms_since(t0);
  return out;
}

HmdPose PoseTracker::locate(const RgbImage& frame, const std::optional<Eigen::Isometry3d>& seed) {
  const auto t0 = Clock::now();
  HmdPose out;
  if (frame_ok(frame, out)) out = full_frame(frame, seed, false);
  out.ms_total = ms_since(t0);
  return out;
}

}  // namespace skyshade::runtime
