#pragma once
// HDR exposure brackets on any FrameSource. docs/CAPTURE.md ("Aravis, brackets and
// auto-exposure") gives the design; in short:
//  - real cameras apply a new exposure one or more frames late (Aravis #312), and frames already
//    in flight when the exposure changes carry the old one. A frame is accepted for bracket slot
//    k only when (1) it is Good, (2) it arrived after the exposure change for slot k was written
//    (host clock), (3) `settle_frames` frames have been discarded since that change, and (4) its
//    read-back exposure matches the request within `readback_tolerance` (when the source gives
//    a read-back). Everything else is discarded and counted; one bracket never mixes exposures.
//  - where the source implements SoftwareTrigger (Aravis with TriggerSource=Software), the
//    controller triggers one frame at a time after each exposure change, so no frame is exposed
//    under a half-applied setting; otherwise the source free-runs and the guards above apply.
//  - a camera sequencer (per-frame exposure lists in the camera) is not used: few cameras have
//    one, Aravis has no helper for it, and the fake camera has none to test against.
#include <chrono>
#include <cstdint>
#include <vector>

#include "skyshade/capture/frame.hpp"

namespace skyshade::capture {

// Optional capability of a FrameSource: one frame per software trigger. The bracket controller
// finds it with dynamic_cast.
class SoftwareTrigger {
 public:
  virtual ~SoftwareTrigger() = default;
  // Switches between free-running (false) and one frame per trigger() (true). Returns false if
  // the device cannot; call while the source is stopped or started (the source handles both).
  virtual bool set_software_trigger_mode(bool enabled) = 0;
  virtual bool software_trigger_mode() const = 0;
  // Asks for one frame. Only meaningful in software trigger mode.
  virtual void trigger() = 0;
};

enum class BracketTrigger : std::uint8_t {
  Auto,         // software trigger when the source implements SoftwareTrigger, else free-running
  FreeRunning,  // never trigger, even if the source could
  Software,     // require SoftwareTrigger (InvalidArgument from the constructor otherwise)
};

struct BracketOptions {
  std::vector<double> exposures_s;   // one bracket slot per entry, in this order; each > 0
  int frames_per_exposure = 1;       // accepted frames per slot (>= 1)
  // Frames discarded after each exposure change before one may be accepted. Must be at least
  // the camera's lag when the source's read-back is the register value rather than the frame's
  // own exposure (Aravis without chunk data): then the read-back alone cannot catch a late frame.
  int settle_frames = 1;
  double readback_tolerance = 0.02;  // relative; |readback - requested| <= tol * requested
  // When true, a frame without a read-back (exposure_readback_s == 0) is refused; when false it
  // is accepted on the settle count alone.
  bool require_readback = false;
  BracketTrigger trigger = BracketTrigger::Auto;
  std::chrono::nanoseconds frame_timeout{std::chrono::seconds(2)};  // per next() call
  // Frames (of any kind) a slot may discard before next_bracket() gives up with IoError
  // naming the slot and the last read-back (a camera that never applies the exposure).
  int max_discards_per_slot = 64;
  // Consecutive next() timeouts in one slot before IoError (a stalled or lost source).
  int max_timeouts_per_slot = 3;

  void validate() const;  // throws InvalidArgument naming the bad value
};

struct BracketStats {
  std::uint64_t brackets = 0;            // complete brackets returned
  std::uint64_t frames_accepted = 0;
  std::uint64_t discarded_not_good = 0;  // Incomplete / Timeout / Corrupt frames from the source
  std::uint64_t discarded_stale = 0;     // arrived before the exposure change was written
  std::uint64_t discarded_settle = 0;    // within settle_frames after a change
  std::uint64_t discarded_mismatch = 0;  // read-back exposure outside the tolerance (or missing)
  std::uint64_t timeouts = 0;            // next() returned nothing in frame_timeout
  std::uint64_t exposure_changes = 0;    // set_exposure_s calls made
  std::uint64_t triggers = 0;            // software triggers sent
  std::uint64_t frames_discarded() const {
    return discarded_not_good + discarded_stale + discarded_settle + discarded_mismatch;
  }
};

class BracketController {
 public:
  // The source must outlive the controller. Validates options and, when software trigger is
  // chosen, switches the source to it (construct before source.start() where the device
  // refuses trigger changes while acquiring). The caller starts and stops the source.
  BracketController(FrameSource& source, BracketOptions options);
  // Returns
  // exposures_s.size() * frames_per_exposure Good frames in slot order, each tagged with
  // bracket_index (the slot) and bracket_id (0, 1, 2, ... per bracket) and
  // exposure_requested_s. Throws IoError when a slot cannot be filled (see the limits above).
  std::vector<Frame> next_bracket();
  BracketStats stats() const { return stats_; }
  // True when brackets are taken one software trigger per frame.
  bool uses_software_trigger() const { return trigger_ != nullptr; }
  // Replaces options.settle_frames (e.g. with measure_exposure_lag's result); validated.
  void set_settle_frames(int frames);
  int settle_frames() const { return options_.settle_frames; }

