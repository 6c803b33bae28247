// poly/gui/render_options.cc — the Render > Options dialog (poly/gui/render_options.h).
#include "poly/gui/render_options.h"

#include <algorithm>
#include <cstdlib>
#include <vector>

#include "poly/gui/app.h"
#include "poly/gui/main_window.h"
#include "renderd/client.h"

namespace shastra::poly::gui {

void RenderOptions::Load() {
  Engine& engine = app_.engine();
  const DistributedOptions& o = engine.distributed_options();
  const bool local = engine.servers().empty();
  const bool from_kernel = !local && where_.rfind("kernel ", 0) == 0;
  XmToggleButtonSetState(local_, local, False);
  XmToggleButtonSetState(servers_, !local && !from_kernel, False);
  XmToggleButtonSetState(kernel_, from_kernel, False);
  std::string list;
  for (const auto& s : engine.servers()) list += (list.empty() ? "" : ",") + s;
  if (!from_kernel) XmTextFieldSetString(server_list_, const_cast<char*>(list.c_str()));
  if (from_kernel) XmScaleSetValue(kernel_count_, std::clamp(static_cast<int>(engine.servers().size()), 1, 64));
  const bool equal = o.partition == DistributedOptions::Partition::kEqual;
  XmToggleButtonSetState(equal_, equal, False);
  XmToggleButtonSetState(adaptive_, !equal, False);
  XmScaleSetValue(cell_size_, std::clamp(o.cell_size, 1, 1024));  // larger cells: render-options
  if (!equal) {
    const std::string spec = PartitionSpec(o).substr(9);
    XmTextFieldSetString(adaptive_kb_, const_cast<char*>(spec.c_str()));
  }
  for (int i = 0; i < 3; ++i) {
    static const xdr::Codec codecs[3] = {xdr::Codec::kRle0, xdr::Codec::kZstd, xdr::Codec::kNone};
    XmToggleButtonSetState(codec_[i], o.codec == codecs[i], False);
  }
  XmScaleSetValue(in_flight_, std::clamp(o.in_flight, 1, 64));
  XmToggleButtonSetState(cache_, o.cache, False);
}

void RenderOptions::RenderedOn(const std::string& where) {
  where_ = where;
  if (shell_) Load();
}

// Apply: the options as one render-options command, then render-on when where changed; the
// view renders again with them.
std::string RenderOptions::Apply() {
  Engine& engine = app_.engine();
  int cell = 64, in_flight = 3;
  XmScaleGetValue(cell_size_, &cell);
  XmScaleGetValue(in_flight_, &in_flight);
  const char* codec = XmToggleButtonGetState(codec_[1]) ? "zstd" : XmToggleButtonGetState(codec_[2]) ? "none" : "rle0";
  const std::string partition = XmToggleButtonGetState(adaptive_) ? "adaptive:" + TextOf(adaptive_kb_) : "equal:" + std::to_string(cell);
  std::string out = app_.interp().Execute("render-options partition " + partition + " codec " + codec + " in-flight " +
                                          std::to_string(in_flight) + " cache " + (XmToggleButtonGetState(cache_) ? "on" : "off"));
  std::string where = "local";
  if (XmToggleButtonGetState(servers_)) where = "servers " + TextOf(server_list_);
  if (XmToggleButtonGetState(kernel_)) {
    int n = 1;
    XmScaleGetValue(kernel_count_, &n);
    where = "kernel " + std::to_string(n);
  }
  // Where renders run now (a script's or a menu's render-on included): only a change reconnects.
  std::string now = "local";
  if (!engine.servers().empty()) {
    now = "servers ";
    for (size_t i = 0; i < engine.servers().size(); ++i) now += (i ? "," : "") + engine.servers()[i];
    if (where_.rfind("kernel ", 0) == 0) now = where_;
  }
  if (out.rfind("ok", 0) == 0 && where != now) {
    const std::string r = app_.interp().Execute("render-on " + where);
    if (r.rfind("ok", 0) == 0) where_ = where;
    out += "; " + r;
  }
  if (out.find("error") == std::string::npos) app_.main().Redraw(false);
  app_.main().SetStatus(out);  // after the render, whose progress was on the status line
  return out;
}

void RenderOptions::Show() {
  if (!shell_) {
    shell_ = XmCreateFormDialog(app_.top(), const_cast<char*>("renderoptions"), nullptr, 0);
    XtVaSetValues(shell_, XmNautoUnmanage, False, nullptr);
    XtVaSetValues(XtParent(shell_), XmNtitle, "Render options", nullptr);
    app_.PlaceBeside(shell_, 0);
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, shell_, XmNtopAttachment, XmATTACH_FORM,
                                            XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                            XmNbottomAttachment, XmATTACH_FORM, nullptr);
    std::vector<Widget> t;
    XtVaCreateManagedWidget("Render on", xmLabelWidgetClass, column, nullptr);
    Radio(column, "where", {"Locally", "On servers", "From the kernel"}, &t);
    local_ = t[0], servers_ = t[1], kernel_ = t[2];
    server_list_ = XtVaCreateManagedWidget("serverlist", xmTextFieldWidgetClass, column, XmNcolumns, 40, nullptr);
    kernel_count_ = LabelledScale(column, "servers from the kernel", 1, 64, 2);
    XtVaCreateManagedWidget("Image cells", xmLabelWidgetClass, column, nullptr);
    t.clear();
    Radio(column, "partition", {"Equal", "Adaptive (KB of voxels)"}, &t);
    equal_ = t[0], adaptive_ = t[1];
    cell_size_ = LabelledScale(column, "cell size, pixels", 1, 1024, 64);
    adaptive_kb_ = XtVaCreateManagedWidget("adaptivekb", xmTextFieldWidgetClass, column, XmNcolumns, 20, XmNvalue,
                                           "64,4096", nullptr);
    XtVaCreateManagedWidget("Voxel coding on the wire", xmLabelWidgetClass, column, nullptr);
    t.clear();
    Radio(column, "codec", {"rle0", "zstd", "none"}, &t);
    std::copy(t.begin(), t.end(), codec_);
    in_flight_ = LabelledScale(column, "cells in flight per server", 1, 64, 3);
    cache_ = XtVaCreateManagedWidget("Servers cache volume blocks", xmToggleButtonWidgetClass, column, nullptr);
    Widget row = XtVaCreateManagedWidget("buttons", xmRowColumnWidgetClass, column, XmNorientation, XmHORIZONTAL, nullptr);
    Widget apply = XtVaCreateManagedWidget("Apply", xmPushButtonWidgetClass, row, nullptr);
    XtAddCallback(apply, XmNactivateCallback, [](Widget, XtPointer self, XtPointer) { static_cast<RenderOptions*>(self)->Apply(); }, this);
    Widget close = XtVaCreateManagedWidget("Close", xmPushButtonWidgetClass, row, nullptr);
    XtAddCallback(close, XmNactivateCallback,
                  [](Widget, XtPointer self, XtPointer) { XtUnmanageChild(static_cast<RenderOptions*>(self)->shell_); }, this);
  }
  Load();
  XtManageChild(shell_);
}

