// poly/engine.cc — POLY's application engine (poly/engine.h).
#include "poly/engine.h"

#include <openssl/evp.h>
#include <sys/stat.h>

#include <algorithm>
#include <cstring>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <optional>

#include "base/files.h"
#include "renderd/client.h"
#include "volume/extract.h"
#include "xdr/messages.h"
#include "xs/xs.h"

namespace shastra::poly {

using session::CheckAction;
using session::Hex;
using session::IsNumber;
using session::ValidName;

static_assert(xs::kNoDepth == kNoDepth, "a mesh's empty pixels must read as the ray caster's");


// ---- Engine ---------------------------------------------------------------------------------------------

Engine::Engine() = default;
Engine::~Engine() = default;
Engine::Engine(Engine&&) noexcept = default;
Engine& Engine::operator=(Engine&&) noexcept = default;

Status Engine::RenderOn(std::vector<std::string> servers, const std::string& secret) {
  servers_ = std::move(servers);
  secret_ = secret;
  coordinator_.reset();
  last_cells_.clear();
  last_cell_servers_.clear();
  if (servers_.empty()) return Status::Ok();
  DistributedOptions opt = options_;
  opt.servers = servers_;
  opt.secret = secret_;
  coordinator_ = std::make_unique<Coordinator>(opt);
  return Status::Ok();
}

void Engine::SetDistributedOptions(const DistributedOptions& options) {
  options_ = options;
  options_.servers.clear(), options_.secret.clear(), options_.progress = nullptr;
  if (!servers_.empty()) RenderOn(servers_, secret_);  // new connections with the new options
}

Status Engine::Apply(const Action& a) {
  SHASTRA_RETURN_IF_ERROR(state_.Apply(a));
  // A removed volume is read again if it comes back; a new path: VolumeOf sees it differs.
  if (a.object.rfind("volume/", 0) == 0) {
    const std::string name = a.object.substr(7);
    if (a.attr == "*" && a.value.empty()) loaded_.erase(name);
    if (a.attr == "path" && !a.value.empty()) NoteVolumePath(name);
  }
  std::string link(reinterpret_cast<const char*>(chain_.data()), chain_.size());
  for (const std::string* f : {&a.user, &a.object, &a.attr, &a.value}) link += std::to_string(f->size()) + ":" + *f;
  link += std::to_string(a.seq);
  unsigned int len = 0;
  EVP_Digest(link.data(), link.size(), chain_.data(), &len, EVP_sha256(), nullptr);
  return Status::Ok();
}

void Engine::SetPrivate(const std::string& object, const std::string& attr, bool is_private) {
  if (is_private) {
    private_attrs_.insert({object, attr});
    // Start from what everyone sees.
    const std::string shared = state_.Get(object, attr);
    if (!shared.empty()) private_[object][attr] = shared;
  } else {
    private_attrs_.erase({object, attr});
    auto o = private_.find(object);
    if (o != private_.end()) o->second.erase(attr);
  }
}

bool Engine::IsPrivate(const std::string& object, const std::string& attr) const {
  return private_attrs_.count({object, attr}) != 0;
}

Status Engine::ApplyPrivate(const Action& a) {
  SHASTRA_RETURN_IF_ERROR(CheckAction(a));
  if (a.value.empty()) private_[a.object].erase(a.attr);
  else private_[a.object][a.attr] = a.value;
  return Status::Ok();
}

std::string Engine::Value(const std::string& object, const std::string& attr, const std::string& fallback) const {
  if (IsPrivate(object, attr)) {
    auto o = private_.find(object);
    if (o == private_.end()) return fallback;
    auto v = o->second.find(attr);
    return v == o->second.end() ? fallback : v->second;
  }
  return state_.Get(object, attr, fallback);
}

std::map<std::string, std::string> Engine::Attributes(const std::string& object) const {
  std::map<std::string, std::string> out;
  auto o = state_.objects.find(object);
  if (o != state_.objects.end()) out = o->second;
  for (const auto& [obj, attr] : private_attrs_) {
    if (obj != object) continue;
    const std::string v = Value(object, attr);
    if (v.empty()) out.erase(attr);
    else out[attr] = v;
  }
  return out;
}

void Engine::Reset(SharedState state) {
  state_ = std::move(state);
  loaded_.clear();
  chain_ = {};
  for (const auto& [object, attrs] : state_.objects) {
    if (object.rfind("volume/", 0) == 0 && attrs.count("path")) NoteVolumePath(object.substr(7));
  }
}

// ---- Whose paths are opened ------------------------------------------------------------------

namespace {

// The canonical absolute name of an existing path ("" when it does not resolve).
std::string Resolved(const std::string& path) {
  auto r = RealPath(path);
  return r.ok() ? r.value() : "";
}

}  // namespace

Status Engine::SetDataRoots(const std::vector<std::string>& roots) {
  std::vector<std::string> resolved;
  for (const std::string& root : roots) {
    struct stat st;
    const std::string r = Resolved(root);
    if (r.empty() || ::stat(r.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
      return InvalidArgument("--data-root " + Quote(root, 200) + ": not an existing directory; give the directory "
                             "that holds the volumes others may open");
    }
    resolved.push_back(r);
  }
  roots_ = std::move(resolved);
  return Status::Ok();
}

Result<std::string> Engine::OpenablePath(const std::string& name) const {
  const std::string path = state_.Get("volume/" + name, "path");
  if (path.empty()) return NotFound("no volume " + Quote(name, 64) + " is loaded; load it with: load " + name + " PATH");
  if (trusted_.count(path)) return path;
  const std::string resolved = Resolved(path);
  if (!resolved.empty()) {
    for (const std::string& root : roots_) {
      if (PathUnder(resolved, root)) return resolved;
    }
  }
  return InvalidArgument(RefusalText(name, path));
}

std::string Engine::RefusalText(const std::string& name, const std::string& path) const {
  const std::string who = SetterOf(name);
  std::string roots;
  for (const std::string& r : roots_) roots += (roots.empty() ? "" : ", ") + r;
  return "volume " + Quote(name, 64) + ": " + (who.empty() ? "the session's snapshot" : Quote(who, 64)) +
         " set its path to " + Quote(path, 200) + ", which is not under a data root of yours (" +
         (roots.empty() ? "none given" : roots) + "); " + HowToAllow(name);
}

std::string Engine::SetterOf(const std::string& name) const {
  auto it = state_.path_setters.find("volume/" + name);
  return it == state_.path_setters.end() ? "" : it->second;
}

void Engine::NoteVolumePath(const std::string& name) {
  if (!OpenablePath(name).ok()) refusals_.push_back({name, state_.Get("volume/" + name, "path"), SetterOf(name)});
}

std::vector<Engine::Refusal> Engine::TakeRefusals() {
  std::vector<Refusal> out;
  out.swap(refusals_);
  return out;
}

std::string Engine::History() const { return Hex(chain_); }

Result<std::shared_ptr<const Volume>> Engine::VolumeOf(const std::string& view) {
  // A view shows the volume of its own name, unless it was made a view of another (Figure 2:
  // several views of one volume, each with its own camera and cutaways).
  return OpenVolume(Value("view/" + view, "volume", view));
}

Result<Volume> Engine::Read(const std::string& path, int64_t time) const {
  if (reader) return reader(path, time);
  ReadOptions options;
  options.time = time;
  return ReadVolume(path, options);
}

int64_t Engine::TimeOf(const std::string& name) const {
  const std::string t = Value("volume/" + name, "time");
  return t.empty() ? 0 : std::stoll(t);  // (CheckAction let only digits in)
}

Axes Engine::AxesOf(const std::string& name, const Volume& volume) const {
  auto set = ParseOrientation(Value("volume/" + name, "orient"));
  return set.ok() ? set.value() : volume.axes;
}

int64_t Engine::StepsOf(const std::string& name) const {
  auto it = loaded_.find(name);
  return it == loaded_.end() ? 0 : it->second.steps;
}

Result<std::shared_ptr<const Volume>> Engine::OpenVolume(const std::string& name) {
  const std::string path = state_.Get("volume/" + name, "path");
  if (path.empty()) return NotFound("no volume " + Quote(name, 64) + " is loaded; load it with: load " + name + " PATH");
  const int64_t time = TimeOf(name);
  const bool remove_table = Value("volume/" + name, "remove-table") == "on";
  auto it = loaded_.find(name);
  if (it != loaded_.end() && it->second.path == path && it->second.time == time &&
      it->second.table_removed == remove_table) {
    return it->second.volume;
  }
  auto openable = OpenablePath(name);  // someone else's path: under a data root, or agreed to
  if (!openable.ok()) return openable.status();
  if (it != loaded_.end() && it->second.path == path && time >= it->second.steps) {
    return InvalidArgument("volume " + name + " has " + std::to_string(it->second.steps) + " time step" +
                           (it->second.steps == 1 ? " (0)" : "s (0.." + std::to_string(it->second.steps - 1) + ")") +
                           ", not " + std::to_string(time) + "; time " + name + " T picks one");
  }
  // Only the step in use is held: the one read before is let go first.
  if (it != loaded_.end() && it->second.path == path) {
    it->second.volume.reset(), it->second.mapped.reset(), it->second.grid.reset(), it->second.gradients.reset();
    last_renderer_.reset();
  }
  auto v = Read(openable.value(), time);
  if (!v.ok()) return v.status();
  if (remove_table) {  // everyone's the same: the attribute is shared
    std::string note;
    SHASTRA_RETURN_IF_ERROR(RemoveTable(&v.value(), &note));
    v->notes.push_back(note);
  }
  auto shared = std::make_shared<const Volume>(std::move(v.value()));
  Adopt(name, path, shared);
  loaded_[name].table_removed = remove_table;
  if (remove_table) loaded_[name].mapped.reset();  // (its voxels are no longer the file's)
  return shared;
}

void Engine::Adopt(const std::string& name, const std::string& path, std::shared_ptr<const Volume> volume) {
  Loaded l;
  l.path = path;
  l.time = volume->time_index, l.steps = volume->time_steps;
  ComputeRange(*volume, &l.lo, &l.hi);
  // For render servers that see the same file; only when it holds what was read (the file is
  // read twice: one replaced in between is not named).
  ReadOptions step;
  step.time = volume->time_index;
  auto mapped = MappedVolume::Open(path, step);
  if (mapped.ok() && !mapped.value()->swapped()) {
    const Volume& g = mapped.value()->geometry();
    if (g.type == volume->type && g.dims == volume->dims && g.spacing == volume->spacing &&
        std::memcmp(mapped.value()->voxels(), volume->data.data(), volume->data.size()) == 0) {
      l.mapped = mapped.value();
    }
  }
  l.volume = std::move(volume);
  loaded_[name] = std::move(l);
}

Status Engine::RangeOf(const std::string& view, double* lo, double* hi) {
  auto vol = VolumeOf(view);
  if (!vol.ok()) return vol.status();
  const Loaded& l = loaded_[Value("view/" + view, "volume", view)];
  *lo = l.lo, *hi = l.hi;
  return Status::Ok();
}

Result<RenderSettings> Engine::ViewSettings(const std::string& name, int width, int height) {
  auto vol = VolumeOf(name);
  if (!vol.ok()) return vol.status();
  const std::string view = "view/" + name;
  RenderSettings s;
  s.width = width, s.height = height;
  ViewContext ctx;
  ctx.dims = vol.value()->dims, ctx.spacing = vol.value()->spacing;
  ctx.axes = AxesOf(Value(view, "volume", name), *vol.value());
  SHASTRA_RETURN_IF_ERROR(RangeOf(name, &ctx.tf.data_min, &ctx.tf.data_max));
  for (const ViewAttribute& a : ViewAttributes()) {
    if (a.name) SHASTRA_RETURN_IF_ERROR(ApplyViewValue(a, Value(view, a.name, a.fallback), ctx, &s));
  }
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(s));
  return s;
}

bool Engine::ShowsHu(const std::string& view) const {
  return Value("view/" + view, "tf", ViewDefault("tf")).rfind("ct-", 0) == 0;
}

double Engine::ShownOffset(const std::string& view, double data_min) const {
  if (!ShowsHu(view)) return 0;
  TfContext ctx;
  ctx.data_min = data_min;
  return HuOffset(ctx);
}

Result<RenderedImage> Engine::Render(const std::string& name, int width, int height, int threads) {
  auto img = RenderAsCast(name, width, height, threads);
  if (img.ok() && mirrored_) MirrorImage(&img.value());  // a left-handed grid: the patient as seen
  return img;
}

Result<RenderedImage> Engine::RenderAsCast(const std::string& name, int width, int height, int threads) {
  mirrored_ = false;
  const std::string view = "view/" + name;
  const std::string mode = Value(view, "mode", ViewDefault("mode"));
  auto vol = VolumeOf(name);
  if (!vol.ok()) return vol.status();
  if (mode == "slice") {
    // A cross section, windowed to the slice's 1st..99th percentile, grey.
    SliceSpec spec;
    const std::string axis = Value(view, "axis", ViewDefault("axis"));
    spec.axis = axis == "x" ? 0 : axis == "y" ? 1 : 2;
    double index = -1;
    if (IsNumber(Value(view, "index"), &index)) spec.index = static_cast<int64_t>(index);
    if (spec.index >= vol.value()->dims[spec.axis]) {
      return InvalidArgument("slice index " + std::to_string(spec.index) + " is outside 0.." +
                             std::to_string(vol.value()->dims[spec.axis] - 1) + " on axis " + axis);
    }
    spec.width = width, spec.height = height;
    auto slice = ExtractSlice(*vol.value(), spec);
    if (!slice.ok()) return slice.status();
    // Radiological: the patient's right on the image's left.
    ToReadingConvention(*vol.value(), AxesOf(Value(view, "volume", name), *vol.value()), false, &slice.value());
    // Window/level when the view has them, else a CT's (brain for a head) or the slice's 1st..99th
    // percentile.
    Loaded& held = loaded_[Value(view, "volume", name)];
    if (!held.ct_window_checked) {
      held.ct_window_name = DefaultCtWindow(*vol.value(), &held.ct_window);
      held.ct_window_checked = true;
    }
    Window win = held.ct_window_name.empty() ? PercentileWindow(slice.value()) : held.ct_window;
    double wv = 0, lv = 0;
    if (IsNumber(Value(view, "window"), &wv) && wv > 0 && IsNumber(Value(view, "level"), &lv)) win = {lv, wv};
    const xs::Canvas canvas = ApplyWindow(slice.value(), win, Colormap::kGrey);
    RenderedImage img;
    img.width = canvas.width, img.height = canvas.height;
    img.rgba = canvas.rgba;
    img.depth.assign(static_cast<size_t>(img.width) * img.height, kNoDepth);
    return img;
  }
  auto s = ViewSettings(name, width, height);
  if (!s.ok()) return s.status();
  mirrored_ = s->camera.mirrored;
  if (mode == "iso") {
    // The marching-cubes mesh, drawn through XS's OSMesa backend with the ray caster's camera.
    const Volume& v = *vol.value();
    double lo = 0, hi = 1, iso = 0;
    SHASTRA_RETURN_IF_ERROR(RangeOf(name, &lo, &hi));
    if (!IsNumber(Value(view, "iso"), &iso)) iso = (lo + hi) / 2;
    const std::string key = Value(view, "volume", name) + "@" + std::to_string(iso);
    if (mesh_key_ != key || mesh_volume_ != vol.value()) {
      IsoOptions opt;
      auto mesh = ExtractIsosurface(v, iso, opt);
      if (!mesh.ok()) return mesh.status();
      mesh_ = std::move(mesh.value());
      // Into the camera's world frame: millimetres with the volume's centre at the origin.
      for (size_t i = 0; i < mesh_.positions.size(); ++i) {
        const int a = static_cast<int>(i % 3);
        mesh_.positions[i] -= static_cast<float>(0.5 * (v.dims[a] - 1) * v.spacing[a]);
      }
      mesh_key_ = key;
      mesh_volume_ = vol.value();
    }
    const ViewGeometry geo(v.dims, v.spacing, s->camera, width, height);
    xs::MeshCamera cam;
    for (int a = 0; a < 3; ++a) {
      cam.eye[a] = geo.eye()[a], cam.forward[a] = geo.forward()[a], cam.right[a] = geo.right()[a], cam.up[a] = geo.up()[a];
    }
    cam.orthographic = geo.projection() == Projection::kOrthographic;
    cam.half_width = geo.half_width(), cam.half_height = geo.half_height();
    cam.near = std::max(1e-3, geo.near_distance() * 0.5), cam.far = geo.far_distance() * 1.5 + 1;
    cam.width = width, cam.height = height;
    const uint8_t bone[3] = {237, 230, 209}, black[3] = {0, 0, 0};
    auto canvas = xs::RenderMesh(mesh_.positions, mesh_.normals, mesh_.indices, cam, bone, black);
    if (!canvas.ok()) return canvas.status();
    RenderedImage img;
    img.width = width, img.height = height;
    img.rgba.resize(static_cast<size_t>(width) * height * 4);
    img.depth.assign(static_cast<size_t>(width) * height, kNoDepth);
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x) {
        const size_t i = static_cast<size_t>(y) * width + x;
        const uint8_t* p = canvas->pixel(x, y);
        img.rgba[i * 4] = p[0], img.rgba[i * 4 + 1] = p[1], img.rgba[i * 4 + 2] = p[2], img.rgba[i * 4 + 3] = 255;
        const float z = canvas->depth[i];
        if (z != xs::kNoDepth) {
          // Distance along forward -> along this pixel's ray, as the ray caster reports depth.
          const Vec3 dir = geo.ViewDirection(x, y);
          const double c = dir[0] * cam.forward[0] + dir[1] * cam.forward[1] + dir[2] * cam.forward[2];
          img.depth[i] = static_cast<float>(cam.orthographic || c <= 0 ? z : z / c);
        }
      }
    return img;
  }
  progress_detail_.clear();  // this render's, from its first report
  if (coordinator_) {
    // On the render servers: the same pixels, cells pulled by whichever server is free.
    DistributedStats stats;
    Coordinator::Progress cells;
    if (progress) {
      cells = [this](const FrameProgress& p) {
        progress_detail_ = p.blocks_in_view == 0 ? "" : "blocks sent " + std::to_string(p.blocks_sent) + " (" +
                                                            std::to_string(p.blocks_in_view) + " in view)";
        if (p.blocks_by_file > 0) progress_detail_ += ", read by the servers " + std::to_string(p.blocks_by_file);
        progress(static_cast<int64_t>(p.cells_done), static_cast<int64_t>(p.cells));
      };
    }
    const Loaded& source = loaded_[Value(view, "volume", name)];
    auto img = source.mapped && options_.cache ? coordinator_->Render(source.mapped, s.value(), &stats, cells)
                                               : coordinator_->Render(vol.value(), s.value(), &stats, cells);
    if (!img.ok()) return img.status();
    last_cells_ = stats.cell_rects;
    last_cell_servers_ = stats.cell_server;
    if (mirrored_) MirrorRects(&last_cells_, width);  // as Render shows the image
    return img;
  }
  auto renderer = LocalRenderer(name, s.value(), *vol.value(), threads);
  if (!renderer.ok()) return renderer.status();
  RenderedImage img = renderer.value()->Render({0, 0, width, height}, threads, progress);
  last_renderer_ = std::move(renderer.value());
  return img;
}

