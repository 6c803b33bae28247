// bench/render_bench.cc — how fast the ray caster renders an orbit, next to VTK's CPU ray caster.
//
// Two volumes, both rendered to 512x512 with the ct-bone transfer function, 20 frames turning the
// azimuth 3 degrees per frame:
//   a: 512x512x113 u16 Shepp-Logan (the paper's skull size, 56.5 MiB)
//   b: 256^3 u8 Shepp-Logan
// Each configuration (sampler x shading x threads) first renders a warm-up frame that also builds
// the BlockGrid and the classification (the first-frame cost an animation pays once), then the
// 20 timed frames, each Renderer::Create (sharing grid and classification with the previous
// frame's renderer) + Render (cast, shade, composite) — what `shastra render --frames` does.
//
// The comparison: the same voxels, transfer-function control points, sample distance, camera and
// lighting are written to a temporary directory, and the command given with --vtk-command (see
// scripts/run-bench.sh; normally bench/vtk_render.py) is run on it. It prints one JSON object per
// line; the table's last column is VTK ms / our ms, so a value above 1 means we are faster.
// When VTK cannot run, the table says why and the benchmark still succeeds: only a failure of
// our own renderer makes the exit status non-zero.
//
// Usage: render_bench [--frames N] [--passes N] [--json FILE] [--vtk-command CMD | --vtk-unavailable WHY]
//                     [--only S[,S...]] [--analysis] [--keep DIR] [--reference DIR] [--no-vtk]
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "base/malloc_tuning.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra {
namespace {

constexpr int kWidth = 512, kHeight = 512;
constexpr double kStep = 0.5;  // voxels; spacing is 1, so also VTK's sample distance in world units

enum Exit { kOk = 0, kFailure = 1, kUsage = 2 };

void Fail(const std::string& message) { std::fprintf(stderr, "render_bench: error: %s\n", message.c_str()); }

// ---- The volumes -----------------------------------------------------------------------------------

struct VolumeCase {
  std::string key;    // "a", "b", "ct", "inv": configuration names start with it
  std::string label;  // for the table
  Dims dims;
  ScalarType type;
  Volume volume;
  TransferFunction tf;
  // The scene: orbit start, elevation and roll, and the lighting (both renderers get them).
  double azimuth0 = 0, elevation = 0, roll = 0;
  Lighting light;
  // VTK's ScalarOpacityUnitDistance for vtk_opacity (ours is always per smallest spacing):
  // the real scans give VTK the opacity per millimetre with unit distance 1.
  double vtk_unit_distance = 0;  // 0: the smallest spacing, with tf's own opacities
  std::vector<TransferFunction::OpacityPoint> vtk_opacity;
  bool available = true;         // false: a real scan that is not there (why in `missing`)
  std::string missing;
};

// The voxels are made only when `voxels` (a configuration uses the volume); the rest always.
Result<VolumeCase> MakeCase(const std::string& key, const Dims& dims, ScalarType type, bool voxels) {
  VolumeCase c;
  c.key = key;
  c.dims = dims;
  c.type = type;
  if (voxels) {
    auto vol = MakePhantom(PhantomKind::kSheppLogan, dims, type);
    if (!vol.ok()) return vol.status();
    c.volume = std::move(vol.value());
  }
  char label[96];
  std::snprintf(label, sizeof label, "%lldx%lldx%lld %s (%.1f MiB)", static_cast<long long>(dims[0]),
                static_cast<long long>(dims[1]), static_cast<long long>(dims[2]), ScalarTypeName(type),
                static_cast<double>(dims[0] * dims[1] * dims[2]) * ScalarSize(type) / 1048576.0);
  c.label = label;
  // ct-bone is defined in Hounsfield units and resolves against the data range. The u16 phantom
  // is in its natural units (0..3000 = HU + 1024), so the preset applies as it is. The u8
  // phantom is the same head scaled by 255/3000: resolving ct-bone against 0..255 would make it
  // all transparent, so resolve it for the natural units and scale the control points the same
  // way. Both renderers get these points.
  TfContext ctx;
  double scale = 1;
  if (type == ScalarType::kU8) {
    ctx.data_min = 0, ctx.data_max = 3000;
    scale = 255.0 / 3000.0;
  } else if (voxels) {
    ComputeRange(c.volume, &ctx.data_min, &ctx.data_max);
  }
  auto tf = ResolveTransferFunction("ct-bone", ctx);
  if (!tf.ok()) return tf.status();
  c.tf = std::move(tf.value());
  for (auto& p : c.tf.opacity) p.value *= scale;
  for (auto& p : c.tf.color) p.value *= scale;
  return c;
}

// The real scans of ../shared/data (issue 11's scene): a translucent CT transfer function with
// skin faint over bone, the camera 15 degrees above the head's horizon, ambient 0.2 / diffuse
// 0.7 / specular 0.2 / power 10. Opacities are per millimetre (VTK: unit distance 1); ours are
// per smallest spacing, so each control point is converted: 1 - (1 - a)^(spacing / 1 mm).
// `shift` moves the value of every point (InVesalius stores HU, CThead HU + 1024).
Result<VolumeCase> MakeScanCase(const std::string& key, const std::string& path, double shift, double azimuth0,
                                double elevation, double roll, bool voxels) {
  VolumeCase c;
  c.key = key;
  c.azimuth0 = azimuth0, c.elevation = elevation, c.roll = roll;
  c.light = {0.2f, 0.7f, 0.2f, 10.0f};
  c.vtk_unit_distance = 1.0;
  c.label = path;
  if (!voxels) return c;
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    c.available = false;
    c.missing = path + " not found (run from the repository root, beside ../shared)";
    return c;
  }
  auto vol = ReadVolume(path);
  if (!vol.ok()) return vol.status();
  c.volume = std::move(vol.value());
  c.dims = c.volume.dims;
  c.type = c.volume.type;
  const double ref = std::min({c.volume.spacing[0], c.volume.spacing[1], c.volume.spacing[2]});
  const std::pair<double, double> opacity[] = {{0, 0},        {900, 0},   {1040, 0.008}, {1300, 0.008},
                                               {1500, 0.15}, {2500, 0.9}, {4095, 0.9}};
  for (const auto& [v, a] : opacity) {
    c.vtk_opacity.push_back({v + shift, a});
    c.tf.opacity.push_back({v + shift, 1.0 - std::pow(1.0 - a, ref)});
  }
  c.tf.color = {{0 + shift, 0, 0, 0},
                {900 + shift, 0.55, 0.25, 0.15},
                {1300 + shift, 0.88, 0.6, 0.29},
                {2000 + shift, 0.95, 0.9, 0.8},
                {3000 + shift, 1, 1, 1}};
  c.tf.name = "issue-11 skin over bone";
  char label[160];
  std::snprintf(label, sizeof label, "%s %lldx%lldx%lld %s, spacing %g,%g,%g", path.c_str(),
                static_cast<long long>(c.dims[0]), static_cast<long long>(c.dims[1]), static_cast<long long>(c.dims[2]),
                ScalarTypeName(c.type), c.volume.spacing[0], c.volume.spacing[1], c.volume.spacing[2]);
  c.label = label;
  return c;
}

