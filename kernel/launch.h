// kernel/launch.h — kernels started by a cluster launcher find each other (`shastra kernel
// --peers-from mpi|slurm [--rendezvous DIR]`).
//
// `srun shastra kernel …` or `mpiexec shastra kernel …` starts one kernel per task. Each learns
// its rank and the job from the launcher's environment (LaunchFromEnv: SLURM_PROCID/SLURM_NTASKS,
// OMPI_COMM_WORLD_RANK/SIZE, PMI_RANK/PMI_SIZE, PMIX_RANK), listens, then learns the names of the
// kernels of the lower ranks and peers with them, so every pair is linked once and the tasks
// form one environment (a full mesh, with or without a shared secret):
//   - with --rendezvous DIR (a directory every task sees: a shared file system, or /tmp on one
//     node): each task writes DIR/shastra-JOB/rank-R with its name and reads those of the lower
//     ranks (ExchangeFiles);
//   - mpi without it: through the launcher's PMIx server (Put, Fence, Get: ExchangePmix;
//     libpmix is loaded when needed);
//   - slurm without it: rank 0 is on the step's first node (the nodelist expanded as
//     `scontrol show hostnames` does: ExpandHostList) at the --listen port, which must then be
//     fixed; every task listens on that port plus its SLURM_LOCALID and peers with rank 0 only,
//     so the rest of the mesh forms through it, which needs --secret-file (kernels dial the peers
//     their peers list only then).
#ifndef SHASTRA_KERNEL_LAUNCH_H_
#define SHASTRA_KERNEL_LAUNCH_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "base/status.h"

namespace shastra::kernel {

struct Launch {
  std::string from;                // "mpi" or "slurm"
  uint32_t rank = 0, size = 1;     // this task among size
  uint32_t local_id = 0;           // among the tasks on this node
  std::string job;                 // the same for every task of one launch; names the rendezvous
  std::vector<std::string> nodes;  // slurm: the step's hosts, in order
  bool pmix = false;               // a PMIx server is there (PMIX_NAMESPACE set)
  std::string Describe() const;    // "rank 1 of 3 (mpi job 1891958785)"
};

// The environment variable lookup (std::getenv in the daemon; a map in tests).
using EnvFn = std::function<const char*(const char*)>;

// `from` is "mpi" or "slurm". An error names the variable that is missing or malformed and what
// to do (e.g. "not started by srun: SLURM_PROCID is not set").
Result<Launch> LaunchFromEnv(const std::string& from, const EnvFn& env);

// Slurm's compressed host list ("node[01-03,07],gpu5,a[1-2]b") expanded in order, as `scontrol show
// hostnames` prints it; at most `max` hosts (an error beyond, or for a malformed list).
Result<std::vector<std::string>> ExpandHostList(const std::string& list, size_t max = 65536);

// Writes `self` (this kernel's HOST:PORT name) as DIR/shastra-JOB/rank-R and waits, up to
// timeout_ms, for the names of ranks 0..R-1; returns them in rank order. `log` gets one line
// while waiting long. A name that is not HOST:PORT is an error naming its file.
Result<std::vector<std::string>> ExchangeFiles(const Launch& launch, const std::string& dir, const std::string& self,
                                               int timeout_ms, const std::function<void(const std::string&)>& log);
// The file ExchangeFiles wrote for this task (removed when the kernel stops).
std::string RendezvousFile(const Launch& launch, const std::string& dir);

// Through the launcher's PMIx server: puts `self`, fences with the whole job, gets the names of
// ranks 0..R-1. An error when libpmix cannot be loaded or the server does not answer.
Result<std::vector<std::string>> ExchangePmix(const Launch& launch, const std::string& self, int timeout_ms);

}  // namespace shastra::kernel

#endif  // SHASTRA_KERNEL_LAUNCH_H_
