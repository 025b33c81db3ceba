// The exposure lag of a camera, measured from its images (bracket.hpp, docs/CAPTURE.md).
#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "skyshade/capture/auto_exposure.hpp"
#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

namespace skyshade::capture {

void ExposureLagOptions::validate() const {
  if (!std::isfinite(base_exposure_s) || base_exposure_s <= 0)
    throw InvalidArgument("exposure lag: base_exposure_s = " + std::to_string(base_exposure_s) +
                          " s (must be finite and > 0)");
  if (!std::isfinite(ratio) || ratio <= 1.5)
    throw InvalidArgument("exposure lag: ratio = " + std::to_string(ratio) + " (must be > 1.5)");
  if (steps < 1) throw InvalidArgument("exposure lag: steps = " + std::to_string(steps) + " (must be >= 1)");
  if (frames_per_step < 4)
    throw InvalidArgument("exposure lag: frames_per_step = " + std::to_string(frames_per_step) +
                          " (must be >= 4)");
  if (stride < 1) throw InvalidArgument("exposure lag: stride = " + std::to_string(stride) + " (must be >= 1)");
  if (!(min_level >= 0 && min_level < max_level && max_level <= 1))
    throw InvalidArgument("exposure lag: levels [" + std::to_string(min_level) + ", " +
                          std::to_string(max_level) + "] (need 0 <= min < max <= 1)");
  if (frame_timeout.count() <= 0)
    throw InvalidArgument("exposure lag: frame_timeout = " + std::to_string(frame_timeout.count()) +
                          " ns (must be > 0)");
  if (max_timeouts < 1)
    throw InvalidArgument("exposure lag: max_timeouts = " + std::to_string(max_timeouts) + " (must be >= 1)");
}

namespace {

std::string level_text(double v) { return std::to_string(100 * v).substr(0, 6) + " %"; }

}  // namespace

double lag_probe_exposure_s(const std::vector<double>& bracket_exposures_s) {
  if (bracket_exposures_s.empty()) throw InvalidArgument("exposure lag: no bracket exposures to probe between");
  double log_sum = 0;
  for (double e : bracket_exposures_s) {
    if (!(e > 0)) throw InvalidArgument("exposure lag: a bracket exposure of " + std::to_string(e) + " s (must be > 0)");
    log_sum += std::log(e);
  }
  return std::exp(log_sum / static_cast<double>(bracket_exposures_s.size()));
}

ExposureLagResult measure_exposure_lag(FrameSource& source, const ExposureLagOptions& options) {
  options.validate();
  auto* trig = dynamic_cast<SoftwareTrigger*>(&source);
  if (trig != nullptr && !trig->software_trigger_mode()) trig = nullptr;
  ExposureLagResult result;
  result.software_trigger = trig != nullptr;
  const std::string id = source.info().camera_id;

  AutoExposureOptions level_options;
  level_options.percentile = 0.5;
  level_options.mask_sun = false;
  level_options.stride = options.stride;

  std::int64_t write_ns = 0;
  std::size_t taken = 0;  // frames received after the last write, damaged ones included
  // The level of the next good frame received after the last exposure write, and how many
  // frames after the write it came (a damaged frame cannot be classified, but it counts: the
  // lag is in frames, so a step whose boundary a damaged frame hides reads high, never low).
  auto next_level = [&]() -> std::pair<double, std::size_t> {
    int timeouts = 0;
    for (;;) {
      if (trig != nullptr) trig->trigger();
      std::optional<Frame> f = source.next(options.frame_timeout);
      if (!f) {
        if (++timeouts >= options.max_timeouts)
          throw IoError("exposure lag: no frame from '" + id + "' in " + std::to_string(timeouts) + " waits of " +
                        std::to_string(options.frame_timeout.count() / 1000000) + " ms");
        continue;
      }
      timeouts = 0;
      ++result.frames;
      if (f->t.host_monotonic_ns != 0 && f->t.host_monotonic_ns < write_ns) continue;  // in flight
      const std::size_t index = taken++;
      if (f->status != FrameStatus::Good) continue;
      const double v = measure_exposure(*f, level_options).percentile_value;
      return {std::max(v, 1e-6), index};  // a black frame is a level (refused below), not log(0)
    }
  };
  auto set = [&](double e) {
    if (!source.set_exposure_s(e))
      throw IoError("exposure lag: '" + id + "' cannot set its exposure (to " + std::to_string(e) + " s)");
    write_ns = monotonic_now_ns();
    taken = 0;
  };

  const double low_s = options.base_exposure_s, high_s = options.base_exposure_s * options.ratio;
  const auto n = static_cast<std::size_t>(options.frames_per_step);
  // Settle at the low exposure first: the last frames give its level.
  set(low_s);
  std::vector<double> levels(n);
  std::vector<std::size_t> after(n);  // levels[i] came after[i] frames after the write
  auto take_step = [&] {
    for (std::size_t i = 0; i < n; ++i) std::tie(levels[i], after[i]) = next_level();
  };
  take_step();
  auto settled = [&] {  // the median of the last three
    double a = levels[n - 3], b = levels[n - 2], c = levels[n - 1];
    return std::max(std::min(a, b), std::min(std::max(a, b), c));
  };
  double previous = settled();
  for (int step = 0; step < options.steps; ++step) {
    const bool up = step % 2 == 0;
    set(up ? high_s : low_s);
    take_step();
    const double now = settled();
    const double low = up ? previous : now, high = up ? now : previous;
    if (low < options.min_level)
      throw IoError("exposure lag: the scene is too dark at " + std::to_string(low_s) + " s (median " +
                    level_text(low) + " of full scale, need > " + level_text(options.min_level) +
                    "): raise base_exposure_s or light the target");
    if (high > options.max_level)
      throw IoError("exposure lag: the scene clips at " + std::to_string(high_s) + " s (median " +
                    level_text(high) + " of full scale, need < " + level_text(options.max_level) +
                    "): lower base_exposure_s");
    // A linear sensor gives ratio; accept down to its square root (gamma, black level).
    if (std::log(high / low) < 0.5 * std::log(options.ratio))
      throw IoError("exposure lag: the level does not follow the exposure (" + level_text(low) + " at " +
                    std::to_string(low_s) + " s, " + level_text(high) + " at " + std::to_string(high_s) +
                    " s, step " + std::to_string(step) + "): is the scene still, the camera in manual exposure?");
    const double mid = 0.5 * (std::log(previous) + std::log(now));
    auto is_new = [&](double v) { return up ? std::log(v) > mid : std::log(v) < mid; };
    std::size_t first_new = 0;
    while (first_new < n && !is_new(levels[first_new])) ++first_new;
    if (first_new + 3 > n)
      throw IoError("exposure lag: " + std::to_string(first_new) + " or more frames of " + std::to_string(n) +
                    " still at the old level after step " + std::to_string(step) + ": raise frames_per_step");
    for (std::size_t i = first_new; i < n; ++i)
      if (!is_new(levels[i]))
        throw IoError("exposure lag: the level flickers after step " + std::to_string(step) + " (frame " +
                      std::to_string(after[i]) + " back at " + level_text(levels[i]) + " after " +
                      std::to_string(first_new) + " old frames): the scene must be still while measuring");
    const std::size_t lag = after[first_new];
    result.step_lags.push_back(static_cast<int>(lag));
    result.lag_frames = std::max(result.lag_frames, static_cast<int>(lag));
    if (up) result.high_level = now; else result.low_level = now;
    if (step == 0) result.low_level = previous;
    previous = now;
  }
  if (options.steps % 2 == 1) set(low_s);
  result.settle_frames = result.lag_frames + (result.software_trigger ? 0 : 1);
  return result;
}

}  // namespace skyshade::capture
