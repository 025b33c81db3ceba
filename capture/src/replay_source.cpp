#include <cmath>
#include <thread>

#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/replay.hpp"

namespace skyshade::capture {

void ReplayOptions::validate() const {
  if (!std::isfinite(speed) || speed <= 0)
    throw InvalidArgument("replay speed " + std::to_string(speed) + " must be finite and > 0");
}

ReplaySource::ReplaySource(const std::string& dir, ReplayOptions options)
    : dir_(dir), options_(std::move(options)), index_(read_recording_index(dir)) {
  options_.validate();
  for (const auto& p : index_.problems) note("", 0, p);
  for (std::size_t k = 0; k < index_.cameras.size(); ++k) {
    const auto& c = index_.cameras[k];
    if (!options_.camera.empty() && options_.camera != c.dir && options_.camera != c.info.camera_id)
      continue;
    cursors_.push_back(Cursor{k});
    report_.indexed += c.entries.size();
    if (c.torn_tail) report_.torn_tails.push_back(c.dir + "/" + c.torn_tail_text);
    for (const auto& b : c.bad_lines) note(c.dir, 0, "bad index line " + b);
    if (c.bad_lines_not_listed) note(c.dir, 0, std::to_string(c.bad_lines_not_listed) + " more bad index lines, not listed");
    for (const auto& p : c.problems) note(c.dir, 0, p);
  }
  if (cursors_.empty())
    throw InvalidArgument("recording " + dir + " has no camera '" + options_.camera + "'");
}

SourceInfo ReplaySource::info() const {
  SourceInfo i;
  i.kind = "replay";
  if (cursors_.size() == 1) {
    i = index_.cameras[cursors_[0].camera].info;
    i.kind = "replay";
  }
  i.camera_id = cursors_.size() == 1 ? index_.cameras[cursors_[0].camera].info.camera_id
                                     : "replay:" + dir_;
  return i;
}

void ReplaySource::start() {
  started_ = true;
  have_t0_ = false;
}

void ReplaySource::stop() { started_ = false; }

void ReplaySource::note(const std::string& camera, std::size_t line, std::string what) {
  if (report_.events.size() < 1000) report_.events.push_back({camera, line, std::move(what)});
}

std::optional<Frame> ReplaySource::next(std::chrono::nanoseconds timeout) {
  if (!started_) throw InvalidArgument("replay: next() before start()");
  for (;;) {
    // The camera whose next frame is earliest (ties: the lower camera) goes first.
    Cursor* pick = nullptr;
    for (auto& c : cursors_) {
      const auto& entries = index_.cameras[c.camera].entries;
      if (c.pos >= entries.size()) continue;
      if (!pick || entries[c.pos].meta.t.host_monotonic_ns <
                       index_.cameras[pick->camera].entries[pick->pos].meta.t.host_monotonic_ns)
        pick = &c;
    }
    if (!pick) throw EndOfStream("replay of " + dir_ + ": end of recording");
    const CameraIndex& cam = index_.cameras[pick->camera];
    const IndexEntry& e = cam.entries[pick->pos];
    const std::int64_t t = e.meta.t.host_monotonic_ns;

    if (options_.pacing == ReplayPacing::RealTime) {
      const std::int64_t now = monotonic_now_ns();
      if (!have_t0_) {
        have_t0_ = true;
        t0_recorded_ns_ = t;
        t0_host_ns_ = now;
      }
      const double offset = static_cast<double>(t - t0_recorded_ns_) / options_.speed;
      const std::int64_t due = t0_host_ns_ + static_cast<std::int64_t>(std::max(0.0, offset));
      if (due - now > timeout.count()) {
        std::this_thread::sleep_for(timeout);
        return std::nullopt;
      }
      if (due > now) std::this_thread::sleep_for(std::chrono::nanoseconds(due - now));
    }
    ++pick->pos;
    virtual_now_ns_ = std::max(virtual_now_ns_, t);

    if (pick->have_prev) {
      if (e.meta.sequence > pick->prev_seq + 1) {
        const std::uint64_t missing = e.meta.sequence - pick->prev_seq - 1;
        report_.sequence_gaps += missing;
        stats_.sequence_gaps += missing;
        note(cam.dir, e.line, "gap of " + std::to_string(missing) + " frames (sequence " +
                                  std::to_string(pick->prev_seq) + " -> " +
                                  std::to_string(e.meta.sequence) + ")");
      }
      if (t < pick->prev_t) {
        ++report_.reorders;
        note(cam.dir, e.line, "timestamp goes back " + std::to_string(pick->prev_t - t) + " ns");
      }
    }
    pick->have_prev = true;
    pick->prev_seq = e.meta.sequence;
    pick->prev_t = t;

    Frame frame;
    std::string why;
    const FrameLoad load = load_frame(dir_ + "/" + cam.dir, e, frame, &why);
    if (load != FrameLoad::Ok) {
      ++report_.damaged;
      ++stats_.frames_corrupt;
      note(cam.dir, e.line, std::string(to_string(load)) + ": " + why);
      if (options_.on_damage == ReplayDamage::Skip) {
        ++report_.skipped;
        continue;
      }
      frame.data.clear();
      frame.status = FrameStatus::Corrupt;
    } else {
      switch (frame.status) {
        case FrameStatus::Good: ++stats_.frames_good; ++report_.good; break;
        case FrameStatus::Incomplete: ++stats_.frames_incomplete; break;
        case FrameStatus::Timeout: ++stats_.frames_timeout; break;
        case FrameStatus::Corrupt: ++stats_.frames_corrupt; break;
      }
    }
    ++report_.delivered;
    return frame;
  }
}

}  // namespace skyshade::capture
