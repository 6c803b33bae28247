// poly/gui/gui.h — POLY's Motif GUI: the same engine and commands as the ASCII interface, drawn
// through XS; one window per class in poly/gui/ (the application object: poly/gui/app.h). Runs
// the Xt event loop on the calling thread until the user or the script quits. Returns the exit
// status (1 when the display cannot be opened, the script cannot be read, or a --script line
// had errors); errors are printed as "shastra poly: error: ...".
#ifndef SHASTRA_POLY_GUI_GUI_H_
#define SHASTRA_POLY_GUI_GUI_H_

#include <string>
#include <vector>

namespace shastra::xdr {
class Client;
}

namespace shastra::poly {

// `position`: "+X+Y" of the main window on the screen ("" lets the window manager choose).
// `kernel_link`: this POLY's registration with its kernel (may be null; it must outlive the
// call), watched for the invitations the kernel relays. `data_roots`: where volume paths others
// set may be opened without asking (Engine::SetDataRoots; checked by the caller).
int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path,
           const std::string& position = "", const std::string& kernel = "", const std::string& secret = "",
           xdr::Client* kernel_link = nullptr, const std::vector<std::string>& data_roots = {});

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_GUI_GUI_H_