 private:
  Frame take_slot_frame(std::size_t slot, double exposure_s, bool exposure_changed);

  FrameSource& source_;
  BracketOptions options_;
  SoftwareTrigger* trigger_ = nullptr;
  double current_exposure_s_ = 0;  // last exposure written (0 = never)
  std::int64_t change_host_ns_ = 0;
  int settle_left_ = 0;
  int pending_triggers_ = 0;  // triggers sent whose frame has not arrived
  std::uint64_t next_bracket_id_ = 0;
  BracketStats stats_;
};

// How many frames a camera delivers with the old exposure after a new one was written: what
// BracketOptions::settle_frames must be at least when the read-back is a register value.
// Measured from the images: the exposure is stepped by `ratio` (up, down, up, ...) and each
// frame's median level (fraction of full scale, every `stride`-th pixel) is classified as old or
// new by whichever level it is nearer to on a log scale. The scene must be still and respond to
// exposure (a uniform target, or the sky without the sun moving through clouds): a flickering
// level, a level that does not follow the exposure, or too dark/too bright a scene is refused
// with IoError naming the levels. Free-running, or one software trigger per frame when the
// source is in software trigger mode (as the bracket controller puts it). Frames received
// before the write returned are not counted (the controller ignores them too).
struct ExposureLagOptions {
  double base_exposure_s = 0;  // the lower exposure; required, > 0
  double ratio = 4;            // the step, > 1.5
  int steps = 4;               // exposure changes measured, >= 1
  // Frames looked at after each change, >= 4 (lag <= this - 3). Frames captured before the
  // write (by their host stamp: Aravis' first packet, a V4L2 driver's monotonic stamp) are not
  // counted, as the bracket controller discards them too; where a V4L2 driver stamps on another
  // clock they are stamped at dequeue, and the frames waiting in its queue count in the lag.
  int frames_per_step = 16;
  int stride = 4;              // pixel subsampling for the level
  double min_level = 0.02;     // lower exposure's level must be above (fraction of full scale)
  double max_level = 0.95;     // higher exposure's level must be below
  std::chrono::nanoseconds frame_timeout{std::chrono::seconds(2)};
  int max_timeouts = 3;        // consecutive timeouts before IoError

  void validate() const;  // throws InvalidArgument naming the bad value
};

struct ExposureLagResult {
  int lag_frames = 0;           // the largest over the steps
  // What to give BracketOptions::settle_frames: lag_frames under a software trigger, one more
  // free-running, where the write lands at another point of the frame period each time and a
  // few steps may not have seen the worst.
  int settle_frames = 0;
  std::vector<int> step_lags;   // per step, in order
  double low_level = 0;         // median level at base_exposure_s (fraction of full scale)
  double high_level = 0;        // at base_exposure_s * ratio
  bool software_trigger = false;
  std::uint64_t frames = 0;     // frames taken in all (stale and not-good ones included)
};

// Leaves the source at base_exposure_s. The source must be started.
ExposureLagResult measure_exposure_lag(FrameSource& source, const ExposureLagOptions& options);

// The probe's exposure for a bracket of these exposures when none is given: their geometric
// mean (the middle of the bracket on a log scale). InvalidArgument if empty or not all > 0.
double lag_probe_exposure_s(const std::vector<double>& bracket_exposures_s);

}  // namespace skyshade::capture
