// poly/engine.h — POLY's application engine and interface mapper (paper §2.5: Application Engine,
// Interface Mapper, ASCII/GUI/Network interfaces).
//
// The engine holds the shared state (session/shared_state.h: objects of string attributes,
// changed by ordered Actions) and this participant's private attributes, and turns them into
// renders: a view's attributes become RenderSettings for the volume of the same name, loaded from
// its path on first use.
// Not thread-safe: one caller (the Interpreter of poly/commands.h, or a test).
#ifndef SHASTRA_POLY_ENGINE_H_
#define SHASTRA_POLY_ENGINE_H_

#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "base/status.h"
#include "renderd/client.h"
#include "session/shared_state.h"
#include "volume/extract.h"
#include "volume/mapped.h"
#include "volume/render.h"
#include "volume/view_spec.h"
#include "volume/volume.h"

namespace shastra::poly {

// The shared data model lives with the session manager, which orders it (session/shared_state.h).
using session::Action;
using session::SharedState;

class Engine {
 public:
  Engine();
  ~Engine();
  Engine(Engine&&) noexcept;
  Engine& operator=(Engine&&) noexcept;
  // Validates (names, numbers, presets, cutaways) and applies; the state is unchanged on error.
  Status Apply(const Action& action);
  // Shared or private, per attribute and participant (the paper: shared data and viewpoint,
  // private cutaways). A private attribute's local value masks the shared one for this
  // participant only; changes to it stay here. Marking it shared again drops the local value.
  void SetPrivate(const std::string& object, const std::string& attr, bool is_private);
  bool IsPrivate(const std::string& object, const std::string& attr) const;
  Status ApplyPrivate(const Action& action);
  // What this participant sees: the private value when there is one, else the shared one.
  std::string Value(const std::string& object, const std::string& attr, const std::string& fallback = "") const;
  std::map<std::string, std::string> Attributes(const std::string& object) const;
  const SharedState& state() const { return state_; }
  void Reset(SharedState state);
  // The render settings of view `name` at `width` x `height`, with its volume loaded.
  Result<RenderSettings> ViewSettings(const std::string& name, int width, int height);
  Result<std::shared_ptr<const Volume>> VolumeOf(const std::string& view);  // the volume a view shows
  Result<std::shared_ptr<const Volume>> OpenVolume(const std::string& name);  // volume NAME, read if need be
  // Its value range, computed once per loaded volume (not per render).
  Status RangeOf(const std::string& view, double* lo, double* hi);
  // How the GUI shows view NAME's values: in HU when its transfer function is a CT preset
  // ("ct-..."), as the presets take them; the stored value less the offset HuOffset gives for
  // data whose smallest value is `data_min` (0 when not in HU).
  bool ShowsHu(const std::string& view) const;
  double ShownOffset(const std::string& view, double data_min) const;
  // A volume already read (by `load`) for `name` at `path`: kept so it is not read again.
  void Adopt(const std::string& name, const std::string& path, std::shared_ptr<const Volume> volume);

  // ---- Whose paths are opened --------------------------------------------------------------
  // `volume/NAME path` is shared state: anyone in the session may set it. A path this user chose
  // (Trust: `load`, `load-state`, `allow volume`, the GUI's Open and its dialog) is opened as it
  // is. A path someone else set is opened only when it resolves (realpath: `..` and symlinks
  // cannot leave them) under one of the data roots, and then by its resolved name; otherwise
  // VolumeOf refuses it, naming who set it and how to allow it. No roots (the default): nothing
  // someone else sets is opened until this user agrees.
  // SetDataRoots: each must be an existing directory (the error names the one that is not).
  Status SetDataRoots(const std::vector<std::string>& roots);
  const std::vector<std::string>& data_roots() const { return roots_; }
  void Trust(const std::string& path) { trusted_.insert(path); }
  // The path to read volume NAME from now: the trusted path itself, or its resolved name under a
  // data root; the refusal (who set it, the path, `allow volume NAME` and --data-root) otherwise.
  Result<std::string> OpenablePath(const std::string& name) const;
  // Who set volume NAME's path last ("" when it came in a snapshot, which does not say).
  std::string SetterOf(const std::string& name) const;
  // A path someone else set, refused when it arrived (once per arrival): for the user to hear.
  struct Refusal {
    std::string name, path, user;
  };
  std::vector<Refusal> TakeRefusals();
  // The sentence for a refused volume: who set what, and the command and flag that allow it.
  std::string RefusalText(const std::string& name, const std::string& path) const;
  static std::string HowToAllow(const std::string& name) {
    return "to open it: allow volume " + name + " (or start poly with --data-root DIR)";
  }

