#include "kernel/launch.h"

#include <dlfcn.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <pmix.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>
#include <type_traits>

#include "xdr/conn.h"
#include "xdr/messages.h"

namespace shastra::kernel {
namespace {

constexpr size_t kMaxName = 512;  // a rendezvous record: one HOST:PORT line

// A decimal count from the first of `names` that is set; `missing` when none is, an error naming
// the variable when it is not a number.
Status ReadCount(const EnvFn& env, std::initializer_list<const char*> names, uint32_t* out, const std::string& missing) {
  for (const char* name : names) {
    const char* v = env(name);
    if (!v) continue;
    char* end = nullptr;
    errno = 0;
    const unsigned long n = std::strtoul(v, &end, 10);
    if (!*v || *end || errno || n > 0xFFFFFFFFul || v[0] == '-') {
      return InvalidArgument(std::string(name) + "=" + Quote(v, 32) + " is not a number");
    }
    *out = static_cast<uint32_t>(n);
    return Status::Ok();
  }
  return InvalidArgument(missing);
}

const char* First(const EnvFn& env, std::initializer_list<const char*> names) {
  for (const char* name : names) {
    if (const char* v = env(name); v && *v) return v;
  }
  return nullptr;
}

// A job name fit for a file name: letters, digits, '.', '_' and '-'.
bool SafeJob(const std::string& job) {
  if (job.empty() || job.size() > 128 || job[0] == '.') return false;
  for (char c : job) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '_' && c != '-') return false;
  }
  return true;
}

Status CheckName(const std::string& name, const std::string& where) {
  if (name.empty() || name.size() > xdr::kMaxNameLength) return Corrupt(where + ": no HOST:PORT name in it");
  auto split = xdr::SplitHostPort(name, where + ": the name");
  if (!split.ok()) return Corrupt(split.status().message());
  return Status::Ok();
}

}  // namespace

std::string Launch::Describe() const {
  return "rank " + std::to_string(rank) + " of " + std::to_string(size) + " (" + from + " job " + job + ")";
}

