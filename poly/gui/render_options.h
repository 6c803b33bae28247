// poly/gui/render_options.h — the Render > Options dialog: where renders run (locally, on named
// servers, or servers from the kernel) and how (image cells, voxel coding on the wire, cells in
// flight, server block caches). Apply gives one render-options command, then render-on when
// where changed. Owns its dialog, widgets and the render-on last applied; the App owns it. Xt
// event-loop thread only; errors are result lines, shown on the status line.
#ifndef SHASTRA_POLY_GUI_RENDER_OPTIONS_H_
#define SHASTRA_POLY_GUI_RENDER_OPTIONS_H_

#include "poly/gui/widgets.h"

#include <sstream>
#include <string>

namespace shastra::poly::gui {

class RenderOptions {
 public:
  explicit RenderOptions(App* app) : app_(*app) {}
  void Show();
  Widget shell() const { return shell_ ? XtParent(shell_) : nullptr; }  // null before Show
  // Apply: the result lines, joined; the view renders again with the options.
  std::string Apply();
  // A render-on command succeeded elsewhere (a script, a menu): the dialog follows it.
  void RenderedOn(const std::string& where);
  // render-dialog KEY VALUE ... [apply]: the widgets set as a user would (`first`: the first
  // key), then Apply when asked; the result line.
  std::string Script(const std::string& first, std::istringstream& in);

 private:
  // The widgets show the engine's options and where renders run now.
  void Load();

  App& app_;
  Widget shell_ = nullptr;
  Widget local_ = nullptr, servers_ = nullptr, kernel_ = nullptr;  // where (radio)
  Widget server_list_ = nullptr, kernel_count_ = nullptr;
  Widget equal_ = nullptr, adaptive_ = nullptr, cell_size_ = nullptr, adaptive_kb_ = nullptr;
  Widget codec_[3] = {};  // rle0, zstd, none
  Widget in_flight_ = nullptr, cache_ = nullptr;
  std::string where_ = "local";  // the render-on last applied from the dialog
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_RENDER_OPTIONS_H_
