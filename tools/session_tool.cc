// `shastra session`: flags to session::DaemonConfig, then session::Serve (session/daemon.h).
#include <sys/prctl.h>

#include <csignal>

#include "session/daemon.h"
#include "tools/tools.h"

namespace shastra {

int RunSession(int argc, char** argv) {
  static const ToolSpec kSpec = WithNetLimits({
      "session", "[--listen IP:PORT] [--state FILE] [--kernel HOST:PORT] [--secret-file F]",
      "The collaboration session manager: members, modes and the baton, permissions, hot spots, and\n"
      "the one order of every change to the shared objects, which it keeps. With --state every\n"
      "acknowledged change is on disk first; restarted with the same file it resumes. Usually\n"
      "spawned by a kernel for `session create`. Prints 'session listening on IP:PORT' when ready.\n"
      "With --secret-file every connection is TLS 1.3 keyed by the secret. The connection limits'\n"
      "defaults come from SHASTRA_MAX_CONNECTIONS, SHASTRA_MAX_CONNECTIONS_PER_PEER and\n"
      "SHASTRA_MESSAGE_DEADLINE_MS (ENVIRONMENT in the man page); the flags override them.",
      {
          {"listen", "IP:PORT", "address to listen on (default 127.0.0.1:0)"},
          {"state", "FILE", "session file (snapshot; FILE.journal holds the changes since)"},
          {"name", "NAME", "the session's name, shown in the kernel's directory"},
          {"advertise", "HOST", "the address participants reach this manager by (default: the --listen address)"},
          {"kernel", "HOST:PORT", "register in this kernel's directory"},
          {"secret-file", "F", "require the shared secret of every client"},
          {"insecure", nullptr, "allow a non-loopback --listen without --secret-file"},
          {"away-timeout-ms", "MS", "how long a disconnected member keeps the baton and hot spots (default 30000)"},
          {"snapshot-every", "N", "rewrite the session file after N journal records (default 10000)"},
          {"snapshot-bytes", "N", "... or after the journal has grown by N bytes (default 4194304)"},
          {"new-state", nullptr, "the --state file must not exist (a new session; the kernel's spawns use it)"},
          {"max-changes-per-s", "N", "per member: changes and hot spot requests a second, in bursts of 4 s (default 500)"},
          {"max-says-per-s", "N", "per member: say messages a second, in bursts of 4 s (default 5)"},
          {"exit-with-parent", nullptr, "stop when the process that started this one exits (used by the kernel)"},
      },
      0, 0});
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  if (args.has("exit-with-parent")) ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  session::DaemonConfig cfg;
  cfg.listen = args.get("listen", cfg.listen);
  cfg.state_path = args.get("state", "");
  cfg.kernel = args.get("kernel", "");
  cfg.name = args.get("name", "");
  cfg.advertise = args.get("advertise", "");
  cfg.insecure = args.has("insecure");
  if (auto rc = ReadSecretFlag("session", args, &cfg.secret)) return *rc;
  auto away = args.Int("away-timeout-ms", cfg.away_timeout_ms, 10, 86400000);
  if (!away.ok()) return Fail("session", away.status());
  cfg.away_timeout_ms = static_cast<int>(away.value());
  auto every = args.Int("snapshot-every", static_cast<long long>(cfg.snapshot_every), 1, 100000000);
  if (!every.ok()) return Fail("session", every.status());
  cfg.snapshot_every = static_cast<size_t>(every.value());
  auto bytes = args.Int("snapshot-bytes", static_cast<long long>(cfg.snapshot_bytes), 1024, 1LL << 30);
  if (!bytes.ok()) return Fail("session", bytes.status());
  cfg.snapshot_bytes = static_cast<size_t>(bytes.value());
  cfg.new_state = args.has("new-state");
  if (auto rc = ReadNetLimits("session", args, &cfg.limits)) return *rc;
  if (auto rc = ReadLogFlags("session", args)) return *rc;
  if (cfg.new_state && cfg.state_path.empty()) return Fail("session", InvalidArgument("--new-state needs --state FILE"));
  auto changes = args.Int("max-changes-per-s", static_cast<long long>(cfg.changes_per_s), 1, 1000000);
  if (!changes.ok()) return Fail("session", changes.status());
  cfg.changes_per_s = static_cast<double>(changes.value());
  auto says = args.Int("max-says-per-s", static_cast<long long>(cfg.says_per_s), 1, 1000000);
  if (!says.ok()) return Fail("session", says.status());
  cfg.says_per_s = static_cast<double>(says.value());
  return session::Serve(std::move(cfg));
}

}  // namespace shastra
