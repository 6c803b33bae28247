// Kernels started by a cluster launcher (kernel/launch.h): the launchers' environments parsed,
// Slurm host lists expanded, the file rendezvous in process; then real `mpiexec -n 3 shastra
// kernel --peers-from mpi` jobs (PMIx and --rendezvous) and three kernels started with the
// variables srun gives its tasks, each forming one environment that brokers a render.
#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <future>
#include <map>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "kernel/kernel.h"
#include "kernel/launch.h"
#include "tests/test_util.h"
#include "xdr/conn.h"

namespace shastra {
namespace {

using test::Process;
using test::TempDir;

kernel::EnvFn EnvOf(const std::map<std::string, std::string>& vars) {
  return [vars](const char* name) -> const char* {
    auto it = vars.find(name);
    return it == vars.end() ? nullptr : it->second.c_str();
  };
}

std::map<std::string, std::string> SrunTask(uint32_t rank) {
  return {{"SLURM_PROCID", std::to_string(rank)}, {"SLURM_NTASKS", "3"},      {"SLURM_LOCALID", std::to_string(rank)},
          {"SLURM_JOB_ID", "4242"},               {"SLURM_STEP_ID", "0"},     {"SLURM_STEP_NODELIST", "127.0.0.1"},
          {"SLURM_JOB_NODELIST", "127.0.0.1"}};
}

TEST_CASE("Launchers' environments: srun and mpiexec tasks, and what is missing or wrong", "[kernel][launch]") {
  auto slurm = kernel::LaunchFromEnv("slurm", EnvOf({{"SLURM_PROCID", "2"},
                                                     {"SLURM_NTASKS", "4"},
                                                     {"SLURM_LOCALID", "1"},
                                                     {"SLURM_JOB_ID", "977"},
                                                     {"SLURM_STEP_ID", "3"},
                                                     {"SLURM_STEP_NODELIST", "cn[07-08]"}}));
  REQUIRE(slurm.ok());
  CHECK(slurm->rank == 2);
  CHECK(slurm->size == 4);
  CHECK(slurm->local_id == 1);
  CHECK(slurm->job == "977.3");
  CHECK(slurm->nodes == std::vector<std::string>{"cn07", "cn08"});
  CHECK_FALSE(slurm->pmix);
  CHECK(slurm->Describe() == "rank 2 of 4 (slurm job 977.3)");

  auto mpi = kernel::LaunchFromEnv("mpi", EnvOf({{"OMPI_COMM_WORLD_RANK", "1"},
                                                 {"OMPI_COMM_WORLD_SIZE", "3"},
                                                 {"OMPI_COMM_WORLD_LOCAL_RANK", "1"},
                                                 {"PMIX_NAMESPACE", "1891958785"}}));
  REQUIRE(mpi.ok());
  CHECK(mpi->rank == 1);
  CHECK(mpi->size == 3);
  CHECK(mpi->job == "1891958785");
  CHECK(mpi->pmix);
  // MPICH's Hydra says PMI_RANK / PMI_SIZE / PMI_KVSNAME.
  auto hydra = kernel::LaunchFromEnv("mpi", EnvOf({{"PMI_RANK", "0"}, {"PMI_SIZE", "2"}, {"PMI_KVSNAME", "kvs_77_0"}}));
  REQUIRE(hydra.ok());
  CHECK(hydra->size == 2);
  CHECK(hydra->job == "kvs_77_0");

  auto fails = [](const std::string& from, std::map<std::string, std::string> vars, const std::string& says) {
    auto r = kernel::LaunchFromEnv(from, EnvOf(vars));
    INFO(from << " should say " << says);
    REQUIRE_FALSE(r.ok());
    CHECK_THAT(r.status().message(), Catch::Contains(says));
  };
  fails("slurm", {}, "not started by srun: SLURM_PROCID is not set");
  fails("mpi", {}, "mpiexec -n N shastra kernel --peers-from mpi");
  fails("slurm", {{"SLURM_PROCID", "x1"}, {"SLURM_NTASKS", "2"}}, "SLURM_PROCID='x1' is not a number");
  fails("slurm", {{"SLURM_PROCID", "-1"}, {"SLURM_NTASKS", "2"}}, "is not a number");
  fails("slurm", {{"SLURM_PROCID", "0"}, {"SLURM_NTASKS", "2"}}, "SLURM_JOB_ID is not set");
  fails("slurm", {{"SLURM_PROCID", "0"}, {"SLURM_NTASKS", "2"}, {"SLURM_JOB_ID", "1"}}, "SLURM_STEP_NODELIST is not set");
  fails("slurm", {{"SLURM_PROCID", "0"}, {"SLURM_NTASKS", "2"}, {"SLURM_JOB_ID", "1"}, {"SLURM_STEP_NODELIST", "n[1-"}},
        "SLURM_STEP_NODELIST");
  fails("mpi", {{"OMPI_COMM_WORLD_RANK", "3"}, {"OMPI_COMM_WORLD_SIZE", "3"}, {"PMIX_NAMESPACE", "1"}},
        "the rank must be below the number of tasks");
  fails("mpi", {{"OMPI_COMM_WORLD_RANK", "0"}, {"OMPI_COMM_WORLD_SIZE", "500"}, {"PMIX_NAMESPACE", "1"}},
        "at most 65 kernels");
  fails("mpi", {{"OMPI_COMM_WORLD_RANK", "0"}, {"OMPI_COMM_WORLD_SIZE", "2"}}, "names no job");
  fails("pbs", {}, "give mpi (mpiexec, mpirun) or slurm (srun)");
  // A job name unfit for a file is not used as one: its hash is, the same for the same name and
  // another for another job.
  auto odd = kernel::LaunchFromEnv("mpi", EnvOf({{"PMI_RANK", "0"}, {"PMI_SIZE", "1"}, {"PMI_KVSNAME", "../../etc"}}));
  auto again = kernel::LaunchFromEnv("mpi", EnvOf({{"PMI_RANK", "0"}, {"PMI_SIZE", "1"}, {"PMI_KVSNAME", "../../etc"}}));
  auto other = kernel::LaunchFromEnv("mpi", EnvOf({{"PMI_RANK", "0"}, {"PMI_SIZE", "1"}, {"PMI_KVSNAME", "../../usr"}}));
  REQUIRE(odd.ok());
  REQUIRE(again.ok());
  REQUIRE(other.ok());
  CHECK(odd->job.rfind("job-", 0) == 0);
  CHECK(odd->job.size() == 20);
  CHECK(odd->job.find('/') == std::string::npos);
  CHECK(odd->job == again->job);
  CHECK(odd->job != other->job);
}

TEST_CASE("Slurm host lists expand as scontrol show hostnames does", "[kernel][launch]") {
  auto hosts = [](const std::string& list) {
    auto r = kernel::ExpandHostList(list);
    INFO(list << ": " << (r.ok() ? "" : r.status().message()));
    REQUIRE(r.ok());
    return r.value();
  };
  using V = std::vector<std::string>;
  CHECK(hosts("node1") == V{"node1"});
  CHECK(hosts("node[1-3]") == V{"node1", "node2", "node3"});
  CHECK(hosts("cn[007-009,011],gpu5") == V{"cn007", "cn008", "cn009", "cn011", "gpu5"});
  CHECK(hosts("r[1-2]n[01-02]") == V{"r1n01", "r1n02", "r2n01", "r2n02"});
  CHECK(hosts("a[8-10]-ib") == V{"a8-ib", "a9-ib", "a10-ib"});
  CHECK(hosts("10.0.0.5,10.0.0.6") == V{"10.0.0.5", "10.0.0.6"});
  for (const char* bad : {"", "n[1-3", "n]1[", "n[[1]]", "n[3-1]", "n[a-b]", "n[1-2],,m", "n[]"}) {
    INFO(bad);
    CHECK_FALSE(kernel::ExpandHostList(bad).ok());
  }
  // Bounded: a short list cannot ask for a billion names.
  auto huge = kernel::ExpandHostList("n[1-999999999]", 1000);
  REQUIRE_FALSE(huge.ok());
  CHECK_THAT(huge.status().message(), Catch::Contains("more than 1000 hosts"));
  CHECK_FALSE(kernel::ExpandHostList("a[1-100]b[1-100]", 1000).ok());
}

TEST_CASE("File rendezvous: each task gets the lower ranks' names; a lying or missing file is named", "[kernel][launch]") {
  TempDir dir;
  auto task = [&](uint32_t rank) {
    auto l = kernel::LaunchFromEnv("slurm", EnvOf(SrunTask(rank)));
    REQUIRE(l.ok());
    return l.value();
  };
  // Ranks start in any order: 2 first, waiting for 0 and 1.
  auto two = std::async(std::launch::async, [&] {
    return kernel::ExchangeFiles(task(2), dir.path(), "127.0.0.1:7002", 20000, {});
  });
  auto one = std::async(std::launch::async, [&] {
    return kernel::ExchangeFiles(task(1), dir.path(), "127.0.0.1:7001", 20000, {});
  });
  auto zero = kernel::ExchangeFiles(task(0), dir.path(), "127.0.0.1:7000", 20000, {});
  REQUIRE(zero.ok());
  CHECK(zero->empty());
  auto r1 = one.get(), r2 = two.get();
  REQUIRE(r1.ok());
  REQUIRE(r2.ok());
  CHECK(r1.value() == std::vector<std::string>{"127.0.0.1:7000"});
  CHECK(r2.value() == std::vector<std::string>{"127.0.0.1:7000", "127.0.0.1:7001"});
  CHECK(kernel::RendezvousFile(task(2), dir.path()) == dir.path() + "/shastra-4242.0/rank-2");
  CHECK(test::ReadFileBytes(dir.path() + "/shastra-4242.0/rank-1") == "127.0.0.1:7001\n");

  // A file that is not one HOST:PORT line is refused, naming it.
  test::WriteFile(dir.path() + "/shastra-4242.0/rank-0", "rm -rf /\n");
  auto lied = kernel::ExchangeFiles(task(1), dir.path(), "127.0.0.1:7001", 5000, {});
  REQUIRE_FALSE(lied.ok());
  CHECK_THAT(lied.status().message(), Catch::Contains("rank-0") && Catch::Contains("HOST:PORT"));
  test::WriteFile(dir.path() + "/shastra-4242.0/rank-0", std::string(4000, 'x') + ":1\n");
  lied = kernel::ExchangeFiles(task(1), dir.path(), "127.0.0.1:7001", 5000, {});
  REQUIRE_FALSE(lied.ok());
  CHECK_THAT(lied.status().message(), Catch::Contains("rank-0"));
  // Rank 0 never comes: a timeout that says what to check.
  std::filesystem::remove(dir.path() + "/shastra-4242.0/rank-0");
  auto late = kernel::ExchangeFiles(task(1), dir.path(), "127.0.0.1:7001", 1000, {});
  REQUIRE_FALSE(late.ok());
  CHECK_THAT(late.status().message(), Catch::Contains("0 of the 1 lower ranks") && Catch::Contains("--rendezvous"));
  auto nodir = kernel::ExchangeFiles(task(0), dir.file("absent"), "127.0.0.1:7000", 1000, {});
  REQUIRE_FALSE(nodir.ok());
  CHECK_THAT(nodir.status().message(), Catch::Contains("is not a directory"));
}

std::string FindProgram(const std::string& name) {
  const char* path = std::getenv("PATH");
  std::string dirs = path ? path : "/usr/bin:/bin";
  size_t start = 0;
  while (start <= dirs.size()) {
    const size_t colon = dirs.find(':', start);
    const std::string d = dirs.substr(start, colon == std::string::npos ? std::string::npos : colon - start);
    const std::string full = (d.empty() ? "." : d) + "/" + name;
    if (::access(full.c_str(), X_OK) == 0) return full;
    if (colon == std::string::npos) break;
    start = colon + 1;
  }
  return "";
}

int FreePort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof a;
  int port = -1;
  if (fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0) {
    port = ntohs(a.sin_port);
  }
  if (fd >= 0) ::close(fd);
  return port > 65000 ? port - 1000 : port;
}

// The first of `n` consecutive loopback ports that are all free now (a base port for tasks that
// listen at base + their local id), or -1.
int FreePorts(int n) {
  for (int attempt = 0; attempt < 50; ++attempt) {
    const int base = FreePort();
    if (base <= 0 || base + n > 65535) continue;
    std::vector<int> fds;
    bool all = true;
    for (int i = 0; i < n && all; ++i) {
      const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      a.sin_port = htons(static_cast<uint16_t>(base + i));
      all = fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
      if (fd >= 0) fds.push_back(fd);
    }
    for (int fd : fds) ::close(fd);
    if (all) return base;
  }
  return -1;
}

std::vector<xdr::WireService> Services(const std::string& kernel, const std::string& role,
                                       const std::string& secret = "") {
  auto dir = kernel::List(kernel, secret, 5000);
  std::vector<xdr::WireService> out;
  if (!dir.ok()) return out;
  for (const auto& e : dir->entries) {
    if (e.service == role) out.push_back(e);
  }
  return out;
}

// The three kernels of a job: every one lists all three; a render brokered through one of them
// uses a server on each and equals the local render.
void CheckOneEnvironment(const TempDir& dir, const std::vector<std::string>& kernels, const std::string& secret = "",
                         const std::vector<std::string>& secret_args = {}) {
  REQUIRE(kernels.size() == 3);
  for (const auto& k : kernels) {
    INFO("kernel " << k);
    CHECK(test::Eventually([&] { return Services(k, "kernel", secret).size() == 3; }));
  }
  std::vector<std::string> ls_args = {"ls", "--kernel", kernels[2]};
  ls_args.insert(ls_args.end(), secret_args.begin(), secret_args.end());
  auto ls = test::RunShastra(ls_args);
  REQUIRE(ls.exit_code == 0);
  for (const auto& k : kernels) CHECK_THAT(ls.out, Catch::Contains(k));
  REQUIRE(test::RunShastra({"phantom", "--size", "40x40x24", "-o", dir.file("p.nrrd")}).exit_code == 0);
  const std::vector<std::string> view = {"--size", "80x64", "--azimuth", "20"};
  std::vector<std::string> local = {"render", dir.file("p.nrrd"), "-o", dir.file("local.png")};
  local.insert(local.end(), view.begin(), view.end());
  REQUIRE(test::RunShastra(local).exit_code == 0);
  std::vector<std::string> brokered = {"render",   dir.file("p.nrrd"), "-o",         dir.file("job.png"), "--kernel",
                                       kernels[0], "--nservers",       "3",          "--partition",      "equal:16"};
  brokered.insert(brokered.end(), view.begin(), view.end());
  brokered.insert(brokered.end(), secret_args.begin(), secret_args.end());
  auto r = test::RunShastra(brokered);
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("on 3 servers"));
  CHECK(test::ReadFileBytes(dir.file("job.png")) == test::ReadFileBytes(dir.file("local.png")));
  std::set<std::string> hosts;
  for (const auto& e : Services(kernels[0], "renderd", secret)) hosts.insert(e.kernel);
  CHECK(hosts.size() == 3);  // one server on each kernel: equal hosts, least loaded first
}