// ---- Our renderer ----------------------------------------------------------------------------------

struct Config {
  std::string name;  // "a-trilinear-gradient-t2"
  size_t volume;     // index into the cases
  Sampler sampler;
  Shading shading;
  int threads;
  bool skipping = true;
  bool analysis = false;  // only with --analysis: not part of the published table
};

struct Timing {
  double median_ms = 0, min_ms = 0, max_ms = 0;
};

Timing Summarize(std::vector<double> ms) {
  Timing t;
  if (ms.empty()) return t;
  std::sort(ms.begin(), ms.end());
  const size_t n = ms.size();
  t.median_ms = n % 2 ? ms[n / 2] : 0.5 * (ms[n / 2 - 1] + ms[n / 2]);
  t.min_ms = ms.front();
  t.max_ms = ms.back();
  return t;
}

struct OurResult {
  Timing timing;
  double first_frame_ms = 0;  // warm-up frame: BlockGrid build + classification + render
  double grid_ms = 0;         // of which the BlockGrid build and (trilinear) the GradientVolume build
  double classify_ms = 0;     // of which the first Renderer::Create (tables, empty-block distances)
  RenderStats stats;          // summed over the timed frames
  int frames = 0;
  // Fraction of the image's pixels that the volume covers (alpha > 0) in the first timed frame:
  // the check that VTK's camera frames the same amount of volume.
  double coverage = 0;
  std::vector<double> frame_ms;  // every timed frame, of every pass
  std::vector<uint8_t> first_rgba;  // the first timed frame (for --reference)
  double psnr = -1;                 // against --reference's image of this configuration; -1: none
};

