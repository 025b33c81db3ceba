#include "skyshade/capture/bracket.hpp"

#include <cmath>
#include <string>
#include <utility>

#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

namespace skyshade::capture {

void BracketOptions::validate() const {
  if (exposures_s.empty()) throw InvalidArgument("bracket: exposures_s is empty");
  for (std::size_t i = 0; i < exposures_s.size(); ++i)
    if (!std::isfinite(exposures_s[i]) || exposures_s[i] <= 0)
      throw InvalidArgument("bracket: exposure " + std::to_string(i) + " = " +
                            std::to_string(exposures_s[i]) + " s (must be finite and > 0)");
  if (frames_per_exposure < 1)
    throw InvalidArgument("bracket: frames_per_exposure = " + std::to_string(frames_per_exposure) +
                          " (must be >= 1)");
  if (settle_frames < 0)
    throw InvalidArgument("bracket: settle_frames = " + std::to_string(settle_frames) +
                          " (must be >= 0)");
  if (!std::isfinite(readback_tolerance) || readback_tolerance < 0 || readback_tolerance >= 1)
    throw InvalidArgument("bracket: readback_tolerance = " + std::to_string(readback_tolerance) +
                          " (must be in [0, 1))");
  if (frame_timeout.count() <= 0)
    throw InvalidArgument("bracket: frame_timeout = " + std::to_string(frame_timeout.count()) +
                          " ns (must be > 0)");
  if (max_discards_per_slot < settle_frames)
    throw InvalidArgument("bracket: max_discards_per_slot = " +
                          std::to_string(max_discards_per_slot) + " is below settle_frames = " +
                          std::to_string(settle_frames));
  if (max_timeouts_per_slot < 1)
    throw InvalidArgument("bracket: max_timeouts_per_slot = " +
                          std::to_string(max_timeouts_per_slot) + " (must be >= 1)");
}

BracketController::BracketController(FrameSource& source, BracketOptions options)
    : source_(source), options_(std::move(options)) {
  options_.validate();
  auto* trigger = dynamic_cast<SoftwareTrigger*>(&source_);
  if (options_.trigger == BracketTrigger::Software && trigger == nullptr)
    throw InvalidArgument("bracket: software trigger requested but source '" +
                          source_.info().camera_id + "' has no software trigger");
  if (options_.trigger != BracketTrigger::FreeRunning && trigger != nullptr) {
    if (trigger->set_software_trigger_mode(true))
      trigger_ = trigger;
    else if (options_.trigger == BracketTrigger::Software)
      throw InvalidArgument("bracket: source '" + source_.info().camera_id +
                            "' refused software trigger mode");
  } else if (trigger != nullptr && trigger->software_trigger_mode()) {
    // Free-running was asked for: do not leave the source waiting for triggers.
    trigger->set_software_trigger_mode(false);
  }
}

void BracketController::set_settle_frames(int frames) {
  BracketOptions o = options_;
  o.settle_frames = frames;
  o.validate();
  options_ = std::move(o);
}

std::vector<Frame> BracketController::next_bracket() {
  std::vector<Frame> out;
  out.reserve(options_.exposures_s.size() * static_cast<std::size_t>(options_.frames_per_exposure));
  const std::uint64_t id = next_bracket_id_;
  for (std::size_t slot = 0; slot < options_.exposures_s.size(); ++slot) {
    const double exposure_s = options_.exposures_s[slot];
    for (int n = 0; n < options_.frames_per_exposure; ++n) {
      Frame f = take_slot_frame(slot, exposure_s, n == 0);
      f.bracket_index = static_cast<int>(slot);
      f.bracket_id = id;
      f.exposure_requested_s = exposure_s;
      out.push_back(std::move(f));
    }
  }
  ++next_bracket_id_;
  ++stats_.brackets;
  return out;
}

Frame BracketController::take_slot_frame(std::size_t slot, double exposure_s, bool first_of_slot) {
  if (first_of_slot && exposure_s != current_exposure_s_) {
    // Frames triggered but not yet received belong to the old exposure: drain them first so
    // they cannot be taken for the new slot.
    if (trigger_ != nullptr) {
      while (pending_triggers_ > 0) {
        auto late = source_.next(options_.frame_timeout);
        --pending_triggers_;
        if (!late) break;  // lost: nothing left in flight from it
        ++stats_.discarded_stale;
      }
      pending_triggers_ = 0;
    }
    if (!source_.set_exposure_s(exposure_s))
      throw IoError("bracket: source '" + source_.info().camera_id +
                    "' cannot set its exposure (to " + std::to_string(exposure_s) + " s)");
    ++stats_.exposure_changes;
    current_exposure_s_ = exposure_s;
    change_host_ns_ = monotonic_now_ns();
    settle_left_ = options_.settle_frames;
  }
  int discards = 0;
  int timeouts = 0;
  double last_readback_s = 0;
  auto discard = [&](std::uint64_t& counter) {
    ++counter;
    if (++discards > options_.max_discards_per_slot)
      throw IoError("bracket: slot " + std::to_string(slot) + " (" + std::to_string(exposure_s) +
                    " s) found no acceptable frame in " + std::to_string(discards) +
                    " frames; last read-back " + std::to_string(last_readback_s) + " s");
  };
  for (;;) {
    if (trigger_ != nullptr) {
      trigger_->trigger();
      ++stats_.triggers;
      ++pending_triggers_;
    }
    std::optional<Frame> f = source_.next(options_.frame_timeout);
    if (!f) {
      ++stats_.timeouts;
      if (++timeouts >= options_.max_timeouts_per_slot)
        throw IoError("bracket: slot " + std::to_string(slot) + " (" +
                      std::to_string(exposure_s) + " s): no frame from '" +
                      source_.info().camera_id + "' in " + std::to_string(timeouts) +
                      " waits of " + std::to_string(options_.frame_timeout.count() / 1000000) +
                      " ms");
      continue;
    }
    if (pending_triggers_ > 0) --pending_triggers_;
    last_readback_s = f->exposure_readback_s;
    if (f->status != FrameStatus::Good) {
      discard(stats_.discarded_not_good);
      continue;
    }
    // A frame the host received before the change was written cannot carry the new exposure.
    if (f->t.host_monotonic_ns != 0 && f->t.host_monotonic_ns < change_host_ns_) {
      discard(stats_.discarded_stale);
      continue;
    }
    if (settle_left_ > 0) {
      --settle_left_;
      discard(stats_.discarded_settle);
      continue;
    }
    const double rb = f->exposure_readback_s;
    const bool has_readback = rb > 0;
    if ((has_readback &&
         std::abs(rb - exposure_s) > options_.readback_tolerance * exposure_s) ||
        (!has_readback && options_.require_readback)) {
      discard(stats_.discarded_mismatch);
      continue;
    }
    ++stats_.frames_accepted;
    return std::move(*f);
  }
}

}  // namespace skyshade::capture
