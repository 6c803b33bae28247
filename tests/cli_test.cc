// Tests for the command-line front end: the real ./shastra binary (or $SHASTRA_BIN) is run as a
// child process, and its exit code, stdout and stderr are checked.
#include <algorithm>
#include <filesystem>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include "tests/test_util.h"

namespace shastra {
namespace {

using test::RunResult;
using test::RunShastra;
using test::TempDir;

const std::vector<std::string> kToolNames = {"render", "phantom", "info", "slice", "iso", "convert"};

size_t LineCount(const std::string& s) { return static_cast<size_t>(std::count(s.begin(), s.end(), '\n')); }

#define INFO_RUN(r) INFO("exit " << (r).exit_code << "\nstdout:\n" << (r).out << "\nstderr:\n" << (r).err)

TEST_CASE("shastra --help exits 0 and lists every tool", "[cli]") {
  RunResult r = RunShastra({"--help"});
  INFO_RUN(r);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("usage: shastra"));
  for (const auto& name : kToolNames) {
    INFO(name);
    CHECK_THAT(r.out, Catch::Contains("  " + name + " "));
  }
}

TEST_CASE("Small things users hit: names in any case, did-you-mean, X in sizes, PNG names, frame lists, --raw on gzip",
          "[cli]") {
  TempDir dir;
  REQUIRE(RunShastra({"phantom", "--size", "24x24x24", "-o", dir.file("p.nrrd")}).exit_code == 0);
  auto upper = RunShastra({"render", dir.file("p.nrrd"), "--tf", "CT-Bone", "--size", "32X24", "-o", dir.file("a.png")});
  CHECK(upper.exit_code == 0);
  CHECK_THAT(upper.out, Catch::Contains("(32x24,"));
  auto typo = RunShastra({"render", dir.file("p.nrrd"), "--tf", "ct-bones", "-o", dir.file("a.png")});
  CHECK(typo.exit_code == 2);
  CHECK_THAT(typo.err, Catch::Contains("did you mean ct-bone?"));
  auto jpeg = RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("a.jpg")});
  CHECK(jpeg.exit_code == 2);
  CHECK_THAT(jpeg.err, Catch::Contains("SHASTRA writes PNG images; name the file " + dir.file("a") + ".png"));
  CHECK_FALSE(std::filesystem::exists(dir.file("a.jpg")));
  auto slice_jpeg = RunShastra({"slice", dir.file("p.nrrd"), "-o", dir.file("s.JPEG")});
  CHECK(slice_jpeg.exit_code == 2);
  auto pattern = RunShastra({"render", dir.file("p.nrrd"), "--frames", "2", "-o", dir.file("f-%s.png")});
  CHECK(pattern.exit_code == 2);
  CHECK_THAT(pattern.err, Catch::Contains("a frame pattern takes one %d"));
  auto frames = RunShastra({"render", dir.file("p.nrrd"), "--frames", "3", "--size", "16x16", "-o", dir.file("f-%02d.png")});
  CHECK(frames.exit_code == 0);
  CHECK_THAT(frames.out, Catch::Contains("wrote " + dir.file("f-00.png") + " .. " + dir.file("f-02.png") + ", 3 files"));
  // A gzip file read with --raw says it is compressed and what to do.
  REQUIRE(RunShastra({"phantom", "--size", "8x8x8", "-o", dir.file("q.nhdr")}).exit_code == 0);
  auto raw = RunShastra({"info", dir.file("q.raw.gz"), "--raw", "8x8x8:u16"});
  CHECK(raw.exit_code != 0);
  CHECK_THAT(raw.err, Catch::Contains("is gzip-compressed") && Catch::Contains("gunzip"));
  // POLY's command language suggests too; kernel --help says (repeatable) once.
  test::Interactive poly;
  REQUIRE(poly.Start({"poly", "--ascii"}, dir.file("poly.log")));
  CHECK_THAT(poly.Command("rendr x"), Catch::Contains("unknown command 'rendr'; did you mean render?"));
  CHECK_THAT(poly.Command("tf x preset ct-bonez"), Catch::Contains("did you mean ct-bone?"));
  auto help = RunShastra({"kernel", "--help"});
  CHECK(help.out.find("(repeatable) (repeatable)") == std::string::npos);
  CHECK(help.out.find("(repeatable; ") == std::string::npos);
}

