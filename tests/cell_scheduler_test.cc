// CellScheduler (renderd/cell_scheduler.h): the queue, re-queueing, refusals and the end of a frame,
// without sockets.
#include <catch2/catch.hpp>

#include <atomic>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "renderd/cell_scheduler.h"

namespace shastra {
namespace {

std::vector<std::string> Names(size_t n) {
  std::vector<std::string> out;
  for (size_t i = 0; i < n; ++i) out.push_back("cell " + std::to_string(i));
  return out;
}

TEST_CASE("CellScheduler hands out cells in queue order and ends the frame when all are done", "[scheduler]") {
  int overs = 0;
  CellScheduler s(Names(3), 2, [&] { ++overs; });
  size_t a = 99, b = 99, c = 99, none = 99;
  REQUIRE(s.TryTake(0, &a));
  REQUIRE(s.TryTake(1, &b));
  REQUIRE(s.TryTake(0, &c));
  CHECK(std::vector<size_t>{a, b, c} == std::vector<size_t>{0, 1, 2});
  CHECK_FALSE(s.TryTake(1, &none));
  CHECK(s.Finish(a, 0));
  CHECK(s.Finish(b, 1));
  CHECK_FALSE(s.Finish(b, 0));  // a second result for a cell is not counted
  CHECK(overs == 0);
  CHECK(s.Finish(c, 0));
  CHECK(overs == 1);
  CHECK(s.done_count() == 3);
  CHECK(s.server_of(1) == 1);
  CHECK_FALSE(s.WaitForWork(1));  // the frame is over: no waiting
  CHECK(s.abort_reason().empty());
  CHECK(s.requeued() == 0);
}

TEST_CASE("CellScheduler gives each server its own cells first, then steals the lightest of the busiest owner",
          "[scheduler]") {
  // Six cells, heaviest first: 0, 2, 4 are server 0's, 1 and 3 server 1's, 5 nobody's.
  CellScheduler s(Names(6), 3, nullptr, {0, 1, 0, 1, 0, -1});
  size_t c;
  REQUIRE(s.TryTake(1, &c));
  CHECK(c == 1);
  REQUIRE(s.TryTake(0, &c));
  CHECK(c == 0);
  REQUIRE(s.TryTake(1, &c));
  CHECK(c == 3);
  // Server 1 has none of its own left: nobody's cell next, then a steal.
  REQUIRE(s.TryTake(1, &c));
  CHECK(c == 5);
  CHECK(s.stolen() == 0);
  // Server 2 owns nothing: it steals from server 0 (two cells left), the last (lightest) one.
  REQUIRE(s.TryTake(2, &c));
  CHECK(c == 4);
  CHECK(s.stolen() == 1);
  REQUIRE(s.TryTake(0, &c));
  CHECK(c == 2);  // server 0 still gets its heaviest remaining one
  size_t none;
  CHECK_FALSE(s.TryTake(1, &none));
  for (size_t cell = 0; cell < 6; ++cell) CHECK(s.Finish(cell, cell == 4 ? 2 : cell % 2));
  CHECK(s.done_count() == 6);
}

TEST_CASE("CellScheduler steals at the border: what the thief has read before, then nearest its own cells",
          "[scheduler]") {
  // Eight cells in rows 0..7 (their places); 0-3 are server 0's, 4-7 server 1's.
  const std::vector<int> owner = {0, 0, 0, 0, 1, 1, 1, 1};
  const std::vector<double> place = {0, 1, 2, 3, 4, 5, 6, 7};
  size_t c;
  SECTION("by place: server 0, done with its own, takes row 4, the next to its rows, not the lightest (7)") {
    CellScheduler s(Names(8), 2, nullptr, owner, place);
    for (int i = 0; i < 4; ++i) REQUIRE(s.TryTake(0, &c));
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 4);
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 5);
    CHECK(s.stolen() == 2);
    REQUIRE(s.TryTake(1, &c));
    CHECK(c == 6);  // the owner keeps its own order
  }
  SECTION("by affinity first: server 0 has read cell 6's blocks before") {
    std::vector<std::vector<float>> affinity(8, std::vector<float>(2, 0.0f));
    affinity[6][0] = 0.9f;
    affinity[5][0] = 0.2f;
    CellScheduler s(Names(8), 2, nullptr, owner, place, affinity);
    for (int i = 0; i < 4; ++i) REQUIRE(s.TryTake(0, &c));
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 6);
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 5);  // the most read before
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 4);  // none read before: the nearest
    REQUIRE(s.TryTake(1, &c));
    CHECK(c == 7);
  }
  SECTION("places or affinities of the wrong length are ignored: the lightest, as without") {
    CellScheduler s(Names(8), 2, nullptr, owner, {1, 2}, {{0.5f}});
    for (int i = 0; i < 4; ++i) REQUIRE(s.TryTake(0, &c));
    REQUIRE(s.TryTake(0, &c));
    CHECK(c == 7);
  }
}