// The pids of a job's kernels and of the servers they spawned, as `kernel` lists them.
std::vector<int> JobPids(const std::string& kernel) {
  std::vector<int> pids;
  for (const char* role : {"kernel", "renderd"}) {
    for (const auto& e : Services(kernel, role)) pids.push_back(static_cast<int>(e.pid));
  }
  return pids;
}

bool AllGone(const std::vector<int>& pids) {
  return test::Eventually([&] { return std::none_of(pids.begin(), pids.end(), [](int pid) { return ::kill(pid, 0) == 0; }); });
}

// A job's shared secret file (mode 600) in `dir`; its secret in *secret.
std::string JobSecret(const TempDir& dir, std::string* secret) {
  const std::string file = dir.file("secret");
  test::WriteFile(file, "one job, one secret, 0123456789\n");
  ::chmod(file.c_str(), 0600);
  *secret = xdr::ReadSecretFile(file).value();
  return file;
}

std::vector<std::string> StartJob(Process* job, const TempDir& dir, const std::vector<std::string>& extra) {
  const std::string mpiexec = FindProgram("mpiexec");
  const std::vector<std::string> prefix = {"/usr/bin/env", "OMPI_ALLOW_RUN_AS_ROOT=1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1",
                                           "OMPI_MCA_btl=self,tcp", mpiexec, "--oversubscribe", "-n", "3"};
  std::vector<std::string> args = {"kernel", "--listen", "127.0.0.1:0", "--peers-from", "mpi",
                                   "--heartbeat-ms", "200", "--renderd-threads", "1"};
  args.insert(args.end(), extra.begin(), extra.end());
  std::vector<std::string> kernels;
  std::string line = job->Start(args, "kernel listening on ", dir.file("job.log"), prefix);
  while (!line.empty()) {
    kernels.push_back(line.substr(line.rfind(' ') + 1));
    if (kernels.size() == 3) break;
    line = job->WaitLine("kernel listening on ", 30000);
  }
  INFO(test::ReadFileBytes(dir.file("job.log")));
  REQUIRE(kernels.size() == 3);
  return kernels;
}