double Ms(std::chrono::steady_clock::time_point a, std::chrono::steady_clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

RenderSettings SettingsFor(const Config& c, const VolumeCase& v, double azimuth) {
  RenderSettings s;
  s.width = kWidth;
  s.height = kHeight;
  s.camera.azimuth = v.azimuth0 + azimuth;
  s.camera.elevation = v.elevation;
  s.camera.roll = v.roll;
  s.camera.fov = 30;
  s.sampler = c.sampler;
  s.shading = c.shading;
  s.step = kStep;
  s.tf = v.tf;
  s.empty_space_skipping = c.skipping;
  s.light = v.light;  // the phantoms: our defaults (ambient 0.3, diffuse 0.7, specular 0.25, shininess 32)
  return s;
}

double Coverage(const RenderedImage& img) {
  // The background is opaque black, so "covered" is any pixel brighter than it.
  size_t covered = 0;
  for (size_t i = 0; i + 3 < img.rgba.size(); i += 4) {
    if (img.rgba[i] | img.rgba[i + 1] | img.rgba[i + 2]) ++covered;
  }
  return img.rgba.empty() ? 0 : static_cast<double>(covered) / (img.rgba.size() / 4);
}

Result<OurResult> RunOurs(const Config& c, const VolumeCase& v, int frames, double rotate,
                          const std::string& snapshot_png) {
  OurResult r;
  r.frames = frames;
  const Brick brick = WholeBrick(v.volume);
  const Rect whole{0, 0, kWidth, kHeight};

  // Warm-up frame: what the first frame of an animation costs, the BlockGrid build and the
  // classification (tables, empty-block distances) included. Later frames share both, as
  // `shastra render --frames` does, by passing the previous frame's renderer.
  const auto t0 = std::chrono::steady_clock::now();
  auto grid = BlockGrid::Build(brick, c.threads);
  std::shared_ptr<const GradientVolume> gradients;
  if (c.sampler == Sampler::kTrilinear) gradients = GradientVolume::Build(brick, c.threads);
  const auto t1 = std::chrono::steady_clock::now();
  auto first = Renderer::Create(brick, SettingsFor(c, v, 0), grid, nullptr, gradients);
  if (!first.ok()) return first.status();
  std::unique_ptr<Renderer> previous = std::move(first.value());
  const auto t2 = std::chrono::steady_clock::now();
  {
    RenderedImage img = previous->Render(whole, c.threads);
    (void)img;
  }
  const auto t3 = std::chrono::steady_clock::now();
  r.grid_ms = Ms(t0, t1);
  r.classify_ms = Ms(t1, t2);
  r.first_frame_ms = Ms(t0, t3);

  std::vector<double> ms;
  for (int f = 0; f < frames; ++f) {
    const RenderSettings s = SettingsFor(c, v, f * rotate);
    const auto a = std::chrono::steady_clock::now();
    auto renderer = Renderer::Create(brick, s, grid, previous.get(), gradients);
    if (!renderer.ok()) return renderer.status();
    RenderedImage img = renderer.value()->Render(whole, c.threads);
    const auto b = std::chrono::steady_clock::now();
    ms.push_back(Ms(a, b));
    r.stats.Add(img.stats);
    previous = std::move(renderer.value());
    if (f == 0) {
      r.coverage = Coverage(img);
      r.first_rgba = img.rgba;
      if (!snapshot_png.empty()) {
        xs::Canvas canvas(img.width, img.height);
        canvas.rgba = img.rgba;
        Status st = xs::WritePng(canvas, snapshot_png, false);
        if (!st.ok()) return st;
      }
    }
  }
  r.frame_ms = ms;
  r.timing = Summarize(ms);
  return r;
}

// PSNR in dB of two RGB(A) images of the same size over the RGB channels (infinity when equal).
double Psnr(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b) {
  double se = 0;
  size_t n = 0;
  for (size_t i = 0; i + 3 < a.size() && i + 3 < b.size(); i += 4) {
    for (int k = 0; k < 3; ++k) {
      const double d = static_cast<double>(a[i + k]) - b[i + k];
      se += d * d;
      ++n;
    }
  }
  if (se == 0 || n == 0) return std::numeric_limits<double>::infinity();
  return 10 * std::log10(255.0 * 255.0 / (se / n));
}

// ---- Files for the VTK script ------------------------------------------------------------------------

// A temporary directory removed with everything in it when this goes out of scope, unless kept.
class WorkDir {
 public:
  static Result<std::unique_ptr<WorkDir>> Make(const std::string& keep) {
    auto d = std::unique_ptr<WorkDir>(new WorkDir);
    if (!keep.empty()) {
      std::error_code ec;
      std::filesystem::create_directories(keep, ec);
      if (ec) return IoError("--keep " + keep + ": " + ec.message());
      d->path_ = keep;
      d->keep_ = true;
      return d;
    }
    const char* tmp = std::getenv("TMPDIR");
    std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/shastra-bench-XXXXXX";
    std::vector<char> buf(pattern.begin(), pattern.end());
    buf.push_back('\0');
    if (!mkdtemp(buf.data())) return IoError(pattern + ": cannot create a temporary directory: " + std::strerror(errno));
    d->path_ = buf.data();
    return d;
  }
  ~WorkDir() {
    if (keep_ || path_.empty()) return;
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  WorkDir() = default;
  std::string path_;
  bool keep_ = false;
};

Status WriteFile(const std::string& path, const void* data, size_t size) {
  std::ofstream out(path, std::ios::binary);
  out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  out.close();
  if (!out) return IoError(path + ": cannot write " + std::to_string(size) + " bytes");
  return Status::Ok();
}

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// One VTK run: a volume, its interpolation (nearest for our nearest sampler, linear for our
// trilinear one) and the thread count.
struct VtkRun {
  std::string id;  // "a-linear-t2"
  size_t volume;
  std::string interp;
  int threads;
};

std::string VtkRunId(const Config& c, const VolumeCase& v) {
  return v.key + "-" + (c.sampler == Sampler::kNearest ? "nearest" : "linear") + "-t" + std::to_string(c.threads);
}

// cases.json: everything bench/vtk_render.py needs to render what we rendered.
Status WriteCases(const std::string& dir, const std::vector<VolumeCase>& cases, const std::vector<bool>& used,
                  const std::vector<VtkRun>& runs, int frames, double rotate) {
  std::ostringstream j;
  j << "{\n  \"format\": \"shastra-render-bench 1\",\n";
  j << "  \"width\": " << kWidth << ", \"height\": " << kHeight << ", \"frames\": " << frames
    << ", \"rotate_degrees\": " << Num(rotate) << ", \"view_angle\": 30, \"sample_distance\": " << Num(kStep) << ",\n";
  const Lighting light;
  j << "  \"lighting\": {\"ambient\": " << Num(light.ambient) << ", \"diffuse\": " << Num(light.diffuse)
    << ", \"specular\": " << Num(light.specular) << ", \"specular_power\": " << Num(light.shininess) << "},\n";
  j << "  \"volumes\": [";
  bool first_volume = true;
  for (size_t i = 0; i < cases.size(); ++i) {
    if (!used[i]) continue;
    const VolumeCase& c = cases[i];
    const std::string file = c.key + ".raw";
    SHASTRA_RETURN_IF_ERROR(WriteFile(dir + "/" + file, c.volume.data.data(), c.volume.data.size()));
    j << (first_volume ? "\n" : ",\n");
    first_volume = false;
    j << "    {\"key\": \"" << c.key << "\", \"file\": \"" << file << "\", \"type\": \"" << ScalarTypeName(c.type)
      << "\", \"dims\": [" << c.dims[0] << ", " << c.dims[1] << ", " << c.dims[2] << "], \"spacing\": ["
      << Num(c.volume.spacing[0]) << ", " << Num(c.volume.spacing[1]) << ", " << Num(c.volume.spacing[2]) << "],\n";
    // The scene of this volume: camera (view up -z when the image is rolled 180 degrees, as
    // CThead's z runs from the top of the head down), lighting, opacity unit distance.
    const double min_spacing = std::min({c.volume.spacing[0], c.volume.spacing[1], c.volume.spacing[2]});
    j << "     \"azimuth0\": " << Num(c.azimuth0) << ", \"elevation\": " << Num(c.elevation)
      << ", \"view_up\": [0, 0, " << (std::fabs(c.roll - 180) < 1e-9 ? -1 : 1) << "], \"unit_distance\": "
      << Num(c.vtk_unit_distance > 0 ? c.vtk_unit_distance : min_spacing) << ",\n";
    j << "     \"lighting\": {\"ambient\": " << Num(c.light.ambient) << ", \"diffuse\": " << Num(c.light.diffuse)
      << ", \"specular\": " << Num(c.light.specular) << ", \"specular_power\": " << Num(c.light.shininess) << "},\n";
    const auto& opacity = c.vtk_opacity.empty() ? c.tf.opacity : c.vtk_opacity;
    j << "     \"opacity\": [";
    for (size_t k = 0; k < opacity.size(); ++k) {
      j << (k ? ", " : "") << "[" << Num(opacity[k].value) << ", " << Num(opacity[k].alpha) << "]";
    }
    j << "],\n     \"color\": [";
    for (size_t k = 0; k < c.tf.color.size(); ++k) {
      const auto& p = c.tf.color[k];
      j << (k ? ", " : "") << "[" << Num(p.value) << ", " << Num(p.r) << ", " << Num(p.g) << ", " << Num(p.b) << "]";
    }
    j << "]}";
  }
  j << "\n  ],\n  \"runs\": [";
  for (size_t i = 0; i < runs.size(); ++i) {
    j << (i ? ",\n" : "\n") << "    {\"id\": \"" << runs[i].id << "\", \"volume\": \"" << cases[runs[i].volume].key
      << "\", \"interpolation\": \"" << runs[i].interp << "\", \"threads\": " << runs[i].threads << "}";
  }
  j << "\n  ]\n}\n";
  const std::string text = j.str();
  return WriteFile(dir + "/cases.json", text.data(), text.size());
}

// ---- Reading the VTK script's answers ------------------------------------------------------------------

// The script prints flat JSON objects, one a line: strings, numbers, true/false. This reads
// exactly that much JSON; anything else on stdout is ignored.
using Flat = std::map<std::string, std::string>;

bool ParseFlatJson(const std::string& line, Flat* out) {
  size_t i = 0;
  auto ws = [&] { while (i < line.size() && std::isspace(static_cast<unsigned char>(line[i]))) ++i; };
  auto str = [&](std::string* s) -> bool {
    if (i >= line.size() || line[i] != '"') return false;
    ++i;
    s->clear();
    while (i < line.size() && line[i] != '"') {
      if (line[i] == '\\' && i + 1 < line.size()) {
        ++i;
        const char e = line[i];
        if (e == 'n') s->push_back('\n');
        else if (e == 't') s->push_back('\t');
        else if (e == 'u') { s->push_back('?'); i += 4; }
        else s->push_back(e);
      } else {
        s->push_back(line[i]);
      }
      ++i;
    }
    if (i >= line.size()) return false;
    ++i;
    return true;
  };
  ws();
  if (i >= line.size() || line[i] != '{') return false;
  ++i;
  while (true) {
    ws();
    if (i < line.size() && line[i] == '}') return true;
    std::string key, value;
    if (!str(&key)) return false;
    ws();
    if (i >= line.size() || line[i] != ':') return false;
    ++i;
    ws();
    if (i < line.size() && line[i] == '"') {
      if (!str(&value)) return false;
    } else {
      const size_t start = i;
      while (i < line.size() && line[i] != ',' && line[i] != '}') ++i;
      value = line.substr(start, i - start);
      while (!value.empty() && std::isspace(static_cast<unsigned char>(value.back()))) value.pop_back();
    }
    (*out)[key] = value;
    ws();
    if (i < line.size() && line[i] == ',') { ++i; continue; }
    if (i < line.size() && line[i] == '}') return true;
    return false;
  }
}

struct VtkResult {
  bool ok = false;
  std::string reason;  // when !ok
  Timing timing;
  double first_frame_ms = 0;
  double coverage = 0;
};

struct VtkAnswers {
  std::string unavailable;  // non-empty: no VTK figures at all, and why
  std::string version;
  std::map<std::string, VtkResult> runs;
};

std::string LastLines(const std::string& path, int n) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) {
    if (!l.empty()) lines.push_back(l);
  }
  std::string out;
  for (size_t k = lines.size() > static_cast<size_t>(n) ? lines.size() - n : 0; k < lines.size(); ++k) {
    out += (out.empty() ? "" : " | ") + lines[k].substr(0, 200);
  }
  return out;
}

