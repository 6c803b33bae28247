// poly/gui/collaboration.cc — the collaboration window (poly/gui/collaboration.h).
#include "poly/gui/collaboration.h"

#include <chrono>
#include <map>
#include <set>
#include <sstream>

#include "poly/gui/app.h"
#include "poly/gui/main_window.h"
#include "poly/network.h"

namespace shastra::poly::gui {

namespace {

const char* const kPermissions[4] = {"access", "browse", "modify", "copy"};

// Whether a permission list ("access,browse", "all") has `permission`.
bool HasPermission(const std::string& list, const std::string& permission) {
  return list == "all" || ("," + list + ",").find("," + permission + ",") != std::string::npos;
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

// The answers of a question dialog, which live as long as it does (destroyed after the answer).
struct Answers {
  App* app;
  std::string yes, no;
};

}  // namespace

// The session's mode and one row per participant ("ana leader access,... baton"), from `who`;
// false outside a session.
bool Collaboration::WhoRows(std::string* mode, std::vector<std::string>* rows) {
  if (app_.interp().session_fd() < 0) return false;
  std::string who = app_.interp().Execute("who");
  if (who.rfind("ok ", 0) != 0) return false;
  // "ok MODE, N members", then each member on a line of its own, indented.
  std::stringstream in(who.substr(3));
  std::string first;
  std::getline(in, first);
  *mode = first.substr(0, first.find(", "));
  for (std::string row; std::getline(in, row);) {
    const auto at = row.find_first_not_of(' ');
    if (at != std::string::npos) rows->push_back(row.substr(at));
  }
  return true;
}

// The name of the participant selected in the list.
std::string Collaboration::SelectedParticipant() {
  const std::string row = SelectedRow(people_);
  return row.substr(0, row.find(' '));
}

void Collaboration::ChatLine(const std::string& line) {
  if (!chat_) return;
  XmTextPosition end = XmTextGetLastPosition(chat_);
  XmTextInsert(chat_, end, const_cast<char*>((line + "\n").c_str()));
  XmTextShowPosition(chat_, XmTextGetLastPosition(chat_));
}

void Collaboration::RefreshPeople() {
  std::string mode;
  std::vector<std::string> rows;
  if (!people_ || !WhoRows(&mode, &rows)) return;
  XmListDeleteAllItems(people_);
  for (const auto& r : rows) ListAdd(people_, r);
  XtVaSetValues(dialog_, XmNdialogTitle, nullptr, nullptr);
  XmString title = XmStringCreateLocalized(const_cast<char*>(("Session: " + mode).c_str()));
  XtVaSetValues(dialog_, XmNdialogTitle, title, nullptr);
  XmStringFree(title);
}

void Collaboration::Hear(const Notice& n, bool ask) {
  std::string rest;  // the event's fields after its user
  for (const std::string* f : {&n.a, &n.b, &n.c}) {
    if (!f->empty()) rest += (rest.empty() ? "" : " ") + *f;
  }
  const bool event = n.type == Notice::Type::kEvent;
  if (event && n.kind == "say") {
    ChatLine(n.user + ":" + (rest.empty() ? "" : " " + rest));
  } else {
    ChatLine(n.Line().substr(6));
  }
  static const std::set<std::string> membership = {"joined", "left", "baton", "mode", "perms", "away", "back",
                                                   "expired", "hotspot", "leader", "designee"};
  if (event && membership.count(n.kind)) RefreshPeople();
  if (!event) return;
  if (n.kind == "invited") pending_ = {"session join " + rest, "session decline " + rest};
  if (n.kind == "asks") pending_ = {"session admit " + n.user, "session refuse " + n.user};
  // Someone else's volume path outside this user's data roots: opened only if the user agrees.
  if (n.kind == "volume-refused") pending_ = {"allow volume " + n.a, "# not opened"};
  if (!ask) return;
  // Interactive: the paper's dialogs. (A script answers them with `answer yes|no`.)
  if (n.kind == "invited") {
    // rest is "HOST:PORT CODE": the question names the address, the answers carry the code too.
    Ask(n.user + " invites you to the session at " + rest.substr(0, rest.find(' ')), "Accept", "session join " + rest,
        "Decline", "session decline " + rest);
  }
  if (n.kind == "asks") {
    Ask(n.user + " asks to join the session", "Admit", "session admit " + n.user, "Refuse", "session refuse " + n.user);
  }
  if (n.kind == "volume-refused") {
    Ask(n.user + " set volume " + n.a + " to open\n" + n.b + "\non this computer, outside your data roots (--data-root).\n"
        "Open it and show it to the session's render servers too?",
        "Open it", "allow volume " + n.a, "Do not open", "# not opened");
  }
}

std::string Collaboration::Answer(bool yes) {
  if (pending_.first.empty()) return "error: answer: no invitation, request or refused volume to answer";
  const std::string line = yes ? pending_.first : pending_.second;
  pending_ = {};
  return app_.Command(line);
}

// A button's command line (its XmNuserData): '@' stands for the panel's view, '%' for the
// selected participant.
void Collaboration::CollabCommand(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<Collaboration*>(data);
  std::string line = static_cast<const char*>(UserData(w));
  const auto at = line.find('@');
  if (at != std::string::npos) line.replace(at, 1, self->app_.view().empty() ? "volume" : self->app_.view());
  const auto who = line.find('%');
  if (who != std::string::npos) {
    const std::string user = self->SelectedParticipant();
    if (user.empty()) {
      self->app_.main().SetStatus("select a participant in the list first");
      return;
    }
    line.replace(who, 1, user);
  }
  const std::string r = self->app_.Command(line);
  self->ChatLine("> " + line + "  ->  " + r);
  self->RefreshPeople();
}

// The users of the kernel directory not in the session (nor this one), to invite.
std::string Collaboration::RefreshDirectory() {
  const std::string r = app_.interp().Execute("users");
  if (!directory_) return r;
  XmListDeleteAllItems(directory_);
  if (r.rfind("ok users", 0) != 0) {
    ListAdd(directory_, r);
    return r;
  }
  std::string mode;
  std::vector<std::string> rows;
  std::set<std::string> members = {app_.interp().user()};
  WhoRows(&mode, &rows);
  for (const auto& row : rows) members.insert(row.substr(0, row.find(' ')));
  std::istringstream in(r.substr(r.find(':') == std::string::npos ? r.size() : r.find(':') + 1));
  for (std::string u; in >> u;) {
    if (!members.count(u)) ListAdd(directory_, u);
  }
  return r;
}

// directory: the directory list again; directory wait USER: until USER's POLY is in the directory (10 s at most); directory invite
// USER: select USER there and press Invite.
std::string Collaboration::Directory(const std::string& verb, const std::string& user) {
  if (!dialog_) Show();
  if (verb.empty()) return RefreshDirectory();
  if (verb == "wait") {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    for (;;) {
      const std::string r = RefreshDirectory();
      if (r.rfind("error", 0) == 0) return r;  // no kernel, or it cannot be reached: waiting will not help
      std::istringstream words(r.substr(std::min(r.size(), r.find(':') + 1)));
      for (std::string u; words >> u;) {
        if (u == user) return "ok directory has " + user;
      }
      if (std::chrono::steady_clock::now() > deadline) return "error: directory wait: " + user + " is not in the directory within 10 s (" + r + ")";
      app_.Notices(app_.interp().TakeNotices(100));  // waits on the session link: not an idle sleep
      app_.Flush();
    }
  }
  if (verb == "invite") {
    XmString item = XmStringCreateLocalized(const_cast<char*>(user.c_str()));
    const bool found = XmListItemExists(directory_, item);
    if (found) XmListSelectItem(directory_, item, False);
    XmStringFree(item);
    if (!found) return "error: directory invite: " + Quote(user, 64) + " is not in the directory list (directory wait " + user + ")";
    return InviteSelected();
  }
  return "error: usage: directory [wait USER | invite USER]";
}

// Invite: the user selected in the directory list; the result line.
std::string Collaboration::InviteSelected() {
  const std::string user = SelectedRow(directory_);
  if (user.empty() || user.find(' ') != std::string::npos) {
    const std::string e = "error: select a user in the directory list first (Refresh directory lists the kernel's)";
    app_.main().SetStatus(e);
    return e;
  }
  const std::string r = app_.Command("session invite " + user);
  ChatLine("> session invite " + user + "  ->  " + r);
  return r;
}

void Collaboration::LoadPrivacy() {
  for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
    if (!privacy_[i]) continue;
    const bool is_private = !app_.view().empty() && app_.engine().IsPrivate("view/" + app_.view(), PrivacyGroups()[i].second.front());
    XmToggleButtonSetState(privacy_[i], is_private, False);
  }
}

// A toggle changed (its group's index in XmNuserData): its attributes become private (kept
// here, not sent) or shared again.
void Collaboration::PrivacyChanged(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<Collaboration*>(data);
  const std::string& view = self->app_.view();
  if (view.empty()) {
    self->app_.main().SetStatus("open a volume first");
    XmToggleButtonSetState(w, False, False);
    return;
  }
  const auto& group = PrivacyGroups()[static_cast<size_t>(reinterpret_cast<intptr_t>(UserData(w)))];
  const bool on = XmToggleButtonGetState(w);
  for (const char* attr : group.second) self->app_.interp().Execute(std::string(on ? "private " : "share ") + view + " " + attr);
  self->app_.main().SetStatus(std::string(group.first) + " of " + view + (on ? " is private: your changes stay here" : " is shared again"));
}

std::string Collaboration::Privacy(const std::string& name, const std::string& state) {
  if (!dialog_) Show();
  for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
    if (name != PrivacyGroups()[i].first || (state != "private" && state != "shared")) continue;
    XmToggleButtonSetState(privacy_[i], state == "private", True);
    return "ok privacy " + name + " " + state;
  }
  return "error: usage: privacy camera|tf|cutaways|mode private|shared";
}