TEST_CASE("mpiexec -n 3 shastra kernel --peers-from mpi: one environment through PMIx, a brokered render over it",
          "[kernel][launch][integration]") {
  if (FindProgram("mpiexec").empty()) {
    test::Skip("mpiexec is not installed (scripts/deps.sh installs openmpi-bin)");
    return;
  }
  TempDir dir;
  Process job;
  const auto kernels = StartJob(&job, dir, {});
  CheckOneEnvironment(dir, kernels);
  const std::string log = test::ReadFileBytes(dir.file("job.log"));
  CHECK_THAT(log, Catch::Contains("rank 0 of 3 (mpi job") && Catch::Contains("through PMIx: the first") &&
                      Catch::Contains("rank 2 of 3") && Catch::Contains("through PMIx: peering with 127.0.0.1:"));
  // Stopping the job stops every kernel and the servers they spawned.
  const std::vector<int> pids = JobPids(kernels[0]);
  REQUIRE(pids.size() == 6);
  job.Kill(SIGTERM);
  CHECK(AllGone(pids));
}

TEST_CASE("mpiexec with --rendezvous DIR: the job meets through files there, removed when it stops",
          "[kernel][launch][integration]") {
  if (FindProgram("mpiexec").empty()) {
    test::Skip("mpiexec is not installed (scripts/deps.sh installs openmpi-bin)");
    return;
  }
  TempDir dir;
  const std::string meet = dir.file("meet");
  REQUIRE(::mkdir(meet.c_str(), 0700) == 0);
  Process job;
  const auto kernels = StartJob(&job, dir, {"--rendezvous", meet});
  size_t files = 0;
  for (const auto& d : std::filesystem::directory_iterator(meet)) {
    for (const auto& f : std::filesystem::directory_iterator(d.path())) files += f.path().filename().string().rfind("rank-", 0) == 0;
  }
  CHECK(files == 3);
  CheckOneEnvironment(dir, kernels);
  CHECK_THAT(test::ReadFileBytes(dir.file("job.log")), Catch::Contains("through " + meet));
  job.Kill(SIGTERM);
  CHECK(test::Eventually([&] { return std::filesystem::is_empty(meet); }));
}

