#pragma once
// What the sky half hands the HMD half (docs/SESSION.md "Threads"): one immutable snapshot per
// processed bracket, published whole. The compositor reads only a snapshot it holds, so a frame
// never sees half an update: a new sky is a new object, swapped in under the publisher's lock,
// and the one a frame holds stays alive (shared_ptr) until the frame lets it go.
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <memory>
#include <mutex>
#include <vector>

#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/shading.hpp"

namespace skyshade::session {

struct SkySnapshot {
  std::uint64_t version = 0;           // brackets processed when it was made (1 for the first)
  bool has_alpha = false;
  std::vector<std::shared_ptr<const runtime::PlaneImage>> alpha;  // per plane; shared with older snapshots while unchanged
  std::vector<std::uint64_t> plane_version;                      // per plane: bumped when its alpha changed
  std::uint64_t sky_version = 0;       // bumped when the sky the shading is lit by changed
  std::shared_ptr<const runtime::SkyLighting> lighting;          // the shading's input (SH9, the sun, cells)
  double white_lux = 0;                // shown as display 1 (the horizontal illuminance)
  std::int64_t last_sky_wall_ns = 0;   // the last bracket measured (a held sky keeps the older one)
};

// One writer (the sky thread) publishes snapshots in version order; readers take the latest or
// wait for a version. A failure of the writer (its exception) is rethrown to waiters.
class SkyPublisher {
 public:
  void publish(std::shared_ptr<const SkySnapshot> snapshot) {
    {
      std::lock_guard lock(m_);
      latest_ = std::move(snapshot);
    }
    cv_.notify_all();
  }
  std::shared_ptr<const SkySnapshot> latest() const {
    std::lock_guard lock(m_);
    return latest_;
  }
  // The first snapshot of at least `version` (null for version 0 with none published). Rethrows
  // the writer's failure.
  std::shared_ptr<const SkySnapshot> wait_for(std::uint64_t version) const {
    std::unique_lock lock(m_);
    cv_.wait(lock, [&] { return ready(version); });
    if (failure_) std::rethrow_exception(failure_);
    return latest_;
  }
  // As wait_for, but for at most `timeout_s`: then the latest (null if none yet).
  std::shared_ptr<const SkySnapshot> wait_for(std::uint64_t version, double timeout_s) const {
    std::unique_lock lock(m_);
    cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return ready(version); });
    if (failure_) std::rethrow_exception(failure_);
    return latest_;
  }
  // The latest, or the writer's failure rethrown (a reader that never waits still stops).
  std::shared_ptr<const SkySnapshot> latest_or_failure() const {
    std::lock_guard lock(m_);
    if (failure_) std::rethrow_exception(failure_);
    return latest_;
  }
  void fail(std::exception_ptr e) {
    {
      std::lock_guard lock(m_);
      failure_ = std::move(e);
    }
    cv_.notify_all();
  }

 private:
  // Under m_: the failure, or a snapshot of at least `version` (version 0: nothing to wait for).
  bool ready(std::uint64_t version) const { return failure_ || version == 0 || (latest_ && latest_->version >= version); }
  mutable std::mutex m_;
  mutable std::condition_variable cv_;
  std::shared_ptr<const SkySnapshot> latest_;
  std::exception_ptr failure_;
};

}  // namespace skyshade::session