std::string RenderOptions::Script(const std::string& first, std::istringstream& in) {
  Show();
  const std::string usage =
      "error: usage: render-dialog [where local|servers H:P,...|kernel N] [cells equal:SIZE|adaptive:MIN,MAX] "
      "[codec rle0|zstd|none] [in-flight N] [cache on|off] [apply]";
  // A whole number lo..hi, or nothing.
  auto whole = [](const std::string& text, int lo, int hi, int* out) {
    char* end = nullptr;
    const long v = std::strtol(text.c_str(), &end, 10);
    if (text.empty() || *end != '\0' || v < lo || v > hi) return false;
    *out = static_cast<int>(v);
    return true;
  };
  std::string key = first, value;
  while (!key.empty() && key != "apply") {
    if (!(in >> value)) return "error: render-dialog: " + key + " needs a value; " + usage.substr(7);
    int n = 0;
    if (key == "where") {
      if (value != "local" && value != "servers" && value != "kernel") {
        return "error: render-dialog: where " + Quote(value, 16) + " is not local, servers or kernel";
      }
      std::string arg;
      if (value != "local" && !(in >> arg)) return "error: render-dialog: where " + value + " needs " + (value == "servers" ? "H:P,H:P" : "N");
      if (value == "kernel" && !whole(arg, 1, 64, &n)) return "error: render-dialog: where kernel " + Quote(arg, 16) + " is not 1..64";
      XmToggleButtonSetState(local_, value == "local", True);
      XmToggleButtonSetState(servers_, value == "servers", True);
      XmToggleButtonSetState(kernel_, value == "kernel", True);
      if (value == "servers") XmTextFieldSetString(server_list_, const_cast<char*>(arg.c_str()));
      if (value == "kernel") XmScaleSetValue(kernel_count_, n);
    } else if (key == "cells") {
      const bool adaptive = value.rfind("adaptive:", 0) == 0;
      if (!adaptive && !(value.rfind("equal:", 0) == 0 && whole(value.substr(6), 1, 1024, &n))) {
        return "error: render-dialog: cells " + Quote(value, 32) + " is not equal:1..1024 or adaptive:MIN_KB,MAX_KB";
      }
      XmToggleButtonSetState(equal_, !adaptive, True);
      XmToggleButtonSetState(adaptive_, adaptive, True);
      if (adaptive) XmTextFieldSetString(adaptive_kb_, const_cast<char*>(value.substr(9).c_str()));
      else XmScaleSetValue(cell_size_, n);
    } else if (key == "codec") {
      static const char* const kCodecs[3] = {"rle0", "zstd", "none"};
      if (value != kCodecs[0] && value != kCodecs[1] && value != kCodecs[2]) return "error: render-dialog: codec " + Quote(value, 16) + " is not rle0, zstd or none";
      for (int i = 0; i < 3; ++i) XmToggleButtonSetState(codec_[i], value == kCodecs[i], True);
    } else if (key == "in-flight") {
      if (!whole(value, 1, 64, &n)) return "error: render-dialog: in-flight " + Quote(value, 16) + " is not 1..64";
      XmScaleSetValue(in_flight_, n);
    } else if (key == "cache") {
      if (value != "on" && value != "off") return "error: render-dialog: cache " + Quote(value, 16) + " is not on or off";
      XmToggleButtonSetState(cache_, value == "on", True);
    } else {
      return usage;
    }
    if (!(in >> key)) key.clear();
  }
  if (key != "apply") return "ok render options window (not applied)";
  return Apply();
}

}  // namespace shastra::poly::gui
