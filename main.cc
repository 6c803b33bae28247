// shastra: one binary, many roles. This file only dispatches on the first argument.
#include <cstdio>
#include <cstring>
#include <string>

#include "tools/tools.h"

namespace {

void PrintUsage(FILE* out) {
  std::fprintf(out,
               "usage: shastra ROLE|TOOL [options]\n\n"
               "SHASTRA: distributed and collaborative volume visualization.\n\n");
  for (const auto& t : shastra::AllTools()) {
    if (!t.hidden) std::fprintf(out, "  %-10s %s\n", t.name, t.summary);
  }
  std::fprintf(out,
               "\nRun 'shastra TOOL --help' for a tool's options; 'man shastra' for the tour (before 'make install',\n"
               "in the source tree: man -l man/shastra.1).\n"
               "Exit status: 0 success, 1 failure, 2 bad usage.\n");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    PrintUsage(stderr);
    return shastra::kExitUsage;
  }
  std::string name = argv[1];
  if (name == "--help" || name == "-h" || name == "help") {
    PrintUsage(stdout);
    return shastra::kExitOk;
  }
  if (name == "--version") {
    std::printf("shastra 0.1\n");
    return shastra::kExitOk;
  }
  std::vector<std::string> names;
  for (const auto& t : shastra::AllTools()) {
    if (name == t.name) return t.run(argc - 1, argv + 1);
    if (!t.hidden) names.push_back(t.name);
  }
  std::string hint = shastra::Closest(name, names);
  std::fprintf(stderr, "shastra: error: unknown role or tool '%s'%s\n  (run 'shastra --help' for the list)\n",
               name.c_str(), hint.empty() ? "" : ("; did you mean '" + hint + "'?").c_str());
  return shastra::kExitUsage;
}