TEST_CASE("srun's tasks (its variables, three kernels): by --rendezvous, and by the nodelist with a secret",
          "[kernel][launch][integration]") {
  TempDir dir;
  auto launch = [&](Process* p, uint32_t rank, const std::string& listen, const std::vector<std::string>& extra) {
    std::vector<std::string> prefix = {"/usr/bin/env"};
    for (const auto& [k, v] : SrunTask(rank)) prefix.push_back(k + "=" + v);
    std::vector<std::string> args = {"kernel", "--listen", listen, "--peers-from", "slurm", "--heartbeat-ms", "200",
                                     "--renderd-threads", "1"};
    args.insert(args.end(), extra.begin(), extra.end());
    REQUIRE(p->Launch(args, dir.file("k" + std::to_string(rank) + ".log"), prefix));
  };
  auto ready = [&](Process* p, uint32_t rank) {
    const std::string line = p->WaitLine("kernel listening on ");
    INFO(test::ReadFileBytes(dir.file("k" + std::to_string(rank) + ".log")));
    REQUIRE(!line.empty());
    return line.substr(line.rfind(' ') + 1);
  };
  auto start = [&](Process* p, uint32_t rank, const std::string& listen, const std::vector<std::string>& extra) {
    launch(p, rank, listen, extra);
    return ready(p, rank);
  };
  SECTION("--rendezvous: ports of their own, no secret needed") {
    const std::string meet = dir.file("meet");
    REQUIRE(::mkdir(meet.c_str(), 0700) == 0);
    Process a, b, c;
    // Started in reverse order: a task is ready once the lower ranks' names have come.
    launch(&c, 2, "127.0.0.1:0", {"--rendezvous", meet});
    launch(&b, 1, "127.0.0.1:0", {"--rendezvous", meet});
    launch(&a, 0, "127.0.0.1:0", {"--rendezvous", meet});
    const std::string k0 = ready(&a, 0), k1 = ready(&b, 1), k2 = ready(&c, 2);
    CheckOneEnvironment(dir, {k0, k1, k2});
    CHECK_THAT(test::ReadFileBytes(dir.file("k2.log")), Catch::Contains("rank 2 of 3 (slurm job 4242.0) through " + meet));
  }
  SECTION("by the nodelist: rank 0 on the first node at the --listen port, the others at port + SLURM_LOCALID") {
    std::string secret;
    const std::string secret_file = JobSecret(dir, &secret);
    const int base = FreePorts(3);  // rank 0 there, the others at base + SLURM_LOCALID
    REQUIRE(base > 0);
    const std::string listen = "127.0.0.1:" + std::to_string(base);
    Process a, b, c;
    const std::string k0 = start(&a, 0, listen, {"--secret-file", secret_file});
    CHECK(k0 == listen);
    const std::string k1 = start(&b, 1, listen, {"--secret-file", secret_file});
    const std::string k2 = start(&c, 2, listen, {"--secret-file", secret_file});
    CHECK(k1 == "127.0.0.1:" + std::to_string(base + 1));
    CHECK(k2 == "127.0.0.1:" + std::to_string(base + 2));
    CheckOneEnvironment(dir, {k0, k1, k2}, secret, {"--secret-file", secret_file});
    CHECK_THAT(test::ReadFileBytes(dir.file("k2.log")), Catch::Contains("by the nodelist: peering with " + listen));
  }
  SECTION("by the nodelist without a fixed port or a secret: refused, saying what to give") {
    auto r = test::RunShastra({"kernel", "--listen", "127.0.0.1:0", "--peers-from", "slurm"},
                              [] {
                                std::vector<std::string> prefix = {"/usr/bin/env"};
                                for (const auto& [k, v] : SrunTask(1)) prefix.push_back(k + "=" + v);
                                return prefix;
                              }());
    CHECK(r.exit_code == 2);
    CHECK_THAT(r.err, Catch::Contains("needs a fixed --listen port") && Catch::Contains("--rendezvous DIR"));
    r = test::RunShastra({"kernel", "--listen", "127.0.0.1:7999", "--peers-from", "slurm"}, [] {
      std::vector<std::string> prefix = {"/usr/bin/env"};
      for (const auto& [k, v] : SrunTask(1)) prefix.push_back(k + "=" + v);
      return prefix;
    }());
    CHECK(r.exit_code == 2);
    CHECK_THAT(r.err, Catch::Contains("needs --secret-file"));
  }
}