TEST_CASE("shastra without arguments exits 2 with the usage on stderr", "[cli]") {
  RunResult r = RunShastra({});
  INFO_RUN(r);
  CHECK(r.exit_code == 2);
  CHECK_THAT(r.err, Catch::Contains("usage: shastra"));
  CHECK(r.out.empty());
}

TEST_CASE("shastra with an unknown tool exits 2 and suggests the closest", "[cli]") {
  RunResult r = RunShastra({"rendr", "x.nrrd"});
  INFO_RUN(r);
  CHECK(r.exit_code == 2);
  CHECK_THAT(r.err, Catch::Contains("'rendr'"));
  CHECK_THAT(r.err, Catch::Contains("did you mean 'render'"));

  RunResult far = RunShastra({"zzzzzzzz"});
  INFO_RUN(far);
  CHECK(far.exit_code == 2);
  CHECK_THAT(far.err, !Catch::Contains("did you mean"));
}

TEST_CASE("every tool's --help exits 0 and prints its usage", "[cli]") {
  for (const auto& name : kToolNames) {
    RunResult r = RunShastra({name, "--help"});
    INFO(name);
    INFO_RUN(r);
    CHECK(r.exit_code == 0);
    CHECK_THAT(r.out, Catch::StartsWith("usage: shastra " + name + " "));
  }
}

TEST_CASE("shastra info with an unknown flag exits 2 and suggests the closest", "[cli]") {
  RunResult r = RunShastra({"info", "--bisn", "4", "x.nrrd"});
  INFO_RUN(r);
  CHECK(r.exit_code == 2);
  CHECK_THAT(r.err, Catch::StartsWith("shastra info: error: unknown option --bisn"));
  CHECK_THAT(r.err, Catch::Contains("did you mean --bins"));
  CHECK_THAT(r.err, Catch::Contains("shastra info --help"));
}

TEST_CASE("shastra info with a flag missing its value exits 2", "[cli]") {
  RunResult r = RunShastra({"info", "x.nrrd", "--bins"});
  INFO_RUN(r);
  CHECK(r.exit_code == 2);
  CHECK_THAT(r.err, Catch::Contains("--bins needs a value"));

  RunResult bad = RunShastra({"info", "x.nrrd", "--bins", "zero"});
  INFO_RUN(bad);
  CHECK(bad.exit_code == 2);
  CHECK_THAT(bad.err, Catch::Contains("--bins: 'zero' is not a whole number"));

  RunResult two = RunShastra({"info", "a.nrrd", "b.nrrd"});
  INFO_RUN(two);
  CHECK(two.exit_code == 2);
  CHECK_THAT(two.err, Catch::Contains("unexpected argument 'b.nrrd'"));

  RunResult none = RunShastra({"info"});
  INFO_RUN(none);
  CHECK(none.exit_code == 2);
  CHECK_THAT(none.err, Catch::Contains("missing argument"));
}

TEST_CASE("shastra info on a missing file exits 1 naming the file", "[cli]") {
  RunResult r = RunShastra({"info", "missing.nrrd"});
  INFO_RUN(r);
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::StartsWith("shastra info: error:"));
  CHECK_THAT(r.err, Catch::Contains("missing.nrrd"));
  CHECK(r.out.empty());
}

