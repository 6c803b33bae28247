// The README's shell blocks, run as a new user would on one host: in order, in a scratch
// directory, with ../shared/data where it is present and phantoms in its place where not.
#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "tests/test_util.h"

namespace shastra {
namespace {

using test::TempDir;

struct Block {
  int number = 0;
  std::vector<std::string> lines;  // continuation lines joined, comments cut
};

std::vector<Block> ShellBlocks(const std::string& readme) {
  std::vector<Block> out;
  std::istringstream in(readme);
  std::string line, pending;
  bool inside = false;
  int number = 0;
  while (std::getline(in, line)) {
    if (!inside && line.rfind("```sh", 0) == 0) {
      inside = true;
      out.push_back({++number, {}});
      continue;
    }
    if (inside && line.rfind("```", 0) == 0) {
      inside = false;
      continue;
    }
    if (!inside) continue;
    if (const size_t hash = line.find(" #"); hash != std::string::npos) line.resize(hash);
    while (!line.empty() && line.back() == ' ') line.pop_back();
    if (!line.empty() && line.back() == '\\') {
      line.pop_back();
      pending += line + " ";
      continue;
    }
    line = pending + line;
    pending.clear();
    if (line.find_first_not_of(' ') == std::string::npos || line[line.find_first_not_of(' ')] == '#') continue;
    out.back().lines.push_back(line);
  }
  return out;
}

// Why a block is an illustration this test does not run ("" when it runs): the build itself,
// other hosts' prompts, a cluster's launcher, or POLY's own language.
std::string Skipped(const Block& b) {
  for (const std::string& l : b.lines) {
    if (l.rfind("make ", 0) == 0) return "the build itself (make demo and make test run in CI)";
    const size_t dollar = l.find("$ ");
    if (dollar != std::string::npos && l.find(' ') > dollar) return "a command for another host (" + l.substr(0, dollar + 1) + ")";
    if (l.rfind("mpiexec ", 0) == 0 || l.rfind("srun ", 0) == 0) return "a cluster launcher";
  }
  return b.lines.empty() || b.lines[0].rfind("shastra ", 0) != 0 ? "not shell commands" : "";
}

void Replace(std::string* s, const std::string& from, const std::string& to) {
  for (size_t at = s->find(from); at != std::string::npos; at = s->find(from, at + to.size())) s->replace(at, from.size(), to);
}

TEST_CASE("The README's shell blocks run as written, in order, on one host with daemons on ephemeral ports",
          "[readme][cli][integration]") {
  std::ifstream f("README.md");
  REQUIRE(f.good());
  std::stringstream all;
  all << f.rdbuf();
  const std::vector<Block> blocks = ShellBlocks(all.str());
  TempDir dir;
  const std::string work = dir.file("work");
  REQUIRE(std::system(("mkdir -p " + work + " " + dir.file("shared")).c_str()) == 0);
  // ../shared/data: the real scans, or phantoms under their names.
  const std::string data = test::SharedDataDir();
  if (!data.empty()) {
    char at[4096];
    REQUIRE(::realpath(data.c_str(), at) != nullptr);
    REQUIRE(::symlink(at, dir.file("shared/data").c_str()) == 0);
  } else {
    REQUIRE(::mkdir(dir.file("shared/data").c_str(), 0755) == 0);
    for (const char* name : {"CThead", "InVesalius_Cranium"}) {
      REQUIRE(test::RunShastra({"phantom", "--size", "128x128x64", "--type", "i16", "-o",
                                dir.file("shared/data/" + std::string(name) + ".nhdr")}).exit_code == 0);
    }
  }
  // `shastra` on the PATH is the binary under test.
  REQUIRE(::mkdir(dir.file("bin").c_str(), 0755) == 0);
  char real[4096];
  REQUIRE(::realpath(test::ShastraBinary().c_str(), real) != nullptr);
  REQUIRE(::symlink(real, dir.file("bin/shastra").c_str()) == 0);
  const std::string path_env = "PATH=" + dir.file("bin") + ":/usr/bin:/bin";

  std::vector<std::unique_ptr<test::Process>> daemons;
  std::vector<std::pair<std::string, std::string>> addresses;  // as the README gives them -> as bound
  int ran = 0;
  for (const Block& b : blocks) {
    const std::string why = Skipped(b);
    if (!why.empty()) {
      WARN("README block " << b.number << " not run: " << why);
      continue;
    }
    ++ran;
    for (std::string line : b.lines) {
      INFO("README block " << b.number << ": " << line);
      for (const auto& [from, to] : addresses) Replace(&line, from, to);
      if (line.back() == '&') {
        // A daemon: started here on an ephemeral port; later lines use the port it bound.
        line.pop_back();
        std::istringstream words(line);
        std::vector<std::string> w;
        for (std::string x; words >> x;) w.push_back(x);
        REQUIRE(w.size() >= 4);
        REQUIRE(w[0] == "shastra");
        std::string given;
        for (size_t i = 1; i + 1 < w.size(); ++i) {
          if (w[i] == "--listen") given = w[i + 1], w[i + 1] = "127.0.0.1:0";
        }
        REQUIRE(!given.empty());
        std::string command = "cd " + work + " && exec env " + path_env + " shastra";
        for (size_t i = 1; i < w.size(); ++i) command += " " + w[i];
        daemons.push_back(std::make_unique<test::Process>());
        REQUIRE(daemons.back()->LaunchProgram({"/bin/bash", "-c", command}, dir.file("daemon.log")));
        const std::string ready = daemons.back()->WaitLine(w[1] + " listening on ");
        REQUIRE(!ready.empty());
        addresses.emplace_back(given, ready.substr(ready.rfind(' ') + 1));
        continue;
      }
      const std::string out = dir.file("out.txt");
      const int rc = std::system(("cd " + work + " && env " + path_env + " timeout 300 bash -c '" + line + "' > " + out +
                                  " 2>&1").c_str());
      INFO(test::ReadFileBytes(out));
      CHECK(rc == 0);
    }
  }
  CHECK(ran >= 2);  // the single-host examples
  // What they wrote is there: the images of the second block and the distributed frames.
  for (const char* file : {"skull.png", "head.png", "brain.png", "frames-035.png", "cells.png", "spin-23.png"}) {
    INFO(file);
    CHECK(::access((work + "/" + file).c_str(), R_OK) == 0);
  }
}

}  // namespace
}  // namespace shastra
