// poly/gui_collab.cc — POLY's GUI: the collaboration window (participants, baton, permissions, privacy, chat).
#include "poly/gui_internal.h"

namespace shastra::poly::gui {

// ---- The collaboration window --------------------------------------------------------------------

// Appends a row to a Motif list.
void ListAdd(Widget list, const std::string& text) {
  XmString item = XmStringCreateLocalized(const_cast<char*>(text.c_str()));
  XmListAddItem(list, item, 0);
  XmStringFree(item);
}

// Whether a permission list ("access,browse", "all") has `permission`.
bool HasPermission(const std::string& list, const std::string& permission) {
  return list == "all" || ("," + list + ",").find("," + permission + ",") != std::string::npos;
}

// The session's mode and one row per participant ("ana leader access,... baton"), from `who`;
// false outside a session.
bool WhoRows(std::string* mode, std::vector<std::string>* rows) {
  Gui& g = *g_gui;
  if (g.interp->session_fd() < 0) return false;
  std::string who = g.interp->Execute("who");
  if (who.rfind("ok ", 0) != 0) return false;
  who = who.substr(3);
  const auto colon = who.find(": ");
  *mode = who.substr(0, colon);
  std::stringstream in(colon == std::string::npos ? "" : who.substr(colon + 2));
  for (std::string row; std::getline(in, row, ';');) rows->push_back(row.substr(row.find_first_not_of(' ')));
  return true;
}

// The text of row `i` (0 first) of a Motif list, or "".
std::string ListRow(Widget list, int i) {
  int n = 0;
  XmStringTable items = nullptr;
  if (!list) return "";
  XtVaGetValues(list, XmNitems, &items, XmNitemCount, &n, nullptr);
  if (!items || i < 0 || i >= n) return "";
  char* text = nullptr;
  std::string out;
  if (XmStringGetLtoR(items[i], const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &text) && text) out = text;
  if (text) XtFree(text);
  return out;
}

// The text of a list's selected row, or "".
std::string SelectedRow(Widget list) {
  int* pos = nullptr;
  int count = 0;
  std::string out;
  if (list && XmListGetSelectedPos(list, &pos, &count) && count > 0) out = ListRow(list, pos[0] - 1);
  if (pos) XtFree(reinterpret_cast<char*>(pos));
  return out;
}

// The name of the participant selected in the collaboration window's list.
std::string SelectedParticipant() {
  const std::string row = SelectedRow(g_gui->people);
  return row.substr(0, row.find(' '));
}

void ChatLine(const std::string& line) {
  Gui& g = *g_gui;
  if (!g.chat) return;
  XmTextPosition end = XmTextGetLastPosition(g.chat);
  XmTextInsert(g.chat, end, const_cast<char*>((line + "\n").c_str()));
  XmTextShowPosition(g.chat, XmTextGetLastPosition(g.chat));
}

// The participant list from `who` ("MODE: user role perms [away] [baton] [holds ...] [at ...]; ...").
void RefreshPeople() {
  Gui& g = *g_gui;
  std::string mode;
  std::vector<std::string> rows;
  if (!g.people || !WhoRows(&mode, &rows)) return;
  XmListDeleteAllItems(g.people);
  for (const auto& r : rows) ListAdd(g.people, r);
  XtVaSetValues(g.collab, XmNdialogTitle, nullptr, nullptr);
  XmString title = XmStringCreateLocalized(const_cast<char*>(("Session: " + mode).c_str()));
  XtVaSetValues(g.collab, XmNdialogTitle, title, nullptr);
  XmStringFree(title);
}

void CollabCommand(Widget, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  std::string line = static_cast<const char*>(data);
  const auto at = line.find('@');
  if (at != std::string::npos) line.replace(at, 1, g.view.empty() ? "volume" : g.view);
  const auto who = line.find('%');
  if (who != std::string::npos) {
    const std::string user = SelectedParticipant();
    if (user.empty()) {
      SetStatus("select a participant in the list first");
      return;
    }
    line.replace(who, 1, user);
  }
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
}

// The users of the kernel directory not in the session (nor this one), to invite.
std::string RefreshDirectory() {
  Gui& g = *g_gui;
  const std::string r = g.interp->Execute("users");
  if (!g.directory) return r;
  XmListDeleteAllItems(g.directory);
  if (r.rfind("ok users", 0) != 0) {
    ListAdd(g.directory, r);
    return r;
  }
  std::string mode;
  std::vector<std::string> rows;
  std::set<std::string> members = {g.interp->user()};
  WhoRows(&mode, &rows);
  for (const auto& row : rows) members.insert(row.substr(0, row.find(' ')));
  std::istringstream in(r.substr(r.find(':') == std::string::npos ? r.size() : r.find(':') + 1));
  for (std::string u; in >> u;) {
    if (!members.count(u)) ListAdd(g.directory, u);
  }
  return r;
}

// Invite: the user selected in the directory list; the result line.
std::string InviteSelected() {
  Gui& g = *g_gui;
  const std::string user = SelectedRow(g.directory);
  if (user.empty() || user.find(' ') != std::string::npos) {
    const std::string e = "error: select a user in the directory list first (Refresh directory lists the kernel's)";
    SetStatus(e);
    return e;
  }
  const std::string r = Command("session invite " + user);
  ChatLine("> session invite " + user + "  ->  " + r);
  return r;
}

// Which view attributes each shared/private toggle covers.
const std::vector<std::pair<const char*, std::vector<const char*>>>& PrivacyGroups() {
  static const std::vector<std::pair<const char*, std::vector<const char*>>> k = {
      {"camera", {"azimuth", "elevation", "roll", "zoom", "fov", "pan"}},
      {"tf", {"tf", "opacity"}},
      {"cutaways", {"cutaways"}},
      {"mode", {"mode", "iso", "axis", "index", "window", "level", "shading", "sampler", "step"}},
  };
  return k;
}

void LoadPrivacy() {
  Gui& g = *g_gui;
  for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
    if (!g.privacy[i]) continue;
    const bool is_private = !g.view.empty() && g.engine.IsPrivate("view/" + g.view, PrivacyGroups()[i].second.front());
    XmToggleButtonSetState(g.privacy[i], is_private, False);
  }
}