std::string ShellQuote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

VtkAnswers RunVtk(const std::string& command, const std::string& dir) {
  VtkAnswers a;
  const std::string err = dir + "/vtk-stderr.txt";
  const std::string cmd = command + " " + ShellQuote(dir) + " 2>" + ShellQuote(err);
  std::fflush(stdout);
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) {
    a.unavailable = "cannot start " + command + ": " + std::strerror(errno);
    return a;
  }
  std::string line;
  char buf[4096];
  std::vector<std::string> lines;
  while (std::fgets(buf, sizeof buf, p)) {
    line += buf;
    if (!line.empty() && line.back() == '\n') {
      lines.push_back(line);
      line.clear();
    }
  }
  if (!line.empty()) lines.push_back(line);
  const int status = pclose(p);
  for (const auto& l : lines) {
    Flat f;
    if (!ParseFlatJson(l, &f)) continue;
    if (f.count("unavailable")) {
      a.unavailable = f["unavailable"];
      continue;
    }
    if (f.count("vtk_version")) a.version = f["vtk_version"];
    if (!f.count("id")) continue;
    VtkResult r;
    r.ok = f["ok"] == "true";
    r.reason = f.count("reason") ? f["reason"] : "";
    r.timing.median_ms = std::atof(f["median_ms"].c_str());
    r.timing.min_ms = std::atof(f["min_ms"].c_str());
    r.timing.max_ms = std::atof(f["max_ms"].c_str());
    r.first_frame_ms = std::atof(f["first_frame_ms"].c_str());
    r.coverage = std::atof(f["coverage"].c_str());
    a.runs[f["id"]] = r;
  }
  if (a.unavailable.empty() && a.runs.empty()) {
    std::string why;
    if (status == -1) why = "cannot wait for it";
    else if (WIFSIGNALED(status)) why = "killed by signal " + std::to_string(WTERMSIG(status));
    else if (WEXITSTATUS(status) == 124) why = "timed out";
    else if (WEXITSTATUS(status) > 128) why = "killed by signal " + std::to_string(WEXITSTATUS(status) - 128);
    else why = "exit status " + std::to_string(WEXITSTATUS(status));
    const std::string tail = LastLines(err, 2);
    a.unavailable = "the VTK script printed no results (" + why + ")" + (tail.empty() ? "" : ": " + tail);
  }
  return a;
}

