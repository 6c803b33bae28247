// The rooms' dependency direction (README "Where to look in the code"): a file may include only
// headers of its own directory and of the directories below it, so no edge points up (no daemon
// includes tools/, session/ never includes poly/). Read from the sources the test runs beside
// (tests run from the repository root).
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <string>
#include <vector>

namespace shastra {
namespace {

namespace fs = std::filesystem;

// Each room and the rooms it may include besides itself.
const std::map<std::string, std::set<std::string>>& Allowed() {
  static const std::map<std::string, std::set<std::string>> k = {
      {"base", {}},
      {"xs", {"base"}},
      {"xdr", {"base"}},
      {"volume", {"base", "xs"}},
      {"kernel", {"base", "xdr"}},
      {"renderd", {"base", "kernel", "volume", "xdr", "xs"}},
      {"session", {"base", "kernel", "volume", "xdr"}},
      {"poly", {"base", "kernel", "renderd", "session", "volume", "xdr", "xs"}},
      {"poly/gui", {"base", "kernel", "poly", "renderd", "session", "volume", "xdr", "xs"}},
      {"tools", {"base", "kernel", "poly", "poly/gui", "renderd", "session", "volume", "xdr", "xs"}},
  };
  return k;
}

// The rooms `text` includes by a quoted "ROOM/..." path: the header's directory ("poly/gui" for
// "poly/gui/app.h"), so that poly/ including poly/gui/ is an edge like any other.
std::set<std::string> IncludedRooms(const std::string& text) {
  static const std::regex include(R"re(^\s*#\s*include\s*"([a-z_]+(?:/[a-z_]+)*)/[^/"]+")re", std::regex::multiline);
  std::set<std::string> out;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), include); it != std::sregex_iterator(); ++it) {
    out.insert((*it)[1].str());
  }
  return out;
}

// "FILE includes ROOM/" for every include `room`'s files make outside what they may.
std::vector<std::string> UpwardEdges(const std::string& room) {
  std::vector<std::string> out;
  const auto& allowed = Allowed().at(room);
  for (const auto& entry : fs::directory_iterator(room)) {
    const std::string ext = entry.path().extension().string();
    if (ext != ".cc" && ext != ".h") continue;
    std::ifstream in(entry.path());
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    for (const std::string& to : IncludedRooms(text)) {
      if (to != room && !allowed.count(to)) out.push_back(entry.path().string() + " includes " + to + "/");
    }
  }
  return out;
}

TEST_CASE("IncludedRooms finds quoted room includes only", "[layering]") {
  const auto rooms = IncludedRooms("#include \"base/status.h\"\n  # include \"poly/engine.h\"\n#include <vector>\n"
                                   "// #include \"tools/tools.h\" is not at the line's start\n");
  CHECK(rooms == std::set<std::string>{"base", "poly"});
}

TEST_CASE("IncludedRooms names a nested room by its directory", "[layering]") {
  const auto rooms = IncludedRooms("#include \"poly/gui/app.h\"\n#include \"poly/engine.h\"\n");
  CHECK(rooms == std::set<std::string>{"poly/gui", "poly"});
  // poly/ may not include the GUI above it; the GUI and tools/ may.
  CHECK(Allowed().at("poly").count("poly/gui") == 0);
  CHECK(Allowed().at("tools").count("poly/gui") == 1);
}

TEST_CASE("No room includes a room above it", "[layering]") {
  REQUIRE(fs::is_directory("base"));  // run from the repository root
  for (const auto& [room, allowed] : Allowed()) {
    INFO("room " << room);
    REQUIRE(fs::is_directory(room));
    const auto edges = UpwardEdges(room);
    for (const auto& e : edges) UNSCOPED_INFO(e);
    CHECK(edges.empty());
  }
}

}  // namespace
}  // namespace shastra