// The selected participant's permissions on the toggles (from the participant list's row).
void Collaboration::ParticipantSelected(Widget, XtPointer data, XtPointer) {
  auto* self = static_cast<Collaboration*>(data);
  const std::string row = SelectedRow(self->people_);
  if (row.empty()) return;
  std::istringstream words(row);
  std::string who, role, perms;
  words >> who >> role >> perms;
  for (int i = 0; i < 4; ++i) XmToggleButtonSetState(self->perm_[i], HasPermission(perms, kPermissions[i]), False);
}

// The toggles as a permission list ("none" when all are off).
std::string Collaboration::TogglePermissions() {
  std::string perms;
  for (int i = 0; i < 4; ++i) {
    if (XmToggleButtonGetState(perm_[i])) perms += (perms.empty() ? "" : ",") + std::string(kPermissions[i]);
  }
  return perms.empty() ? "none" : perms;
}

// Set for selected (or Set as default): the toggles as the participant's permissions; the result.
std::string Collaboration::SetPermissions(bool as_default) {
  std::string line;
  if (as_default) {
    line = "session default " + TogglePermissions();
  } else {
    const std::string user = SelectedParticipant();
    if (user.empty()) {
      const std::string e = "error: select a participant in the list first";
      app_.main().SetStatus(e);
      return e;
    }
    line = "session permit " + user + " " + TogglePermissions();
  }
  const std::string r = app_.Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  return r;
}

