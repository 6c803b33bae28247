// base/parallel.h — one parallel loop for the whole project.
//
// ParallelFor(threads, count, fn) runs fn(i) for every i in [0, count) on up to `threads` threads,
// the caller's among them. Items are taken one at a time from a shared counter, so uneven items
// balance. When the system refuses another thread the loop goes on with fewer: the work still gets
// done. With a State type, each thread has its own State (scratch buffers) and fn(i, state) is
// called. progress(done, count), when set, is called by the calling thread only, as its items
// finish and once at the end.
#ifndef SHASTRA_BASE_PARALLEL_H_
#define SHASTRA_BASE_PARALLEL_H_

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <functional>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

namespace shastra {

struct NoState {};

template <typename State = NoState, typename Fn>
void ParallelFor(int threads, int64_t count, Fn&& fn,
                 const std::function<void(int64_t done, int64_t total)>& progress = nullptr) {
  std::atomic<int64_t> next{0}, done{0};
  auto worker = [&](bool caller) {
    State state;
    for (int64_t i; (i = next.fetch_add(1)) < count;) {
      if constexpr (std::is_same_v<State, NoState>) {
        fn(i);
      } else {
        fn(i, state);
      }
      const int64_t d = done.fetch_add(1) + 1;
      if (caller && progress) progress(d, count);
    }
  };
  const int64_t n = std::min<int64_t>(std::max(1, threads), count);
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < n; ++t) {
    try {
      pool.emplace_back(worker, false);
    } catch (const std::system_error&) {
      break;
    }
  }
  worker(true);
  for (auto& t : pool) t.join();
  if (progress) progress(count, count);
}

// Threads for a loop of the caller's: every hardware thread, at least one.
inline int HardwareThreads() { return static_cast<int>(std::max(1u, std::thread::hardware_concurrency())); }

}  // namespace shastra

#endif  // SHASTRA_BASE_PARALLEL_H_
