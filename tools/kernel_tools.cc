// `shastra kernel` (flags to kernel::Config, then kernel::Serve), and `shastra ls` and `shastra
// spawn`: the admin's view of, and hand on, a kernel's environment.
#include <sys/prctl.h>
#include <unistd.h>

#include <csignal>

#include <algorithm>
#include <climits>
#include <cstdlib>
#include <optional>
#include <cstdio>
#include <ctime>
#include <string>

#include "kernel/kernel.h"
#include "tools/tools.h"
#include "xdr/conn.h"

namespace shastra {

namespace {

const FlagSpec kKernelFlag = {"kernel", "HOST:PORT", "the kernel to ask (default 127.0.0.1:7207)"};
const FlagSpec kSecretFlag = {"secret-file", "F", "the kernel's shared secret"};
const FlagSpec kTimeoutFlag = {"timeout", "MS", "give up after MS milliseconds without an answer (default 30000)"};

// The secret (empty without --secret-file) and the timeout, or an exit code.
std::optional<int> Common(const char* tool, const ParsedArgs& args, std::string* secret, int* timeout_ms) {
  if (auto rc = ReadSecretFlag(tool, args, secret)) return rc;
  auto t = args.Int("timeout", 30000, 100, 3600000);
  if (!t.ok()) return Fail(tool, t.status());
  *timeout_ms = static_cast<int>(t.value());
  return std::nullopt;
}

std::string Age(uint64_t since) {
  const long long s = static_cast<long long>(std::time(nullptr)) - static_cast<long long>(since);
  char buf[32];
  if (s < 120) std::snprintf(buf, sizeof buf, "%llds", std::max(0LL, s));
  else if (s < 7200) std::snprintf(buf, sizeof buf, "%lldm", s / 60);
  else std::snprintf(buf, sizeof buf, "%lldh", s / 3600);
  return buf;
}

}  // namespace

int RunLs(int argc, char** argv) {
  static const ToolSpec kSpec = {
      "ls", "[--kernel HOST:PORT] [--secret-file F]",
      "List every service of the kernel's environment (its own host and its peers'): service,\n"
      "address, pid, load (cells being rendered), CPUs of its host, how long it has been up, user\n"
      "and the kernel it belongs to.",
      {kKernelFlag, kSecretFlag, kTimeoutFlag}, 0, 0};
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  std::string secret;
  int timeout = 0;
  if (auto rc = Common("ls", args, &secret, &timeout)) return *rc;
  auto dir = kernel::List(args.get("kernel", "127.0.0.1:7207"), secret, timeout);
  if (!dir.ok()) return Fail("ls", dir.status());
  auto entries = dir->entries;
  // By kernel, each kernel's own line first.
  std::stable_sort(entries.begin(), entries.end(), [](const xdr::WireService& a, const xdr::WireService& b) {
    if (a.kernel != b.kernel) return a.kernel < b.kernel;
    return (a.service == "kernel") && (b.service != "kernel");
  });
  std::printf("%-8s %-22s %7s %5s %5s %6s %-12s %s\n", "SERVICE", "ADDRESS", "PID", "LOAD", "CPUS", "SINCE", "USER",
              "KERNEL");
  for (const auto& e : entries) {
    std::printf("%-8s %-22s %7u %5u %5u %6s %-12s %s\n", e.service.c_str(), kernel::Location(e).c_str(), e.pid, e.load,
                e.cpus, Age(e.since).c_str(), e.user.empty() ? "-" : e.user.c_str(), e.kernel.c_str());
  }
  return kExitOk;
}

int RunSpawn(int argc, char** argv) {
  static const ToolSpec kSpec = {
      "spawn", "ROLE [--kernel HOST:PORT] [--count N] [--host KERNEL] [--secret-file F]",
      "Ask a kernel to start ROLE processes (renderd) and print where to reach them, one per\n"
      "line. --host names another kernel of the environment (as `shastra ls` shows it) to start\n"
      "them there; the kernel forwards the request.",
      {kKernelFlag,
       {"count", "N", "how many (default 1, at most 64)"},
       {"host", "KERNEL", "the kernel (HOST:PORT) to start them on (default: the one asked)"},
       kSecretFlag,
       kTimeoutFlag},
      1, 1};
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  std::string secret;
  int timeout = 0;
  if (auto rc = Common("spawn", args, &secret, &timeout)) return *rc;
  auto count = args.Int("count", 1, 1, 64);
  if (!count.ok()) return Fail("spawn", count.status());
  auto got = kernel::Spawn(args.get("kernel", "127.0.0.1:7207"), args.positional()[0],
                           static_cast<uint32_t>(count.value()), args.get("host", ""), secret, timeout);
  if (!got.ok()) return Fail("spawn", got.status());
  for (const auto& e : got.value()) {
    std::printf("%s %s pid %u on kernel %s\n", e.service.c_str(), kernel::Location(e).c_str(), e.pid, e.kernel.c_str());
  }
  return kExitOk;
}

int RunKernel(int argc, char** argv) {
  static const ToolSpec kSpec = WithNetLimits({
      "kernel", "[--listen HOST:PORT] [--peer HOST:PORT]... [--peers-from mpi|slurm [--rendezvous DIR]] [--secret-file F]",
      "The per-host SHASTRA daemon: directory and location of the services on this host,\n"
      "distribution (spawns render servers on request), peering with the kernels of other hosts\n"
      "into one environment, and brokering of render servers by load. Prints 'kernel listening on\n"
      "HOST:PORT' when ready; logs one line per event to stderr; SIGTERM or SIGINT stops it and\n"
      "the processes it spawned.\n"
      "With --secret-file every connection is TLS 1.3 keyed by the secret. The connection limits'\n"
      "defaults come from SHASTRA_MAX_CONNECTIONS, SHASTRA_MAX_CONNECTIONS_PER_PEER and\n"
      "SHASTRA_MESSAGE_DEADLINE_MS (ENVIRONMENT in the man page); the flags override them.",
      {
          {"listen", "HOST:PORT", "address to listen on (default 127.0.0.1:7207; port 0 picks one)"},
          {"peer", "HOST:PORT", "another host's kernel to join (theirs are joined too)", true},
          {"peers-from", "mpi|slurm", "started by mpiexec or srun (one per task): join the job's other kernels"},
          {"rendezvous", "DIR", "with --peers-from: meet through files in DIR, which every task sees (default: PMIx, or Slurm's nodelist)"},
          {"rendezvous-timeout", "S", "how long a task waits for the others (default 60)"},
          {"secret-file", "F", "require the HMAC-SHA256 challenge-response on this shared secret (mode 600)"},
          {"insecure", nullptr, "allow a non-loopback --listen without --secret-file (trusted networks only)"},
          {"advertise", "HOST", "address other hosts use to reach this one (default: the --listen host)"},
          {"heartbeat-ms", "MS", "heartbeat to peers; one silent for 3 heartbeats leaves (default 1000)"},
          {"spawn-timeout-ms", "MS", "how long a spawned server may take to register (default 20000)"},
          {"renderd-threads", "N", "--threads for the render servers it spawns (default: all cores)"},
          {"state-dir", "DIR", "private directory (yours, mode 0700) for spawned managers' session files (default /tmp/shastra-UID)"},
          {"max-children", "N", "spawned processes alive at once, in all (default 64)"},
          {"max-children-per-connection", "N", "of those, asked for by one connection (default 32)"},
      },
      0, 0});
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  kernel::Config cfg;
  cfg.listen = args.get("listen", cfg.listen);
  cfg.peers = args.all("peer");
  cfg.peers_from = args.get("peers-from", "");
  if (!cfg.peers_from.empty() && cfg.peers_from != "mpi" && cfg.peers_from != "slurm") {
    return Fail("kernel", InvalidArgument("--peers-from " + Quote(cfg.peers_from, 32) +
                                          ": give mpi (mpiexec, mpirun) or slurm (srun)"));
  }
  // A task stops with its launcher (mpiexec, slurmstepd), as the servers a kernel spawns do with it.
  if (!cfg.peers_from.empty()) ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  cfg.rendezvous = args.get("rendezvous", "");
  if (!cfg.rendezvous.empty() && cfg.peers_from.empty()) {
    return Fail("kernel", InvalidArgument("--rendezvous needs --peers-from mpi|slurm (the launcher says who is which task)"));
  }
  auto rt_s = args.Int("rendezvous-timeout", cfg.rendezvous_timeout_ms / 1000, 1, 3600);
  if (!rt_s.ok()) return Fail("kernel", rt_s.status());
  cfg.rendezvous_timeout_ms = static_cast<int>(rt_s.value() * 1000);
  cfg.advertise = args.get("advertise", "");
  cfg.insecure = args.has("insecure");
  if (auto rc = ReadSecretFlag("kernel", args, &cfg.secret)) return *rc;
  if (args.has("secret-file")) {
    // The servers it spawns read the same file, wherever they start.
    char resolved[4096];
    cfg.secret_file = ::realpath(args.get("secret-file").c_str(), resolved) ? resolved : args.get("secret-file");
  }
  auto hb = args.Int("heartbeat-ms", cfg.heartbeat_ms, 50, 600000);
  if (!hb.ok()) return Fail("kernel", hb.status());
  cfg.heartbeat_ms = static_cast<int>(hb.value());
  auto st = args.Int("spawn-timeout-ms", cfg.spawn_timeout_ms, 100, 600000);
  if (!st.ok()) return Fail("kernel", st.status());
  cfg.spawn_timeout_ms = static_cast<int>(st.value());
  auto rt = args.Int("renderd-threads", cfg.renderd_threads, 0, 1024);
  if (!rt.ok()) return Fail("kernel", rt.status());
  cfg.renderd_threads = static_cast<int>(rt.value());
  cfg.state_dir = args.get("state-dir", cfg.state_dir);
  auto mc = args.Int("max-children", cfg.max_children, 1, 4096);
  if (!mc.ok()) return Fail("kernel", mc.status());
  cfg.max_children = static_cast<int>(mc.value());
  auto mpc = args.Int("max-children-per-connection", cfg.max_children_per_connection, 1, 4096);
  if (!mpc.ok()) return Fail("kernel", mpc.status());
  cfg.max_children_per_connection = static_cast<int>(mpc.value());
  if (auto rc = ReadNetLimits("kernel", args, &cfg.limits)) return *rc;
  if (auto rc = ReadLogFlags("kernel", args)) return *rc;
  char exe[4096];
  const ssize_t n = ::readlink("/proc/self/exe", exe, sizeof exe - 1);
  if (n <= 0) return Fail("kernel", "cannot find its own binary (/proc/self/exe) to spawn servers with");
  cfg.self_exe.assign(exe, static_cast<size_t>(n));
  return kernel::Serve(std::move(cfg));
}

}  // namespace shastra