TEST_CASE("CellScheduler: a costly steal waits for the victim's silence, a cheap one does not", "[scheduler]") {
  // Cells 0-3 are server 0's, 4-7 server 1's; server 0 has read more of cell 5 than server 1 has
  // (a cheap steal), the others less than their owner, or (cell 6) as much (costly).
  const std::vector<int> owner = {0, 0, 0, 0, 1, 1, 1, 1};
  const std::vector<double> place = {0, 1, 2, 3, 4, 5, 6, 7};
  std::vector<std::vector<float>> affinity(8, std::vector<float>{0.0f, 1.0f});
  for (int i = 0; i < 4; ++i) affinity[static_cast<size_t>(i)] = {1.0f, 0.0f};
  affinity[5] = {0.6f, 0.5f};
  affinity[6] = {1.0f, 1.0f};
  double now = 100;
  CellScheduler s(Names(8), 2, nullptr, owner, place, affinity);
  s.SetPatience(0.05, [&] { return now; });
  size_t c;
  for (int i = 0; i < 4; ++i) {
    REQUIRE(s.TryTake(0, &c));
    CHECK(s.Finish(c, 0));
  }
  REQUIRE(s.TryTake(0, &c));
  CHECK(c == 5);  // cheap: at once
  CHECK(s.Finish(c, 0));
  CHECK_FALSE(s.TryTake(0, &c));  // 4, 6 and 7 are costly; server 1 finished nothing for 0 s
  now += 0.049;
  CHECK_FALSE(s.TryTake(0, &c));
  REQUIRE(s.TryTake(1, &c));
  CHECK(c == 4);
  CHECK(s.Finish(c, 1));  // server 1 is alive: its silence starts again
  now += 0.03;
  CHECK_FALSE(s.TryTake(0, &c));
  now += 0.021;  // 51 ms since server 1's last result
  REQUIRE(s.TryTake(0, &c));
  CHECK(c == 6);  // the nearest of the costly ones
  CHECK(s.stolen() == 2);
  REQUIRE(s.TryTake(1, &c));
  CHECK(c == 7);
  CHECK(s.Finish(6, 0));
  CHECK(s.Finish(7, 1));
  CHECK(s.done_count() == 8);

  SECTION("without a patience, or without affinities, a thief steals at once") {
    CellScheduler t(Names(8), 2, nullptr, owner, place, affinity);
    for (int i = 0; i < 5; ++i) REQUIRE(t.TryTake(0, &c));
    REQUIRE(t.TryTake(0, &c));  // cell 5 went in the fifth take; now a costly one, at once
    CHECK(t.stolen() == 2);
    CellScheduler u(Names(8), 2, nullptr, owner, place);
    u.SetPatience(10, [&] { return now; });
    for (int i = 0; i < 4; ++i) REQUIRE(u.TryTake(0, &c));
    REQUIRE(u.TryTake(0, &c));
    CHECK(u.stolen() == 1);
  }
}

TEST_CASE("CellScheduler: WaitForWork wakes when a costly steal's patience runs out", "[scheduler]") {
  // On the steady clock: server 1 holds its cells and says nothing; server 0, done with its own,
  // waits, then steals.
  std::vector<std::vector<float>> affinity = {{1.0f, 0.0f}, {0.0f, 1.0f}, {0.0f, 1.0f}};
  CellScheduler s(Names(3), 2, nullptr, {0, 1, 1}, {0, 1, 2}, affinity);
  s.SetPatience(0.02);
  size_t c;
  REQUIRE(s.TryTake(0, &c));
  CHECK(s.Finish(c, 0));
  size_t taken = 0;
  while (taken < 2) {
    if (s.TryTake(0, &c)) {
      CHECK(c != 0);
      CHECK(s.Finish(c, 0));
      ++taken;
      continue;
    }
    REQUIRE(s.WaitForWork(0));
  }
  CHECK(s.stolen() == 2);
  CHECK(s.done_count() == 3);
  CHECK_FALSE(s.WaitForWork(0));  // the frame is over
}

