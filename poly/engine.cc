#include "base/parallel.h"
#include "poly/engine.h"

#include <openssl/evp.h>

#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <sstream>
#include <thread>

#include "kernel/kernel.h"
#include "volume/extract.h"
#include "poly/coordinator.h"
#include "poly/network.h"
#include "xs/xs.h"

namespace shastra::poly {

using session::CheckAction;
using session::Hex;
using session::IsNumber;
using session::IsViewAttribute;
using session::ParsePan;
using session::SplitList;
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
  if (a.attr == "*" && a.value.empty() && a.object.rfind("volume/", 0) == 0) loaded_.erase(a.object.substr(7));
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
}

std::string Engine::History() const { return Hex(chain_); }

Result<std::shared_ptr<const Volume>> Engine::VolumeOf(const std::string& view) {
  // A view shows the volume of its own name, unless it was made a view of another (Figure 2:
  // several views of one volume, each with its own camera and cutaways).
  const std::string name = Value("view/" + view, "volume", view);
  const std::string path = state_.Get("volume/" + name, "path");
  if (path.empty()) return NotFound("no volume " + Quote(name, 64) + " is loaded; load it with: load " + name + " PATH");
  auto it = loaded_.find(name);
  if (it != loaded_.end() && it->second.path == path) return it->second.volume;
  auto v = ReadVolume(path);
  if (!v.ok()) return v.status();
  auto shared = std::make_shared<const Volume>(std::move(v.value()));
  Adopt(name, path, shared);
  return shared;
}

void Engine::Adopt(const std::string& name, const std::string& path, std::shared_ptr<const Volume> volume) {
  Loaded l;
  l.path = path;
  ComputeRange(*volume, &l.lo, &l.hi);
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
  auto num = [&](const char* attr, double fallback) {
    double v = fallback;
    IsNumber(Value(view, attr), &v);
    return v;
  };
  s.camera.azimuth = num("azimuth", 0);
  s.camera.elevation = num("elevation", 0);
  s.camera.roll = num("roll", 0);
  s.camera.zoom = num("zoom", 1);
  s.camera.fov = num("fov", 30);
  double pan_x = 0, pan_y = 0;
  if (ParsePan(Value(view, "pan"), &pan_x, &pan_y)) s.camera = PanCamera(s.camera, vol.value()->dims, vol.value()->spacing, pan_x, pan_y);
  s.step = num("step", 0.5);
  if (!ParseSampler(Value(view, "sampler", "trilinear"), &s.sampler)) s.sampler = Sampler::kTrilinear;
  if (!ParseShading(Value(view, "shading", "gradient"), &s.shading)) s.shading = Shading::kGradient;
  for (const auto& c : SplitList(Value(view, "cutaways"), ';')) {
    auto cut = ParseCutaway(c, vol.value()->dims);
    if (!cut.ok()) return cut.status();
    s.cutaways.push_back(cut.value());
  }
  TfContext ctx;
  SHASTRA_RETURN_IF_ERROR(RangeOf(name, &ctx.data_min, &ctx.data_max));
  auto tf = ResolveTransferFunction(Value(view, "tf", "ct-bone"), ctx);
  if (!tf.ok()) return tf.status();
  s.tf = std::move(tf.value());
  // An edited curve (the TF editor) replaces the preset's opacity; the preset's colours stay
  // unless a point has a colour of its own (then every point's colour is the ramp).
  const std::string opacity = Value(view, "opacity");
  if (!opacity.empty()) {
    auto points = ParseTfPoints(opacity);
    if (!points.ok()) return points.status();
    const bool coloured = std::any_of(points->begin(), points->end(), [](const TfPoint& p) { return p.has_color; });
    std::vector<TransferFunction::ColorPoint> colors;
    s.tf.opacity.clear();
    for (const auto& p : points.value()) {
      s.tf.opacity.push_back({p.value, p.alpha});
      if (!coloured) continue;
      const auto preset = s.tf.Color(p.value);
      colors.push_back(p.has_color ? TransferFunction::ColorPoint{p.value, p.rgb[0] / 255.0, p.rgb[1] / 255.0, p.rgb[2] / 255.0}
                                   : TransferFunction::ColorPoint{p.value, preset[0], preset[1], preset[2]});
    }
    if (coloured) s.tf.color = std::move(colors);
  }
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(s));
  return s;
}

