// A recording as the session loop's feed.
#include "skyshade/session/recording_feed.hpp"

#include <algorithm>
#include <chrono>

#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"
#include "skyshade/error.hpp"

namespace skyshade::session {
namespace {

// A camera by its dir or id (by_role false) or by its settings' role.
const capture::CameraIndex* find_camera(const capture::RecordingIndex& index, const std::string& name_or_role, bool by_role) {
  for (const auto& c : index.cameras) {
    if (by_role) {
      const auto r = c.settings.find("role");
      if (r != c.settings.end() && r->second == name_or_role) return &c;
    } else if (c.dir == name_or_role || c.info.camera_id == name_or_role) {
      return &c;
    }
  }
  return nullptr;
}

}  // namespace

struct RecordingFeed::Impl {
  std::unique_ptr<capture::ReplaySource> source;
  std::string sky_id, hmd_id;
  SessionFeed feed;
  bool running = false;
};

RecordingFeed::RecordingFeed(const std::string& dir, const RecordingFeedOptions& o) : impl_(std::make_unique<Impl>()) {
  // The cameras' roles: the sky camera (named, else role=sky, else cam0) and, with the HMD
  // half, the HMD camera (named, else role=hmd).
  const capture::RecordingIndex index = capture::read_recording_index(dir);
  const capture::CameraIndex* sky_cam = !o.sky_camera.empty() ? find_camera(index, o.sky_camera, false) : find_camera(index, "sky", true);
  if (!sky_cam && o.sky_camera.empty()) sky_cam = find_camera(index, "cam0", false);
  if (!sky_cam)
    throw InvalidArgument("recording '" + dir + "' has no sky camera '" + (o.sky_camera.empty() ? "cam0" : o.sky_camera) + "'");
  const capture::CameraIndex* hmd_cam = nullptr;
  if (o.hmd_half) {
    hmd_cam = !o.hmd_camera.empty() ? find_camera(index, o.hmd_camera, false) : find_camera(index, "hmd", true);
    if (!hmd_cam)
      throw InvalidArgument("recording '" + dir + "' has no HMD camera (" +
                            (!o.hmd_camera.empty() ? "'" + o.hmd_camera + "'" : std::string("no role=hmd")) +
                            "); give --hmd-camera camN");
  }
  Impl& m = *impl_;
  m.sky_id = sky_cam->info.camera_id;
  m.hmd_id = hmd_cam ? hmd_cam->info.camera_id : std::string();
  std::size_t bracket_size = 0;  // exposures per bracket, from the recorded settings when said
  if (const auto e = sky_cam->settings.find("exposures_s"); e != sky_cam->settings.end())
    bracket_size = static_cast<std::size_t>(std::count(e->second.begin(), e->second.end(), ',')) + 1;

  capture::ReplayOptions ro;
  ro.camera = o.hmd_half ? std::string() : sky_cam->dir;
  m.source = std::make_unique<capture::ReplaySource>(dir, ro);
  m.feed.title = "Replay of " + dir;
  m.feed.hmd_half = o.hmd_half;
  m.feed.bracket_size = bracket_size;
  m.source->start();
  m.running = true;
  m.feed.next = [&m]() -> std::optional<FeedFrame> {
    while (true) {
      std::optional<capture::Frame> f;
      try {
        f = m.source->next(std::chrono::seconds(1));
      } catch (const capture::EndOfStream&) {
        return std::nullopt;
      }
      if (!f) continue;
      if (m.feed.hmd_half && f->camera_id == m.hmd_id) return FeedFrame{true, std::move(*f)};
      if (f->camera_id == m.sky_id) return FeedFrame{false, std::move(*f)};
    }
  };
  m.feed.summary = [&m]() {
    const capture::ReplayReport& r = m.source->report();
    SourceSummary out;
    out.line = "Recording: " + std::to_string(r.indexed) + " frames indexed, " + std::to_string(r.good) + " good, " +
               std::to_string(r.damaged) + " damaged, " + std::to_string(r.sequence_gaps) + " missing by sequence, " +
               std::to_string(r.reorders) + " reordered.";
    out.damaged = r.damaged;
    for (const auto& e : r.events) out.events.push_back(e.camera + " line " + std::to_string(e.line) + ": " + e.what);
    return out;
  };
}

RecordingFeed::~RecordingFeed() { stop(); }

SessionFeed& RecordingFeed::feed() { return impl_->feed; }

void RecordingFeed::stop() {
  if (impl_ && impl_->running) {
    impl_->running = false;
    impl_->source->stop();
  }
}

}  // namespace skyshade::session