// ---- Output ------------------------------------------------------------------------------------------------

std::string Fixed(double v, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", digits, v);
  return buf;
}

std::string JsonString(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') o += '\\', o += c;
    else if (static_cast<unsigned char>(c) < 0x20) o += ' ';
    else o += c;
  }
  return o + "\"";
}

struct Row {
  const Config* config;
  OurResult ours;
  std::string vtk_id;
};

void PrintTable(const std::vector<VolumeCase>& cases, const std::vector<bool>& used, const std::vector<Row>& rows,
                const VtkAnswers* vtk, int frames, int passes) {
  std::printf("\nrender_bench: %dx%d image, step %.1f voxel (of the smallest spacing), %d frames orbiting 3 deg/frame; "
              "ms per frame\n", kWidth, kHeight, kStep, frames);
  for (size_t i = 0; i < cases.size(); ++i) {
    if (!used[i]) continue;
    const VolumeCase& c = cases[i];
    if (c.vtk_opacity.empty()) {
      std::printf("  %s: %s Shepp-Logan, ct-bone, elevation 0, default lighting\n", c.key.c_str(), c.label.c_str());
    } else {
      std::printf("  %s: %s, skin over bone (issue 11), azimuth %g+, elevation %g, roll %g, light %.1f/%.1f/%.1f/%g\n",
                  c.key.c_str(), c.label.c_str(), c.azimuth0, c.elevation, c.roll, c.light.ambient, c.light.diffuse,
                  c.light.specular, c.light.shininess);
    }
  }
  std::printf("%-28s %7s %7s %7s %9s %7s %7s %6s %6s %6s | %7s %7s %6s %6s\n", "configuration", "median", "min", "max",
              "Msmp/s/c", "skipped", "1st fr", "grid", "class", "cover", "VTK med", "VTK 1st", "cover", "VTK/us");
  for (const Row& r : rows) {
    const RenderStats& s = r.ours.stats;
    const double total = static_cast<double>(s.samples + s.skipped);
    std::string vtk_med = "-", vtk_first = "-", ratio = "-", vtk_cover = "-";
    if (vtk && vtk->unavailable.empty()) {
      auto it = vtk->runs.find(r.vtk_id);
      if (it != vtk->runs.end() && it->second.ok) {
        vtk_med = Fixed(it->second.timing.median_ms, 1);
        vtk_first = Fixed(it->second.first_frame_ms, 0);
        ratio = Fixed(it->second.timing.median_ms / r.ours.timing.median_ms, 2);
        vtk_cover = Fixed(100 * it->second.coverage, 1) + "%";
        // The scenes must frame the same amount of volume for the times to compare.
        if (std::fabs(it->second.coverage - r.ours.coverage) > 0.02) vtk_cover += "!";
      } else {
        vtk_med = "n/a";
      }
    }
    std::printf("%-28s %7.1f %7.1f %7.1f %9.1f %6.1f%% %7.0f %6.1f %6.1f %5.1f%% | %7s %7s %6s %6s\n",
                r.config->name.c_str(), r.ours.timing.median_ms, r.ours.timing.min_ms, r.ours.timing.max_ms,
                s.seconds > 0 ? s.samples / s.seconds / 1e6 / r.config->threads : 0.0,
                total > 0 ? 100.0 * s.skipped / total : 0.0, r.ours.first_frame_ms, r.ours.grid_ms,
                r.ours.classify_ms, 100 * r.ours.coverage, vtk_med.c_str(), vtk_first.c_str(), vtk_cover.c_str(),
                ratio.c_str());
  }
  std::printf("  Msmp/s/c: samples classified per second of cast time per thread (RenderStats.samples / seconds /\n"
              "  threads). skipped: share of ray steps skipped as empty space. 1st fr: the warm-up frame, including\n"
              "  the BlockGrid and GradientVolume builds (grid) and the classification (class). cover: share of the image's pixels\n"
              "  the volume covers in the first frame ('!': ours and VTK's differ by more than 2 points).\n"
              "  VTK: vtkFixedPointVolumeRayCastMapper, same threads, nearest or linear interpolation to match\n"
              "  our sampler, always gradient-shaded; VTK 1st includes its gradient precomputation. VTK/us > 1\n"
              "  means we are faster. With VTK, both sides run %d times, in turns (ours, VTK, ours, VTK, ...):\n"
              "  median is the fastest pass's median (interference on this VM only adds time), min and max over all.\n",
              passes);
  if (!vtk) {
    std::printf("VTK: not run (no --vtk-command)\n");
  } else if (!vtk->unavailable.empty()) {
    std::printf("VTK: unavailable (%s)\n", vtk->unavailable.c_str());
  } else {
    std::printf("VTK %s:", vtk->version.empty() ? "(version unknown)" : vtk->version.c_str());
    for (const auto& [id, v] : vtk->runs) {
      if (v.ok) std::printf(" %s %.1f ms (min %.1f, max %.1f)", id.c_str(), v.timing.median_ms, v.timing.min_ms,
                            v.timing.max_ms);
      else std::printf(" %s failed (%s)", id.c_str(), v.reason.c_str());
      std::printf(";");
    }
    std::printf("\n");
  }
}

