// poly/gui/colour_dialog.h — the point-colour dialog (Render > Point colour, or middle-click a
// point of the TF editor): red, green and blue scales for the selected point of the TfEditor's
// curve (dragging previews in the editor; the release re-renders the view) and "Preset colour".
// Owns its dialog and scales, created on first Show; the App owns it. Xt event-loop thread only;
// with no point selected it says so on the status line.
#ifndef SHASTRA_POLY_GUI_COLOUR_DIALOG_H_
#define SHASTRA_POLY_GUI_COLOUR_DIALOG_H_

#include "poly/gui/widgets.h"

namespace shastra::poly::gui {

class ColourDialog {
 public:
  explicit ColourDialog(App* app) : app_(*app) {}
  // Opens the dialog for the selected point (open), or refreshes it when it is open.
  void Show(bool open);
  Widget shell() const { return dialog_ ? XtParent(dialog_) : nullptr; }  // null before Show

 private:
  // The selected point's colour as the scales show it (its own, or the preset's there).
  void LoadScales();
  // A scale moved: the selected point takes that colour; `drag`: preview only.
  void Changed(bool drag);

  App& app_;
  Widget dialog_ = nullptr, scale_[3] = {};
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_COLOUR_DIALOG_H_