// Create, Join or Request with the address typed (Create without one: the kernel spawns a
// manager; Join with the invitation code typed); the result line. The chat shows the command
// without the code.
std::string Collaboration::SessionButton(const std::string& verb) {
  const std::string address = TextOf(session_address_);
  const std::string code = verb == "join" ? TextOf(session_code_) : "";
  const std::string line = "session " + verb + (address.empty() ? "" : " " + address);
  const std::string r = app_.Command(line + (code.empty() ? "" : " " + code));
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  if (!app_.interp().kernel().empty()) RefreshDirectory();
  return r;
}

// collab create|join|request [HOST:PORT [CODE]]: type the address (and the invitation code) and press that button; collab permit
// USER PERMS: select USER, set the permission toggles, press Set for selected; collab default
// PERMS: the toggles, then Set as default.
std::string Collaboration::Script(const std::string& verb, const std::string& a, const std::string& b) {
  if (!dialog_) Show();
  if (verb == "create" || verb == "join" || verb == "request") {
    XmTextFieldSetString(session_address_, const_cast<char*>(a.c_str()));
    XmTextFieldSetString(session_code_, const_cast<char*>(b.c_str()));
    return SessionButton(verb);
  }
  if (verb == "permit" || verb == "default") {
    const std::string perms = verb == "permit" ? b : a;
    if (verb == "permit") {
      RefreshPeople();
      int found = 0;
      for (int i = 0; !found; ++i) {
        const std::string row = ListRow(people_, i);
        if (row.empty()) break;
        if (row.substr(0, row.find(' ')) == a) found = i + 1;
      }
      if (!found) return "error: collab permit: " + Quote(a, 64) + " is not in the participant list";
      XmListSelectPos(people_, found, True);
    }
    for (int i = 0; i < 4; ++i) XmToggleButtonSetState(perm_[i], HasPermission(perms, kPermissions[i]), False);
    return SetPermissions(verb == "default");
  }
  return "error: usage: collab create|join|request [HOST:PORT [CODE]] | collab permit USER PERMS | collab default PERMS";
}