Result<Launch> LaunchFromEnv(const std::string& from, const EnvFn& env) {
  Launch l;
  l.from = from;
  l.pmix = First(env, {"PMIX_NAMESPACE"}) != nullptr;
  if (from == "slurm") {
    const std::string how = "; start it as: srun shastra kernel --peers-from slurm ...";
    SHASTRA_RETURN_IF_ERROR(ReadCount(env, {"SLURM_PROCID"}, &l.rank, "not started by srun: SLURM_PROCID is not set" + how));
    SHASTRA_RETURN_IF_ERROR(ReadCount(env, {"SLURM_STEP_NUM_TASKS", "SLURM_NTASKS", "SLURM_NPROCS"}, &l.size,
                                      "not started by srun: SLURM_NTASKS is not set" + how));
    if (env("SLURM_LOCALID")) SHASTRA_RETURN_IF_ERROR(ReadCount(env, {"SLURM_LOCALID"}, &l.local_id, ""));
    const char* job = First(env, {"SLURM_JOB_ID", "SLURM_JOBID"});
    if (!job) return InvalidArgument("not started by srun: SLURM_JOB_ID is not set" + how);
    l.job = job;
    if (const char* step = First(env, {"SLURM_STEP_ID", "SLURM_STEPID"})) l.job += std::string(".") + step;
    const char* nodes = First(env, {"SLURM_STEP_NODELIST", "SLURM_JOB_NODELIST", "SLURM_NODELIST"});
    if (!nodes) return InvalidArgument("not started by srun: SLURM_STEP_NODELIST is not set" + how);
    auto list = ExpandHostList(nodes);
    if (!list.ok()) return InvalidArgument("SLURM_STEP_NODELIST: " + list.status().message());
    l.nodes = std::move(list.value());
  } else if (from == "mpi") {
    const std::string how = "; start it as: mpiexec -n N shastra kernel --peers-from mpi ...";
    SHASTRA_RETURN_IF_ERROR(ReadCount(env, {"OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"}, &l.rank,
                                      "not started by an MPI launcher: OMPI_COMM_WORLD_RANK (or PMI_RANK) is not set" + how));
    SHASTRA_RETURN_IF_ERROR(ReadCount(env, {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE"}, &l.size,
                                      "not started by an MPI launcher: OMPI_COMM_WORLD_SIZE (or PMI_SIZE) is not set" + how));
    for (const char* name : {"OMPI_COMM_WORLD_LOCAL_RANK", "MPI_LOCALRANKID", "PMI_LOCAL_RANK"}) {
      if (env(name)) {
        SHASTRA_RETURN_IF_ERROR(ReadCount(env, {name}, &l.local_id, ""));
        break;
      }
    }
    const char* job = First(env, {"PMIX_NAMESPACE", "OMPI_MCA_ess_base_jobid", "PMI_KVSNAME"});
    if (!job) return InvalidArgument("the MPI launcher names no job (PMIX_NAMESPACE, OMPI_MCA_ess_base_jobid or PMI_KVSNAME)" + how);
    l.job = job;
  } else {
    return InvalidArgument("--peers-from " + Quote(from, 32) + ": give mpi (mpiexec, mpirun) or slurm (srun)");
  }
  if (l.size == 0 || l.rank >= l.size) {
    return InvalidArgument(l.Describe() + ": the rank must be below the number of tasks");
  }
  if (l.size > xdr::kMaxPeers + 1) {
    return InvalidArgument(std::to_string(l.size) + " tasks: an environment holds at most " +
                           std::to_string(xdr::kMaxPeers + 1) + " kernels (one per host); start fewer tasks, one per node");
  }
  if (!SafeJob(l.job)) {
    // Only names the rendezvous directory: an unfit name becomes its FNV-1a hash, the same in
    // every task and different for another job (never one shared directory for all of them).
    uint64_t h = 14695981039346656037ull;
    for (unsigned char c : l.job) h = (h ^ c) * 1099511628211ull;
    char hex[24];
    std::snprintf(hex, sizeof hex, "job-%016llx", static_cast<unsigned long long>(h));
    l.job = hex;
  }
  return l;
}

Result<std::vector<std::string>> ExpandHostList(const std::string& list, size_t max) {
  // Split at the commas outside brackets.
  std::vector<std::string> items;
  std::string item;
  int depth = 0;
  for (char c : list) {
    if (c == '[') ++depth;
    if (c == ']') --depth;
    if (depth < 0 || depth > 1) return InvalidArgument(Quote(list, 64) + ": unbalanced or nested brackets");
    if (c == ',' && depth == 0) {
      items.push_back(item);
      item.clear();
    } else {
      item += c;
    }
  }
  if (depth != 0) return InvalidArgument(Quote(list, 64) + ": a '[' is not closed");
  items.push_back(item);
  std::vector<std::string> out;
  for (const std::string& it : items) {
    if (it.empty()) return InvalidArgument(Quote(list, 64) + ": an empty host name");
    // Expand bracket groups left to right: every prefix so far times each value of the group.
    std::vector<std::string> partial = {""};
    size_t at = 0;
    while (at < it.size()) {
      const size_t open = it.find('[', at);
      const std::string text = it.substr(at, open == std::string::npos ? std::string::npos : open - at);
      for (auto& p : partial) p += text;
      if (open == std::string::npos) break;
      const size_t close = it.find(']', open);
      const std::string ranges = it.substr(open + 1, close - open - 1);
      std::vector<std::string> values;
      size_t from = 0;
      while (from <= ranges.size()) {
        const size_t comma = ranges.find(',', from);
        const std::string r = ranges.substr(from, comma == std::string::npos ? std::string::npos : comma - from);
        const size_t dash = r.find('-');
        const std::string lo = r.substr(0, dash), hi = dash == std::string::npos ? lo : r.substr(dash + 1);
        auto digits = [](const std::string& s) {
          return !s.empty() && s.size() <= 9 && s.find_first_not_of("0123456789") == std::string::npos;
        };
        if (!digits(lo) || !digits(hi)) return InvalidArgument(Quote(list, 64) + ": " + Quote(r, 32) + " is not N or N-M");
        const long a = std::stol(lo), b = std::stol(hi);
        if (b < a) return InvalidArgument(Quote(list, 64) + ": the range " + Quote(r, 32) + " runs backwards");
        if (static_cast<size_t>(b - a + 1) > max) return InvalidArgument(Quote(list, 64) + ": more than " + std::to_string(max) + " hosts");
        for (long v = a; v <= b; ++v) {
          std::string s = std::to_string(v);
          if (s.size() < lo.size()) s.insert(0, lo.size() - s.size(), '0');  // "01-03": the width of the first
          values.push_back(s);
        }
        if (comma == std::string::npos) break;
        from = comma + 1;
      }
      if (partial.size() * values.size() > max) return InvalidArgument(Quote(list, 64) + ": more than " + std::to_string(max) + " hosts");
      std::vector<std::string> next;
      for (const auto& p : partial) {
        for (const auto& v : values) next.push_back(p + v);
      }
      partial = std::move(next);
      at = close + 1;
    }
    for (auto& p : partial) {
      if (out.size() >= max) return InvalidArgument(Quote(list, 64) + ": more than " + std::to_string(max) + " hosts");
      out.push_back(std::move(p));
    }
  }
  return out;
}

std::string RendezvousFile(const Launch& launch, const std::string& dir) {
  return dir + "/shastra-" + launch.job + "/rank-" + std::to_string(launch.rank);
}

Result<std::vector<std::string>> ExchangeFiles(const Launch& launch, const std::string& dir, const std::string& self,
                                               int timeout_ms, const std::function<void(const std::string&)>& log) {
  struct stat st;
  if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
    return NotFound("--rendezvous " + Quote(dir) + " is not a directory; give one that every task sees (a shared file system)");
  }
  if (!SafeJob(launch.job)) return InvalidArgument("the launcher's job name " + Quote(launch.job, 64) + " cannot name a file");
  const std::string job_dir = dir + "/shastra-" + launch.job;
  if (::mkdir(job_dir.c_str(), 0700) != 0 && errno != EEXIST) {
    return IoError("cannot create " + job_dir + ": " + std::strerror(errno) + "; give a --rendezvous directory you may write");
  }
  // Written whole, then renamed: a reader sees the old file, none, or this one.
  const std::string mine = RendezvousFile(launch, dir), tmp = mine + ".tmp" + std::to_string(::getpid());
  {
    const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    const std::string line = self + "\n";
    const bool ok = fd >= 0 && ::write(fd, line.data(), line.size()) == static_cast<ssize_t>(line.size());
    if (fd >= 0) ::close(fd);
    if (!ok || ::rename(tmp.c_str(), mine.c_str()) != 0) {
      ::unlink(tmp.c_str());
      return IoError("cannot write " + mine + ": " + std::strerror(errno));
    }
  }
  std::vector<std::string> names(launch.rank);
  uint32_t have = 0;
  const auto start = std::chrono::steady_clock::now();
  bool said = false;
  while (have < launch.rank) {
    for (uint32_t r = 0; r < launch.rank; ++r) {
      if (!names[r].empty()) continue;
      const std::string path = job_dir + "/rank-" + std::to_string(r);
      const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
      if (fd < 0) continue;
      char buf[kMaxName + 1];
      const ssize_t n = ::read(fd, buf, sizeof buf);
      ::close(fd);
      if (n <= 0) continue;
      std::string text(buf, static_cast<size_t>(n));
      if (text.size() > kMaxName || text.back() != '\n') return Corrupt(path + ": not one HOST:PORT line");
      text.pop_back();
      SHASTRA_RETURN_IF_ERROR(CheckName(text, path));
      names[r] = text;
      ++have;
    }
    if (have == launch.rank) break;
    const auto waited = std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() - start);
    if (waited.count() >= timeout_ms) {
      return IoError("rendezvous in " + job_dir + ": " + std::to_string(have) + " of the " + std::to_string(launch.rank) +
                     " lower ranks wrote their names within " + std::to_string(timeout_ms / 1000) +
                     " s; did every task start, and do they all see --rendezvous " + dir + "?");
    }
    if (!said && waited.count() >= 5000 && log) {
      log("waiting in " + job_dir + " for the lower ranks' names (" + std::to_string(have) + " of " +
          std::to_string(launch.rank) + ")");
      said = true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // a shared file system has no change notices
  }
  return names;
}