// Output of a shell command line (a launcher's client: sinfo, mungekey), "" when it fails.
std::string Output(const std::string& command) {
  std::string out;
  FILE* f = ::popen((command + " 2>/dev/null").c_str(), "r");
  if (!f) return out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) out.append(buf, n);
  return ::pclose(f) == 0 ? out : "";
}

// A one-node Slurm cluster of this host's own (munged, slurmctld and slurmd in a temporary
// directory, on free ports), as root; `why_not` says what is missing when it cannot start.
struct SlurmCluster {
  TempDir dir;
  Process munge, ctld, slurmd;
  std::string conf, why_not;

  std::string Env() const { return "SLURM_CONF=" + conf; }
  static std::string Sbin(const char* tool) {
    const std::string p = FindProgram(tool);
    return p.empty() ? std::string("/usr/sbin/") + tool : p;
  }
  // Cancels every job (slurmstepd then stops their tasks: SIGTERM, as on a real cluster) and waits
  // until none is left, so that nothing outlives the cluster.
  bool CancelAll() {
    if (conf.empty()) return true;
    std::system((Env() + " " + Sbin("scancel") + " --user=root >/dev/null 2>&1").c_str());
    return test::Eventually([&] { return Output(Env() + " " + Sbin("squeue") + " -h -o %i").empty(); }, 30);
  }
  ~SlurmCluster() { CancelAll(); }

