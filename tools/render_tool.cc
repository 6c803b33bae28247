// `shastra render`: the scriptable front door to the ray caster.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <numeric>
#include <thread>

#include "base/malloc_tuning.h"
#include "base/parallel.h"
#include "kernel/kernel.h"
#include "renderd/client.h"
#include "renderd/index_cache.h"
#include "tools/tools.h"
#include "volume/mapped.h"
#include "volume/render.h"
#include "volume/view_spec.h"
#include "volume/volume.h"
#include "xdr/conn.h"
#include "xs/xs.h"

namespace shastra {

namespace {

const ToolSpec& Spec() {
  static const ToolSpec kSpec = [] {
    ToolSpec s = {
        "render", "FILE -o OUT.png [options]",
        "Ray cast a volume (NIfTI, NRRD, MetaImage, DICOM directory or --raw brick) to a PNG:\n"
        "front-to-back compositing with early ray termination, empty-space skipping, and\n"
        "z-buffer or gradient shading. The image does not depend on --threads.",
        {
            {"output", "OUT.png", "output PNG; with --frames, a printf pattern like out-%03d.png writes every frame"},
            {"size", "WxH", "image size (default 512x512)"},
            {"tf", "NAME|FILE", "transfer function: ct-bone (default), ct-skin (opaque skin), ct-skin-bone (skin faint over bone), ct-soft, mri-head, grey, or a file"},
            {"hu-offset", "N", "CT presets: the file stores HU + N (default: 0 if the data goes below -200, else 1024)"},
            {"sampler", "KIND", "nearest (3D DDA through voxels, as the paper) or trilinear (default)"},
            {"step", "S", "trilinear sample distance in voxels (default 0.5)"},
            {"shading", "KIND", "none, zbuffer (the paper's depth-image normals) or gradient (default)"},
            {"termination", "T", "stop a ray when its transmittance falls below T (default 0.02)"},
            {"cutaway", "SPEC", "plane:nx,ny,nz,d or box:x0,y0,z0,x1,y1,z1 (voxel coordinates; box values may be N%), or "
                                "side:anterior|posterior|left|right|superior|inferior[:P%] (that part of the patient, "
                                "default 50%)", true},
            {"view", "SIDE", "look at the patient from anterior (default), posterior, left, right, superior or "
                             "inferior, superior up (by the file's orientation, or --orient)"},
            {"azimuth", "DEG", "turn the camera about the patient's superior axis (the volume's z for LPS)"},
            {"elevation", "DEG", "raise the camera towards superior"},
            {"roll", "DEG", "turn the image about the view direction"},
            {"zoom", "Z", "magnify (default 1: the whole volume fits)"},
            {"fov", "DEG", "vertical field of view for perspective (default 30)"},
            {"ortho", nullptr, "orthographic instead of perspective projection"},
            {"eye", "X,Y,Z", "camera position in mm, volume centre at 0 (with --at, --up)"},
            {"at", "X,Y,Z", "point looked at (default 0,0,0)"},
            {"up", "X,Y,Z", "up direction (default 0,0,1)"},
            {"pan", "X,Y", "move the camera and the point it looks at X mm right and Y mm up in the image"},
            {"background", "R,G,B[,A]", "background colour 0..1 (default 0,0,0); A < 1 writes RGBA"},
            {"threads", "N", "worker threads (default: all cores)"},
            {"depth", "FILE.png", "also write the depth image (16-bit grey; 65535 = nothing hit)"},
            {"stats", nullptr, "print rays, samples, skipped samples, early-terminated rays, time"},
            {"frames", "N", "render N frames, turning the azimuth by --rotate each; prints per-frame times"},
            {"rotate", "DEG", "azimuth step between frames (default 3; 0 with --time-step)"},
            {"time-step", "K", "with --frames, move K time steps a frame through a 4D file, from --time, wrapping "
                               "round at its last step (K may be negative)"},
            {"no-skip", nullptr, "disable empty-space skipping (to measure what it saves)"},
            {"no-jitter", nullptr, "trilinear: sample every ray at the same lattice (shows wood-grain rings)"},
            {"servers", "H:P,H:P", "render on these render servers (shastra renderd) instead of locally"},
            {"kernel", "H:P", "ask this kernel for render servers (--nservers), reusing idle ones, spawning the rest"},
            {"nservers", "N", "with --kernel: how many render servers (default 2)"},
            {"secret-file", "F", "the shared secret of the kernel and its servers"},
            {"partition", "SPEC", "image cells: equal:SIZE (default equal:64) or adaptive:MIN_KB,MAX_KB"},
            {"codec", "C", "voxel coding on the wire: rle0 (default), zstd or none"},
            {"in-flight", "N", "cells outstanding per server (default 3)"},
            {"timeout", "MS", "give up on a server that does not answer for MS milliseconds (default 30000)"},
            {"show-partition", "FILE.png", "also write the image with cell borders, tinted by server"},
            {"no-cache", nullptr, "send each cell's exact voxels every frame instead of cached volume blocks"},
            {"send-data", nullptr, "send the volume's blocks even to servers that could read its file themselves (--data-root)"},
        },
        1, 1, "output"};
    for (const auto& f : VolumeFlags()) s.flags.push_back(f);
    return s;
  }();
  return kSpec;
}

Status ParseVec(const ParsedArgs& args, const char* name, Vec3* out) {
  if (!args.has(name)) return Status::Ok();
  auto v = ParseList(std::string("--") + name, args.get(name), 3);
  if (!v.ok()) return v.status();
  *out = {v.value()[0], v.value()[1], v.value()[2]};
  return Status::Ok();
}

// Frame f's camera: the orbit turned to `azimuth` (f * --rotate), then moved by --pan (X, Y; none
// when empty).
Camera FrameCamera(const std::vector<double>& pan, const VoxelView& vol, Camera orbit, double azimuth) {
  orbit.azimuth = azimuth;
  return pan.empty() ? orbit : PanCamera(orbit, vol.dims, vol.spacing, pan[0], pan[1]);
}

// `lo`..`hi`: the voxels' value range (what the transfer function's presets are placed by).
Status Settings(const ParsedArgs& args, const VoxelView& vol, const Axes& axes, double lo, double hi,
                RenderSettings* s, std::string* tf_note) {
  auto size = ParseSize("--size", args.get("size", "512x512"), 2);
  if (!size.ok()) return size.status();
  s->width = static_cast<int>(size.value()[0]);
  s->height = static_cast<int>(size.value()[1]);
  // The view's flags (volume/view_spec.h: the same table as POLY's view attributes), each given
  // value in turn, or the default; --pan moves each frame's camera (FrameCamera).
  ViewContext ctx;
  ctx.dims = vol.dims, ctx.spacing = vol.spacing;
  ctx.axes = axes;
  ctx.tf.data_min = lo, ctx.tf.data_max = hi;
  if (args.has("hu-offset")) {
    auto o = args.Double("hu-offset", 0);
    if (!o.ok()) return o.status();
    ctx.tf.has_hu_offset = true;
    ctx.tf.hu_offset = o.value();
  }
  for (const ViewAttribute& a : ViewAttributes()) {
    if (!a.flag || !a.apply || a.syntax == ViewSyntax::kPan) continue;
    const std::vector<std::string> given = args.has(a.flag) ? args.all(a.flag) : std::vector<std::string>{a.fallback};
    for (const std::string& v : given) {
      if (!v.empty()) SHASTRA_RETURN_IF_ERROR(ApplyViewFlag(a, v, ctx, s));
    }
  }
  if (args.has("ortho")) s->camera.projection = Projection::kOrthographic;
  if (args.has("eye")) {
    s->camera.explicit_eye = true;
    SHASTRA_RETURN_IF_ERROR(ParseVec(args, "eye", &s->camera.eye));
    SHASTRA_RETURN_IF_ERROR(ParseVec(args, "at", &s->camera.at));
    SHASTRA_RETURN_IF_ERROR(ParseVec(args, "up", &s->camera.up));
  } else if (args.has("at") || args.has("up")) {
    return InvalidArgument("--at and --up need --eye");
  }
  if (args.has("background")) {
    auto bg = ParseList("--background", args.get("background"), 0);
    if (!bg.ok()) return bg.status();
    if (bg->size() != 3 && bg->size() != 4) return InvalidArgument("--background needs R,G,B or R,G,B,A");
    for (size_t i = 0; i < bg->size(); ++i) {
      if (bg.value()[i] < 0 || bg.value()[i] > 1) return InvalidArgument("--background components must be in 0..1");
      s->background[i] = static_cast<float>(bg.value()[i]);
    }
  }
  s->empty_space_skipping = !args.has("no-skip");
  s->jitter = !args.has("no-jitter");
  const std::string tf_name = args.get("tf", ViewDefault("tf"));
  if (tf_name.rfind("ct-", 0) == 0) {
    *tf_note = "tf " + tf_name + " (HU offset " + std::to_string(static_cast<int>(HuOffset(ctx.tf))) + ")";
  } else {
    *tf_note = "tf " + tf_name;
  }
  return ValidateSettings(*s);
}

// The pattern with its one %d (an optional 0 and width: %03d) as `frame` and %% as %; false for
// any other % (never given to printf: "out-%s.png" must not read what is not there).
bool ExpandFramePattern(const std::string& p, int frame, std::string* out) {
  out->clear();
  int conversions = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    if (p[i] != '%') {
      *out += p[i];
      continue;
    }
    if (i + 1 < p.size() && p[i + 1] == '%') {
      *out += '%';
      ++i;
      continue;
    }
    size_t j = i + 1;
    const bool zero = j < p.size() && p[j] == '0';
    if (zero) ++j;
    size_t width = 0;
    while (j < p.size() && p[j] >= '0' && p[j] <= '9' && width <= 64) width = width * 10 + static_cast<size_t>(p[j] - '0'), ++j;
    if (j >= p.size() || p[j] != 'd' || width > 64) return false;
    std::string number = std::to_string(frame);
    if (number.size() < width) number = std::string(width - number.size(), zero ? '0' : ' ') + number;
    *out += number;
    i = j;
    ++conversions;
  }
  return conversions <= 1;
}

std::string FramePath(const std::string& pattern, int frame) {
  if (pattern.find('%') == std::string::npos) return pattern;
  std::string out;
  return ExpandFramePattern(pattern, frame, &out) ? out : pattern;  // (checked by RunRender first)
}

Status WriteOutputs(const RenderedImage& img, const RenderSettings& s, const ViewGeometry& geometry,
                    const std::string& out, const std::string& depth_path) {
  xs::Canvas canvas(img.width, img.height);
  canvas.rgba = img.rgba;
  SHASTRA_RETURN_IF_ERROR(xs::WritePng(canvas, out, s.background[3] < 1.0f));
  if (!depth_path.empty()) {
    SHASTRA_RETURN_IF_ERROR(xs::WritePng16(DepthTo16(img.depth, geometry), img.width, img.height, depth_path));
  }
  return Status::Ok();
}

// What the frames were written to: the file, or for a pattern the first and last ("f-00.png ..
// f-23.png, 24 files"; the last frame only when the pattern has no %).
std::string Written(const std::string& pattern, long long frames) {
  if (frames <= 1 || FramePath(pattern, 0) == pattern) return FramePath(pattern, 0);
  return FramePath(pattern, 0) + " .. " + FramePath(pattern, static_cast<int>(frames - 1)) + ", " +
         std::to_string(frames) + " files";
}

// Which time step each frame shows: --time, then --time-step K further each frame, wrapping round.
struct TimePlan {
  int64_t first = 0, step = 0, count = 1;
  int64_t At(long long frame) const {
    const int64_t t = (first + static_cast<int64_t>(frame % count) * (step % count)) % count;
    return t < 0 ? t + count : t;
  }
  // " over time steps 3..7 of 10" for the summary line ("" without --time-step).
  std::string Shown(long long frames) const {
    if (step == 0) return "";
    const long long distinct = std::min<long long>(frames, count / std::gcd(count, std::abs(step) % count));
    return ", showing " + std::to_string(distinct) + " of " + std::to_string(count) + " time steps (from " +
           std::to_string(first) + ", " + (step > 0 ? "+" : "") + std::to_string(step) + " a frame)";
  }
};

// Time step `t` of `path`, read as the first was (its notes printed only for the first).
Result<Volume> LoadStep(const ParsedArgs& args, const std::string& path, int64_t t) {
  auto options = ReadOptionsFrom(args);
  if (!options.ok()) return options.status();
  options->time = t;
  return ReadVolume(path, options.value());
}

// On render servers (--servers, or --kernel's): the frames, their files and the line of what was
// sent.
// `mapped`, when set, is the volume named by its file (data by reference); else `volume`.
int RenderDistributed(const ParsedArgs& args, std::shared_ptr<const Volume> volume,
                      std::shared_ptr<const MappedVolume> mapped, RenderSettings settings, const std::string& tf_note,
                      const std::vector<double>& pan, long long frame_count, double rotate_deg,
                      const TimePlan& time) {
  Status st;
  DistributedOptions opt;
  if (auto rc = ReadSecretFlag("render", args, &opt.secret)) return *rc;
  if (args.has("kernel")) {
    auto n = args.Int("nservers", 2, 1, 64);
    if (!n.ok()) return Fail("render", n.status());
    auto got = kernel::Broker(args.get("kernel"), "renderd", static_cast<uint32_t>(n.value()), opt.secret, 60000);
    if (!got.ok()) return Fail("render", got.status());
    for (const auto& e : got.value()) opt.servers.push_back(kernel::Location(e));
    if (opt.servers.size() < static_cast<size_t>(n.value())) {
      std::fprintf(stderr, "shastra render: warning: the kernel found %zu of %lld render servers\n", opt.servers.size(),
                   n.value());
    }
  } else {
    auto servers = ParseServerList(args.get("servers"));
    if (!servers.ok()) return Fail("render", servers.status());
    opt.servers = servers.value();
  }
  if (Status st = ParsePartition(args.get("partition", "equal:64"), &opt); !st.ok()) {
    return UsageError("render", "--" + st.message());
  }
  if (args.has("codec") && !xdr::ParseCodec(args.get("codec"), &opt.codec)) {
    return UsageError("render", "--codec " + Quote(args.get("codec")) + " is not rle0, zstd or none");
  }
  auto in_flight = args.Int("in-flight", 3, 1, 64);
  if (!in_flight.ok()) return Fail("render", in_flight.status());
  opt.in_flight = static_cast<int>(in_flight.value());
  auto timeout = args.Int("timeout", 30000, 100, 3600000);
  if (!timeout.ok()) return Fail("render", timeout.status());
  opt.timeout_ms = static_cast<int>(timeout.value());
  if (isatty(2)) {
    opt.progress = [](const FrameProgress& p) {
      // Blocks only while they are being sent (the first frame of a volume): later frames send few.
      char blocks[96] = "";
      if (p.blocks_by_file > 0) {
        std::snprintf(blocks, sizeof blocks, ", blocks sent %zu, read by the servers %zu (%zu in view)", p.blocks_sent,
                      p.blocks_by_file, p.blocks_in_view);
      } else if (p.blocks_sent > 0) {
        std::snprintf(blocks, sizeof blocks, ", blocks sent %zu (%zu in view)", p.blocks_sent, p.blocks_in_view);
      }
      std::fprintf(stderr, "\rcells %zu/%zu%s, %.1f MB sent%s", p.cells_done, p.cells, blocks, p.bytes_sent / 1e6,
                   p.cells_done == p.cells ? "\n" : "");
    };
  }
  opt.cache = !args.has("no-cache");
  VoxelView view = mapped ? ViewOf(*mapped) : ViewOf(*volume);
  Coordinator coordinator(opt);
  const Camera orbit = settings.camera;
  std::vector<double> times, mbytes;
  DistributedStats ds, total;
  int64_t held = time.first;
  const std::string path = args.positional()[0];
  for (int f = 0; f < frame_count; ++f) {
    if (const int64_t t = time.At(f); t != held) {
      // The next time step: named again by its file, or read and sent; the servers' block caches
      // keep what the steps share (blocks are named by their contents).
      if (mapped) {
        auto options = ReadOptionsFrom(args);
        if (!options.ok()) return Fail("render", options.status());
        options->time = t;
        auto next = MappedVolume::Open(path, options.value());
        if (!next.ok()) return Fail("render", next.status());
        mapped = next.value();
        view = ViewOf(*mapped);
      } else {
        auto next = LoadStep(args, path, t);
        if (!next.ok()) return Fail("render", next.status());
        volume = std::make_shared<const Volume>(std::move(next.value()));
        view = ViewOf(*volume);
      }
      held = t;
    }
    settings.camera = FrameCamera(pan, view, orbit, orbit.azimuth + f * rotate_deg);
    const auto t0 = std::chrono::steady_clock::now();
    auto img = mapped ? coordinator.Render(mapped, settings, &ds) : coordinator.Render(volume, settings, &ds);
    times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    if (!img.ok()) return Fail("render", img.status());
    if (settings.camera.mirrored) MirrorImage(&img.value());  // a left-handed grid: the patient as seen
    mbytes.push_back(ds.bytes_sent / 1e6);
    total.bytes_sent += ds.bytes_sent, total.raw_bytes += ds.raw_bytes, total.requeued += ds.requeued;
    total.resent += ds.resent;
    for (const auto& e : ds.cell_errors) std::fprintf(stderr, "shastra render: warning: %s (re-queued)\n", e.c_str());
    for (const auto& e : ds.server_failures) std::fprintf(stderr, "shastra render: warning: server %s\n", e.c_str());
    // (Each server's reason ends "; the client sends the blocks".)
    for (const auto& e : ds.source_refused) std::fprintf(stderr, "shastra render: note: server %s\n", e.c_str());
    total.blocks_by_file += ds.blocks_by_file;
    if (args.has("stats") && f == 0 && (ds.index_seconds > 0 || ds.index_cached)) {
      std::printf("block hashes: %s in %.3f s\n", ds.index_cached ? "read from the cache" : "computed", ds.index_seconds);
    }
    if (frame_count > 1 && args.has("stats")) {
      std::printf("frame %d: %.1f ms, %zu cells, %.3f MB sent, %.3f MB back, %zu blocks sent, %zu named from the cache%s%s\n",
                  f, times.back() * 1e3, ds.cells, ds.bytes_sent / 1e6, ds.bytes_received / 1e6, ds.blocks_sent,
                  ds.blocks_referenced,
                  ds.blocks_by_place ? (" (" + std::to_string(ds.blocks_by_place) + " by place)").c_str() : "",
                  ds.blocks_by_file ? (", " + std::to_string(ds.blocks_by_file) + " read by the servers from the file").c_str() : "");
    }
    const std::string out = FramePath(args.get("output"), f);
    const bool last = f + 1 == frame_count;
    if (!last && out == args.get("output")) continue;
    const ViewGeometry geo(view.dims, view.spacing, settings.camera, settings.width, settings.height);
    st = WriteOutputs(img.value(), settings, geo, out, args.has("depth") ? FramePath(args.get("depth"), f) : "");
    if (st.ok() && last && args.has("show-partition")) {
      xs::Canvas shown(img->width, img->height);
      shown.rgba = img->rgba;
      std::vector<Rect> cells = ds.cell_rects;
      if (settings.camera.mirrored) MirrorRects(&cells, img->width);  // as the image is shown
      DrawCellOverlay(&shown, cells, ds.cell_server);
      st = xs::WritePng(shown, args.get("show-partition"), false);
    }
    if (!st.ok()) return Fail("render", st);
  }
  char voxels[160];
  if (mapped && ds.raw_bytes == 0 && (total.blocks_by_file > 0 || ds.servers_mapped > 0)) {
    std::snprintf(voxels, sizeof voxels, "the servers read the voxels from %s", mapped->layout().path.c_str());
  } else if (ds.raw_bytes > 0) {
    std::snprintf(voxels, sizeof voxels, "%.1f MB of voxels, %s %.2f:1", ds.raw_bytes / 1e6, xdr::CodecName(opt.codec),
                  static_cast<double>(ds.raw_bytes) / static_cast<double>(ds.bytes_sent));
  } else {
    std::snprintf(voxels, sizeof voxels, "every voxel already cached on the servers");
  }
  std::printf("wrote %s (%dx%d, %s, %s, %s) on %zu servers: %zu cells, %.2f MB sent (%s), %.2f MB back, "
              "%zu re-queued, %.3f s\n",
              Written(args.get("output"), frame_count).c_str(), settings.width, settings.height, SamplerName(settings.sampler),
              ShadingName(settings.shading), tf_note.c_str(), opt.servers.size(), ds.cells, ds.bytes_sent / 1e6, voxels,
              ds.bytes_received / 1e6, ds.requeued, times.back());
  if (frame_count > 1) {
    std::vector<double> sorted = times, later(mbytes.begin() + 1, mbytes.end());
    std::sort(sorted.begin(), sorted.end());
    std::sort(later.begin(), later.end());
    std::printf("frames: %lld  median %.1f ms  min %.1f ms  max %.1f ms; MB sent: first frame %.3f, later median %.3f "
                "(block cache %s)%s\n",
                frame_count, 1e3 * sorted[sorted.size() / 2], 1e3 * sorted.front(), 1e3 * sorted.back(),
                mbytes.front(), later[later.size() / 2], opt.cache ? "on" : "off", time.Shown(frame_count).c_str());
  }
  return kExitOk;
}

// Here, on `threads` threads: the frames, their files and, with --stats, where the time went.
int RenderLocal(const ParsedArgs& args, Volume first, RenderSettings settings, const std::string& tf_note,
                const std::vector<double>& pan, long long frame_count, double rotate_deg, int threads, double load_s,
                const TimePlan& time) {
  Status st;
  Volume volume = std::move(first);
  int64_t held = time.first;
  Brick brick = WholeBrick(volume);
  std::shared_ptr<const BlockGrid> grid;
  // The trilinear caster's voxels with their central differences, once for every frame (of a
  // time step): by brick, near what the transfer function shows, when that costs less than for
  // every voxel.
  std::shared_ptr<const GradientVolume> gradients;
  double grid_s = 0, gradients_s = 0;
  auto prepare = [&]() {
    const auto t_grid = std::chrono::steady_clock::now();
    grid = BlockGrid::Build(brick, threads);
    const auto t_gradients = std::chrono::steady_clock::now();
    grid_s += std::chrono::duration<double>(t_gradients - t_grid).count();
    gradients = GradientVolume::ForLocal(brick, grid, settings, threads);
    gradients_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_gradients).count();
  };
  prepare();
  double classify_s = 0;
  const Rect whole{0, 0, settings.width, settings.height};
  std::vector<double> times;
  RenderStats total;
  const Camera orbit = settings.camera;
  std::unique_ptr<Renderer> previous;
  for (int f = 0; f < frame_count; ++f) {
    if (const int64_t t = time.At(f); t != held) {  // the next time step, and what is made of it
      const auto t_load = std::chrono::steady_clock::now();
      previous.reset();
      gradients.reset();
      auto next = LoadStep(args, args.positional()[0], t);
      if (!next.ok()) return Fail("render", next.status());
      volume = std::move(next.value());
      brick = WholeBrick(volume);
      held = t;
      load_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_load).count();
      prepare();
    }
    settings.camera = FrameCamera(pan, ViewOf(volume), orbit, orbit.azimuth + f * rotate_deg);
    const auto t0 = std::chrono::steady_clock::now();
    auto renderer = Renderer::Create(brick, settings, grid, previous.get(), gradients);
    if (!renderer.ok()) return Fail("render", renderer.status());
    if (!renderer.value()->PrepareRecords({}, {}, threads)) {  // (no room left: every voxel's)
      gradients = GradientVolume::Build(brick, threads);
      renderer = Renderer::Create(brick, settings, grid, previous.get(), gradients);
      if (!renderer.ok()) return Fail("render", renderer.status());
    }
    classify_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // Progress on a terminal only: tiles done / total, at most ~20 updates a second.
    Renderer::Progress progress;
    if (isatty(2) && frame_count == 1) {
      progress = [last = std::chrono::steady_clock::time_point()](int64_t done, int64_t total) mutable {
        const auto now = std::chrono::steady_clock::now();
        if (done < total && now - last < std::chrono::milliseconds(50)) return;
        last = now;
        std::fprintf(stderr, "\rrendering: %lld/%lld tiles%s", static_cast<long long>(done),
                     static_cast<long long>(total), done == total ? "\n" : "");
      };
    }
    RenderedImage img = renderer.value()->Render(whole, threads, progress);
    if (settings.camera.mirrored) MirrorImage(&img);  // a left-handed grid: the patient as seen
    times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    total.Add(img.stats);
    const std::string out = FramePath(args.get("output"), f);
    const bool last = f + 1 == frame_count;
    if (last || out != args.get("output")) {
      st = WriteOutputs(img, settings, renderer.value()->geometry(), out,
                        args.has("depth") ? FramePath(args.get("depth"), f) : "");
      if (!st.ok()) return Fail("render", st);
    }
    if (isatty(2) && frame_count > 1) std::fprintf(stderr, "\rframe %d/%lld", f + 1, frame_count);
    previous = std::move(renderer.value());
  }
  if (isatty(2) && frame_count > 1) std::fprintf(stderr, "\n");
  std::printf("wrote %s (%dx%d, %s, %s, %s)\n", Written(args.get("output"), frame_count).c_str(), settings.width, settings.height,
              SamplerName(settings.sampler), ShadingName(settings.shading), tf_note.c_str());
  if (frame_count > 1) {
    std::vector<double> sorted = times;
    std::sort(sorted.begin(), sorted.end());
    std::printf("frames: %lld  median %.1f ms  min %.1f ms  max %.1f ms%s\n", frame_count,
                1e3 * sorted[sorted.size() / 2], 1e3 * sorted.front(), 1e3 * sorted.back(), time.Shown(frame_count).c_str());
  }
  if (args.has("stats")) {
    const double secs = total.seconds;
    std::printf("load %.3f s, block grid %.3f s, gradients %.3f s (%.0f MB%s)\n", load_s, grid_s, gradients_s,
                gradients ? gradients->bytes() / 1e6 : 0.0, gradients && gradients->bricked() ? ", by brick" : "");
    std::printf("rays %llu  samples %llu  skipped %llu  terminated %llu  time %.3f s  (%.1f Msamples/s)\n",
                static_cast<unsigned long long>(total.rays), static_cast<unsigned long long>(total.samples),
                static_cast<unsigned long long>(total.skipped), static_cast<unsigned long long>(total.terminated),
                secs, secs > 0 ? total.samples / secs / 1e6 : 0.0);
    std::printf("time split over %lld frame%s: classify %.3f s, cast %.3f s (%s), shade %.3f s, composite %.3f s\n",
                frame_count, frame_count == 1 ? "" : "s", classify_s, secs,
                settings.shading == Shading::kGradient ? "gradient shading per sample included" : "no shading in it",
                total.shade_seconds, total.composite_seconds);
    if (settings.sampler == Sampler::kTrilinear) {
      std::string all;
      for (const std::string& t : SimdTargets()) all += (all.empty() ? "" : ", ") + t;
      std::printf("simd %s (this CPU: %s; SHASTRA_SIMD chooses)\n", SimdTarget().c_str(), all.c_str());
    }
  }
  return kExitOk;
}

}  // namespace