namespace {

// libpmix, loaded when first needed (a kernel not started by an MPI launcher never maps it).
struct Pmix {
  decltype(&PMIx_Init) init = nullptr;
  decltype(&PMIx_Finalize) finalize = nullptr;
  decltype(&PMIx_Put) put = nullptr;
  decltype(&PMIx_Commit) commit = nullptr;
  decltype(&PMIx_Fence) fence = nullptr;
  decltype(&PMIx_Get) get = nullptr;
  decltype(&PMIx_Error_string) error = nullptr;
  decltype(&PMIx_Value_destruct) destruct = nullptr;
  std::string failure;
};

const Pmix& LoadPmix() {
  static const Pmix pmix = [] {
    Pmix p;
    void* lib = ::dlopen("libpmix.so.2", RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
      p.failure = std::string("cannot load libpmix.so.2 (") + ::dlerror() + "); install libpmix2, or give --rendezvous DIR";
      return p;
    }
    auto sym = [&](auto* fn, const char* name) {
      *fn = reinterpret_cast<std::remove_pointer_t<decltype(fn)>>(::dlsym(lib, name));
      if (!*fn && p.failure.empty()) p.failure = std::string("libpmix.so.2 has no ") + name;
    };
    sym(&p.init, "PMIx_Init");
    sym(&p.finalize, "PMIx_Finalize");
    sym(&p.put, "PMIx_Put");
    sym(&p.commit, "PMIx_Commit");
    sym(&p.fence, "PMIx_Fence");
    sym(&p.get, "PMIx_Get");
    sym(&p.error, "PMIx_Error_string");
    sym(&p.destruct, "PMIx_Value_destruct");
    return p;
  }();
  return pmix;
}

void LoadInfo(pmix_info_t* info, const char* key) {
  std::memset(info, 0, sizeof *info);
  std::strncpy(info->key, key, PMIX_MAX_KEYLEN);
}

}  // namespace