// A toggle changed: its attributes become private (kept here, not sent) or shared again.
void PrivacyChanged(Widget w, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) {
    SetStatus("open a volume first");
    XmToggleButtonSetState(w, False, False);
    return;
  }
  const auto& group = PrivacyGroups()[static_cast<size_t>(reinterpret_cast<intptr_t>(data))];
  const bool on = XmToggleButtonGetState(w);
  for (const char* attr : group.second) g.interp->Execute(std::string(on ? "private " : "share ") + g.view + " " + attr);
  SetStatus(std::string(group.first) + " of " + g.view + (on ? " is private: your changes stay here" : " is shared again"));
}

std::string TextOf(Widget w);
std::string RefreshDirectory();
const char* const kPermissions[4] = {"access", "browse", "modify", "copy"};

// The selected participant's permissions on the toggles (from the participant list's row).
void ParticipantSelected(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  const std::string row = SelectedRow(g.people);
  if (row.empty()) return;
  std::istringstream words(row);
  std::string who, role, perms;
  words >> who >> role >> perms;
  for (int i = 0; i < 4; ++i) XmToggleButtonSetState(g.perm[i], HasPermission(perms, kPermissions[i]), False);
}

// The toggles as a permission list ("none" when all are off).
std::string TogglePermissions() {
  Gui& g = *g_gui;
  std::string perms;
  for (int i = 0; i < 4; ++i) {
    if (XmToggleButtonGetState(g.perm[i])) perms += (perms.empty() ? "" : ",") + std::string(kPermissions[i]);
  }
  return perms.empty() ? "none" : perms;
}

// Set for selected (or Set as default): the toggles as the participant's permissions; the result.
std::string SetPermissions(bool as_default) {
  std::string line;
  if (as_default) {
    line = "session default " + TogglePermissions();
  } else {
    const std::string user = SelectedParticipant();
    if (user.empty()) {
      const std::string e = "error: select a participant in the list first";
      SetStatus(e);
      return e;
    }
    line = "session permit " + user + " " + TogglePermissions();
  }
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  return r;
}

// Create, Join or Request with the address typed (Create without one: the kernel spawns a
// manager); the result line.
std::string SessionButton(const std::string& verb) {
  Gui& g = *g_gui;
  const std::string address = TextOf(g.session_address);
  const std::string line = "session " + verb + (address.empty() ? "" : " " + address);
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  if (!g.interp->kernel().empty()) RefreshDirectory();
  return r;
}