  bool Start() {
    for (const char* tool : {"munged", "mungekey", "slurmctld", "slurmd", "srun", "sinfo", "squeue", "scancel"}) {
      if (FindProgram(tool).empty() && ::access((std::string("/usr/sbin/") + tool).c_str(), X_OK) != 0) {
        why_not = std::string(tool) + " is not installed (scripts/deps.sh installs slurmctld, slurmd, slurm-client, munge)";
        return false;
      }
    }
    if (::geteuid() != 0) {
      why_not = "slurmd needs root here";
      return false;
    }
    auto sbin = [](const char* tool) { return Sbin(tool); };
    const std::string key = dir.file("munge.key"), sock = dir.file("munge.sock");
    if (std::system((sbin("mungekey") + " -c -k " + key + " >/dev/null 2>&1").c_str()) != 0) {
      why_not = "mungekey could not create a key";
      return false;
    }
    ::chmod(key.c_str(), 0600);
    REQUIRE(munge.LaunchProgram({sbin("munged"), "-F", "--force", "--key-file=" + key, "--socket=" + sock,
                                 "--pid-file=" + dir.file("munged.pid"), "--log-file=" + dir.file("munged.log"),
                                 "--seed-file=" + dir.file("munge.seed")},
                                dir.file("munged.out")));
    if (!test::Eventually([&] { return ::access(sock.c_str(), F_OK) == 0; })) {
      why_not = "munged did not start: " + test::ReadFileBytes(dir.file("munged.log"));
      return false;
    }
    for (const char* d : {"state", "spool"}) ::mkdir(dir.file(d).c_str(), 0700);
    conf = dir.file("slurm.conf");
    const int ports = FreePorts(2);  // slurmctld's, then slurmd's
    REQUIRE(ports > 0);
    test::WriteFile(conf, "ClusterName=shastratest\nSlurmctldHost=localhost(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n"
                          "SlurmctldPort=" + std::to_string(ports) + "\nSlurmdPort=" + std::to_string(ports + 1) +
                          "\nAuthType=auth/munge\nAuthInfo=socket=" + sock + "\nCredType=cred/munge\n"
                          "StateSaveLocation=" + dir.file("state") + "\nSlurmdSpoolDir=" + dir.file("spool") +
                          "\nSlurmctldPidFile=" + dir.file("ctld.pid") + "\nSlurmdPidFile=" + dir.file("slurmd.pid") +
                          "\nSlurmctldLogFile=" + dir.file("ctld.log") + "\nSlurmdLogFile=" + dir.file("slurmd.log") +
                          "\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nJobAcctGatherType=jobacct_gather/none\n"
                          "AccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/none\nMpiDefault=none\n"
                          "SchedulerType=sched/builtin\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n"
                          "ReturnToService=2\nNodeName=localhost NodeAddr=127.0.0.1 CPUs=" +
                          std::to_string(std::max(1u, std::thread::hardware_concurrency())) + " State=UNKNOWN\n"
                          "PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE\n");
    REQUIRE(ctld.LaunchProgram({sbin("slurmctld"), "-D", "-i", "-f", conf}, dir.file("ctld.out")));
    REQUIRE(slurmd.LaunchProgram({sbin("slurmd"), "-D", "-N", "localhost", "-f", conf}, dir.file("slurmd.out")));
    // Ready when the node is idle (each poll asks slurmctld).
    if (!test::Eventually([&] { return Output(Env() + " " + sbin("sinfo") + " -h -o %T").rfind("idle", 0) == 0; }, 30)) {
      why_not = "the node did not come up: " + test::ReadFileBytes(dir.file("ctld.log")).substr(0, 2000) +
                test::ReadFileBytes(dir.file("slurmd.log")).substr(0, 2000);
      return false;
    }
    return true;
  }
};