TEST_CASE("CellScheduler: a failed server's cells, and a dead owner's, go to anyone", "[scheduler]") {
  CellScheduler s(Names(4), 2, nullptr, {0, 0, 0, 0});
  size_t a, b;
  REQUIRE(s.TryTake(0, &a));
  REQUIRE(s.TryTake(0, &b));
  s.Fail(0, {a, b}, "h:1: connection reset");
  std::vector<size_t> got;
  size_t c;
  while (s.TryTake(1, &c)) got.push_back(c);
  REQUIRE(got.size() == 4);
  CHECK(std::set<size_t>{got[0], got[1]} == std::set<size_t>{a, b});  // the failed server's first
  CHECK(std::vector<size_t>{got[2], got[3]} == std::vector<size_t>{2, 3});  // then the rest in order
  CHECK(s.stolen() == 0);  // a dead owner's cells are nobody's: not counted as stolen
}

TEST_CASE("CellScheduler puts a failed server's unfinished cells back at the front for the others", "[scheduler]") {
  CellScheduler s(Names(4), 2, nullptr);
  size_t c0, c1, c2;
  REQUIRE(s.TryTake(0, &c0));  // 0
  REQUIRE(s.TryTake(0, &c1));  // 1
  REQUIRE(s.TryTake(1, &c2));  // 2
  CHECK(s.Finish(c0, 0));
  s.Fail(0, {c0, c1}, "h:1: connection reset");  // c0 is done: only c1 goes back
  CHECK(s.requeued() == 1);
  CHECK(s.failures() == std::vector<std::string>{"h:1: connection reset"});
  size_t next;
  REQUIRE(s.TryTake(1, &next));
  CHECK(next == c1);  // before cell 3, which was never taken
  REQUIRE(s.TryTake(1, &next));
  CHECK(next == 3);
  for (size_t cell : {c2, c1, size_t{3}}) CHECK(s.Finish(cell, 1));
  CHECK(s.done_count() == 4);
  CHECK(s.server_of(c1) == 1);  // rendered by the server that took it over
  CHECK_FALSE(s.WaitForWork(1));
  CHECK(s.abort_reason().empty());
}

TEST_CASE("CellScheduler gives a refused cell to another server, and fails the frame when all refuse it",
          "[scheduler]") {
  SECTION("another server takes it") {
    CellScheduler s(Names(1), 2, nullptr);
    size_t c;
    REQUIRE(s.TryTake(0, &c));
    s.Refuse(c, 0, "h:1: cell 0: ERROR 10: too large");
    CHECK(s.abort_reason().empty());
    size_t again;
    CHECK_FALSE(s.TryTake(0, &again));  // not back to the server that refused it
    REQUIRE(s.TryTake(1, &again));
    CHECK(again == c);
    CHECK(s.Finish(again, 1));
    CHECK(s.cell_errors().size() == 1);
    CHECK(s.requeued() == 1);
  }
  SECTION("every live server refused it") {
    int overs = 0;
    CellScheduler s(Names(2), 2, [&] { ++overs; });
    size_t c0, c1;
    REQUIRE(s.TryTake(0, &c0));
    REQUIRE(s.TryTake(1, &c1));
    s.Refuse(c0, 0, "a: too large");
    CHECK(overs == 0);
    s.Refuse(c0, 1, "b: too large");
    CHECK(overs == 1);
    CHECK_THAT(s.abort_reason(), Catch::Contains("cell 0 was refused by every render server") &&
                                     Catch::Contains("a: too large; b: too large"));
    size_t any;
    CHECK_FALSE(s.TryTake(1, &any));  // a failed frame hands out nothing more
    CHECK_FALSE(s.WaitForWork(1));
  }
  SECTION("the only server able to take it left") {
    CellScheduler s(Names(2), 2, nullptr);
    size_t c0, c1;
    REQUIRE(s.TryTake(0, &c0));
    REQUIRE(s.TryTake(1, &c1));
    s.Refuse(c0, 0, "a: no");
    CHECK(s.abort_reason().empty());
    s.Fail(1, {c1}, "b: gone");
    CHECK_THAT(s.abort_reason(), Catch::Contains("cell 0 was refused"));
  }
}

TEST_CASE("CellScheduler ends the frame when no server is left", "[scheduler]") {
  int overs = 0;
  CellScheduler s(Names(3), 2, [&] { ++overs; });
  size_t c;
  REQUIRE(s.TryTake(0, &c));
  s.Fail(0, {c}, "a: refused the connection");
  CHECK(overs == 0);
  s.Leave(1);
  CHECK(overs == 1);
  CHECK(s.done_count() == 0);
  CHECK(s.abort_reason().empty());  // the caller reports the cells left unrendered
}