Result<std::unique_ptr<Renderer>> Engine::LocalRenderer(const std::string& name, const RenderSettings& settings,
                                                        const Volume& volume, int threads) {
  // The volume's block grid is built once, and the classification (tables, empty-block
  // distances) is the previous frame's while the transfer function stays: a turn costs its rays.
  Loaded& loaded = loaded_[Value("view/" + name, "volume", name)];
  const Brick brick = WholeBrick(volume);
  if (!loaded.grid) loaded.grid = BlockGrid::Build(brick, threads);
  if (!loaded.gradients && settings.sampler == Sampler::kTrilinear) {
    loaded.gradients = GradientVolume::ForLocal(brick, loaded.grid, settings, threads);
  }
  // Records by brick serve only renderers with empty-space skipping, and only as long as they
  // have room for what a new transfer function shows: else every voxel's, from then on.
  if (loaded.gradients && loaded.gradients->bricked() && !settings.empty_space_skipping) {
    loaded.gradients = GradientVolume::Build(brick, threads);
  }
  auto r = Renderer::Create(brick, settings, loaded.grid, last_renderer_.get(), loaded.gradients);
  if (r.ok() && !r.value()->PrepareRecords({}, {}, threads)) {
    loaded.gradients = GradientVolume::Build(brick, threads);
    r = Renderer::Create(brick, settings, loaded.grid, last_renderer_.get(), loaded.gradients);
  }
  return r;
}