TEST_CASE("A real Slurm job: srun -n 3 shastra kernel --peers-from slurm forms one environment, by --rendezvous "
          "and by the nodelist",
          "[kernel][launch][integration][slurm]") {
  SlurmCluster slurm;
  if (!slurm.Start()) {
    test::Skip("no Slurm cluster here (" + slurm.why_not + "): its environment parsing is checked above");
    return;
  }
  TempDir dir;
  const std::string srun = FindProgram("srun");
  auto job = [&](Process* p, const std::vector<std::string>& extra, const std::string& log) {
    std::vector<std::string> prefix = {"/usr/bin/env", slurm.Env(), srun, "-n", "3", "--overcommit", "--kill-on-bad-exit=1"};
    std::vector<std::string> args = {"kernel", "--peers-from", "slurm", "--heartbeat-ms", "200", "--renderd-threads", "1"};
    args.insert(args.end(), extra.begin(), extra.end());
    std::vector<std::string> kernels;
    std::string line = p->Start(args, "kernel listening on ", dir.file(log), prefix);
    while (!line.empty()) {
      kernels.push_back(line.substr(line.rfind(' ') + 1));
      if (kernels.size() == 3) break;
      line = p->WaitLine("kernel listening on ", 30000);
    }
    INFO(test::ReadFileBytes(dir.file(log)));
    REQUIRE(kernels.size() == 3);
    return kernels;
  };
  SECTION("--rendezvous") {
    const std::string meet = dir.file("meet");
    REQUIRE(::mkdir(meet.c_str(), 0700) == 0);
    Process p;
    const auto kernels = job(&p, {"--listen", "127.0.0.1:0", "--rendezvous", meet}, "job.log");
    CheckOneEnvironment(dir, kernels);
    CHECK_THAT(test::ReadFileBytes(dir.file("job.log")), Catch::Contains("rank 2 of 3 (slurm job ") &&
                                                              Catch::Contains("through " + meet));
    // Cancelling the job stops every task, which removes its file, and the servers they spawned.
    const std::vector<int> pids = JobPids(kernels[0]);
    CHECK(pids.size() == 6);
    REQUIRE(slurm.CancelAll());
    CHECK(test::Eventually([&] { return std::filesystem::is_empty(meet); }));
    CHECK(AllGone(pids));
  }
  SECTION("by the nodelist, with a secret") {
    std::string secret;
    const std::string secret_file = JobSecret(dir, &secret);
    const int base = FreePorts(3);  // rank 0 there, the others at base + SLURM_LOCALID
    REQUIRE(base > 0);
    Process p;
    const auto kernels =
        job(&p, {"--listen", "127.0.0.1:" + std::to_string(base), "--secret-file", secret_file}, "job.log");
    CheckOneEnvironment(dir, kernels, secret, {"--secret-file", secret_file});
    CHECK_THAT(test::ReadFileBytes(dir.file("job.log")),
               Catch::Contains("by the nodelist: peering with localhost:" + std::to_string(base)));
  }
}

}  // namespace
}  // namespace shastra