int RunRender(int argc, char** argv) {
  KeepFrameBuffers();
  ParsedArgs args;
  if (auto rc = ParseArgs(Spec(), argc, argv, &args)) return *rc;
  if (!args.has("output")) return UsageError("render", "missing -o OUT.png");
  if (Status st = xs::CheckPngPath(args.get("output")); !st.ok()) return UsageError("render", "-o " + st.message());
  for (const char* flag : {"output", "depth"}) {
    std::string expanded;
    if (args.has(flag) && !ExpandFramePattern(args.get(flag), 0, &expanded)) {
      return UsageError("render", std::string("--") + flag + " " + Quote(args.get(flag)) +
                                      ": a frame pattern takes one %d (with a width: %03d), and %% for a percent sign");
    }
  }
  auto threads = args.Int("threads", HardwareThreads(), 1, 1024);
  if (!threads.ok()) return Fail("render", threads.status());
  auto frames = args.Int("frames", 1, 1, 100000);
  if (!frames.ok()) return Fail("render", frames.status());
  auto rotate = args.Double("rotate", args.has("time-step") ? 0 : 3);
  if (!rotate.ok()) return Fail("render", rotate.status());
  auto time_step = args.Int("time-step", 0, -(int64_t{1} << 24), int64_t{1} << 24);
  if (!time_step.ok()) return Fail("render", time_step.status());
  if (args.has("time-step") && !args.has("frames")) return UsageError("render", "--time-step needs --frames N");

  const std::string path = args.positional()[0];
  const bool distributed = args.has("servers") || args.has("kernel");
  const auto t_load = std::chrono::steady_clock::now();
  // On servers, a file whose voxels can be used as they lie is named to them (data by
  // reference), mapped here, never read whole.
  std::shared_ptr<const MappedVolume> mapped;
  if (distributed && !args.has("no-cache") && !args.has("send-data")) {
    auto options = ReadOptionsFrom(args);
    if (!options.ok()) return Fail("render", options.status());
    auto opened = MappedVolume::Open(path, options.value());
    if (opened.ok()) {
      mapped = opened.value();
    } else if (opened.status().code() != Code::kUnsupported) {
      return Fail("render", opened.status());
    } else if (isatty(2)) {
      std::fprintf(stderr, "shastra render: note: the servers are sent the voxels: %s\n", opened.status().message().c_str());
    }
  }
  Result<Volume> vol = Volume();
  if (!mapped) vol = LoadVolume(args, path);
  if (!vol.ok()) return Fail("render", vol.status());
  const double load_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_load).count();
  const VoxelView view = mapped ? ViewOf(*mapped) : ViewOf(vol.value());
  TimePlan time;
  time.count = mapped ? mapped->geometry().time_steps : vol->time_steps;
  time.first = mapped ? mapped->geometry().time_index : vol->time_index;
  time.step = time_step.value();
  if (args.has("time-step") && time.count < 2) {
    return Fail("render", InvalidArgument(path + ": --time-step needs a file of several time steps; it has one "
                                                 "(4D NIfTI, NRRD and MetaImage files and DICOM time series have several)"));
  }

  RenderSettings settings;
  std::string tf_note;
  double lo = 0, hi = 0;
  if (mapped) MappedRange(*mapped, &lo, &hi, HardwareThreads());  // cached; else a pass that leaves no page resident
  else ComputeRange(view, &lo, &hi, HardwareThreads());
  Status st = Settings(args, view, mapped ? mapped->geometry().axes : vol->axes, lo, hi, &settings, &tf_note);
  if (!st.ok()) return Fail("render", st);
  // Applied per frame (FrameCamera), after --rotate has turned the orbit.
  std::vector<double> pan;
  if (args.has("pan")) {
    auto parsed = ParsePan("--pan", args.get("pan"));
    if (!parsed.ok()) return Fail("render", parsed.status());
    pan = {parsed.value()[0], parsed.value()[1]};
  }

  if (args.has("servers") && args.has("kernel")) return UsageError("render", "give --servers or --kernel, not both");
  if (args.has("nservers") && !args.has("kernel")) return UsageError("render", "--nservers needs --kernel HOST:PORT");
  if (args.has("secret-file") && !args.has("kernel") && !args.has("servers")) {
    return UsageError("render", "--secret-file is for --kernel or --servers; a local render needs none");
  }
  if (args.has("send-data") && !distributed) return UsageError("render", "--send-data is for --servers or --kernel");
  if (distributed) {
    return RenderDistributed(args, mapped ? nullptr : std::make_shared<const Volume>(std::move(vol.value())), mapped,
                             settings, tf_note, pan, frames.value(), rotate.value(), time);
  }
  return RenderLocal(args, std::move(vol.value()), settings, tf_note, pan, frames.value(), rotate.value(),
                     static_cast<int>(threads.value()), load_s, time);
}

}  // namespace shastra