Result<std::vector<RenderedImage>> Engine::RenderViews(const std::vector<std::string>& names, int width, int height,
                                                       int threads, SharedSamples* shared) {
  std::vector<RenderedImage> out(names.size());
  std::vector<char> done(names.size(), 0);
  // Volume-mode views and their settings (the others render one by one).
  std::vector<std::optional<RenderSettings>> settings(names.size());
  std::vector<std::shared_ptr<const Volume>> volumes(names.size());
  for (size_t i = 0; i < names.size(); ++i) {
    if (Value("view/" + names[i], "mode", ViewDefault("mode")) != "volume") continue;
    auto vol = VolumeOf(names[i]);
    if (!vol.ok()) return vol.status();
    auto s = ViewSettings(names[i], width, height);
    if (!s.ok()) return s.status();
    volumes[i] = vol.value();
    settings[i] = std::move(s.value());
  }
  for (size_t i = 0; i < names.size(); ++i) {
    if (done[i]) continue;
    std::vector<size_t> group = {i};
    for (size_t j = i + 1; settings[i] && j < names.size(); ++j) {
      if (!done[j] && settings[j] && volumes[j] == volumes[i] && SameButCutaways(*settings[i], *settings[j])) {
        group.push_back(j);
      }
    }
    if (group.size() == 1) {
      auto img = Render(names[i], width, height, threads);
      if (!img.ok()) return Status(img.status().code(), names[i] + ": " + img.status().message());
      out[i] = std::move(img.value());
      done[i] = 1;
      continue;
    }
    ViewCuts cuts;
    for (size_t j : group) cuts.push_back(settings[j]->cutaways);
    std::vector<RenderedImage> imgs;
    if (coordinator_) {
      // On the render servers, a cell cast once for the group (protocol 3), in groups the
      // protocol takes; should that fail (a server speaking only 2), view by view.
      if (group.size() > xdr::kMaxCellViews) group.resize(xdr::kMaxCellViews), cuts.resize(xdr::kMaxCellViews);
      DistributedStats stats;
      const Loaded& source = loaded_[Value("view/" + names[i], "volume", names[i])];
      auto got = source.mapped && options_.cache
                     ? coordinator_->RenderViews(source.mapped, *settings[i], cuts, &stats, shared)
                     : coordinator_->RenderViews(volumes[i], *settings[i], cuts, &stats, shared);
      if (!got.ok()) {
        for (size_t j : group) {
          auto img = Render(names[j], width, height, threads);
          if (!img.ok()) return Status(img.status().code(), names[j] + ": " + img.status().message());
          out[j] = std::move(img.value());
          done[j] = 1;
        }
        continue;
      }
      last_cells_ = stats.cell_rects;
      last_cell_servers_ = stats.cell_server;
      if (settings[i]->camera.mirrored) MirrorRects(&last_cells_, width);  // as the images are shown
      imgs = std::move(got.value());
    } else {
      auto renderer = LocalRenderer(names[i], *settings[i], *volumes[i], threads);
      if (!renderer.ok()) return renderer.status();
      imgs = renderer.value()->RenderViews({0, 0, width, height}, cuts, threads, shared, progress);
      last_renderer_ = std::move(renderer.value());
    }
    for (size_t k = 0; k < group.size(); ++k) {
      if (settings[i]->camera.mirrored) MirrorImage(&imgs[k]);  // a left-handed grid: the patient as seen
      out[group[k]] = std::move(imgs[k]);
      done[group[k]] = 1;
    }
  }
  return out;
}

}  // namespace shastra::poly
