// bench/timing.h — milliseconds between two clock readings and the median of a run's figures,
// for the benchmarks in bench/ (header-only: each bench/*.cc is its own program).
#ifndef SHASTRA_BENCH_TIMING_H_
#define SHASTRA_BENCH_TIMING_H_

#include <algorithm>
#include <chrono>
#include <vector>

namespace shastra::bench {

using Clock = std::chrono::steady_clock;

inline double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

// The middle value (the upper one of an even count); 0 for none.
inline double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace shastra::bench

#endif  // SHASTRA_BENCH_TIMING_H_