TEST_CASE("CellScheduler under server threads: every cell once, progress seen to the end", "[scheduler]") {
  constexpr size_t kCells = 500, kServers = 4;
  std::atomic<int> overs{0};
  CellScheduler s(Names(kCells), kServers, [&] { ++overs; });
  std::vector<std::vector<size_t>> got(kServers);
  std::vector<std::thread> threads;
  for (size_t si = 0; si < kServers; ++si) {
    threads.emplace_back([&, si] {
      size_t n = 0;
      while (true) {
        size_t cell;
        if (s.TryTake(si, &cell)) {
          // Server 3 refuses every seventh cell it gets: the others must render those.
          if (si == 3 && ++n % 7 == 0) {
            s.Refuse(cell, si, "s3: no");
            continue;
          }
          if (s.Finish(cell, si)) got[si].push_back(cell);
          continue;
        }
        if (!s.WaitForWork(si)) break;
      }
      s.Leave(si);
      s.ThreadDone();
    });
  }
  size_t reported = 0, last = 0;
  bool increasing = true;
  while (s.WaitProgress(reported, &reported)) {
    increasing = increasing && reported > last;
    last = reported;
  }
  for (auto& t : threads) t.join();
  CHECK(increasing);
  CHECK(last == kCells);
  CHECK(overs == 1);
  std::set<size_t> all;
  size_t total = 0;
  for (const auto& g : got) total += g.size(), all.insert(g.begin(), g.end());
  CHECK(total == kCells);
  CHECK(all.size() == kCells);
  for (size_t c = 0; c < kCells; ++c) CHECK(s.done(c));
  CHECK(s.abort_reason().empty());
}

// `n` cells in a column: their rows 0..n-1.
std::vector<int> Rows(size_t n) {
  std::vector<int> r;
  for (size_t i = 0; i < n; ++i) r.push_back(static_cast<int>(i));
  return r;
}

// 40 cells of even cost in a column on 2 servers: each is a twentieth of a share, and the bands
// split them 20 and 20 (`want`).
struct FortyCells {
  const std::vector<int> rows = Rows(40), cols = std::vector<int>(40, 0);
  const std::vector<double> even = std::vector<double>(40, 1.0);
  std::vector<int> want = std::vector<int>(40, 0);
  FortyCells() {
    for (size_t i = 20; i < 40; ++i) want[i] = 1;
  }
};

TEST_CASE("BandOwners: bands of rows splitting the cost evenly, then the server holding most of a cell's blocks",
          "[scheduler]") {
  const std::vector<int> rows = Rows(8), cols(8, 0);
  // Even costs: the top four rows to server 0, the rest to 1.
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 2) == std::vector<int>{0, 0, 0, 0, 1, 1, 1, 1});
  // Uneven: the first two cells hold half the cost.
  CHECK(BandOwners(rows, cols, {3, 3, 1, 1, 1, 1, 1, 1}, 2) == std::vector<int>{0, 0, 1, 1, 1, 1, 1, 1});
  // Rows, not the given order, decide the bands.
  CHECK(BandOwners({7, 6, 5, 4, 3, 2, 1, 0}, cols, std::vector<double>(8, 1.0), 2) ==
        std::vector<int>{1, 1, 1, 1, 0, 0, 0, 0});
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 1) == std::vector<int>(8, -1));

  // Server 0 holds all of cells 4 and 5 (server 1 nothing): they go to it, out of server 1's band.
  std::vector<std::vector<uint64_t>> held(8, std::vector<uint64_t>(2, 0));
  held[4] = {100, 0};
  held[5] = {200, 0};
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 2, held) == std::vector<int>{0, 0, 0, 0, 0, 0, 1, 1});
  // A server that holds as much as the band's does not take the cell.
  held[5] = {200, 200};
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 2, held) == std::vector<int>{0, 0, 0, 0, 0, 1, 1, 1});
  // Of three (bands 0,0,0,1,1,2,2,2): the band's server where it holds most, else the first that does.
  const std::vector<std::vector<uint64_t>> three(8, std::vector<uint64_t>{5, 9, 9});
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 3) == std::vector<int>{0, 0, 0, 1, 1, 2, 2, 2});
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 3, three) == std::vector<int>{1, 1, 1, 1, 1, 2, 2, 2});
  // Held bytes of the wrong shape are ignored.
  CHECK(BandOwners(rows, cols, std::vector<double>(8, 1.0), 2, {{1, 0}}) == std::vector<int>{0, 0, 0, 0, 1, 1, 1, 1});
}