Result<RenderedImage> Engine::Render(const std::string& name, int width, int height, int threads) {
  const std::string view = "view/" + name;
  const std::string mode = Value(view, "mode", "volume");
  auto vol = VolumeOf(name);
  if (!vol.ok()) return vol.status();
  if (mode == "slice") {
    // A cross section, windowed to the slice's 1st..99th percentile, grey.
    SliceSpec spec;
    const std::string axis = Value(view, "axis", "z");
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
    // Window/level when the view has them, else the slice's 1st..99th percentile.
    Window win = PercentileWindow(slice.value());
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
  if (coordinator_) {
    // On the render servers: the same pixels, cells pulled by whichever server is free.
    DistributedStats stats;
    Coordinator::Progress cells;
    if (progress) cells = [this](size_t done, size_t total, uint64_t) { progress(static_cast<int64_t>(done), static_cast<int64_t>(total)); };
    auto img = coordinator_->Render(vol.value(), s.value(), &stats, cells);
    if (!img.ok()) return img.status();
    last_cells_ = stats.cell_rects;
    last_cell_servers_ = stats.cell_server;
    return img;
  }
  // Locally: the volume's block grid is built once, and the classification (tables, empty-block
  // distances) is the previous frame's while the transfer function stays: a turn costs its rays.
  Loaded& loaded = loaded_[Value(view, "volume", name)];
  const Brick brick = WholeBrick(*vol.value());
  if (!loaded.grid) loaded.grid = BlockGrid::Build(brick, threads);
  if (!loaded.gradients && s.value().sampler == Sampler::kTrilinear) {
    loaded.gradients = GradientVolume::Build(brick, threads);
  }
  auto renderer = Renderer::Create(brick, s.value(), loaded.grid, last_renderer_.get(), loaded.gradients);
  if (!renderer.ok()) return renderer.status();
  RenderedImage img = renderer.value()->Render({0, 0, width, height}, threads, progress);
  last_renderer_ = std::move(renderer.value());
  return img;
}

// ---- Interpreter ----------------------------------------------------------------------------------------

const std::vector<std::pair<std::string, std::string>>& Interpreter::Commands() {
  static const std::vector<std::pair<std::string, std::string>> k = {
      {"help", "list the commands"},
      {"load NAME PATH", "load a volume file (NIfTI, NRRD, MetaImage, DICOM directory) as NAME"},
      {"unload NAME", "forget volume NAME and its view"},
      {"view NAME azimuth|elevation|roll|zoom|fov|step VALUE", "set a camera attribute of NAME's view"},
      {"view NAME pan X,Y", "move NAME's camera X mm right and Y mm up in its image (view NAME reset: back)"},
      {"view NAME reset", "the default camera again"},
      {"view NAME of VOLUME", "another view of a loaded volume, with its own camera and cutaways"},
      {"tf NAME preset ct-bone|ct-skin|ct-soft|mri-head|grey", "the view's transfer function"},
      {"opacity NAME V:A;V:A;... | opacity NAME preset", "an edited opacity curve over the preset's colours, or the preset's again"},
      {"mode NAME volume|iso|slice", "render mode of the view"},
      {"iso NAME VALUE", "the isosurface value (iso mode; default the middle of the data range)"},
      {"slice NAME x|y|z INDEX", "the cross section (slice mode; default the middle z slice)"},
      {"windowlevel NAME WIDTH LEVEL", "the cross section's window and level (default: the slice's 1st..99th percentile)"},
      {"shading NAME none|zbuffer|gradient", "shading of the view"},
      {"sampler NAME nearest|trilinear", "sampler of the view"},
      {"cutaway NAME add box:x0,y0,z0,x1,y1,z1|plane:nx,ny,nz,d", "add a cutaway (voxel coordinates, box values may be N%)"},
      {"cutaway NAME clear", "remove the view's cutaways"},
      {"render NAME OUT.png [WxH]", "render the view to a PNG (default 512x512)"},
      {"render-on local | render-on servers H:P,... | render-on kernel N", "where this POLY's renders run (same image)"},
      {"render-options [partition equal:SIZE|adaptive:MIN_KB,MAX_KB] [codec rle0|zstd|none] [in-flight N] [cache on|off]",
       "how distributed renders split and code their work (no arguments: show them)"},
      {"private NAME ATTRIBUTE | share NAME ATTRIBUTE", "keep a view attribute (e.g. cutaways) your own, or share it again"},
      {"show NAME", "print the view's attributes"},
      {"save-state FILE | load-state FILE", "write the shared state to a text file, or make a saved one the state"},
      {"state", "print the state's sequence number and digest"},
      {"session create [HOST:PORT]", "start a session (a manager spawned by --kernel, or the one at HOST:PORT); you lead it"},
      {"session join|request|rejoin HOST:PORT", "join when invited, ask to be admitted, or come back as a member"},
      {"session decline HOST:PORT", "say no to an invitation"},
      {"session leave", "leave the session"},
      {"session invite|admit|refuse|remove|designee USER", "leader (or designee): manage participants"},
      {"session mode regulated|unregulated", "leader: turn-taking with the baton, or free interaction"},
      {"session permit USER PERMS | session default PERMS", "leader: access,browse,modify,copy (or all, none)"},
      {"baton pass USER | baton request", "REGULATED mode: hand over or ask for the baton"},
      {"take ITEM | release ITEM", "a hot spot: exclusive control of a shared item, e.g. view/head.tf"},
      {"say TEXT", "a message to the session (TALK)"},
      {"pointer X Y", "move your telepointer (sent coalesced, not logged)"},
      {"who", "participants with role, permissions, baton and hot spots"},
      {"users", "the users whose POLY is in the kernel directory (whom session invite can reach)"},
      {"sync", "wait until everything ordered so far is applied; print seq and digest"},
      {"wait EVENT [USER]", "wait (10 s at most) for a session event, e.g. wait joined bo"},
      {"quit", "end the session of commands"},
  };
  return k;
}

Interpreter::Interpreter(Engine* engine, std::string user) : engine_(engine), user_(std::move(user)) {}

Interpreter::~Interpreter() = default;

void Interpreter::SetKernel(std::string kernel, std::string secret) {
  kernel_ = std::move(kernel);
  secret_ = std::move(secret);
}

int Interpreter::session_fd() const { return link_ ? link_->fd() : -1; }

std::vector<std::string> Interpreter::TakeNotices(int wait_ms) {
  std::vector<std::string> out;
  out.swap(waiting_);
  if (link_) {
    for (auto& n : link_->Poll(wait_ms)) out.push_back(std::move(n));
  }
  return out;
}

Status Interpreter::Change(const std::string& object, const std::string& attr, const std::string& value) {
  Action a;
  a.user = user_, a.object = object, a.attr = attr, a.value = value;
  if (engine_->IsPrivate(object, attr)) {
    if (link_) {
      auto browse = link_->Call("browse");  // one's own view of the shared data needs Browse
      if (!browse.ok()) return browse.status();
    }
    return engine_->ApplyPrivate(a);
  }
  if (link_) {
    auto r = link_->Call("action", object, attr, value);
    return r.ok() ? Status::Ok() : r.status();
  }
  return engine_->Apply(a);
}

Result<std::string> Interpreter::RunSession(const std::vector<std::string>& w) {
  const std::string& cmd = w[0];
  auto call = [&](const std::string& op, const std::string& a = "", const std::string& b = "") -> Result<std::string> {
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    return link_->Call(op, a, b);
  };
  auto argn = [&](size_t n, const char* usage) -> Status {
    if (w.size() != n) return InvalidArgument("usage: " + std::string(usage));
    return Status::Ok();
  };
  if (cmd == "session") {
    if (w.size() < 2) return InvalidArgument("usage: session create|join|request|rejoin|leave|invite|admit|...");
    const std::string& sub = w[1];
    if (sub == "create" || sub == "join" || sub == "request" || sub == "rejoin") {
      if (link_) return InvalidArgument("already in the session at " + link_->address() + "; session leave first");
      std::string address;
      if (w.size() == 3) {
        address = w[2];
      } else if (sub == "create" && !kernel_.empty()) {
        auto got = kernel::Spawn(kernel_, "session", 1, "", secret_, 30000);
        if (!got.ok()) return got.status();
        address = kernel::Location(got.value().front());
      } else {
        return InvalidArgument("usage: session " + sub + " HOST:PORT" +
                               (sub == "create" ? " (or start poly with --kernel to have one spawned)" : ""));
      }
      auto link = std::make_unique<SessionLink>(engine_, user_, secret_);
      SHASTRA_RETURN_IF_ERROR(link->Open(address));
      // What the leader has open becomes the session's starting state.
      const SharedState local = engine_->state();
      const char* op = sub == "create" ? "create" : sub == "join" ? "accept" : sub == "request" ? "request" : "rejoin";
      auto r = link->Call(op, "", "", "0");
      if (!r.ok()) return r.status();
      link_ = std::move(link);
      if (sub == "create") {
        for (const auto& [object, attrs] : local.objects) {
          for (const auto& [attr, value] : attrs) SHASTRA_RETURN_IF_ERROR(Change(object, attr, value));
        }
        return "session " + address + " created; you lead it";
      }
      if (sub == "request") return "asked to join " + address + "; waiting for the leader";
      return "joined " + address + " at seq " + std::to_string(link_->applied());
    }
    if (sub == "decline") {
      if (w.size() != 3) return InvalidArgument("usage: session decline HOST:PORT (from the invitation)");
      SessionLink link(engine_, user_, secret_);
      SHASTRA_RETURN_IF_ERROR(link.Open(w[2]));
      auto r = link.Call("decline");
      if (!r.ok()) return r.status();
      return "declined " + w[2];
    }
    if (sub == "leave") {
      auto r = call("leave");
      if (link_) {
        for (auto& n : link_->TakeNotices()) waiting_.push_back(std::move(n));
      }
      link_.reset();
      if (!r.ok()) return r.status();
      return std::string("left the session");
    }
    static const std::set<std::string> one_user = {"invite", "admit", "refuse", "remove", "designee"};
    if (one_user.count(sub)) {
      SHASTRA_RETURN_IF_ERROR(argn(3, ("session " + sub + " USER").c_str()));
      return call(sub, w[2]);
    }
    if (sub == "mode") {
      SHASTRA_RETURN_IF_ERROR(argn(3, "session mode regulated|unregulated"));
      return call("mode", w[2]);
    }
    if (sub == "permit") {
      SHASTRA_RETURN_IF_ERROR(argn(4, "session permit USER access,browse,modify,copy|all|none"));
      return call("permit", w[2], w[3]);
    }
    if (sub == "default") {
      SHASTRA_RETURN_IF_ERROR(argn(3, "session default access,browse,modify,copy|all|none"));
      return call("default", w[2]);
    }
    return InvalidArgument("session: " + Quote(sub, 32) + " is not create, join, request, rejoin, leave, invite, admit, "
                           "refuse, remove, designee, mode, permit or default");
  }
  if (cmd == "baton") {
    if (w.size() == 3 && w[1] == "pass") return call("baton", "pass", w[2]);
    if (w.size() == 2 && w[1] == "request") return call("baton", "request");
    return InvalidArgument("usage: baton pass USER | baton request");
  }
  if (cmd == "take" || cmd == "release") {
    SHASTRA_RETURN_IF_ERROR(argn(2, (cmd + " ITEM (e.g. view/head.tf)").c_str()));
    return call(cmd, w[1]);
  }
  if (cmd == "say") {
    std::string text;
    for (size_t i = 1; i < w.size(); ++i) text += (i > 1 ? " " : "") + w[i];
    if (text.empty()) return InvalidArgument("usage: say TEXT");
    return call("say", text);
  }
  if (cmd == "pointer") {
    SHASTRA_RETURN_IF_ERROR(argn(3, "pointer X Y"));
    if (!IsNumber(w[1]) || !IsNumber(w[2])) return InvalidArgument("pointer: X and Y are numbers");
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    SHASTRA_RETURN_IF_ERROR(link_->Post("pointer", w[1], w[2]));
    return std::string();
  }
  if (cmd == "who") return call("who");
  if (cmd == "users") {
    // Who could be invited: the POLYs in the kernel directory of the whole environment.
    if (kernel_.empty()) return InvalidArgument("users needs poly --kernel HOST:PORT (the directory is the kernel's)");
    auto dir = kernel::List(kernel_, secret_, 5000);
    if (!dir.ok()) return dir.status();
    std::set<std::string> users;
    for (const auto& e : dir->entries) {
      if (e.service == "poly" && !e.user.empty()) users.insert(e.user);
    }
    std::string out = "users " + std::to_string(users.size());
    for (const auto& u : users) out += (u == *users.begin() ? ": " : " ") + u;
    return out;
  }
  if (cmd == "sync") {
    // A round trip: everything ordered before it has been applied here when it returns.
    auto r = call("who");
    if (!r.ok()) return r.status();
    return "seq " + std::to_string(engine_->state().seq) + " digest " + engine_->state().Digest() + " order " +
           engine_->History();
  }
  if (cmd == "wait") {
    // wait KIND [USER]: until the session reports such an event (10 s at most).
    if (w.size() < 2 || w.size() > 3) return InvalidArgument("usage: wait EVENT [USER]");
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < deadline) {
      for (auto& n : link_->Poll(100)) {
        std::istringstream in(n);
        std::string ev, kind, who;
        in >> ev >> kind >> who;
        const bool match = kind == w[1] && (w.size() == 2 || who == w[2]);
        waiting_.push_back(std::move(n));
        if (match) return w[1] + (w.size() == 3 ? " " + w[2] : "");
      }
    }
    return IoError("wait: no " + w[1] + " event within 10 s");
  }
  return InvalidArgument("unknown command " + Quote(cmd, 32) + "; 'help' lists them");
}

