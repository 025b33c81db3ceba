#pragma once
// A FrameSource over a recording (docs/CAPTURE.md, "Replay"). Frames come back bit-identical to
// what was recorded, in recording order (cameras merged by host monotonic time), paced by a
// virtual clock that follows the recorded host_monotonic_ns. Damaged frames (missing file,
// unreadable, checksum mismatch) are delivered with status Corrupt and no data, or skipped; they
// are counted either way and never delivered as Good.
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/capture/frame.hpp"
#include "skyshade/capture/recording.hpp"

namespace skyshade::capture {

enum class ReplayPacing : std::uint8_t {
  AsFastAsPossible,  // the virtual clock jumps to each frame's time
  RealTime,          // frame k is served (t_k - t_0) / speed after start()
};

enum class ReplayDamage : std::uint8_t { DeliverCorrupt, Skip };

struct ReplayOptions {
  ReplayPacing pacing = ReplayPacing::AsFastAsPossible;
  double speed = 1.0;                 // RealTime only; 2 = twice as fast; > 0
  ReplayDamage on_damage = ReplayDamage::DeliverCorrupt;
  std::string camera;                 // "cam0" or a camera_id; empty = every camera, merged
  void validate() const;
};

struct ReplayEvent {
  std::string camera;      // "cam0"
  std::size_t line = 0;    // index line of the frame where it was seen
  std::string what;        // "gap of 3 frames (sequence 10 -> 14)", "timestamp back 2 ms", ...
};

struct ReplayReport {
  std::uint64_t indexed = 0;         // frames in the index(es) selected
  std::uint64_t delivered = 0;       // returned by next()
  std::uint64_t good = 0;            // delivered Good (recorded Good and intact)
  std::uint64_t damaged = 0;         // missing / unreadable / checksum mismatch
  std::uint64_t skipped = 0;         // damaged and not delivered (ReplayDamage::Skip)
  std::uint64_t sequence_gaps = 0;   // frames missing by sequence number
  std::uint64_t reorders = 0;        // host timestamps going backwards within a camera
  std::vector<ReplayEvent> events;   // gaps, reorders, damage, torn tails (first 1000)
  std::vector<std::string> torn_tails;  // "cam0/data.csv:LINE: why"
};

class ReplaySource : public FrameSource {
 public:
  // Reads the index now (throws IoError/ParseError as read_recording_index, InvalidArgument for an
  // unknown camera); frames are read lazily in next().
  ReplaySource(const std::string& dir, ReplayOptions options = {});
  SourceInfo info() const override;
  void start() override;
  void stop() override;
  // Throws EndOfStream after the last frame.
  std::optional<Frame> next(std::chrono::nanoseconds timeout) override;
  bool set_exposure_s(double) override { return false; }
  bool set_gain_db(double) override { return false; }
  SourceStats stats() const override { return stats_; }

  const ReplayReport& report() const { return report_; }
  const RecordingIndex& index() const { return index_; }
  // The recorded host_monotonic_ns of the last frame served (the virtual clock).
  std::int64_t virtual_now_ns() const { return virtual_now_ns_; }

 private:
  struct Cursor {
    std::size_t camera;
    std::size_t pos = 0;
    bool have_prev = false;
    std::uint64_t prev_seq = 0;
    std::int64_t prev_t = 0;
  };
  void note(const std::string& camera, std::size_t line, std::string what);

  std::string dir_;
  ReplayOptions options_;
  RecordingIndex index_;
  std::vector<Cursor> cursors_;
  bool started_ = false;
  bool have_t0_ = false;
  std::int64_t t0_recorded_ns_ = 0;
  std::int64_t t0_host_ns_ = 0;
  std::int64_t virtual_now_ns_ = 0;
  SourceStats stats_;
  ReplayReport report_;
};

}  // namespace skyshade::capture