TEST_CASE("BandOwners keeps a cell with last frame's server while its middle is within the slack of the border",
          "[scheduler]") {
  // The border lies between cells 19 (middle 0.025 of a share before it) and 20 (0.025 after),
  // cells 18 and 21 are 0.075 off.
  const FortyCells f;
  const auto& [rows, cols, even, want] = f;
  CHECK(BandOwners(rows, cols, even, 2) == want);
  std::vector<int> previous = want;
  previous[20] = previous[21] = 0;  // the border was two cells lower
  std::vector<int> kept = want;
  kept[20] = 0;  // within the slack: stays; cell 21 is past it
  CHECK(BandOwners(rows, cols, even, 2, {}, previous) == kept);
  previous = want;
  previous[18] = previous[19] = 1;  // two cells higher
  kept = want;
  kept[19] = 1;
  CHECK(BandOwners(rows, cols, even, 2, {}, previous) == kept);
  // Only a neighbouring band's server keeps it; -1 (not rendered) and a wrong shape change nothing.
  const std::vector<int> three = BandOwners(rows, cols, even, 3);
  std::vector<int> far = three;
  for (size_t i = 0; i < 40; ++i) far[i] = three[i] == 0 ? 2 : three[i];
  CHECK(BandOwners(rows, cols, even, 3, {}, far) == three);
  CHECK(BandOwners(rows, cols, even, 2, {}, std::vector<int>(40, -1)) == want);
  CHECK(BandOwners(rows, cols, even, 2, {}, {0, 0}) == want);
  // The server holding more of a cell's blocks still takes it.
  std::vector<std::vector<uint64_t>> held(40, std::vector<uint64_t>(2, 0));
  held[20] = {0, 100};
  previous = want;
  previous[20] = 0;
  CHECK(BandOwners(rows, cols, even, 2, held, previous) == want);
}

TEST_CASE("BandOwners moves a cell to another band only when last frame's split gave it that band too",
          "[scheduler]") {
  // The border between cells 19 and 20; last frame it lay four cells lower (cells 20-23 on
  // server 0), far past the slack for cells 22 and 23.
  const FortyCells f;
  const auto& [rows, cols, even, want] = f;
  std::vector<int> previous = want;
  for (size_t i = 20; i < 24; ++i) previous[i] = 0;
  // Last frame's split put them on server 0 as well (one frame's costs moved the border): all stay.
  std::vector<int> wanted;
  CHECK(BandOwners(rows, cols, even, 2, {}, previous, previous, &wanted) == previous);
  CHECK(wanted == want);  // this frame's split, for the next frame
  // The next frame's split agrees with this one: the cells past the slack go (20 stays within it).
  std::vector<int> kept = want;
  kept[20] = 0;
  CHECK(BandOwners(rows, cols, even, 2, {}, previous, wanted) == kept);
  // Unknown (-1) or a wrong shape: as without it.
  CHECK(BandOwners(rows, cols, even, 2, {}, previous, std::vector<int>(40, -1)) == kept);
  CHECK(BandOwners(rows, cols, even, 2, {}, previous, {1, 1}) == kept);
  // Only a neighbouring band's server keeps an unconfirmed cell, and not one beyond the servers.
  std::vector<int> beyond = want;
  beyond[39] = 2;
  CHECK(BandOwners(rows, cols, even, 2, {}, beyond, std::vector<int>(40, 0)) == want);
  const std::vector<int> three = BandOwners(rows, cols, even, 3);
  std::vector<int> far = three;
  for (size_t i = 0; i < 40; ++i) far[i] = three[i] == 0 ? 2 : three[i];
  CHECK(BandOwners(rows, cols, even, 3, {}, far, far) == three);
  // The server holding more of a cell's blocks still takes it.
  std::vector<std::vector<uint64_t>> held(40, std::vector<uint64_t>(2, 0));
  held[22] = {0, 100};
  std::vector<int> with_held = previous;
  with_held[22] = 1;
  CHECK(BandOwners(rows, cols, even, 2, held, previous, previous) == with_held);
}

TEST_CASE("StealPatience: four of the longer of the longest cast and result gap, 25 ms to 1 s", "[scheduler]") {
  CHECK(StealPatience(0, 0) == 0);              // nothing known: steals at once
  CHECK(StealPatience(0.002, 0) == 0.025);      // a fast cell on a fast link: the floor
  CHECK(StealPatience(0.010, 0.004) == Approx(0.040));
  CHECK(StealPatience(0.004, 0.030) == Approx(0.120));  // a slow link: results 30 ms apart
  CHECK(StealPatience(0.004, 3.0) == 1.0);      // the ceiling
}

}  // namespace
}  // namespace shastra
