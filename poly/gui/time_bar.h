// poly/gui/time_bar.h — the main window's time bar: for a volume of several time steps (a 4D
// NIfTI, NRRD, MetaImage or DICOM time series), a slider over its steps and a Play toggle that
// steps through them, wrapping round, as fast as the renders come (at most ten a second). Every
// change is the `time VOLUME T|next` command the ASCII interface would type, so in a session
// everyone sharing the step sees it (private: `private NAME time`). Insensitive for a volume of
// one step. The App owns it; Xt event-loop thread only; a command's error stops Play and goes to
// the status line.
#ifndef SHASTRA_POLY_GUI_TIME_BAR_H_
#define SHASTRA_POLY_GUI_TIME_BAR_H_

#include "poly/gui/widgets.h"

#include <string>

namespace shastra::poly::gui {

class TimeBar {
 public:
  explicit TimeBar(App* app) : app_(*app) {}
  ~TimeBar();
  // The bar across `form`, attached above `below`; returns it (the panel attaches above it).
  Widget Create(Widget form, Widget below);
  // Shows the main panel's volume: its steps, the step shown, whether there is more than one.
  void Update();
  // For scripts: `timeslider T` (the slider dragged to T) and `play on|off|N` (the toggle
  // pressed, or N steps played now, one render each); the result line.
  std::string Slider(const std::string& value);
  std::string Play(const std::string& value);

 private:
  std::string Volume() const;  // the main panel's volume ("" when none)
  bool Step();                 // one `time V next`: false (and Play off) on an error
  void SetPlaying(bool on);
  static void OnScale(Widget, XtPointer self, XtPointer);
  static void OnPlay(Widget, XtPointer self, XtPointer);
  static void Tick(XtPointer self, XtIntervalId*);

  App& app_;
  Widget row_ = nullptr, play_ = nullptr, scale_ = nullptr, label_ = nullptr;
  XtIntervalId timer_ = 0;
  bool playing_ = false;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_TIME_BAR_H_
