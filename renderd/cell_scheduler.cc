// renderd/cell_scheduler.cc — the queue of a distributed frame's cells (renderd/cell_scheduler.h).
#include "renderd/cell_scheduler.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

namespace shastra {

CellScheduler::CellScheduler(std::vector<std::string> names, size_t servers, std::function<void()> on_over,
                             std::vector<int> owner, std::vector<double> place,
                             std::vector<std::vector<float>> affinity)
    : names_(std::move(names)),
      nservers_(servers),
      on_over_(std::move(on_over)),
      refused_(names_.size(), std::vector<char>(servers, 0)),
      why_(names_.size()),
      alive_(servers, 1),
      done_(names_.size(), 0),
      server_(names_.size(), -1),
      owner_(std::move(owner)),
      place_(std::move(place)),
      affinity_(std::move(affinity)),
      live_(servers) {
  owner_.resize(names_.size(), -1);
  for (int& o : owner_) {
    if (o < 0 || static_cast<size_t>(o) >= servers) o = -1;
  }
  if (place_.size() != names_.size()) place_.clear();
  if (affinity_.size() != names_.size()) affinity_.clear();
  for (const auto& row : affinity_) {
    if (row.size() != servers) affinity_.clear();
    if (affinity_.empty()) break;
  }
  if (!place_.empty()) {
    home_.assign(servers, 0);
    std::vector<size_t> owned(servers, 0);
    for (size_t i = 0; i < names_.size(); ++i) {
      if (owner_[i] >= 0) home_[static_cast<size_t>(owner_[i])] += place_[i], ++owned[static_cast<size_t>(owner_[i])];
    }
    for (size_t k = 0; k < servers; ++k) home_[k] = owned[k] ? home_[k] / static_cast<double>(owned[k]) : 0;
  }
  for (size_t i = 0; i < names_.size(); ++i) queue_.push_back(i);
  progress_at_.assign(servers, Now());
}

double CellScheduler::Now() const {
  if (clock_) return clock_();
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void CellScheduler::SetPatience(double seconds, std::function<double()> clock) {
  std::lock_guard<std::mutex> lock(mu_);
  patience_ = std::max(0.0, seconds);
  clock_ = std::move(clock);
  progress_at_.assign(nservers_, Now());
}

void CellScheduler::CheckEnd() {
  if (abort_reason_.empty()) {
    for (size_t c : queue_) {
      bool someone = false;
      for (size_t s = 0; s < nservers_; ++s) someone = someone || (alive_[s] && !refused_[c][s]);
      if (someone || live_ == 0) continue;
      std::string why;
      for (const auto& w : why_[c]) why += (why.empty() ? "" : "; ") + w;
      abort_reason_ = names_[c] + " was refused by every render server (" + why + ")";
      break;
    }
  }
  const bool over = done_count_ == names_.size() || live_ == 0 || !abort_reason_.empty();
  if (over && !over_signalled_) {
    over_signalled_ = true;
    if (on_over_) on_over_();
  }
  cv_.notify_all();
}

std::deque<size_t>::iterator CellScheduler::Pick(size_t s, bool* steal, double* retry_in) {
  *steal = false;
  if (retry_in) *retry_in = -1;
  if (!abort_reason_.empty()) return queue_.end();
  const int me = static_cast<int>(s);
  // A cell's live owner that has not refused it; else it is nobody's.
  auto owner = [&](size_t c) {
    const int o = owner_[c];
    return o >= 0 && alive_[static_cast<size_t>(o)] && !refused_[c][static_cast<size_t>(o)] ? o : -1;
  };
  // Its own, in queue order (heaviest first); then anyone's.
  for (int want : {me, -1}) {
    for (auto it = queue_.begin(); it != queue_.end(); ++it) {
      if (!refused_[*it][s] && owner(*it) == want) return it;
    }
  }
  // A steal from the server with the most left.
  std::vector<size_t> left(nservers_, 0);
  for (size_t c : queue_) {
    if (!refused_[c][s] && owner(c) >= 0) ++left[static_cast<size_t>(owner(c))];
  }
  const auto most = std::max_element(left.begin(), left.end());
  if (most == left.end() || *most == 0) return queue_.end();
  const int victim = static_cast<int>(most - left.begin());
  auto best = queue_.end();
  if (!place_.empty() || !affinity_.empty()) {
    // What the thief has read before, then nearest its own cells (see the header); a costly
    // steal only once the victim has been silent for the patience.
    const double waited = patience_ > 0 && !affinity_.empty() ? Now() - progress_at_[static_cast<size_t>(victim)] : 0;
    const bool costly_ok = patience_ <= 0 || affinity_.empty() || waited >= patience_;
    bool held_back = false;
    float best_a = 0;
    double best_d = 0;
    for (auto it = queue_.begin(); it != queue_.end(); ++it) {
      if (refused_[*it][s] || owner(*it) != victim) continue;
      const float a = affinity_.empty() ? 0.0f : affinity_[*it][s];
      if (!costly_ok && a <= affinity_[*it][static_cast<size_t>(victim)]) {
        held_back = true;
        continue;
      }
      const double d = place_.empty() ? 0.0 : std::abs(place_[*it] - home_[s]);
      if (best == queue_.end() || a > best_a || (a == best_a && d < best_d)) best = it, best_a = a, best_d = d;
    }
    if (best == queue_.end() && held_back && retry_in) *retry_in = patience_ - waited;
  } else {
    // The lightest: the last queued.
    for (auto it = queue_.end(); it != queue_.begin();) {
      --it;
      if (!refused_[*it][s] && owner(*it) == victim) {
        best = it;
        break;
      }
    }
  }
  *steal = best != queue_.end();
  return best;
}

bool CellScheduler::TryTake(size_t s, size_t* cell) {
  std::lock_guard<std::mutex> lock(mu_);
  bool steal = false;
  const auto it = Pick(s, &steal);
  if (it == queue_.end()) return false;
  *cell = *it;
  queue_.erase(it);
  if (steal) ++stolen_;
  return true;
}

size_t CellScheduler::stolen() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stolen_;
}

bool CellScheduler::WaitForWork(size_t s) {
  std::unique_lock<std::mutex> lock(mu_);
  // (A cell it may take: what TryTake would give, so that it does not spin on cells it may not
  // steal; the queue changes only under notifications, a patience only with time.)
  while (true) {
    if (done_count_ == names_.size() || live_ == 0 || !abort_reason_.empty()) break;
    bool steal = false;
    double retry_in = -1;
    if (Pick(s, &steal, &retry_in) != queue_.end()) break;
    if (retry_in < 0) {
      cv_.wait(lock);
    } else {
      cv_.wait_for(lock, std::chrono::duration<double>(std::max(retry_in, 1e-4)));
    }
  }
  return !(done_count_ == names_.size() || !abort_reason_.empty());
}

bool CellScheduler::Finish(size_t cell, size_t s) {
  std::lock_guard<std::mutex> lock(mu_);
  const bool first = !done_[cell];
  progress_at_[s] = Now();
  if (first) {
    done_[cell] = 1;
    ++done_count_;
    server_[cell] = static_cast<int>(s);
  }
  CheckEnd();
  return first;
}

void CellScheduler::Refuse(size_t cell, size_t s, const std::string& why) {
  std::lock_guard<std::mutex> lock(mu_);
  cell_errors_.push_back(why);
  why_[cell].push_back(why);
  refused_[cell][s] = 1;
  progress_at_[s] = Now();
  if (!done_[cell]) queue_.push_back(cell), ++requeued_;
  CheckEnd();
}

void CellScheduler::Fail(size_t s, const std::vector<size_t>& outstanding, const std::string& why) {
  std::lock_guard<std::mutex> lock(mu_);
  for (size_t c : outstanding) {
    if (!done_[c]) queue_.push_front(c), ++requeued_;
  }
  failures_.push_back(why);
  alive_[s] = 0;
  --live_;
  CheckEnd();
}

void CellScheduler::Leave(size_t s) {
  std::lock_guard<std::mutex> lock(mu_);
  alive_[s] = 0;
  --live_;
  CheckEnd();
}

bool CellScheduler::WaitProgress(size_t reported, size_t* done) {
  std::unique_lock<std::mutex> lock(mu_);
  cv_.wait(lock, [&] { return done_count_ != reported || threads_done_ == nservers_; });
  *done = done_count_;
  return done_count_ != reported;
}

void CellScheduler::ThreadDone() {
  std::lock_guard<std::mutex> lock(mu_);
  ++threads_done_;
  cv_.notify_all();
}

size_t CellScheduler::done_count() const {
  std::lock_guard<std::mutex> lock(mu_);
  return done_count_;
}

bool CellScheduler::done(size_t cell) const {
  std::lock_guard<std::mutex> lock(mu_);
  return done_[cell] != 0;
}

int CellScheduler::server_of(size_t cell) const {
  std::lock_guard<std::mutex> lock(mu_);
  return server_[cell];
}

double StealPatience(double longest_cast, double longest_gap) {
  const double longest = std::max(longest_cast, longest_gap);
  return longest > 0 ? std::clamp(4 * longest, 0.025, 1.0) : 0.0;
}

std::vector<int> BandOwners(const std::vector<int>& row, const std::vector<int>& column,
                            const std::vector<double>& cost, size_t servers,
                            const std::vector<std::vector<uint64_t>>& held, const std::vector<int>& previous,
                            const std::vector<int>& wanted_before, std::vector<int>* wanted) {
  const size_t cells = cost.size();
  std::vector<int> owner(cells, -1);
  if (wanted) wanted->assign(cells, -1);
  if (servers < 2 || cells == 0 || row.size() != cells || column.size() != cells) return owner;
  std::vector<double> c(cells);
  double total = 0;
  for (size_t i = 0; i < cells; ++i) c[i] = std::max(cost[i], 1e-12), total += c[i];
  std::vector<size_t> order(cells);
  for (size_t i = 0; i < cells; ++i) order[i] = i;
  std::sort(order.begin(), order.end(),
            [&](size_t a, size_t b) { return std::make_pair(row[a], column[a]) < std::make_pair(row[b], column[b]); });
  const double n = static_cast<double>(servers);
  double before = 0;
  const bool sticky = previous.size() == cells;
  for (size_t i : order) {
    const double at = (before + c[i] / 2) / total * n;  // in shares
    const int band = static_cast<int>(std::min(n - 1, std::floor(at)));
    owner[i] = band;
    if (wanted) (*wanted)[i] = band;
    before += c[i];
    if (!sticky) continue;
    const int p = previous[i];
    // Only a neighbouring band's server keeps a cell (not -1, none; not one past the last).
    if ((p != band - 1 && p != band + 1) || p < 0 || p >= static_cast<int>(servers)) continue;
    // A move to this band that last frame's split did not make too waits a frame.
    const bool confirmed = wanted_before.size() != cells || wanted_before[i] < 0 || wanted_before[i] == band;
    if (!confirmed || (p == band - 1 && at - band <= kBandSlack) || (p == band + 1 && band + 1 - at <= kBandSlack)) owner[i] = p;
  }
  if (held.size() != cells) return owner;
  for (size_t i = 0; i < cells; ++i) {
    if (held[i].size() != servers) continue;
    size_t best = static_cast<size_t>(owner[i]);
    for (size_t s = 0; s < servers; ++s) {
      if (held[i][s] > held[i][best]) best = s;
    }
    owner[i] = static_cast<int>(best);
  }
  return owner;
}

}  // namespace shastra