TEST_CASE("shastra phantom with an unknown kind exits 2 naming the valid kinds", "[cli]") {
  TempDir dir;
  RunResult r = RunShastra({"phantom", "--kind", "cube", "-o", dir.file("c.nrrd")});
  INFO_RUN(r);
  CHECK(r.exit_code == 2);
  CHECK_THAT(r.err, Catch::Contains("'cube'"));
  for (const char* kind : {"shepp-logan", "marschner-lobb", "spheres"}) CHECK_THAT(r.err, Catch::Contains(kind));
  CHECK(test::ReadFileBytes(dir.file("c.nrrd")).empty());

  RunResult size = RunShastra({"phantom", "--size", "16x16", "-o", dir.file("c.nrrd")});
  INFO_RUN(size);
  CHECK(size.exit_code == 2);
  CHECK_THAT(size.err, Catch::Contains("--size"));

  RunResult no_out = RunShastra({"phantom", "--size", "8x8x8"});
  INFO_RUN(no_out);
  CHECK(no_out.exit_code == 2);
  CHECK_THAT(no_out.err, Catch::Contains("-o"));
}

TEST_CASE("shastra phantom writes a volume that shastra info describes", "[cli]") {
  TempDir dir;
  const std::string file = dir.file("F.nrrd");
  RunResult p = RunShastra({"phantom", "--size", "16x16x16", "-o", file});
  INFO_RUN(p);
  REQUIRE(p.exit_code == 0);
  CHECK_THAT(p.out, Catch::Contains("wrote " + file));

  RunResult r = RunShastra({"info", file});
  INFO_RUN(r);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("dims:      16 x 16 x 16"));
  CHECK_THAT(r.out, Catch::Contains("type:      u16"));
  CHECK_THAT(r.out, Catch::Contains("spacing:   1 1 1"));
  CHECK(r.err.empty());

  // Detached, raw, u8, with --spacing and --bins honoured by info.
  const std::string nhdr = dir.file("G.nhdr");
  RunResult q = RunShastra({"phantom", "--kind", "spheres", "--size", "8x6x4", "--type", "u8",
                            "--raw-encoding", "--output", nhdr});
  INFO_RUN(q);
  REQUIRE(q.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("G.raw")).size() == 8 * 6 * 4);
  RunResult s = RunShastra({"info", nhdr, "--spacing", "0.5,0.5,2", "--bins", "4"});
  INFO_RUN(s);
  REQUIRE(s.exit_code == 0);
  CHECK_THAT(s.out, Catch::Contains("dims:      8 x 6 x 4"));
  CHECK_THAT(s.out, Catch::Contains("type:      u8"));
  CHECK_THAT(s.out, Catch::Contains("spacing:   0.5 0.5 2"));
  CHECK_THAT(s.out, Catch::Contains("extent:    4 x 3 x 8"));
  const auto hist = s.out.find("histogram:\n");
  REQUIRE(hist != std::string::npos);
  CHECK(LineCount(s.out.substr(hist)) == 1 + 4);
}

TEST_CASE("shastra info --raw reads a brick of the right size and rejects a wrong one", "[cli]") {
  TempDir dir;
  const std::string good = dir.file("brick.bin"), bad = dir.file("short.bin");
  std::string bytes(64, '\0');
  for (int i = 0; i < 64; ++i) bytes[i] = static_cast<char>(i);
  test::WriteFile(good, bytes);
  test::WriteFile(bad, bytes.substr(0, 63));

  RunResult r = RunShastra({"info", "--raw", "4x4x4:u8", good});
  INFO_RUN(r);
  CHECK(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("dims:      4 x 4 x 4"));
  CHECK_THAT(r.out, Catch::Contains("range:     0 .. 63"));

  RunResult s = RunShastra({"info", "--raw", "4x4x4:u8", bad});
  INFO_RUN(s);
  CHECK(s.exit_code == 1);
  CHECK_THAT(s.err, Catch::StartsWith("shastra info: error:"));
  CHECK_THAT(s.err, Catch::Contains("short.bin"));
  CHECK_THAT(s.err, Catch::Contains("63 bytes"));
  CHECK_THAT(s.err, Catch::Contains("64"));

  RunResult layout = RunShastra({"info", "--raw", "4x4:u8", good});
  INFO_RUN(layout);
  CHECK(layout.exit_code == 2);
  CHECK_THAT(layout.err, Catch::Contains("--raw '4x4:u8'"));
}

