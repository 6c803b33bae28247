// renderd/cell_scheduler.h — which render server renders which cell of a distributed frame (paper
// §2.6: cells go to whichever server is free). Bookkeeping only, no sockets or clocks, so it is
// tested on its own (tests/cell_scheduler_test.cc); the Coordinator (renderd/client.h) drives it
// from one thread per server.
//
// Cells wait in one queue, in the order given (the Coordinator puts the heaviest first). Each cell
// may have an owner: the server that holds its volume blocks (cache affinity). A server takes the
// next queued cell it owns; with none left, a cell nobody (alive) owns; with none of those, it
// steals: the last queued cell (the lightest) of the server with the most cells still queued, so
// that the paper's dynamic balancing stays while each owner keeps most of its own. Given each
// cell's place (its row in the image), the steal is instead the victim's queued cell nearest to
// the thief's own cells (the mean place of those it owns): the cells at the border between two
// servers' parts need much the same volume blocks from both, so what a steal makes the thief
// fetch or prepare stays small, and the border moves by a cell at a time. Given each cell's
// affinity to each server (the part of its blocks the server has read before), a steal takes the
// victim's queued cell the thief has most of, the nearest of those. Such a steal is cheap when the
// thief has read more of the cell than its owner; a costly one (the thief would fetch or prepare
// blocks the owner already holds: for a big volume tens of milliseconds a cell, where the owner
// casts it in one or two) waits — and so does one where both have read all of it, since a block
// read for other rays does not make the records this cell's rays read (bench/reference_bench:
// servers' peak RSS 0.63-0.75x the volume against 0.63-0.84x, frames as fast) — given a patience (SetPatience), until the victim has
// finished nothing for that long: a server still finishing cells will finish its own sooner, and
// one that is stopped or silent loses its queue to the others after the patience, not at its
// timeout. Without a patience (or without affinities) a thief steals as soon as it can. A cell that
// fails on one server (ERROR) goes to the back of the queue for the others; a server that drops
// out puts its unfinished cells back at the front, owned by nobody. The frame is over when every cell is done, when no server is left, or when a queued cell
// has been refused by every server still there (the frame then fails naming the cell and why).
//
// Thread-safe: every method takes one mutex. `on_over` runs once, under it, when the frame ends
// (the Coordinator wakes threads blocked on sockets with it); it must not call back in.
#ifndef SHASTRA_RENDERD_CELL_SCHEDULER_H_
#define SHASTRA_RENDERD_CELL_SCHEDULER_H_

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

namespace shastra {

class CellScheduler {
 public:
  // `names` are the cells' names for messages ("cell 64x64+0+128"), in queue order; `owner`
  // (empty, or one per cell) each cell's preferred server, -1 for none.
  CellScheduler(std::vector<std::string> names, size_t servers, std::function<void()> on_over,
                std::vector<int> owner = {}, std::vector<double> place = {},
                std::vector<std::vector<float>> affinity = {});

  // Costly steals (see above) wait until the victim has finished no cell for `seconds` (0: they
  // do not wait). `clock` gives seconds on any steady scale (default the steady clock; tests give
  // their own). Call before any server takes a cell.
  void SetPatience(double seconds, std::function<double()> clock = {});

  // Server `s` takes a queued cell it has not refused (its own first, then nobody's, then a
  // steal; see above): false when there is none now or the frame has failed.
  bool TryTake(size_t s, size_t* cell);
  // Waits until a cell `s` may take is queued (true), or until the frame is over for it: every
  // cell done or the frame failed (false). A costly steal's patience running out counts as a
  // cell to take (it waits on the steady clock for that).
  bool WaitForWork(size_t s);
  // A result for `cell` from `s`: true when it is the first (the caller keeps it).
  bool Finish(size_t cell, size_t s);
  // `cell` failed on `s` only: queued again for the others; `why` is kept for the frame's error.
  void Refuse(size_t cell, size_t s, const std::string& why);
  // Server `s` dropped out (`why`): its `outstanding` cells that are not done go back to the front.
  void Fail(size_t s, const std::vector<size_t>& outstanding, const std::string& why);
  // Server `s` leaves the frame without blame (the frame ended without needing it).
  void Leave(size_t s);
  // For the caller's thread: waits until more than `reported` cells are done (true, *done set) or
  // every server thread has called ThreadDone (false).
  bool WaitProgress(size_t reported, size_t* done);
  void ThreadDone();

  // The outcome, once every server thread is done.
  size_t done_count() const;
  bool done(size_t cell) const;
  int server_of(size_t cell) const;  // -1: not rendered
  const std::string& abort_reason() const { return abort_reason_; }  // "" unless the frame failed
  size_t requeued() const { return requeued_; }
  const std::vector<std::string>& failures() const { return failures_; }    // "host:port: why"
  const std::vector<std::string>& cell_errors() const { return cell_errors_; }
  size_t stolen() const;  // cells taken by a server other than their live owner