Status WriteJson(const std::string& path, const std::vector<VolumeCase>& cases, const std::vector<Row>& rows,
                 const VtkAnswers* vtk, int frames) {
  std::ostringstream j;
  char date[32];
  const std::time_t now = std::time(nullptr);
  std::strftime(date, sizeof date, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  j << "{\n  \"benchmark\": \"render_bench\",\n  \"date\": \"" << date << "\",\n  \"cores\": "
    << std::thread::hardware_concurrency() << ",\n  \"width\": " << kWidth << ", \"height\": " << kHeight
    << ", \"frames\": " << frames << ", \"step\": " << Num(kStep) << ",\n  \"volumes\": {";
  for (size_t i = 0; i < cases.size(); ++i) {
    j << (i ? ", " : "") << JsonString(cases[i].key) << ": " << JsonString(cases[i].label);
  }
  j << "},\n  \"vtk\": ";
  if (!vtk) j << "{\"available\": false, \"reason\": \"not run\"}";
  else if (!vtk->unavailable.empty()) j << "{\"available\": false, \"reason\": " << JsonString(vtk->unavailable) << "}";
  else j << "{\"available\": true, \"version\": " << JsonString(vtk->version) << "}";
  j << ",\n  \"results\": [";
  for (size_t i = 0; i < rows.size(); ++i) {
    const Row& r = rows[i];
    const RenderStats& s = r.ours.stats;
    j << (i ? ",\n" : "\n") << "    {\"name\": " << JsonString(r.config->name) << ", \"volume\": "
      << JsonString(cases[r.config->volume].key) << ", \"sampler\": \"" << SamplerName(r.config->sampler)
      << "\", \"shading\": \"" << ShadingName(r.config->shading) << "\", \"threads\": " << r.config->threads
      << ", \"skipping\": " << (r.config->skipping ? "true" : "false") << ",\n     \"median_ms\": "
      << Num(r.ours.timing.median_ms) << ", \"min_ms\": " << Num(r.ours.timing.min_ms) << ", \"max_ms\": "
      << Num(r.ours.timing.max_ms) << ", \"first_frame_ms\": " << Num(r.ours.first_frame_ms)
      << ", \"grid_ms\": " << Num(r.ours.grid_ms) << ", \"classify_ms\": " << Num(r.ours.classify_ms) << ",\n     \"rays\": " << s.rays << ", \"samples\": " << s.samples
      << ", \"skipped\": " << s.skipped << ", \"terminated\": " << s.terminated << ", \"cast_seconds\": "
      << Num(s.seconds) << ", \"samples_per_second\": " << Num(s.seconds > 0 ? s.samples / s.seconds : 0)
      << ", \"coverage\": " << Num(r.ours.coverage);
    if (vtk && vtk->unavailable.empty()) {
      auto it = vtk->runs.find(r.vtk_id);
      if (it != vtk->runs.end() && it->second.ok) {
        j << ",\n     \"vtk\": {\"id\": " << JsonString(r.vtk_id) << ", \"median_ms\": " << Num(it->second.timing.median_ms)
          << ", \"min_ms\": " << Num(it->second.timing.min_ms) << ", \"max_ms\": " << Num(it->second.timing.max_ms)
          << ", \"first_frame_ms\": " << Num(it->second.first_frame_ms) << ", \"coverage\": "
          << Num(it->second.coverage) << "}, \"vtk_over_ours\": "
          << Num(it->second.timing.median_ms / r.ours.timing.median_ms);
      }
    }
    j << "}";
  }
  j << "\n  ]\n}\n";
  const std::string text = j.str();
  return WriteFile(path, text.data(), text.size());
}

void Usage() {
  std::fprintf(stderr,
               "usage: render_bench [--frames N] [--passes N] [--json FILE] [--vtk-command CMD | --vtk-unavailable WHY]\n"
               "                    [--only S[,S...]] [--analysis] [--keep DIR] [--reference DIR] [--no-vtk]\n"
               "  --frames N         timed frames per configuration (default 20), after one warm-up frame\n"
               "  --passes N         with VTK: passes of both sides, in turns (default 3); each side's\n"
               "                     median is its fastest pass's\n"
               "  --json FILE        also write the results as JSON\n"
               "  --vtk-command CMD  run CMD DIR for the VTK comparison (scripts/run-bench.sh sets it)\n"
               "  --vtk-unavailable WHY  no VTK comparison; the table says why\n"
               "  --only S[,S...]    only configurations whose name contains one of these\n"
               "  --analysis         add the analysis configurations (shading none, no skipping)\n"
               "  --keep DIR         write the VTK inputs and first-frame PNGs to DIR and keep them\n"
               "  --reference DIR    PSNR of each first frame against DIR/ours-NAME.png (an earlier --keep)\n"
               "  --no-vtk           skip the VTK comparison\n");
}

}  // namespace

// The command line.
struct Options {
  int frames = 20, passes = 3;
  std::string json, vtk_command, vtk_unavailable, only, keep, reference;
  bool analysis = false, no_vtk = false;
};

// Parses argv into *o; an exit code when the benchmark must stop (--help, a usage error).
std::optional<int> ParseOptions(int argc, char** argv, Options* o) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](std::string* out) -> bool {
      if (i + 1 >= argc) {
        Fail(a + " needs a value");
        return false;
      }
      *out = argv[++i];
      return true;
    };
    // A whole number lo..hi after the flag.
    auto count = [&](int lo, int hi, int* out) -> bool {
      std::string v;
      if (!value(&v)) return false;
      char* end = nullptr;
      const long n = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end || n < lo || n > hi) {
        Fail(a + " " + v + ": expected a whole number " + std::to_string(lo) + ".." + std::to_string(hi));
        return false;
      }
      *out = static_cast<int>(n);
      return true;
    };
    if (a == "--frames") {
      if (!count(1, 10000, &o->frames)) return kUsage;
    } else if (a == "--passes") {
      if (!count(1, 20, &o->passes)) return kUsage;
    } else if (a == "--json") {
      if (!value(&o->json)) return kUsage;
    } else if (a == "--vtk-command") {
      if (!value(&o->vtk_command)) return kUsage;
    } else if (a == "--vtk-unavailable") {
      if (!value(&o->vtk_unavailable)) return kUsage;
    } else if (a == "--only") {
      if (!value(&o->only)) return kUsage;
    } else if (a == "--keep") {
      if (!value(&o->keep)) return kUsage;
    } else if (a == "--reference") {
      if (!value(&o->reference)) return kUsage;
    } else if (a == "--analysis") {
      o->analysis = true;
    } else if (a == "--no-vtk") {
      o->no_vtk = true;
    } else if (a == "--help" || a == "-h") {
      Usage();
      return kOk;
    } else {
      Fail("unknown argument '" + a.substr(0, 60) + "'");
      Usage();
      return kUsage;
    }
  }
  return std::nullopt;
}

