// `shastra poly`: the POLY client. The Motif GUI when there is a display (poly/gui/gui.h); with
// --ascii the ASCII interface reads one command per line (stdin or --script) and prints one
// result line per command.
#include <fcntl.h>
#include <poll.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <string>

#include "base/malloc_tuning.h"
#include "kernel/kernel.h"
#include "poly/commands.h"
#include "poly/engine.h"
#include "poly/gui/gui.h"
#include "poly/network.h"
#include "tools/tools.h"
#include "xdr/conn.h"

namespace shastra {

int RunPoly(int argc, char** argv) {
  KeepFrameBuffers();
  static const ToolSpec kSpec = {
      "poly", "[--ascii] [--script FILE] [--user NAME] [--kernel HOST:PORT] [--secret-file F] [--echo] [--position +X+Y] [--data-root DIR]...",
      "POLY, the SHASTRA client: load volumes, set views, render. With --ascii it reads one\n"
      "command per line from standard input (or --script FILE) and prints one result line per\n"
      "command, 'ok ...' or 'error: ...'; 'help' lists the commands (man shastra-poly). With\n"
      "--kernel it registers in the kernel's directory under --user, so others can find it.\n"
      "A volume path someone else in a session set is opened only under a --data-root, or\n"
      "after you agree ('allow volume NAME'; in the GUI, a dialog); your own are opened as typed.",
      {
          {"ascii", nullptr, "the ASCII interface; without it, the Motif GUI (which needs DISPLAY)"},
          {"script", "FILE", "read the commands from FILE instead of standard input"},
          {"user", "NAME", "the user's name (default: $USER)"},
          {"kernel", "HOST:PORT", "register this POLY in that kernel's directory"},
          {"secret-file", "F", "the kernel's shared secret"},
          {"echo", nullptr, "print each command before its result (for transcripts)"},
          {"position", "+X+Y", "GUI: where the main window goes on the screen"},
          {"data-root", "DIR", "open volume paths others set when they lie under DIR (again for more)", true},
      },
      0, 0};
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  if (args.has("secret-file") && !args.has("kernel")) return UsageError("poly", "--secret-file is for --kernel HOST:PORT");
  const char* env_user = std::getenv("USER");
  const std::string user = args.get("user", env_user ? env_user : "user");
  std::unique_ptr<xdr::Client> kernel_link;
  std::string secret;
  if (args.has("kernel")) {
    if (auto rc = ReadSecretFlag("poly", args, &secret)) return *rc;
    xdr::WireService entry;
    entry.service = "poly";
    entry.pid = static_cast<uint32_t>(::getpid());
    entry.user = user;
    auto link = kernel::Register(args.get("kernel"), "poly", entry, secret, 10000);
    if (!link.ok()) return Fail("poly", link.status());
    kernel_link = std::move(link.value());
    std::printf("poly registered with kernel %s as %s\n", args.get("kernel").c_str(), user.c_str());
    std::fflush(stdout);
  }
  // Checked before anything else runs: a mistyped root is a usage error, not a later refusal.
  poly::Engine probe;
  if (Status st = probe.SetDataRoots(args.all("data-root")); !st.ok()) return UsageError("poly", st.message());
  if (!args.has("ascii")) {
    // The GUI, when there is a display; it watches the kernel link for invitations too.
    if (!std::getenv("DISPLAY")) {
      return UsageError("poly", "no X display (DISPLAY is not set): run the GUI under X, or use --ascii");
    }
    return poly::RunGui(argc, argv, user, args.get("script", ""), args.get("position", ""), args.get("kernel", ""), secret,
                        kernel_link.get(), args.all("data-root"));
  }
  int in_fd = 0;
  if (args.has("script")) {
    in_fd = ::open(args.get("script").c_str(), O_RDONLY | O_CLOEXEC);
    if (in_fd < 0) return Fail("poly", "--script " + Quote(args.get("script")) + ": " + std::strerror(errno));
  }
  poly::Engine engine = std::move(probe);
  poly::Interpreter interp(&engine, user);
  if (args.has("kernel")) interp.SetKernel(args.get("kernel"), secret);
  auto show = [](const std::vector<poly::Notice>& notices) {
    for (const auto& n : notices) std::printf("%s\n", n.Line().c_str());
    std::fflush(stdout);
  };
  // Lines from the input; while none is ready, the session's events are shown as they come.
  std::string buffer;
  bool eof = false;
  int errors = 0;
  while (!interp.done()) {
    const auto nl = buffer.find('\n');
    if (nl == std::string::npos) {
      if (eof) {
        if (buffer.empty()) break;
        buffer += '\n';
        continue;
      }
      // Input, the session, and the kernel (which relays invitations to this user).
      pollfd fds[3] = {{in_fd, POLLIN, 0}, {interp.session_fd(), POLLIN, 0}, {kernel_link ? kernel_link->fd() : -1, POLLIN, 0}};
      const int n = ::poll(fds, 3, -1);
      if (n < 0 && errno != EINTR) break;
      if (fds[1].fd >= 0 && (fds[1].revents & (POLLIN | POLLHUP))) show(interp.TakeNotices());
      if (fds[2].fd >= 0 && (fds[2].revents & (POLLIN | POLLHUP))) {
        auto notices = kernel::ReadNotices(kernel_link.get());
        if (!notices.ok()) {
          std::printf("event lost kernel %s (%s)\n", args.get("kernel").c_str(), notices.status().message().c_str());
          std::fflush(stdout);
          kernel_link.reset();
        } else {
          std::vector<poly::Notice> relayed;
          for (const auto& e : notices.value()) relayed.push_back(poly::Notice::Of(e));
          show(relayed);
        }
      }
      if (fds[0].revents & (POLLIN | POLLHUP)) {
        char chunk[4096];
        const ssize_t got = ::read(in_fd, chunk, sizeof chunk);
        if (got <= 0) eof = true;
        else buffer.append(chunk, static_cast<size_t>(got));
      }
      continue;
    }
    const std::string line = buffer.substr(0, nl);
    buffer.erase(0, nl + 1);
    if (args.has("echo")) std::printf("> %s\n", line.c_str());
    const std::string result = interp.Execute(line);
    if (result.rfind("error:", 0) == 0) ++errors;
    std::printf("%s\n", result.c_str());
    show(interp.TakeNotices());
  }
  // A script that hit errors says so in its exit status; an interactive session does not.
  return args.has("script") && errors > 0 ? kExitFailure : kExitOk;
}

}  // namespace shastra