void Collaboration::TalkActivate(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<Collaboration*>(data);
  char* text = XmTextFieldGetString(w);
  if (text && *text) {
    const std::string r = self->app_.Command(std::string("say ") + text);
    if (r.rfind("error", 0) == 0) self->ChatLine(r);
  }
  if (text) XtFree(text);
  XmTextFieldSetString(w, const_cast<char*>(""));
}

// A single-selection list of `rows` rows under `above`, as wide as the window.
Widget Collaboration::List(const char* name, int rows, Widget above) {
  Arg a[2];
  XtSetArg(a[0], XmNvisibleItemCount, rows);
  XtSetArg(a[1], XmNselectionPolicy, XmSINGLE_SELECT);
  Widget l = XmCreateScrolledList(dialog_, const_cast<char*>(name), a, 2);
  XtVaSetValues(XtParent(l), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, above, XmNleftAttachment, XmATTACH_FORM,
                XmNrightAttachment, XmATTACH_FORM, nullptr);
  XtManageChild(l);
  return l;
}

// The session row (create, join or ask to join at an address; Create without one: the
// kernel's) and the buttons under it; the buttons' row.
Widget Collaboration::BuildSessionRows() {
  Widget session_row = XtVaCreateManagedWidget("sessionrow", xmRowColumnWidgetClass, dialog_, XmNorientation,
                                               XmHORIZONTAL, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                               XmATTACH_FORM, nullptr);
  XtVaCreateManagedWidget("Session at", xmLabelWidgetClass, session_row, nullptr);
  session_address_ = XtVaCreateManagedWidget("address", xmTextFieldWidgetClass, session_row, XmNcolumns, 21, nullptr);
  XtVaCreateManagedWidget("invitation code", xmLabelWidgetClass, session_row, nullptr);
  session_code_ = XtVaCreateManagedWidget("code", xmTextFieldWidgetClass, session_row, XmNcolumns, 16, nullptr);
  static const std::map<std::string, const char*> labels = {{"create", "Create"}, {"join", "Join"}, {"request", "Ask to join"}};
  for (const char* verb : {"create", "join", "request"}) {
    Widget b = XtVaCreateManagedWidget(labels.at(verb), xmPushButtonWidgetClass, session_row, XmNuserData,
                                       const_cast<char*>(verb), nullptr);
    XtAddCallback(b, XmNactivateCallback, [](Widget w, XtPointer self, XtPointer) {
      static_cast<Collaboration*>(self)->SessionButton(static_cast<const char*>(UserData(w)));
    }, this);
  }
  Widget buttons = XtVaCreateManagedWidget("buttons", xmRowColumnWidgetClass, dialog_, XmNorientation, XmHORIZONTAL,
                                           XmNpacking, XmPACK_COLUMN, XmNnumColumns, 2, XmNtopAttachment,
                                           XmATTACH_WIDGET, XmNtopWidget, session_row, XmNleftAttachment, XmATTACH_FORM,
                                           XmNrightAttachment, XmATTACH_FORM, nullptr);
  static const std::vector<std::pair<const char*, const char*>> actions = {
      {"Request baton", "baton request"},     {"Pass baton", "baton pass %"},
      {"Take TF", "take view/@.tf"},          {"Release TF", "release view/@.tf"},
      {"Regulated", "session mode regulated"}, {"Unregulated", "session mode unregulated"},
      {"Make designee", "session designee %"}, {"Remove", "session remove %"},
      {"Leave", "session leave"},
  };
  for (const auto& [label, command] : actions) {
    Widget b = XtVaCreateManagedWidget(label, xmPushButtonWidgetClass, buttons, XmNuserData, const_cast<char*>(command), nullptr);
    XtAddCallback(b, XmNactivateCallback, CollabCommand, this);
  }
  return buttons;
}

