// poly/gui/time_bar.cc — the main window's time bar (poly/gui/time_bar.h).
#include "poly/gui/time_bar.h"

#include <algorithm>
#include <cstdlib>

#include "poly/engine.h"
#include "poly/gui/app.h"
#include "poly/gui/main_window.h"

namespace shastra::poly::gui {

namespace {
constexpr unsigned long kPlayIntervalMs = 100;  // between one render's end and the next step
}  // namespace

TimeBar::~TimeBar() {
  if (timer_) XtRemoveTimeOut(timer_);
}

Widget TimeBar::Create(Widget form, Widget below) {
  row_ = XtVaCreateManagedWidget("timebar", xmFormWidgetClass, form, XmNleftAttachment, XmATTACH_FORM,
                                 XmNrightAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_WIDGET,
                                 XmNbottomWidget, below, nullptr);
  play_ = XtVaCreateManagedWidget("Play", xmToggleButtonWidgetClass, row_, XmNleftAttachment, XmATTACH_FORM,
                                  XmNtopAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM, nullptr);
  XtAddCallback(play_, XmNvalueChangedCallback, OnPlay, this);
  label_ = XtVaCreateManagedWidget("time: one step", xmLabelWidgetClass, row_, XmNrightAttachment, XmATTACH_FORM,
                                   XmNtopAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM, XmNwidth, 150,
                                   XmNrecomputeSize, False, XmNalignment, XmALIGNMENT_BEGINNING, nullptr);
  scale_ = XtVaCreateManagedWidget("time", xmScaleWidgetClass, row_, XmNorientation, XmHORIZONTAL, XmNminimum, 0,
                                   XmNmaximum, 1, XmNvalue, 0, XmNshowValue, False, XmNleftAttachment, XmATTACH_WIDGET,
                                   XmNleftWidget, play_, XmNrightAttachment, XmATTACH_WIDGET, XmNrightWidget, label_,
                                   XmNtopAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM, nullptr);
  XtAddCallback(scale_, XmNvalueChangedCallback, OnScale, this);
  Update();
  return row_;
}

std::string TimeBar::Volume() const {
  const std::string& view = app_.view();
  if (view.empty()) return "";
  const std::string shown = app_.engine().Value("view/" + view, "volume", view);
  return app_.engine().state().Get("volume/" + shown, "path").empty() ? "" : shown;
}

void TimeBar::Update() {
  if (!row_) return;
  const std::string vol = Volume();
  const int64_t steps = vol.empty() ? 0 : app_.engine().StepsOf(vol);
  const int64_t t = vol.empty() ? 0 : app_.engine().TimeOf(vol);
  const bool several = steps > 1;
  // (A scale's maximum must exceed its minimum: one step keeps 0..1, insensitive.)
  XtVaSetValues(scale_, XmNmaximum, static_cast<int>(several ? steps - 1 : 1), XmNvalue,
                static_cast<int>(several ? std::min<int64_t>(t, steps - 1) : 0), nullptr);
  XtSetSensitive(scale_, several);
  XtSetSensitive(play_, several);
  if (!several && playing_) SetPlaying(false);
  const std::string text = several ? "time step " + std::to_string(t) + " of " + std::to_string(steps) +
                                         (app_.engine().IsPrivate("volume/" + vol, "time") ? " (yours)" : "")
                                   : "time: one step";
  XmString s = XmStringCreateLocalized(const_cast<char*>(text.c_str()));
  XtVaSetValues(label_, XmNlabelString, s, nullptr);
  XmStringFree(s);
}

bool TimeBar::Step() {
  const std::string vol = Volume();
  if (vol.empty()) return false;
  const std::string result = app_.Command("time " + vol + " next");
  Update();
  if (result.rfind("ok", 0) != 0) {
    SetPlaying(false);
    return false;
  }
  return true;
}

void TimeBar::SetPlaying(bool on) {
  playing_ = on;
  if (play_ && XmToggleButtonGetState(play_) != on) XmToggleButtonSetState(play_, on, False);
  if (!on && timer_) {
    XtRemoveTimeOut(timer_);
    timer_ = 0;
  }
  if (on && !timer_) timer_ = XtAppAddTimeOut(app_.context(), kPlayIntervalMs, Tick, this);
}

void TimeBar::Tick(XtPointer self, XtIntervalId*) {
  auto* bar = static_cast<TimeBar*>(self);
  bar->timer_ = 0;
  if (!bar->playing_) return;
  // A read in flight (the step before, on the reader thread) is waited for, not nested.
  if (bar->app_.reading() || bar->Step()) {
    if (bar->playing_) bar->timer_ = XtAppAddTimeOut(bar->app_.context(), kPlayIntervalMs, Tick, bar);
  }
}

void TimeBar::OnPlay(Widget w, XtPointer self, XtPointer) {
  static_cast<TimeBar*>(self)->SetPlaying(XmToggleButtonGetState(w));
}

void TimeBar::OnScale(Widget w, XtPointer self, XtPointer) {
  auto* bar = static_cast<TimeBar*>(self);
  const std::string vol = bar->Volume();
  if (vol.empty()) return;
  int t = 0;
  XmScaleGetValue(w, &t);
  bar->app_.Command("time " + vol + " " + std::to_string(t));
  bar->Update();
}

std::string TimeBar::Slider(const std::string& value) {
  char* end = nullptr;
  const long t = std::strtol(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0' || t < 0) return "error: usage: timeslider STEP (0 is the first)";
  const std::string vol = Volume();
  if (vol.empty()) return "error: timeslider: no volume is shown; File > Open one";
  if (!XtIsSensitive(scale_)) return "error: timeslider: volume " + vol + " has one time step";
  int max = 1;
  XtVaGetValues(scale_, XmNmaximum, &max, nullptr);
  XmScaleSetValue(scale_, static_cast<int>(std::min<long>(t, max)));
  const std::string result = app_.Command("time " + vol + " " + std::to_string(std::min<long>(t, max)));
  Update();
  return result;
}

std::string TimeBar::Play(const std::string& value) {
  if (value == "on" || value == "off") {
    if (value == "on" && !XtIsSensitive(play_)) return "error: play: the volume shown has one time step";
    XmToggleButtonSetState(play_, value == "on", True);  // as a click does
    return "ok play " + value;
  }
  char* end = nullptr;
  const long n = std::strtol(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0' || n < 1 || n > 10000) return "error: usage: play on|off|N (N steps now, 1..10000)";
  if (!XtIsSensitive(play_)) return "error: play: the volume shown has one time step";
  for (long i = 0; i < n; ++i) {
    if (!Step()) return "error: play stopped after " + std::to_string(i) + " steps; see the status line";
  }
  const std::string vol = Volume();
  return "ok played " + std::to_string(n) + " steps: volume " + vol + " at time step " +
         std::to_string(app_.engine().TimeOf(vol)) + " of " + std::to_string(app_.engine().StepsOf(vol));
}

}  // namespace shastra::poly::gui