TEST_CASE("shastra info on a corrupt NRRD exits 1 with a one-line error", "[cli]") {
  TempDir dir;
  const std::string file = dir.file("corrupt.nrrd");
  SECTION("truncated data") {
    test::WriteFile(file, "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\nshort");
  }
  SECTION("a header line with control characters") {
    test::WriteFile(file, std::string("NRRD0004\ntype\r\x1b[2J uint8\ndimension: 3\n\n") + std::string(64, '\0'));
  }
  SECTION("damaged gzip") {
    test::WriteFile(file, "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: gzip\n\nnot gzip at all");
  }
  RunResult r = RunShastra({"info", file});
  INFO_RUN(r);
  CHECK(r.exit_code == 1);
  CHECK_THAT(r.err, Catch::StartsWith("shastra info: error: " + file));
  CHECK(LineCount(r.err) == 1);
  CHECK(r.err.back() == '\n');
  CHECK(r.out.empty());
}

TEST_CASE("shastra convert writes an uncompressed NRRD, attached or detached, that reads back identically", "[cli]") {
  test::TempDir dir;
  const std::string in = test::WritePhantom(dir.file("in.nrrd"), 24, 20, 12);  // gzip-encoded
  const auto original = ReadVolume(in);
  REQUIRE(original.ok());
  for (const std::string& out : {dir.file("out.nrrd"), dir.file("out.nhdr")}) {
    RunResult r = RunShastra({"convert", in, out});
    INFO_RUN(r);
    REQUIRE(r.exit_code == 0);
    CHECK_THAT(r.out, Catch::StartsWith("wrote " + out + ": 24x20x12 u16"));
    CHECK_THAT(r.err, Catch::Contains("100% ("));
    const auto back = ReadVolume(out);
    REQUIRE(back.ok());
    CHECK(back->dims == original->dims);
    CHECK(back->spacing == original->spacing);
    CHECK(back->data == original->data);
    const std::string header = test::ReadFileBytes(out);
    CHECK_THAT(header, Catch::Contains("encoding: raw"));
    // The voxels lie in the file as in memory: the data is the file's (or the .raw's) last bytes.
    const bool attached = out.compare(out.size() - 5, 5, ".nrrd") == 0;
    const std::string data = attached ? header : test::ReadFileBytes(dir.file("out.raw"));
    REQUIRE(data.size() >= original->data.size());
    CHECK(std::equal(original->data.begin(), original->data.end(),
                     reinterpret_cast<const uint8_t*>(data.data()) + data.size() - original->data.size()));
  }
  // No temporary file is left beside the outputs.
  size_t files = 0;
  for (const auto& f : std::filesystem::directory_iterator(dir.path())) files += f.is_regular_file();
  CHECK(files == 4);  // in.nrrd, out.nrrd, out.nhdr, out.raw
  // Wrong arguments: an output that is not NRRD (exit 2), an input that is not there (exit 1,
  // naming it); neither writes anything.
  RunResult png = RunShastra({"convert", in, dir.file("x.png")});
  CHECK(png.exit_code == 2);
  CHECK_THAT(png.err, Catch::Contains("is not a .nrrd or .nhdr name"));
  RunResult missing = RunShastra({"convert", dir.file("none.nrrd"), dir.file("y.nrrd")});
  CHECK(missing.exit_code == 1);
  CHECK_THAT(missing.err, Catch::Contains(dir.file("none.nrrd")));
  CHECK_FALSE(std::filesystem::exists(dir.file("y.nrrd")));
}


}  // namespace
}  // namespace shastra
