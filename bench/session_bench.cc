// bench/session_bench.cc — one session manager (a real `shastra session` process with its journal
// on disk) and 64 headless clients on loopback (poly::SessionLink in threads of this process):
//   throughput   64 clients each send modifying actions as fast as their answers come back
//   latency      one client sends 1000 actions/s; the others time each broadcast (same clock)
//   catch-up     a late joiner after 10 000 actions: from connect to identical state
//   telepointer  every client moves its pointer as fast as it can; updates delivered per sender
// With --secret-file F the manager and every client use the secret: every connection is TLS 1.3
// (xdr/conn.h); run once with and once without to see what TLS costs the broadcast.
// Usage: session_bench [--clients N] [--actions N] [--seconds S] [--secret-file F]
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "bench/daemon.h"
#include "poly/engine.h"
#include "poly/network.h"
#include "xdr/conn.h"

namespace shastra {
namespace {

using Clock = std::chrono::steady_clock;

class Manager : public bench::Daemon {
 public:
  Manager(const std::string& state, const std::string& secret_file) : bench::Daemon(Args(state, secret_file)) {}

 private:
  static std::vector<std::string> Args(const std::string& state, const std::string& secret_file) {
    std::vector<std::string> args = {"session", "--listen", "127.0.0.1:0", "--state", state};
    if (!secret_file.empty()) args.insert(args.end(), {"--secret-file", secret_file});
    return args;
  }
};

struct Client {
  poly::Engine engine;
  std::unique_ptr<poly::SessionLink> link;
};

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<size_t>(p * static_cast<double>(v.size() - 1))];
}

using Clients = std::vector<std::unique_ptr<Client>>;

// Throughput: everyone at once, each waiting for its own answers. Twice: clients that apply every
// broadcast (real POLYs), and clients that only read them — the manager's own capacity, since here
// the clients share this machine's cores with it. False when an action was refused or lost.
bool Throughput(Clients& clients, Manager& m, int per_client) {
  const int nclients = static_cast<int>(clients.size());
  bool failed = false;
  for (int pass = 0; pass < 2; ++pass) {
    std::atomic<int> failures{0};  // this pass's
    for (size_t i = 1; i < clients.size(); ++i) clients[i]->link->apply_actions = pass == 0;  // u0 always applies
    auto t0 = Clock::now();
    const double cpu0 = m.CpuSeconds();
    {
      std::vector<std::thread> th;
      for (int i = 0; i < nclients; ++i) {
        th.emplace_back([&, i] {
          for (int k = 0; k < per_client; ++k) {
            if (!clients[static_cast<size_t>(i)]->link->Call("action", "view/v" + std::to_string(k % 8), "azimuth",
                                                             std::to_string(k)).ok()) {
              ++failures;
            }
          }
        });
      }
      for (auto& t : th) t.join();
    }
    const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
    const double total = static_cast<double>(nclients) * per_client;
    const double cpu = m.CpuSeconds() - cpu0;
    std::printf("throughput, clients %s: %.0f actions in %.2f s = %.0f actions/s (%d refused or lost); the manager "
                "used %.0f%% of one core, i.e. %.0f actions per CPU-second\n",
                pass == 0 ? "applying every broadcast" : "reading without applying", total, secs, total / secs,
                failures.load(), 100 * cpu / secs, cpu > 0 ? total / cpu : 0.0);
    failed = failed || failures > 0;
  }
  for (size_t i = 1; i < clients.size(); ++i) {
    clients[i]->link->apply_actions = true;
    clients[i]->engine.Reset(clients[0]->engine.state());  // they skipped the second pass's actions
  }
  // Drain what everyone has not read yet.
  for (auto& c : clients) c->link->Call("who");
  return !failed;
}

// CPU seconds this process (the clients) has used.
double SelfCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

// Latency at a fixed rate: u0 sends 1000/s; the others time each broadcast. False when none arrived.
bool Latency(Clients& clients, Manager& m, int seconds) {
  const int nclients = static_cast<int>(clients.size());
  std::mutex mu;
  std::map<std::string, Clock::time_point> sent;  // by value
  std::vector<double> latencies;
  for (int i = 1; i < nclients; ++i) {
    clients[static_cast<size_t>(i)]->link->on_action = [&](const session::Action& a) {
      const auto now = Clock::now();
      std::lock_guard<std::mutex> lock(mu);
      auto it = sent.find(a.value);
      if (a.object == "view/lat" && it != sent.end()) {
        latencies.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
      }
    };
  }
  std::atomic<bool> stop{false};
  std::vector<std::thread> readers;
  for (int i = 1; i < nclients; ++i) {
    readers.emplace_back([&, i] {
      while (!stop) clients[static_cast<size_t>(i)]->link->Poll(20);
    });
  }
  const int rate = 1000, count = rate * seconds;
  const double cpu0 = m.CpuSeconds(), self0 = SelfCpuSeconds();
  const auto t0 = Clock::now();
  auto next = Clock::now();
  for (int k = 0; k < count; ++k) {
    next += std::chrono::microseconds(1000000 / rate);
    std::this_thread::sleep_until(next);  // the offered load, not synchronisation
    const std::string v = std::to_string(1 + k % 5) + "." + std::to_string(k);  // distinct values
    {
      std::lock_guard<std::mutex> lock(mu);
      sent[v] = Clock::now();
    }
    clients[0]->link->Post("action", "view/lat", "zoom", v);
    if (k % 64 == 0) clients[0]->link->Poll(0);  // read our own answers now and then
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(500));  // let the last broadcasts arrive
  stop = true;
  for (auto& t : readers) t.join();
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  const double cpu = m.CpuSeconds() - cpu0, self = SelfCpuSeconds() - self0;
  for (int i = 1; i < nclients; ++i) clients[static_cast<size_t>(i)]->link->on_action = nullptr;
  // Which side saturates first: here the clients share this machine's cores with the manager.
  std::printf("broadcast latency at %d actions/s to %d clients: p50 %.2f ms, p99 %.2f ms (%zu of %d deliveries); "
              "the manager used %.0f%% of one core (%.1f us per delivery), the clients %.0f%%\n",
              rate, nclients - 1, Percentile(latencies, 0.5), Percentile(latencies, 0.99), latencies.size(),
              count * (nclients - 1), 100 * cpu / secs, latencies.empty() ? 0.0 : 1e6 * cpu / latencies.size(),
              100 * self / secs);
  return !latencies.empty();
}

