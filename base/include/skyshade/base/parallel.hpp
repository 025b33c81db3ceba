#pragma once
// The one parallel-for and the one persistent worker pool of skyshade (docs/ARCHITECTURE.md,
// base/). Items are handed out from atomic counters, so the order of completion varies, but
// each item writes its own slot: results are the same for any thread count.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <type_traits>
#include <vector>

namespace skyshade {

// Reported from the calling thread: the fraction of items done, in [0, 1].
using ProgressFn = std::function<void(double)>;

// Threads to use for `requested`: itself (at most 256) when positive, else the hardware's
// (1..64): 0 and negatives mean "automatic". Callers validate their options before this.
inline int resolve_threads(int requested) {
  if (requested > 0) return std::min(requested, 256);
  return static_cast<int>(std::clamp(std::thread::hardware_concurrency(), 1u, 64u));
}

// Runs fn(item) for item in [0, n) on `threads` threads, the calling thread included. Items are
// taken one at a time, so uneven items balance. After the first exception no new item starts,
// and that exception is rethrown here once every thread has stopped. progress (optional) is
// called on the calling thread after each item it finished, and with 1.0 at the end.
template <typename Fn>
void parallel_for(std::size_t n, int threads, Fn&& fn, const ProgressFn& progress = {}) {
  std::atomic<std::size_t> next{0}, done{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  const auto worker = [&](bool caller) {
    for (std::size_t k; (k = next.fetch_add(1)) < n;) {
      try {
        fn(k);
      } catch (...) {
        const std::lock_guard lock(error_mutex);
        if (!error) error = std::current_exception();
        next.store(n);
        return;
      }
      const std::size_t finished = done.fetch_add(1) + 1;
      if (caller && progress) progress(static_cast<double>(finished) / static_cast<double>(n));
    }
  };
  const std::size_t t = std::min<std::size_t>(static_cast<std::size_t>(std::max(1, threads)), std::max<std::size_t>(n, 1));
  std::vector<std::thread> pool;
  for (std::size_t k = 1; k < t; ++k) pool.emplace_back(worker, false);
  worker(true);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
  if (progress) progress(1.0);
}

// Threads kept between calls, for work repeated every frame: parallel_for would start threads
// each time and lose their thread_local scratch (reallocated, page-faulted again) with them.
// run(n, fn) runs fn(item) for item in [0, n) on the workers and the calling thread; the first
// exception thrown by fn is rethrown. Not reentrant: one run at a time.
//
// Items are split into one contiguous block per thread, each taken in order from its own
// cursor; a thread that finishes its block helps with the others' (their cursors, in turn). So
// each thread reads its own forward run through memory: with one shared counter the two
// threads took alternate tiles of the recombination, two interleaved streams with gaps, and a
// frame took ~20 % longer (bench_recombine --profile 60, the default on 2 threads, old and new
// binary alternating, 8 pairs: medians 2.99 vs 2.43 ms, 6 of 8 pairs faster).
//
// Waking a sleeping thread costs tens of microseconds (measured ~55 us per run on this 2-vCPU
// VM: a run of 156 us of work took 143 us on 2 threads instead of ~80), a few per cent of a 2 ms
// frame per run. So the waits spin first, briefly: the caller for the workers' last items
// (they hold at most one item each), the workers for a next run that follows within kAfterRun
// (the passes of one frame); and prewake() lets a caller wake them ahead of a run (at the
// start of a frame's serial part), after which they spin up to kPrewake for it.
class WorkerPool {
 public:
  static constexpr std::chrono::microseconds kAfterRun{100}, kPrewake{2000}, kCallerWait{2000};

  explicit WorkerPool(int threads)  // threads in all, the caller included
      : blocks_(std::make_unique<Block[]>(static_cast<std::size_t>(std::max(1, threads)))) {
    for (int k = 1; k < std::max(1, threads); ++k) workers_.emplace_back([this] { work(); });
  }
  ~WorkerPool() {
    {
      const std::lock_guard lock(mutex_);
      stop_.store(true);
    }
    wake_.notify_all();
    for (auto& t : workers_) t.join();
  }
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;
  int threads() const { return static_cast<int>(workers_.size()) + 1; }

  // Wakes sleeping workers now so that the next run() finds them awake (see above).
  void prewake() {
    if (workers_.empty()) return;
    {
      const std::lock_guard lock(mutex_);
      ++prewake_;
    }
    wake_.notify_all();
  }

  template <typename Fn>
  void run(std::size_t n, Fn&& fn) {
    if (n == 0) return;
    job_ = [](void* f, std::size_t k) { (*static_cast<std::remove_reference_t<Fn>*>(f))(k); };
    fn_ = const_cast<void*>(static_cast<const void*>(&fn));
    error_ = nullptr;
    const std::size_t helpers = std::min(workers_.size(), n - 1);
    parts_ = helpers + 1;
    for (std::size_t b = 0; b < parts_; ++b) {
      blocks_[b].next.store(b * n / parts_, std::memory_order_relaxed);
      blocks_[b].end = (b + 1) * n / parts_;
    }
    {
      const std::lock_guard lock(mutex_);
      busy_.store(helpers);
      wanted_ = helpers;
      generation_.fetch_add(1, std::memory_order_release);
    }
    if (helpers > 0) wake_.notify_all();  // no system call when every worker is spinning
    take_items(0);
    spin_until([&] { return busy_.load(std::memory_order_acquire) == 0; }, kCallerWait);
    std::unique_lock lock(mutex_);
    done_.wait(lock, [&] { return busy_.load() == 0; });
    if (error_) std::rethrow_exception(error_);
  }

 private:
  // Spins (with pause) until done() or `limit` has passed; true if done().
  template <typename Done>
  static bool spin_until(Done&& done, std::chrono::microseconds limit) {
    const auto t0 = std::chrono::steady_clock::now();
    for (unsigned i = 0;; ++i) {
      if (done()) return true;
      if (i % 64 == 0 && std::chrono::steady_clock::now() - t0 > limit) return false;
#if defined(__x86_64__) || defined(__i386__)
      __builtin_ia32_pause();
#endif
    }
  }

  // Thread `me`'s block first, then the others' in turn.
  void take_items(std::size_t me) {
    for (std::size_t step = 0; step < parts_; ++step) {
      Block& block = blocks_[(me + step) % parts_];
      for (std::size_t k; (k = block.next.fetch_add(1)) < block.end;) {
        try {
          job_(fn_, k);
        } catch (...) {
          const std::lock_guard lock(error_mutex_);
          if (!error_) error_ = std::current_exception();
          for (std::size_t b = 0; b < parts_; ++b) blocks_[b].next.store(blocks_[b].end);
        }
      }
    }
  }

  void work() {
    std::uint64_t seen = 0, prewake_seen = 0;
    const auto next_run = [&] {
      return stop_.load(std::memory_order_relaxed) || generation_.load(std::memory_order_acquire) != seen;
    };
    for (;;) {
      std::unique_lock lock(mutex_);
      const auto run_waiting = [&] { return generation_.load() != seen && wanted_ > 0; };
      wake_.wait(lock, [&] { return stop_.load() || run_waiting() || prewake_ != prewake_seen; });
      if (stop_.load()) return;
      if (!run_waiting()) {  // woken ahead of a run: spin for it, then look again
        prewake_seen = prewake_;
        lock.unlock();
        spin_until(next_run, kPrewake);
        continue;
      }
      seen = generation_.load();
      const std::size_t me = wanted_--;  // helpers take blocks parts_ - 1 down to 1
      lock.unlock();
      take_items(me);
      {
        const std::lock_guard done_lock(mutex_);
        if (busy_.fetch_sub(1, std::memory_order_release) == 1) done_.notify_one();
      }
      spin_until(next_run, kAfterRun);
    }
  }

  std::vector<std::thread> workers_;
  std::mutex mutex_, error_mutex_;
  std::condition_variable wake_, done_;
  // Changed under mutex_ (the condition variables' protocol); atomic so that the spins can
  // watch them without it.
  std::atomic<std::uint64_t> generation_{0};
  std::atomic<std::size_t> busy_{0};
  std::atomic<bool> stop_{false};
  std::uint64_t prewake_ = 0;  // under mutex_
  std::size_t wanted_ = 0;     // under mutex_
  void (*job_)(void*, std::size_t) = nullptr;
  void* fn_ = nullptr;
  struct alignas(64) Block {  // one cache line each: the threads' cursors do not share one
    std::atomic<std::size_t> next{0};
    std::size_t end = 0;
  };
  std::unique_ptr<Block[]> blocks_;  // one per thread; the first parts_ used in a run
  std::size_t parts_ = 1;
  std::exception_ptr error_;
};

}  // namespace skyshade
