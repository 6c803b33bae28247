// `shastra renderd`: flags to renderd::Config, then renderd::Serve (renderd/renderd.h).
#include <sys/prctl.h>
#include <unistd.h>

#include <algorithm>
#include <csignal>
#include <cstdint>
#include <fstream>
#include <string>

#include "base/malloc_tuning.h"
#include "base/parallel.h"
#include "renderd/renderd.h"
#include "renderd/source.h"
#include "tools/tools.h"
#include "xdr/xdr.h"

namespace shastra {

namespace {

// --cache-mb's default: half the memory this process may use (the machine's, or its cgroup's
// limit when lower), at least 1024 MiB. A render server holds what it is sent of a volume, its
// voxels and gradient records (10 bytes a voxel for 16-bit data), and only a volume that fits is
// cast from its assembled copy: a budget of a fixed 1 GiB left a 512x512x920 scan on the slow
// path on machines with 24 GiB.
int64_t DefaultCacheMb() {
  uint64_t bytes = static_cast<uint64_t>(::sysconf(_SC_PHYS_PAGES)) * static_cast<uint64_t>(::sysconf(_SC_PAGESIZE));
  std::ifstream cg("/sys/fs/cgroup/memory.max");  // cgroup v2; "max" when unlimited
  std::string limit;
  if (cg >> limit && !limit.empty() && limit != "max") {
    try {
      bytes = std::min<uint64_t>(bytes, std::stoull(limit));
    } catch (const std::exception&) {
    }
  }
  return std::max<int64_t>(1024, static_cast<int64_t>(bytes / 2 >> 20));
}

}  // namespace

int RunRenderd(int argc, char** argv) {
  KeepCellBuffers();
  static const ToolSpec kSpec = WithNetLimits({
      "renderd", "[--listen HOST:PORT] [--threads N] [--secret-file F] [--kernel HOST:PORT] [--data-root DIR]...",
      "The headless render server: casts the image cells that clients (shastra render --servers)\n"
      "send it. Prints 'renderd listening on HOST:PORT' when ready; logs one line per event to\n"
      "stderr; stops on SIGTERM or SIGINT.\n"
      "With --secret-file every connection is TLS 1.3 keyed by the secret. The connection limits'\n"
      "defaults come from SHASTRA_MAX_CONNECTIONS, SHASTRA_MAX_CONNECTIONS_PER_PEER and\n"
      "SHASTRA_MESSAGE_DEADLINE_MS (ENVIRONMENT in the man page); the flags override them.",
      {
          {"listen", "HOST:PORT", "address to listen on (default 127.0.0.1:0, an ephemeral port)"},
          {"threads", "N", "cells rendered at once (default: all cores)"},
          {"max-record", "BYTES", "largest message accepted (default 512 MiB)"},
          {"cache-mb", "MB", "memory for the volumes assembled from the blocks clients send, and the block cache, together (default: half of this machine's memory, at least 1024; 0 keeps nothing)"},
          {"max-cell-mb", "MB", "refuse cells whose brick (or whose inline blocks) need more than MB MiB (default 1024)"},
          {"max-queued", "N", "cells queued or rendering per connection; more are refused with ERROR (default 16)"},
          {"max-queued-total", "N", "cells queued or rendering from all connections (default 64)"},
          {"max-queued-mb", "MB", "memory the queued cells may hold: requests, decoded blocks, bricks (default 4096)"},
          {"secret-file", "F", "require every client to prove this shared secret (HMAC-SHA256 challenge-response)"},
          {"insecure", nullptr, "allow listening on a non-loopback address without --secret-file"},
          {"kernel", "HOST:PORT", "register with this kernel and report the cells being rendered"},
          {"data-root", "DIR", "read volume blocks that clients name by file from files under DIR (a shared file system; again for more)", true},
          {"exit-with-parent", nullptr, "stop when the process that started this one exits (used by the kernel)"},
      },
      0, 0});
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  if (args.has("exit-with-parent")) ::prctl(PR_SET_PDEATHSIG, SIGTERM);
  renderd::Config cfg;
  cfg.listen = args.get("listen", cfg.listen);
  auto threads = args.Int("threads", HardwareThreads(), 1, 1024);
  if (!threads.ok()) return Fail("renderd", threads.status());
  cfg.threads = static_cast<int>(threads.value());
  auto max_record = args.Int("max-record", xdr::kDefaultMaxRecord, 1024, 0x7fffffff);
  if (!max_record.ok()) return Fail("renderd", max_record.status());
  cfg.max_record = static_cast<uint32_t>(max_record.value());
  auto cache_mb = args.Int("cache-mb", DefaultCacheMb(), 0, 1 << 24);
  if (!cache_mb.ok()) return Fail("renderd", cache_mb.status());
  cfg.cache_bytes = static_cast<uint64_t>(cache_mb.value()) << 20;
  auto max_cell_mb = args.Int("max-cell-mb", static_cast<int64_t>(cfg.max_brick_bytes >> 20), 1, 1 << 24);
  if (!max_cell_mb.ok()) return Fail("renderd", max_cell_mb.status());
  cfg.max_brick_bytes = static_cast<uint64_t>(max_cell_mb.value()) << 20;
  auto max_queued = args.Int("max-queued", cfg.max_queued, 1, 1 << 16);
  if (!max_queued.ok()) return Fail("renderd", max_queued.status());
  cfg.max_queued = static_cast<uint32_t>(max_queued.value());
  auto max_queued_total = args.Int("max-queued-total", cfg.max_queued_total, 1, 1 << 20);
  if (!max_queued_total.ok()) return Fail("renderd", max_queued_total.status());
  cfg.max_queued_total = static_cast<uint32_t>(max_queued_total.value());
  auto max_queued_mb = args.Int("max-queued-mb", static_cast<int64_t>(cfg.max_queued_bytes >> 20), 1, 1 << 24);
  if (!max_queued_mb.ok()) return Fail("renderd", max_queued_mb.status());
  cfg.max_queued_bytes = static_cast<uint64_t>(max_queued_mb.value()) << 20;
  if (auto rc = ReadSecretFlag("renderd", args, &cfg.secret)) return *rc;
  cfg.insecure = args.has("insecure");
  cfg.kernel = args.get("kernel", "");
  if (auto rc = ReadNetLimits("renderd", args, &cfg.limits)) return *rc;
  if (auto rc = ReadLogFlags("renderd", args)) return *rc;
  if (args.has("data-root")) {
    auto roots = SourceFiles::Resolve(args.all("data-root"));
    if (!roots.ok()) return UsageError("renderd", roots.status().message());
    cfg.data_roots = roots.value();
  }
  return renderd::Serve(cfg);
}

}  // namespace shastra