// Telepointers: everyone moves as fast as possible; deliveries per sender per second.
void Telepointers(Clients& clients, int seconds) {
  const int nclients = static_cast<int>(clients.size());
  std::atomic<long> posted{0}, delivered{0};
  for (auto& c : clients) c->link->on_pointer = [&](const std::string&) { ++delivered; };
  std::vector<std::thread> movers;
  const auto until = Clock::now() + std::chrono::seconds(seconds);
  for (int i = 0; i < nclients; ++i) {
    movers.emplace_back([&, i] {
      int x = 0;
      while (Clock::now() < until) {
        clients[static_cast<size_t>(i)]->link->Post("pointer", std::to_string(x++ % 512), "100");
        ++posted;
        clients[static_cast<size_t>(i)]->link->Poll(0);
        std::this_thread::sleep_for(std::chrono::milliseconds(1));  // a mouse at ~1 kHz at most
      }
    });
  }
  for (auto& t : movers) t.join();
  for (auto& c : clients) c->link->on_pointer = nullptr;
  std::printf("telepointers: %.0f updates/s sent per client; %.1f delivered per sender per receiver per second "
              "(coalesced to the latest every 20 ms)\n",
              static_cast<double>(posted) / nclients / seconds,
              static_cast<double>(delivered) / nclients / (nclients - 1) / seconds);
}

int Main(int argc, char** argv) {
  int nclients = 64, per_client = 400, seconds = 2;
  std::string secret_file;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--clients") nclients = std::max(2, std::atoi(argv[i + 1]));
    else if (a == "--actions") per_client = std::max(1, std::atoi(argv[i + 1]));
    else if (a == "--seconds") seconds = std::max(1, std::atoi(argv[i + 1]));
    else if (a == "--secret-file") secret_file = argv[i + 1];
  }
  std::string secret;
  if (!secret_file.empty()) {
    auto s = xdr::ReadSecretFile(secret_file);
    if (!s.ok()) {
      std::fprintf(stderr, "session_bench: %s\n", s.status().message().c_str());
      return 2;
    }
    secret = s.value();
  }
  const std::string dir = std::filesystem::temp_directory_path() / ("session_bench." + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  int rc = 0;
  {
    Manager m(dir + "/s.state", secret_file);
    if (m.address().empty()) {
      std::fprintf(stderr, "session_bench: the manager did not start (is ./shastra built? set SHASTRA_BIN)\n");
      return 1;
    }
    Clients clients;
    auto join = [&](const std::string& user, const char* how, const std::string& code = "") -> std::unique_ptr<Client> {
      auto c = std::make_unique<Client>();
      c->link = std::make_unique<poly::SessionLink>(&c->engine, user, secret);
      if (!c->link->Open(m.address()).ok() || !c->link->Call(how, code).ok()) return nullptr;
      return c;
    };
    // The leader invites `user`; the invitation code from its answer.
    auto invite = [&](const std::string& user) -> std::string {
      auto r = clients[0]->link->Call("invite", user);
      if (!r.ok()) return "";
      const auto at = r->find("invitation code ");
      return at == std::string::npos ? "" : r->substr(at + 16, r->find(' ', at + 16) - at - 16);
    };
    clients.push_back(join("u0", "create"));
    if (!clients[0] || !clients[0]->link->Call("mode", "unregulated").ok()) return 1;
    for (int i = 1; i < nclients; ++i) {
      const std::string code = invite("u" + std::to_string(i));
      if (code.empty()) return 1;
      clients.push_back(join("u" + std::to_string(i), "accept", code));
      if (!clients.back()) return 1;
    }
    std::printf("session_bench: %d clients on loopback, manager at %s, journal in %s (fdatasync per batch)%s\n\n",
                nclients, m.address().c_str(), dir.c_str(), secret.empty() ? "" : ", TLS 1.3 (a shared secret)");
    if (!Throughput(clients, m, per_client)) rc = 1;
    if (!Latency(clients, m, seconds)) rc = 1;

    // Catch-up of a late joiner after 10 000 actions.
    const uint64_t seq_now = clients[0]->engine.state().seq;
    for (uint64_t k = seq_now; k < 10000; ++k) {
      clients[0]->link->Call("action", "view/w" + std::to_string(k % 16), "azimuth", std::to_string(k));
    }
    const std::string late_code = invite("late");
    auto t1 = Clock::now();
    auto late = join("late", "accept", late_code);
    const double catch_ms = std::chrono::duration<double, std::milli>(Clock::now() - t1).count();
    clients[0]->link->Call("who");
    const bool same = late && late->engine.state().Digest() == clients[0]->engine.state().Digest();
    std::printf("late joiner after %llu actions: identical state in %.1f ms%s\n",
                static_cast<unsigned long long>(clients[0]->engine.state().seq), catch_ms, same ? "" : " (STATE DIFFERS)");
    if (!same) rc = 1;

    Telepointers(clients, seconds);
  }
  std::filesystem::remove_all(dir);
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) { return shastra::Main(argc, argv); }