std::string Interpreter::Execute(const std::string& line) {
  std::vector<std::string> words;
  std::istringstream in(line);
  for (std::string w; in >> w;) words.push_back(w);
  if (words.empty() || words[0][0] == '#') return "ok";
  auto r = Run(words);
  if (!r.ok()) return "error: " + r.status().message();
  return r.value().empty() ? "ok" : "ok " + r.value();
}

Result<std::string> Interpreter::Run(const std::vector<std::string>& w) {
  const std::string& cmd = w[0];
  auto need = [&](size_t n, const char* usage) -> Status {
    if (w.size() != n) return InvalidArgument("usage: " + std::string(usage));
    return Status::Ok();
  };
  auto name_ok = [&](const std::string& name) -> Status {
    if (!ValidName(name)) return InvalidArgument(Quote(name, 64) + " is not a name (letters, digits, - _ .; 64 at most)");
    return Status::Ok();
  };
  if (cmd == "help") {
    std::string out;
    for (const auto& [usage, what] : Commands()) out += (out.empty() ? "" : " | ") + usage;
    return out;
  }
  if (cmd == "quit") {
    done_ = true;
    return std::string("bye");
  }
  if (cmd == "state") {
    return "seq " + std::to_string(engine_->state().seq) + " digest " + engine_->state().Digest();
  }
  if (cmd == "save-state") {
    // The shared state as text, one "OBJECT ATTRIBUTE VALUE" a line (volume paths made
    // absolute, so the file loads from anywhere); written whole, then renamed over FILE.
    SHASTRA_RETURN_IF_ERROR(need(2, "save-state FILE"));
    std::string text = "# SHASTRA POLY state: OBJECT ATTRIBUTE VALUE (shastra poly: load-state FILE)\n";
    size_t lines = 0;
    for (const auto& [object, attrs] : engine_->state().objects) {
      for (const auto& [attr, value] : attrs) {
        std::string v = value;
        std::error_code ec;
        if (object.rfind("volume/", 0) == 0 && attr == "path") v = std::filesystem::absolute(value, ec).lexically_normal().string();
        text += object + " " + attr + " " + v + "\n";
        ++lines;
      }
    }
    const std::string tmp = w[1] + ".tmp" + std::to_string(::getpid());  // two POLYs saving at once do not clash
    {
      std::ofstream out(tmp, std::ios::trunc);
      out << text;
      if (!out.flush()) return IoError("save-state: cannot write " + Quote(tmp, 200) + "; check the directory exists and is writable");
    }
    std::error_code ec;
    std::filesystem::rename(tmp, w[1], ec);
    if (ec) {
      std::filesystem::remove(tmp, ec);
      return IoError("save-state: cannot replace " + Quote(w[1], 200) + ": " + ec.message());
    }
    return "saved " + std::to_string(engine_->state().objects.size()) + " objects (" + std::to_string(lines) +
           " attributes) to " + w[1];
  }
  if (cmd == "load-state") {
    // A file of save-state's becomes the shared state: every line checked first (nothing is
    // changed when one is wrong), then the changes as actions (in a session, the manager's).
    SHASTRA_RETURN_IF_ERROR(need(2, "load-state FILE"));
    std::ifstream in(w[1]);
    if (!in) return NotFound("load-state: cannot open " + Quote(w[1], 200) + "; check the path");
    std::map<std::string, std::map<std::string, std::string>> wanted;
    std::string line;
    for (int number = 1; std::getline(in, line); ++number) {
      if (line.empty() || line[0] == '#') continue;
      std::istringstream words(line);
      std::string object, attr, value, extra;
      words >> object >> attr >> value;
      const std::string where = "load-state " + w[1] + ":" + std::to_string(number) + ": ";
      if (value.empty() || (words >> extra)) return InvalidArgument(where + "expected OBJECT ATTRIBUTE VALUE, got " + Quote(line, 80));
      const auto slash = object.find('/');
      const std::string kind = object.substr(0, slash);
      if (slash == std::string::npos || (kind != "volume" && kind != "view") || !ValidName(object.substr(slash + 1))) {
        return InvalidArgument(where + Quote(object, 80) + " is not volume/NAME or view/NAME");
      }
      if (attr == "*") return InvalidArgument(where + "'*' is not an attribute");
      Action a;
      a.user = user_, a.object = object, a.attr = attr, a.value = value;
      if (Status st = engine_->Check(a); !st.ok()) return InvalidArgument(where + st.message());
      wanted[object][attr] = value;
    }
    if (in.bad()) return IoError("load-state: cannot read " + Quote(w[1], 200));
    size_t changes = 0;
    // Objects and attributes the file does not have go; then what differs is set.
    const auto current = engine_->state().objects;
    for (const auto& [object, attrs] : current) {
      if (!wanted.count(object)) {
        SHASTRA_RETURN_IF_ERROR(Change(object, "*", ""));
        ++changes;
        continue;
      }
      for (const auto& [attr, value] : attrs) {
        if (wanted[object].count(attr)) continue;
        SHASTRA_RETURN_IF_ERROR(Change(object, attr, ""));
        ++changes;
      }
    }
    for (const auto& [object, attrs] : wanted) {
      for (const auto& [attr, value] : attrs) {
        if (engine_->state().Get(object, attr) == value) continue;
        SHASTRA_RETURN_IF_ERROR(Change(object, attr, value));
        ++changes;
      }
    }
    return "loaded " + std::to_string(wanted.size()) + " objects from " + w[1] + " (" + std::to_string(changes) + " changes)";
  }
  if (cmd == "load") {
    SHASTRA_RETURN_IF_ERROR(need(3, "load NAME PATH"));
    SHASTRA_RETURN_IF_ERROR(name_ok(w[1]));
    // Read it here first: a bad file is this user's error, before anyone else sees the action.
    auto read = ReadVolume(w[2]);
    if (!read.ok()) return read.status();
    const auto v = std::make_shared<const Volume>(std::move(read.value()));
    SHASTRA_RETURN_IF_ERROR(Change("volume/" + w[1], "path", w[2]));
    engine_->Adopt(w[1], w[2], v);  // read once, not again at the first render
    char info[128];
    std::snprintf(info, sizeof info, "%s %lldx%lldx%lld %s", w[1].c_str(), static_cast<long long>(v->dims[0]),
                  static_cast<long long>(v->dims[1]), static_cast<long long>(v->dims[2]), ScalarTypeName(v->type));
    return std::string(info);
  }
  if (cmd == "unload") {
    SHASTRA_RETURN_IF_ERROR(need(2, "unload NAME"));
    SHASTRA_RETURN_IF_ERROR(Change("volume/" + w[1], "*", ""));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "*", ""));
    return std::string();
  }
  if (cmd == "view") {
    if (w.size() == 3 && w[2] == "reset") {
      for (const char* a : {"azimuth", "elevation", "roll", "zoom", "fov", "pan"}) SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], a, ""));
      return std::string();
    }
    if (w.size() == 4 && w[2] == "of") {
      SHASTRA_RETURN_IF_ERROR(name_ok(w[1]));
      if (engine_->state().Get("volume/" + w[3], "path").empty()) return NotFound("no volume " + Quote(w[3], 64) + " is loaded; load it with: load " + w[3] + " PATH");
      SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "volume", w[3]));
      return "view " + w[1] + " shows " + w[3];
    }
    SHASTRA_RETURN_IF_ERROR(need(4, "view NAME azimuth|elevation|roll|zoom|fov|step VALUE | view NAME pan X,Y"));
    static const std::set<std::string> camera = {"azimuth", "elevation", "roll", "zoom", "fov", "step", "pan"};
    if (!camera.count(w[2])) return InvalidArgument("view: " + Quote(w[2], 32) + " is not azimuth, elevation, roll, zoom, fov, step or pan");
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], w[2], w[3]));
    if (link_) {
      // Presence: where this participant is looking from (coalesced by the manager, not logged).
      const std::string v = "view/" + w[1];
      link_->Post("viewpos", "view " + w[1] + " azimuth " + engine_->Value(v, "azimuth", "0") + " elevation " +
                                 engine_->Value(v, "elevation", "0") + " roll " + engine_->Value(v, "roll", "0") +
                                 " zoom " + engine_->Value(v, "zoom", "1"));
    }
    return std::string();
  }
  if (cmd == "tf") {
    SHASTRA_RETURN_IF_ERROR(need(4, "tf NAME preset PRESET"));
    if (w[2] != "preset") return InvalidArgument("tf: only presets for now: tf NAME preset ct-bone");
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "tf", w[3]));
    return std::string();
  }
  if (cmd == "render-on") {
    // Where renders run, for this participant only: local, these servers, or N from the kernel.
    if (w.size() == 2 && w[1] == "local") {
      SHASTRA_RETURN_IF_ERROR(engine_->RenderOn({}, ""));
      return std::string("rendering locally");
    }
    if (w.size() == 3 && w[1] == "servers") {
      auto list = ParseServerList(w[2]);
      if (!list.ok()) return list.status();
      SHASTRA_RETURN_IF_ERROR(engine_->RenderOn(list.value(), secret_));
      return "rendering on " + std::to_string(list->size()) + (list->size() == 1 ? " server" : " servers");
    }
    if (w.size() == 3 && w[1] == "kernel") {
      double n = 0;
      if (!IsNumber(w[2], &n) || n < 1 || n > 64 || n != std::floor(n)) return InvalidArgument("render-on kernel N: N is a whole number 1..64");
      if (kernel_.empty()) return InvalidArgument("render-on kernel needs poly --kernel HOST:PORT");
      auto got = kernel::Broker(kernel_, "renderd", static_cast<uint32_t>(n), secret_, 60000);
      if (!got.ok()) return got.status();
      std::vector<std::string> servers;
      for (const auto& e : got.value()) servers.push_back(kernel::Location(e));
      SHASTRA_RETURN_IF_ERROR(engine_->RenderOn(servers, secret_));
      return "rendering on " + std::to_string(servers.size()) + (servers.size() == 1 ? " server" : " servers") + " from kernel " + kernel_;
    }
    return InvalidArgument("usage: render-on local | render-on servers H:P,H:P | render-on kernel N");
  }
  if (cmd == "render-options") {
    // How distributed renders split and code their work: this participant's, not shared.
    DistributedOptions opt = engine_->distributed_options();
    const char* usage = "usage: render-options [partition equal:SIZE|adaptive:MIN_KB,MAX_KB] [codec rle0|zstd|none] "
                        "[in-flight N] [cache on|off]";
    if (w.size() % 2 != 1) return InvalidArgument(usage);
    for (size_t i = 1; i + 1 < w.size(); i += 2) {
      const std::string &key = w[i], &value = w[i + 1];
      double n = 0;
      if (key == "partition") {
        SHASTRA_RETURN_IF_ERROR(ParsePartition(value, &opt));
      } else if (key == "codec") {
        if (!xdr::ParseCodec(value, &opt.codec)) return InvalidArgument("codec " + Quote(value, 16) + " is not rle0, zstd or none");
      } else if (key == "in-flight") {
        if (!IsNumber(value, &n) || n < 1 || n > 64 || n != std::floor(n)) return InvalidArgument("in-flight " + Quote(value, 16) + " is not a whole number 1..64");
        opt.in_flight = static_cast<int>(n);
      } else if (key == "cache") {
        if (value != "on" && value != "off") return InvalidArgument("cache " + Quote(value, 16) + " is not on or off");
        opt.cache = value == "on";
      } else {
        return InvalidArgument(std::string(usage));
      }
    }
    if (w.size() > 1) engine_->SetDistributedOptions(opt);
    return "render-options partition=" + PartitionSpec(opt) + " codec=" + xdr::CodecName(opt.codec) +
           " in-flight=" + std::to_string(opt.in_flight) + " cache=" + (opt.cache ? "on" : "off") + " servers=" +
           std::to_string(engine_->servers().size());
  }
  if (cmd == "opacity") {
    if (w.size() == 3 && w[2] == "preset") {
      SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "opacity", ""));
      return std::string();
    }
    SHASTRA_RETURN_IF_ERROR(need(3, "opacity NAME VALUE:ALPHA;VALUE:ALPHA;... | opacity NAME preset"));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "opacity", w[2]));
    return std::string();
  }
  if (cmd == "iso") {
    SHASTRA_RETURN_IF_ERROR(need(3, "iso NAME VALUE"));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "iso", w[2]));
    return std::string();
  }
  if (cmd == "windowlevel") {
    SHASTRA_RETURN_IF_ERROR(need(4, "windowlevel NAME WIDTH LEVEL (cross sections)"));
    double width = 0;
    if (!IsNumber(w[2], &width) || width <= 0) return InvalidArgument("windowlevel: the width must be a positive number");
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "window", w[2]));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "level", w[3]));
    return std::string();
  }
  if (cmd == "slice") {
    SHASTRA_RETURN_IF_ERROR(need(4, "slice NAME x|y|z INDEX"));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "axis", w[2]));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "index", w[3]));
    return std::string();
  }
  if (cmd == "mode" || cmd == "shading" || cmd == "sampler") {
    SHASTRA_RETURN_IF_ERROR(need(3, (cmd + " NAME VALUE").c_str()));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], cmd, w[2]));
    return std::string();
  }
  if (cmd == "cutaway") {
    if (w.size() == 3 && w[2] == "clear") {
      SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "cutaways", ""));
      return std::string();
    }
    SHASTRA_RETURN_IF_ERROR(need(4, "cutaway NAME add box:...|plane:..."));
    if (w[2] != "add") return InvalidArgument("cutaway: " + Quote(w[2], 32) + " is not add or clear");
    if (w[3].find(';') != std::string::npos) return InvalidArgument("cutaway: add one at a time (no ';')");
    std::string cuts = engine_->Value("view/" + w[1], "cutaways");
    cuts += (cuts.empty() ? "" : ";") + w[3];
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "cutaways", cuts));
    return std::string();
  }
  if (cmd == "show") {
    SHASTRA_RETURN_IF_ERROR(need(2, "show NAME"));
    SHASTRA_RETURN_IF_ERROR(name_ok(w[1]));
    std::string out = "view " + w[1];
    for (const auto& [k, v] : engine_->Attributes("view/" + w[1])) {
      out += " " + k + "=" + v + (engine_->IsPrivate("view/" + w[1], k) ? "(private)" : "");
    }
    return out;
  }
  if (cmd == "render") {
    if (w.size() != 3 && w.size() != 4) return InvalidArgument("usage: render NAME OUT.png [WxH]");
    int width = 512, height = 512;
    int used = 0;
    if (w.size() == 4 && (std::sscanf(w[3].c_str(), "%dx%d%n", &width, &height, &used) != 2 ||
                          used != static_cast<int>(w[3].size()) || width < 1 || height < 1 || width > 16384 ||
                          height > 16384)) {
      return InvalidArgument("render: " + Quote(w[3], 32) + " is not WxH (1..16384 each)");
    }
    if (link_) {
      auto copy = link_->Call("copy");  // saving shared objects needs the Copy permission
      if (!copy.ok()) return copy.status();
    }
    auto img = engine_->Render(w[1], width, height, HardwareThreads());
    if (!img.ok()) return img.status();
    xs::Canvas canvas(img->width, img->height);
    canvas.rgba = img->rgba;
    SHASTRA_RETURN_IF_ERROR(xs::WritePng(canvas, w[2], false));
    return "wrote " + w[2];
  }
  if (cmd == "private" || cmd == "share") {
    SHASTRA_RETURN_IF_ERROR(need(3, (cmd + " NAME ATTRIBUTE (e.g. cutaways, azimuth, tf)").c_str()));
    SHASTRA_RETURN_IF_ERROR(name_ok(w[1]));
    if (!IsViewAttribute(w[2])) return InvalidArgument(cmd + ": a view has no attribute " + Quote(w[2], 32));
    engine_->SetPrivate("view/" + w[1], w[2], cmd == "private");
    return w[2] + (cmd == "private" ? " of " + w[1] + " is private: your changes stay here"
                                    : " of " + w[1] + " is shared again");
  }
  static const std::set<std::string> session_words = {"session", "baton", "take", "release", "say",
                                                      "pointer", "who",     "sync", "wait", "users"};
  if (session_words.count(cmd)) return RunSession(w);
  return InvalidArgument("unknown command " + Quote(cmd, 32) + "; 'help' lists them");
}

}  // namespace shastra::poly
