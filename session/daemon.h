// session/daemon.h — the session manager daemon (`shastra session`) around session::Manager
// (session/session.h).
//
// Serve runs it until SIGTERM or SIGINT on one Asio loop thread that owns everything. Requests are
// decided in arrival order; those that change state are appended to the journal (STATE.journal)
// and made durable with one fdatasync per batch (group commit) before anyone hears of them: the
// requester's OK and everyone's events go out after the batch is on disk. Restarted with the same
// state file it resumes where the last acknowledged change left it. Prints "session listening on
// IP:PORT" when ready; logs one line per event to stderr.
#ifndef SHASTRA_SESSION_DAEMON_H_
#define SHASTRA_SESSION_DAEMON_H_

#include <cstddef>
#include <string>

namespace shastra::session {

struct DaemonConfig {
  std::string listen = "127.0.0.1:0";  // IP:PORT
  std::string state_path;              // session file; empty: nothing survives a restart
  std::string secret;                  // empty: no challenge-response
  std::string kernel;                  // HOST:PORT to register with; empty: none
  std::string name;                    // the session's name in the kernel's directory
  std::string advertise;               // the address participants reach it by; empty: the listen one
  bool insecure = false;               // allow a non-loopback listen without a secret
  int away_timeout_ms = 30000;         // how long a disconnected member keeps baton and hot spots
  size_t snapshot_every = 10000;       // rewrite the session file after this many journal records
};

// Runs the daemon; returns the process exit code (2 for a listen address it cannot use).
int Serve(DaemonConfig config);

}  // namespace shastra::session

#endif  // SHASTRA_SESSION_DAEMON_H_