// The participant list, and under it the toggles with which the leader edits the selected
// participant's permissions or the session's default; the toggles' row.
Widget Collaboration::BuildPermissions(Widget above) {
  people_ = List("participants", 5, above);
  XtAddCallback(people_, XmNsingleSelectionCallback, ParticipantSelected, this);
  Widget perm_row = XtVaCreateManagedWidget("permissions", xmRowColumnWidgetClass, dialog_, XmNorientation, XmHORIZONTAL,
                                            XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(people_),
                                            XmNleftAttachment, XmATTACH_FORM, nullptr);
  for (int i = 0; i < 4; ++i) perm_[i] = XtVaCreateManagedWidget(kPermissions[i], xmToggleButtonWidgetClass, perm_row, nullptr);
  Widget set = XtVaCreateManagedWidget("Set for selected", xmPushButtonWidgetClass, perm_row, nullptr);
  XtAddCallback(set, XmNactivateCallback, [](Widget, XtPointer self, XtPointer) { static_cast<Collaboration*>(self)->SetPermissions(false); }, this);
  Widget as_default = XtVaCreateManagedWidget("Set as default", xmPushButtonWidgetClass, perm_row, nullptr);
  XtAddCallback(as_default, XmNactivateCallback, [](Widget, XtPointer self, XtPointer) { static_cast<Collaboration*>(self)->SetPermissions(true); }, this);
  return perm_row;
}

