// poly/gui/tf_editor.h — the transfer-function editor under the main window's view panel: the
// volume's histogram (log counts) with the view's opacity curve over it and a colour ramp along
// the top. Left button adds or drags a point, middle button colours it (ColourDialog), right
// button removes it; each edit becomes one `opacity` command. Owns its drawing area, surface and
// the curve being edited; the App owns it. Xt event-loop thread only; no errors of its own (a
// command's error goes to the status line).
#ifndef SHASTRA_POLY_GUI_TF_EDITOR_H_
#define SHASTRA_POLY_GUI_TF_EDITOR_H_

#include "poly/gui/widgets.h"

#include <memory>
#include <string>
#include <vector>

#include "poly/engine.h"
#include "xs/xs.h"

namespace shastra::poly::gui {

class TfEditor {
 public:
  explicit TfEditor(App* app) : app_(*app) {}
  // The editor's drawing area in the main window's form, over `below`.
  Widget Create(Widget form, Widget below);
  // The points shown: the edited curve with its colours, else the preset's curve.
  void Load();
  void Draw();
  // The edited curve becomes the view's opacity: one command, like every other change.
  void Commit();
  // The histogram is computed again (a new volume or size) at the next Draw.
  void Forget() { tf_for_.clear(); }
  int width() const { return width_; }
  // The point the colour dialog edits (-1: none) and the curve it is on.
  int selected() const { return selected_; }
  TfPoint* selected_point();
  // Draws with the selected point's unsaved edit (the colour dialog's drag).
  void Preview();
  // tfcolor INDEX #RRGGBB|preset: what the colour dialog does to point INDEX; the result line.
  std::string SetColour(const std::string& index, const std::string& colour);

 private:
  int X(double v) const;
  double Value(int x) const;
  bool Hu() const;                  // the view's preset is a CT one: values shown in HU
  double Offset() const;            // stored value - HU (0 unless Hu())
  std::vector<double> Ticks() const;  // the axis' ticks, as stored values
  void Input(XEvent* ev);
  static void OnExpose(Widget, XtPointer self, XtPointer);
  static void OnInput(Widget, XtPointer self, XtPointer call);
  static void OnResize(Widget w, XtPointer self, XtPointer);

  App& app_;
  Widget area_ = nullptr;
  std::unique_ptr<xs::Surface> surface_;
  int width_ = kPanel;             // the editor's (and the progress bar's) width now
  std::string tf_for_;             // the view whose histogram is below
  std::vector<double> histogram_;  // log counts, normalised to 0..1
  double lo_ = 0, hi_ = 1;         // the histogram's value range
  std::vector<TfPoint> points_;    // the curve being edited (value, alpha, own colour)
  int dragging_ = -1;
  int selected_ = -1;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_TF_EDITOR_H_