Result<std::vector<std::string>> ExchangePmix(const Launch& launch, const std::string& self, int timeout_ms) {
  if (!launch.pmix) {
    return InvalidArgument("the launcher runs no PMIx server (PMIX_NAMESPACE is not set); give --rendezvous DIR "
                           "(a directory every task sees)");
  }
  const Pmix& p = LoadPmix();
  if (!p.failure.empty()) return IoError(p.failure);
  pmix_proc_t me;
  std::memset(&me, 0, sizeof me);
  pmix_status_t rc = p.init(&me, nullptr, 0);
  if (rc != PMIX_SUCCESS) return IoError(std::string("PMIx_Init: ") + p.error(rc) + "; give --rendezvous DIR instead");
  auto fail = [&](const std::string& what) {
    p.finalize(nullptr, 0);
    return IoError(what + "; give --rendezvous DIR instead");
  };
  if (me.rank != launch.rank) {
    return fail("PMIx says rank " + std::to_string(me.rank) + ", the environment " + std::to_string(launch.rank));
  }
  static constexpr char kKey[] = "shastra.kernel";
  pmix_value_t value;
  std::memset(&value, 0, sizeof value);
  value.type = PMIX_STRING;
  std::string copy = self;
  value.data.string = copy.data();
  if ((rc = p.put(PMIX_GLOBAL, kKey, &value)) != PMIX_SUCCESS) return fail(std::string("PMIx_Put: ") + p.error(rc));
  if ((rc = p.commit()) != PMIX_SUCCESS) return fail(std::string("PMIx_Commit: ") + p.error(rc));
  pmix_info_t info[2];
  LoadInfo(&info[0], PMIX_COLLECT_DATA);
  info[0].value.type = PMIX_BOOL;
  info[0].value.data.flag = true;
  LoadInfo(&info[1], PMIX_TIMEOUT);
  info[1].value.type = PMIX_INT;
  info[1].value.data.integer = std::max(1, timeout_ms / 1000);
  if ((rc = p.fence(nullptr, 0, info, 2)) != PMIX_SUCCESS) {
    return fail(std::string("PMIx_Fence (waiting for every task): ") + p.error(rc));
  }
  std::vector<std::string> names;
  for (uint32_t r = 0; r < launch.rank; ++r) {
    pmix_proc_t other;
    std::memset(&other, 0, sizeof other);
    std::memcpy(other.nspace, me.nspace, sizeof other.nspace);
    other.rank = r;
    pmix_value_t* got = nullptr;
    rc = p.get(&other, kKey, &info[1], 1, &got);
    if (rc != PMIX_SUCCESS || !got) return fail("PMIx_Get of rank " + std::to_string(r) + ": " + p.error(rc));
    std::string name = got->type == PMIX_STRING && got->data.string ? std::string(got->data.string).substr(0, kMaxName + 1) : "";
    p.destruct(got);
    std::free(got);
    if (Status st = CheckName(name, "rank " + std::to_string(r) + "'s PMIx record"); !st.ok()) return fail(st.message());
    names.push_back(name);
  }
  p.finalize(nullptr, 0);
  return names;
}

}  // namespace shastra::kernel