void Collaboration::Show() {
  if (!dialog_) {
    dialog_ = XmCreateFormDialog(app_.top(), const_cast<char*>("collab"), nullptr, 0);
    XtVaSetValues(dialog_, XmNautoUnmanage, False, XmNwidth, 560, XmNheight, 600, nullptr);
    app_.PlaceBeside(dialog_, 420);
    Widget perm_row = BuildPermissions(BuildSessionRows());
    // Invite from the kernel's directory.
    Widget invite_row = XtVaCreateManagedWidget("inviterow", xmRowColumnWidgetClass, dialog_, XmNorientation, XmHORIZONTAL,
                                                XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, perm_row,
                                                XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Kernel directory:", xmLabelWidgetClass, invite_row, nullptr);
    Widget invite = XtVaCreateManagedWidget("Invite", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(invite, XmNactivateCallback, [](Widget, XtPointer self, XtPointer) { static_cast<Collaboration*>(self)->InviteSelected(); }, this);
    Widget refresh = XtVaCreateManagedWidget("Refresh directory", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(refresh, XmNactivateCallback, [](Widget, XtPointer self, XtPointer) { static_cast<Collaboration*>(self)->RefreshDirectory(); }, this);
    directory_ = List("directory", 3, invite_row);
    // Per-attribute shared/private toggles of the view.
    Widget privacy_row = XtVaCreateManagedWidget("privacy", xmRowColumnWidgetClass, dialog_, XmNorientation, XmHORIZONTAL,
                                                 XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(directory_),
                                                 XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Private:", xmLabelWidgetClass, privacy_row, nullptr);
    for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
      privacy_[i] = XtVaCreateManagedWidget(PrivacyGroups()[i].first, xmToggleButtonWidgetClass, privacy_row, XmNuserData,
                                            reinterpret_cast<XtPointer>(static_cast<intptr_t>(i)), nullptr);
      XtAddCallback(privacy_[i], XmNvalueChangedCallback, PrivacyChanged, this);
    }
    talk_ = XtVaCreateManagedWidget("talk", xmTextFieldWidgetClass, dialog_, XmNbottomAttachment, XmATTACH_FORM,
                                    XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtAddCallback(talk_, XmNactivateCallback, TalkActivate, this);
    Arg ta[3];
    XtSetArg(ta[0], XmNeditMode, XmMULTI_LINE_EDIT);
    XtSetArg(ta[1], XmNeditable, False);
    XtSetArg(ta[2], XmNrows, 8);
    chat_ = XmCreateScrolledText(dialog_, const_cast<char*>("chat"), ta, 3);
    XtVaSetValues(XtParent(chat_), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, privacy_row,
                  XmNbottomAttachment, XmATTACH_WIDGET, XmNbottomWidget, talk_, XmNleftAttachment, XmATTACH_FORM,
                  XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtManageChild(chat_);
  }
  XtManageChild(dialog_);
  RefreshPeople();
  LoadPrivacy();
  if (!app_.interp().kernel().empty()) RefreshDirectory();
}

// An invitation or an admittance request: a question with two answers, each a command.
void Collaboration::Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
                        const std::string& no_label, const std::string& no) {
  Widget d = XmCreateQuestionDialog(app_.top(), const_cast<char*>("question"), nullptr, 0);
  XmString msg = XmStringCreateLocalized(const_cast<char*>(question.c_str()));
  XmString ok = XmStringCreateLocalized(const_cast<char*>(yes_label.c_str()));
  XmString cancel = XmStringCreateLocalized(const_cast<char*>(no_label.c_str()));
  XtVaSetValues(d, XmNmessageString, msg, XmNokLabelString, ok, XmNcancelLabelString, cancel, nullptr);
  XmStringFree(msg), XmStringFree(ok), XmStringFree(cancel);
  XtUnmanageChild(XmMessageBoxGetChild(d, XmDIALOG_HELP_BUTTON));
  auto* answers = new Answers{&app_, yes, no};  // deleted by the dialog's destroy callback
  XtAddCallback(d, XmNokCallback, [](Widget w, XtPointer p, XtPointer) {
    const auto* a = static_cast<Answers*>(p);
    a->app->Command(a->yes);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNcancelCallback, [](Widget w, XtPointer p, XtPointer) {
    const auto* a = static_cast<Answers*>(p);
    a->app->Command(a->no);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNdestroyCallback, [](Widget, XtPointer p, XtPointer) { delete static_cast<Answers*>(p); }, answers);
  XtManageChild(d);
}

}  // namespace shastra::poly::gui