 private:
  void CheckEnd();  // under mu_: is the frame over? (wakes everyone either way)
  // Under mu_: the queued cell TryTake(s) gives (*steal: taken from another's), or end(); then
  // *retry_in (when given) is the seconds until a costly steal's patience runs out, or a
  // negative number when none waits.
  std::deque<size_t>::iterator Pick(size_t s, bool* steal, double* retry_in = nullptr);
  double Now() const;

  std::vector<std::string> names_;
  size_t nservers_;
  std::function<void()> on_over_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  // Guarded by mu_:
  std::deque<size_t> queue_;
  std::vector<std::vector<char>> refused_;  // [cell][server]
  std::vector<std::vector<std::string>> why_;
  std::vector<char> alive_, done_;
  std::vector<int> server_;
  std::vector<int> owner_;  // per cell, -1: anyone's
  std::vector<double> place_;  // per cell, or empty
  std::vector<double> home_;   // per server: the mean place of the cells it owns (with place_)
  std::vector<std::vector<float>> affinity_;  // [cell][server], or empty
  double patience_ = 0;
  std::function<double()> clock_;
  std::vector<double> progress_at_;  // per server: when it last finished or refused a cell (Now())
  size_t done_count_ = 0, live_ = 0, threads_done_ = 0, requeued_ = 0, stolen_ = 0;
  std::string abort_reason_;
  bool over_signalled_ = false;
  std::vector<std::string> failures_, cell_errors_;
};

// The patience (CellScheduler::SetPatience) the Coordinator gives a frame's costly steals: four of
// the last frame's longest waits for a server's next result, whichever was longer: the longest
// cell's cast, or the longest time between two results from one server (a slow link, or blocks
// to admit: a server answering every 10-40 ms over 10 Mbit Ethernet is not silent, and a thief
// that takes its cells fetches their blocks over the same link, 1-3 s a frame in model_bench
// against 90-100 ms without steals). At least 25 ms and at most a second; 0 (no patience: steals
// at once) when neither is known yet.
double StealPatience(double longest_cast, double longest_gap);

// Each cell's owner for a CellScheduler (cache affinity, so that a turning view moves only the
// blocks at the edges of each server's part): one horizontal band of the image per server, each
// server's blocks one connected part of the volume (with the camera's up near the volume's z, the
// usual view of a scan, a band is a range of z slices). The bands split `cost` evenly: the cells
// in order of their centre row (then column), each to the band its middle falls in by the running
// sum of costs. Then, given `held` ([cell][server]: the bytes of the cell's blocks each server
// holds, or empty), a cell goes to a server that holds more of them than its band's server (the
// first such of those holding most). Not bounded by a share of the cost: with the cell bound to
// 10% above an even share, model_bench's later frames of the skull took 0.055-0.136 s on 4-64
// servers against 0.031-0.045 s without (a cell moved to balance the bands costs its new server
// the admission and unskipped casts of its blocks, more than the imbalance it saves), and 2
// servers gained nothing measurable. `cost` and the rows are per cell; with fewer than 2
// servers every owner is -1 (anyone's).
// Given `previous` (per cell, the server that rendered it last frame, -1 for none), a cell whose
// middle lies within kBandSlack of a share of the border with that server's band stays with it:
// the border moves only once the drift passes that, not with every frame's noise in the costs (a
// cell that moves costs its new server the records or blocks its old one had: for the 460 MB
// volume by reference, 40-100 ms where it casts in 2-5).
// Given also `wanted_before` (per cell, the band the last frame's split gave it, -1 for none), a
// cell leaves last frame's server for a neighbouring band only when the split gave it that band
// the frame before too: one frame's costs that move a border (a server that shared its CPU for a
// frame reports all its cells slower; reference_bench, 460 MB by reference on 2 renderd: one
// server's cells 1.6x their last figures, the loads 20 and 35 ms the next frame and back the
// frame after) move no cell; a drift that lasts moves it one frame later. `wanted` (when given)
// is set to this frame's split, for the next frame's `wanted_before`.
constexpr double kBandSlack = 0.05;
std::vector<int> BandOwners(const std::vector<int>& row, const std::vector<int>& column,
                            const std::vector<double>& cost, size_t servers,
                            const std::vector<std::vector<uint64_t>>& held = {},
                            const std::vector<int>& previous = {}, const std::vector<int>& wanted_before = {},
                            std::vector<int>* wanted = nullptr);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_CELL_SCHEDULER_H_
