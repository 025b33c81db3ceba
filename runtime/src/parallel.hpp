#pragma once
// A minimal parallel-for over std::thread: items taken from an atomic counter, so the order
// of completion varies but each item's output goes to its own slot (deterministic results).
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstddef>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace skyshade::runtime {

inline int resolve_threads(int requested) {
  if (requested > 0) return requested;
  return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

// Runs fn(item) for item in [0, n) on `threads` threads; the calling thread reports progress
// (if given) every 100 ms. The first exception thrown by fn is rethrown here.
template <typename Fn>
void parallel_for(std::size_t n, int threads, const std::function<void(double)>& progress, Fn&& fn) {
  std::atomic<std::size_t> next{0}, done{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  std::atomic<bool> failed{false};
  const auto worker = [&] {
    for (std::size_t k; (k = next.fetch_add(1)) < n;) {
      try {
        fn(k);
      } catch (...) {
        const std::lock_guard lock(error_mutex);
        if (!error) error = std::current_exception();
        failed.store(true);
        next.store(n);
      }
      done.fetch_add(1);
    }
  };
  const std::size_t t = std::min<std::size_t>(static_cast<std::size_t>(std::max(1, threads)), std::max<std::size_t>(n, 1));
  if (t <= 1 && !progress) {
    worker();
  } else {
    std::vector<std::thread> pool;
    for (std::size_t k = 0; k < t; ++k) pool.emplace_back(worker);
    if (progress) {
      while (done.load() < n && !failed.load()) {
        progress(static_cast<double>(done.load()) / static_cast<double>(std::max<std::size_t>(n, 1)));
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    }
    for (auto& th : pool) th.join();
    if (progress) progress(1.0);
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace skyshade::runtime