// The configurations to run: the real scans, the phantoms, with --analysis the analysis rows;
// with --only those whose name contains one of its comma-separated words (empty: none matched).
std::vector<Config> MakeConfigs(bool analysis, const std::string& only) {
  std::vector<Config> configs;
  const char* const keys[] = {"a", "b", "ct", "inv"};
  auto add = [&](size_t vol, Sampler sm, Shading sh, int threads, bool skipping = true, bool is_analysis = false) {
    const std::string key = keys[vol];
    std::string name = key + "-" + SamplerName(sm) + "-" + ShadingName(sh) + (skipping ? "" : "-noskip") + "-t" +
                       std::to_string(threads);
    configs.push_back({name, vol, sm, sh, threads, skipping, is_analysis});
  };
  // The real scans first: the scenes users look at (issue 11).
  for (size_t scan : {2, 3}) {
    for (int t : {2, 1}) add(scan, Sampler::kTrilinear, Shading::kGradient, t);
  }
  for (int t : {2, 1}) {
    add(0, Sampler::kNearest, Shading::kGradient, t);
    add(0, Sampler::kTrilinear, Shading::kGradient, t);
  }
  add(0, Sampler::kTrilinear, Shading::kZBuffer, 2);
  add(1, Sampler::kNearest, Shading::kGradient, 2);
  add(1, Sampler::kTrilinear, Shading::kGradient, 2);
  add(1, Sampler::kTrilinear, Shading::kZBuffer, 2);
  if (analysis) {
    // What gradient shading and empty-space skipping cost or save on (a), one thread so that
    // the figures are not mixed with thread scaling.
    add(0, Sampler::kTrilinear, Shading::kNone, 1, true, true);
    add(0, Sampler::kTrilinear, Shading::kGradient, 1, false, true);
    add(0, Sampler::kNearest, Shading::kNone, 1, true, true);
    for (size_t scan : {2, 3}) {
      add(scan, Sampler::kTrilinear, Shading::kNone, 1, true, true);
      add(scan, Sampler::kTrilinear, Shading::kNone, 2, true, true);
    }
  }
  if (!only.empty()) {
    // A comma-separated list: configurations whose name contains any of them.
    std::vector<std::string> wanted;
    for (size_t start = 0;;) {
      const size_t comma = only.find(',', start);
      wanted.push_back(only.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
      if (comma == std::string::npos) break;
      start = comma + 1;
    }
    std::erase_if(configs, [&](const Config& c) {
      return std::none_of(wanted.begin(), wanted.end(),
                          [&](const std::string& w) { return c.name.find(w) != std::string::npos; });
    });
  }

  return configs;
}

// Passes 2..passes of both sides, in turns, after the first: ours, then VTK's. This VM's speed
// drifts (other tenants), and at times its second core is taken for a minute (2 threads then run
// slower than 1). Interference only ever adds time, so each side's figure is its fastest pass's
// median; min and max are over all. False when one of our renders failed (said).
bool MorePasses(int passes, int frames, double rotate, const std::vector<VolumeCase>& cases,
                const std::string& vtk_command, const std::string& workdir, std::vector<Row>* rows_out,
                VtkAnswers* vtk) {
  std::vector<Row>& rows = *rows_out;
  for (int pass = 2; pass <= passes; ++pass) {
    for (Row& row : rows) {
      std::fprintf(stderr, "render_bench: %s, pass %d of %d ...", row.config->name.c_str(), pass, passes);
      std::fflush(stderr);
      auto r = RunOurs(*row.config, cases[row.config->volume], frames, rotate, "");
      if (!r.ok()) {
        std::fprintf(stderr, "\n");
        Fail(row.config->name + ": " + r.status().message());
        return false;
      }
      std::fprintf(stderr, " median %.1f ms\n", r.value().timing.median_ms);
      const double best_median = row.ours.timing.median_ms;
      row.ours.frame_ms.insert(row.ours.frame_ms.end(), r.value().frame_ms.begin(), r.value().frame_ms.end());
      row.ours.timing = Summarize(row.ours.frame_ms);
      row.ours.timing.median_ms = std::min(best_median, r.value().timing.median_ms);
      row.ours.stats.Add(r.value().stats);
    }
    std::fprintf(stderr, "render_bench: VTK comparison, pass %d of %d ...\n", pass, passes);
    const VtkAnswers again = RunVtk(vtk_command, workdir);
    for (auto& [id, v] : vtk->runs) {
      const auto it = again.runs.find(id);
      if (it == again.runs.end() || !it->second.ok) continue;
      if (!v.ok) {
        v = it->second;
        continue;
      }
      v.timing.median_ms = std::min(v.timing.median_ms, it->second.timing.median_ms);
      v.timing.min_ms = std::min(v.timing.min_ms, it->second.timing.min_ms);
      v.timing.max_ms = std::max(v.timing.max_ms, it->second.timing.max_ms);
    }
  }
  return true;
}

int Main(int argc, char** argv) {
  Options opt;
  if (auto rc = ParseOptions(argc, argv, &opt)) return *rc;
  const int frames = opt.frames, passes = opt.passes;
  const double rotate = 3;
  const std::string &json = opt.json, &vtk_command = opt.vtk_command, &vtk_unavailable = opt.vtk_unavailable,
                    &keep = opt.keep, &reference = opt.reference;
  const bool no_vtk = opt.no_vtk;
  std::vector<Config> configs = MakeConfigs(opt.analysis, opt.only);
  if (configs.empty()) {
    Fail("--only " + opt.only.substr(0, 60) + " matches no configuration (names look like a-trilinear-gradient-t2)");
    return kUsage;
  }

  std::vector<VolumeCase> cases;
  std::vector<bool> used(4, false);
  for (const auto& c : configs) used[c.volume] = true;
  {
    const auto t0 = std::chrono::steady_clock::now();
    const std::string data = std::getenv("SHASTRA_DATA") ? std::getenv("SHASTRA_DATA") : "../shared/data";
    std::vector<Result<VolumeCase>> made;
    made.push_back(MakeCase("a", {512, 512, 113}, ScalarType::kU16, used[0]));
    made.push_back(MakeCase("b", {256, 256, 256}, ScalarType::kU8, used[1]));
    // CThead's z runs from the top of the head down: elevation -15 and a 180 degree roll put
    // the eye 15 degrees above the head's horizon with the head upright. InVesalius' z runs up
    // and its rows from the back of the head: azimuth 180 faces it.
    made.push_back(MakeScanCase("ct", data + "/CThead.nhdr", 0, 0, -15, 180, used[2]));
    made.push_back(MakeScanCase("inv", data + "/InVesalius_Cranium.nhdr", -1024, 180, 15, 0, used[3]));
    for (auto& m : made) {
      if (!m.ok()) {
        Fail("cannot make the volumes: " + m.status().message());
        return kFailure;
      }
      cases.push_back(std::move(m.value()));
    }
    std::fprintf(stderr, "render_bench: volumes made or read in %.1f s\n",
                 std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  // A real scan that is not there drops its configurations (the table says why).
  std::vector<std::string> dropped;
  for (size_t i = 0; i < cases.size(); ++i) {
    if (used[i] && !cases[i].available) {
      dropped.push_back(cases[i].key + ": " + cases[i].missing);
      used[i] = false;
    }
  }
  std::erase_if(configs, [&](const Config& c) { return !cases[c.volume].available; });

  auto dir = WorkDir::Make(keep);
  if (!dir.ok()) {
    Fail(dir.status().message());
    return kFailure;
  }
  const std::string workdir = dir.value()->path();

  std::vector<Row> rows;
  for (const auto& c : configs) {
    std::fprintf(stderr, "render_bench: %s ...", c.name.c_str());
    std::fflush(stderr);
    const std::string png = keep.empty() ? "" : workdir + "/ours-" + c.name + ".png";
    auto r = RunOurs(c, cases[c.volume], frames, rotate, png);
    if (!r.ok()) {
      std::fprintf(stderr, "\n");
      Fail(c.name + ": " + r.status().message());
      return kFailure;
    }
    std::fprintf(stderr, " median %.1f ms\n", r.value().timing.median_ms);
    rows.push_back({&c, r.value(), VtkRunId(c, cases[c.volume])});
  }

  std::unique_ptr<VtkAnswers> vtk;
  if (!no_vtk && !vtk_unavailable.empty()) {
    vtk = std::make_unique<VtkAnswers>();
    vtk->unavailable = vtk_unavailable;
  } else if (!no_vtk && !vtk_command.empty()) {
    std::vector<VtkRun> runs;
    for (const auto& c : configs) {
      if (c.analysis) continue;
      const std::string id = VtkRunId(c, cases[c.volume]);
      if (std::none_of(runs.begin(), runs.end(), [&](const VtkRun& r) { return r.id == id; })) {
        runs.push_back({id, c.volume, c.sampler == Sampler::kNearest ? "nearest" : "linear", c.threads});
      }
    }
    vtk = std::make_unique<VtkAnswers>();
    if (!runs.empty()) {
      Status st = WriteCases(workdir, cases, used, runs, frames, rotate);
      if (!st.ok()) {
        vtk->unavailable = "cannot write its inputs: " + st.message();
      } else {
        std::fprintf(stderr, "render_bench: VTK comparison (%zu runs) ...\n", runs.size());
        *vtk = RunVtk(vtk_command, workdir);
      }
    }
  }

  if (vtk && vtk->unavailable.empty() && !vtk->runs.empty() &&
      !MorePasses(passes, frames, rotate, cases, vtk_command, workdir, &rows, vtk.get())) {
    return kFailure;
  }
  if (!reference.empty()) {
    for (Row& row : rows) {
      auto ref = xs::ReadPng(reference + "/ours-" + row.config->name + ".png");
      if (ref.ok() && ref.value().rgba.size() == row.ours.first_rgba.size()) {
        row.ours.psnr = Psnr(ref.value().rgba, row.ours.first_rgba);
      }
    }
  }

  PrintTable(cases, used, rows, vtk.get(), frames, passes);
  if (!reference.empty()) {
    std::printf("PSNR of the first frame against %s/ours-NAME.png:", reference.c_str());
    for (const Row& row : rows) {
      if (row.ours.psnr < 0) std::printf(" %s (no reference)", row.config->name.c_str());
      else if (std::isinf(row.ours.psnr)) std::printf(" %s identical", row.config->name.c_str());
      else std::printf(" %s %.1f dB", row.config->name.c_str(), row.ours.psnr);
      std::printf(";");
    }
    std::printf("\n");
  }
  for (const auto& d : dropped) std::printf("skipped %s\n", d.c_str());
  if (!json.empty()) {
    Status st = WriteJson(json, cases, rows, vtk.get(), frames);
    if (!st.ok()) {
      Fail("--json: " + st.message());
      return kFailure;
    }
    std::printf("wrote %s\n", json.c_str());
  }
  return kOk;
}

}  // namespace shastra

int main(int argc, char** argv) {
  shastra::KeepFrameBuffers();  // as shastra render does
  return shastra::Main(argc, argv);
}
