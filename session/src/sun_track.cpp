// The sun's track from a recording's sky brackets (docs/SESSION.md, `skyshade register --recording`).
#include "skyshade/session/sun_track.hpp"

#include <chrono>
#include <cmath>

#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/session/recorded_frames.hpp"

namespace skyshade::session {
namespace {

// The recording's role=sky camera, else cam0.
std::string sky_camera_dir(const std::string& dir) {
  const capture::RecordingIndex index = capture::read_recording_index(dir);
  for (const auto& c : index.cameras)
    if (const auto r = c.settings.find("role"); r != c.settings.end() && r->second == "sky") return c.dir;
  return "cam0";
}

// One bracket's sighting: a NaN direction when no disc showed or the bracket could not be measured.
class TrackBuilder {
 public:
  TrackBuilder(const calib::CameraModel& sky_model, const std::string& radiometry_path, double sigma_deg)
      : sky_model_(sky_model), radiometry_(luminance::RadiometricModel::load(radiometry_path)), sigma_deg_(sigma_deg) {}

  void add(const std::vector<capture::Frame>& pending, SunTrack& out) {
    SunTrackBracket line;
    line.bracket_id = pending.front().bracket_id;
    line.wall_ns = pending.front().t.wall_ns;
    calib::SunSighting s;
    s.wall_ns = pending.front().t.wall_ns;
    s.sigma_deg = sigma_deg_;
    s.dir_cam = Eigen::Vector3d::Constant(std::nan(""));
    try {
      std::vector<luminance::BracketFrame> frames;
      for (const capture::Frame& f : pending) {
        if (f.status != capture::FrameStatus::Good) throw InvalidArgument(std::string("a frame ") + capture::to_string(f.status));
        frames.push_back(bracket_frame_of(f));
      }
      if (!table_) build_table(pending.front().format);
      const luminance::SkyMeasurement m = luminance::measure_sky_bracket(*table_, frames, radiometry_, {}, &workspace_);
      if (m.sun.visible) {
        s.dir_cam = m.sun.dir_enu;  // R = identity: the camera frame
        line.centroid_px = m.sun.centroid_px;
        line.dir_cam = s.dir_cam;
      }
      line.sun = m.sun.visible;
    } catch (const Error& e) {
      line.sun = false;
      line.note = e.what();
    }
    out.brackets.push_back(std::move(line));
    out.sightings.push_back(s);
  }

 private:
  // On the first bracket: its pixel format says the CFA.
  void build_table(capture::PixelFormat format) {
    luminance::SkyTableOptions to;
    const std::string cfa = cfa_of(format);
    if (cfa != "none") radiometry_.cfa = cfa;
    to.cfa = luminance::cfa_from_string(radiometry_.cfa);
    to.stride_px = luminance::auto_stride_px(sky_model_, to.cfa);
    table_.emplace(luminance::SkyTable::build(sky_model_, Eigen::Matrix3d::Identity(), luminance::Dome::from_spec("geodesic:2"), to));
  }

  const calib::CameraModel& sky_model_;
  luminance::RadiometricModel radiometry_;
  const double sigma_deg_;
  std::optional<luminance::SkyTable> table_;
  luminance::BracketWorkspace workspace_;
};

}  // namespace

SunTrack sun_track_from_recording(const std::string& dir, const calib::CameraModel& sky_model,
                                  const std::string& radiometry_path, double sigma_deg) {
  const std::string cam = sky_camera_dir(dir);
  TrackBuilder builder(sky_model, radiometry_path, sigma_deg);
  capture::ReplayOptions ro;
  ro.camera = cam;
  capture::ReplaySource source(dir, ro);
  SunTrack out;
  std::vector<capture::Frame> pending;
  source.start();
  while (true) {
    std::optional<capture::Frame> f;
    try {
      f = source.next(std::chrono::seconds(1));
    } catch (const capture::EndOfStream&) {
      break;
    }
    if (!f || f->bracket_index < 0) continue;
    if (!pending.empty() && f->bracket_id != pending.front().bracket_id) {
      builder.add(pending, out);
      pending.clear();
    }
    pending.push_back(std::move(*f));
  }
  if (!pending.empty()) builder.add(pending, out);
  source.stop();
  if (out.sightings.empty()) throw InvalidArgument("recording '" + dir + "' holds no sky brackets (camera " + cam + ")");
  return out;
}

}  // namespace skyshade::session