  // A view of a volume whose voxel grid is left-handed in patient space is flipped left to right
  // after casting (Camera::mirrored), so that the patient is shown as seen.
  Result<RenderedImage> Render(const std::string& name, int width, int height, int threads);
  // Several views at once, image i of names[i] as Render gives it. Volume-mode views of one
  // volume whose settings differ only in their cutaways are cast in one pass, locally
  // (Renderer::RenderViews: each sample computed once for all of them) or on the render
  // servers (Coordinator::RenderViews; view by view when that fails); others render one by
  // one. `shared` (may be null) adds what the passes shared.
  Result<std::vector<RenderedImage>> RenderViews(const std::vector<std::string>& names, int width, int height,
                                                 int threads, SharedSamples* shared);
  // A hash chain over every action applied since the last Reset, in order (hex): two engines
  // that applied the same actions in the same order agree.
  std::string History() const;
  // Where volume-mode renders run (this participant's choice, not shared): locally (empty
  // list), or on these render servers; the image is the same. The cells of the last
  // distributed render, with the index of the server of each, for the GUI's overlay.
  Status RenderOn(std::vector<std::string> servers, const std::string& secret);
  // How distributed renders split and code their work (partition, codec, cells in flight,
  // block cache); the servers and secret are RenderOn's. Applies from the next render.
  void SetDistributedOptions(const DistributedOptions& options);
  const DistributedOptions& distributed_options() const { return options_; }
  // Called on the rendering thread as a volume render advances (done, total): tiles of a local
  // render, cells of a distributed one (servers() not empty). The GUI's progress bar. Empty: none.
  std::function<void(int64_t done, int64_t total)> progress;
  // A distributed render with the block cache: "blocks sent B (V in view)" so far this frame (its
  // first frame sends most), as of the last call of `progress`; empty otherwise.
  const std::string& progress_detail() const { return progress_detail_; }
  // How volumes are read (load, allow, a view's first render): ReadVolume unless set. The GUI
  // reads on a worker thread and keeps the X event loop running meanwhile, so other calls may
  // come in during a read (the engine's state is consistent there); it may refuse to nest.
  // `time`: the time step of a 4D file (ReadOptions::time).
  std::function<Result<Volume>(const std::string& path, int64_t time)> reader;
  Result<Volume> Read(const std::string& path, int64_t time = 0) const;
  // The time step volume NAME shows (its `time` attribute, private or shared; 0 when unset) and,
  // once it has been read, how many steps its file holds (0 before).
  int64_t TimeOf(const std::string& name) const;
  // The patient directions of volume NAME's voxel axes (`volume`, as read): its `orient`
  // attribute (private or shared) when set, else the file's (or the LPS assumption).
  Axes AxesOf(const std::string& name, const Volume& volume) const;
  int64_t StepsOf(const std::string& name) const;
  const std::vector<std::string>& servers() const { return servers_; }
  const std::vector<Rect>& last_cells() const { return last_cells_; }
  const std::vector<int>& last_cell_servers() const { return last_cell_servers_; }
  // Whether `a` would be accepted (names, attribute kinds and values), without applying it.
  Status Check(const Action& a) const { return session::CheckAction(a); }

 private:
  Result<RenderedImage> RenderAsCast(const std::string& name, int width, int height, int threads);
  bool mirrored_ = false;  // the last RenderAsCast's camera was mirrored
  std::string progress_detail_;
  std::vector<std::string> servers_;
  std::string secret_;
  DistributedOptions options_;
  std::unique_ptr<shastra::Coordinator> coordinator_;
  std::vector<Rect> last_cells_;
  std::vector<int> last_cell_servers_;
  Mesh mesh_;                              // iso mode: the mesh of mesh_key_ ("volume@iso")
  std::string mesh_key_;
  std::shared_ptr<const Volume> mesh_volume_;
  SharedState state_;
  std::map<std::string, std::map<std::string, std::string>> private_;  // object -> attr -> value
  std::set<std::pair<std::string, std::string>> private_attrs_;
  std::array<uint8_t, 32> chain_{};
  struct Loaded {
    std::string path;
    int64_t time = 0, steps = 1;  // the step held (only one is) and how many the file has
    bool table_removed = false;   // RemoveTable was applied (the volume's remove-table attribute)
    // Slices' default window (DefaultCtWindow: "brain", "soft", or "" for data not in HU), once.
    bool ct_window_checked = false;
    std::string ct_window_name;
    Window ct_window;
    std::shared_ptr<const Volume> volume;
    // The same voxels mapped from their file when they can be used as they lie: what render
    // servers are told to read themselves (data by reference) instead of being sent them.
    std::shared_ptr<const MappedVolume> mapped;
    double lo = 0, hi = 0;
    std::shared_ptr<const BlockGrid> grid;  // built at its first local volume render
    std::shared_ptr<const GradientVolume> gradients;  // at its first local trilinear render
  };
  std::map<std::string, Loaded> loaded_;  // volume name -> what its path held when read
  std::vector<std::string> roots_;        // realpath'd data roots
  std::set<std::string> trusted_;         // paths this user chose
  std::vector<Refusal> refusals_;
  void NoteVolumePath(const std::string& name);  // queues a refusal when its path may not be opened
  // A local renderer of `settings` for the volume view `name` shows (its grid and records made
  // at the first render, the previous render's classification reused).
  Result<std::unique_ptr<Renderer>> LocalRenderer(const std::string& name, const RenderSettings& settings,
                                                  const Volume& volume, int threads);
  std::unique_ptr<Renderer> last_renderer_;  // the last local render's: its classification is reused
};

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_ENGINE_H_