void TalkActivate(Widget w, XtPointer, XtPointer) {
  char* text = XmTextFieldGetString(w);
  if (text && *text) {
    const std::string r = Command(std::string("say ") + text);
    if (r.rfind("error", 0) == 0) ChatLine(r);
  }
  if (text) XtFree(text);
  XmTextFieldSetString(w, const_cast<char*>(""));
}

void ShowCollab() {
  Gui& g = *g_gui;
  if (!g.collab) {
    g.collab = XmCreateFormDialog(g.top, const_cast<char*>("collab"), nullptr, 0);
    XtVaSetValues(g.collab, XmNautoUnmanage, False, XmNwidth, 560, XmNheight, 600, nullptr);
    PlaceBeside(g.collab, 420);
    // Create, join or ask to join a session at an address (Create without one: the kernel's).
    Widget session_row = XtVaCreateManagedWidget("sessionrow", xmRowColumnWidgetClass, g.collab, XmNorientation,
                                                 XmHORIZONTAL, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                                 XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Session at", xmLabelWidgetClass, session_row, nullptr);
    g.session_address = XtVaCreateManagedWidget("address", xmTextFieldWidgetClass, session_row, XmNcolumns, 21, nullptr);
    for (const char* verb : {"create", "join", "request"}) {
      static const std::map<std::string, const char*> labels = {{"create", "Create"}, {"join", "Join"}, {"request", "Ask to join"}};
      Widget b = XtVaCreateManagedWidget(labels.at(verb), xmPushButtonWidgetClass, session_row, nullptr);
      XtAddCallback(b, XmNactivateCallback, [](Widget, XtPointer v, XtPointer) { SessionButton(static_cast<const char*>(v)); },
                    const_cast<char*>(verb));
    }
    Widget buttons = XtVaCreateManagedWidget("buttons", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                             XmNpacking, XmPACK_COLUMN, XmNnumColumns, 2, XmNtopAttachment,
                                             XmATTACH_WIDGET, XmNtopWidget, session_row, XmNleftAttachment, XmATTACH_FORM,
                                             XmNrightAttachment, XmATTACH_FORM, nullptr);
    const std::vector<std::pair<const char*, const char*>> actions = {
        {"Request baton", "baton request"},     {"Pass baton", "baton pass %"},
        {"Take TF", "take view/@.tf"},          {"Release TF", "release view/@.tf"},
        {"Regulated", "session mode regulated"}, {"Unregulated", "session mode unregulated"},
        {"Make designee", "session designee %"}, {"Remove", "session remove %"},
        {"Leave", "session leave"},
    };
    for (const auto& [label, command] : actions) {
      Widget b = XtVaCreateManagedWidget(label, xmPushButtonWidgetClass, buttons, nullptr);
      XtAddCallback(b, XmNactivateCallback, CollabCommand, const_cast<char*>(command));
    }
    // A single-selection list of `rows` rows under `above`, as wide as the window.
    auto list = [](const char* name, int rows, Widget above) {
      Arg a[2];
      XtSetArg(a[0], XmNvisibleItemCount, rows);
      XtSetArg(a[1], XmNselectionPolicy, XmSINGLE_SELECT);
      Widget l = XmCreateScrolledList(g_gui->collab, const_cast<char*>(name), a, 2);
      XtVaSetValues(XtParent(l), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, above, XmNleftAttachment, XmATTACH_FORM,
                    XmNrightAttachment, XmATTACH_FORM, nullptr);
      XtManageChild(l);
      return l;
    };
    g.people = list("participants", 5, buttons);
    XtAddCallback(g.people, XmNsingleSelectionCallback, ParticipantSelected, nullptr);
    // The leader edits the selected participant's permissions, or the session's default.
    Widget perm_row = XtVaCreateManagedWidget("permissions", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                              XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(g.people),
                                              XmNleftAttachment, XmATTACH_FORM, nullptr);
    for (int i = 0; i < 4; ++i) g.perm[i] = XtVaCreateManagedWidget(kPermissions[i], xmToggleButtonWidgetClass, perm_row, nullptr);
    Widget set = XtVaCreateManagedWidget("Set for selected", xmPushButtonWidgetClass, perm_row, nullptr);
    XtAddCallback(set, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { SetPermissions(false); }, nullptr);
    Widget as_default = XtVaCreateManagedWidget("Set as default", xmPushButtonWidgetClass, perm_row, nullptr);
    XtAddCallback(as_default, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { SetPermissions(true); }, nullptr);
    // Invite from the kernel's directory.
    Widget invite_row = XtVaCreateManagedWidget("inviterow", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                                XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, perm_row,
                                                XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Kernel directory:", xmLabelWidgetClass, invite_row, nullptr);
    Widget invite = XtVaCreateManagedWidget("Invite", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(invite, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { InviteSelected(); }, nullptr);
    Widget refresh = XtVaCreateManagedWidget("Refresh directory", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(refresh, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { RefreshDirectory(); }, nullptr);
    g.directory = list("directory", 3, invite_row);
    // Per-attribute shared/private toggles of the view.
    Widget privacy_row = XtVaCreateManagedWidget("privacy", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                                 XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(g.directory),
                                                 XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Private:", xmLabelWidgetClass, privacy_row, nullptr);
    for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
      g.privacy[i] = XtVaCreateManagedWidget(PrivacyGroups()[i].first, xmToggleButtonWidgetClass, privacy_row, nullptr);
      XtAddCallback(g.privacy[i], XmNvalueChangedCallback, PrivacyChanged, reinterpret_cast<XtPointer>(static_cast<intptr_t>(i)));
    }
    g.talk = XtVaCreateManagedWidget("talk", xmTextFieldWidgetClass, g.collab, XmNbottomAttachment, XmATTACH_FORM,
                                     XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtAddCallback(g.talk, XmNactivateCallback, TalkActivate, nullptr);
    Arg ta[3];
    XtSetArg(ta[0], XmNeditMode, XmMULTI_LINE_EDIT);
    XtSetArg(ta[1], XmNeditable, False);
    XtSetArg(ta[2], XmNrows, 8);
    g.chat = XmCreateScrolledText(g.collab, const_cast<char*>("chat"), ta, 3);
    XtVaSetValues(XtParent(g.chat), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, privacy_row,
                  XmNbottomAttachment, XmATTACH_WIDGET, XmNbottomWidget, g.talk, XmNleftAttachment, XmATTACH_FORM,
                  XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtManageChild(g.chat);
  }
  XtManageChild(g.collab);
  RefreshPeople();
  LoadPrivacy();
  if (!g.interp->kernel().empty()) RefreshDirectory();
}

// An invitation or an admittance request: a question with two answers, each a command.
void Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
         const std::string& no_label, const std::string& no) {
  Gui& g = *g_gui;
  Widget d = XmCreateQuestionDialog(g.top, const_cast<char*>("question"), nullptr, 0);
  XmString msg = XmStringCreateLocalized(const_cast<char*>(question.c_str()));
  XmString ok = XmStringCreateLocalized(const_cast<char*>(yes_label.c_str()));
  XmString cancel = XmStringCreateLocalized(const_cast<char*>(no_label.c_str()));
  XtVaSetValues(d, XmNmessageString, msg, XmNokLabelString, ok, XmNcancelLabelString, cancel, nullptr);
  XmStringFree(msg), XmStringFree(ok), XmStringFree(cancel);
  XtUnmanageChild(XmMessageBoxGetChild(d, XmDIALOG_HELP_BUTTON));
  // The commands live as long as the dialog (destroyed after the answer).
  auto* answers = new std::pair<std::string, std::string>(yes, no);
  XtAddCallback(d, XmNokCallback, [](Widget w, XtPointer p, XtPointer) {
    Command(static_cast<std::pair<std::string, std::string>*>(p)->first);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNcancelCallback, [](Widget w, XtPointer p, XtPointer) {
    Command(static_cast<std::pair<std::string, std::string>*>(p)->second);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNdestroyCallback, [](Widget, XtPointer p, XtPointer) {
    delete static_cast<std::pair<std::string, std::string>*>(p);
  }, answers);
  XtManageChild(d);
}

// What the X server shows in (0, 0, w, h) of a surface, as a PNG; the result line.

}  // namespace shastra::poly::gui
