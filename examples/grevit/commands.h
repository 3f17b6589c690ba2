// The grevit subcommands. To add one (e.g. train, plan): write cmd_<name>.cpp with
// `int cmd_<name>(const std::vector<std::string>& args)`, declare it here and list it in
// commands() in main.cpp. A subcommand returns its exit code (0 success) and may throw
// UsageError (exit 2), bpp::InputError (exit 1) or any std::exception (exit 1); main prints it.
#pragma once

#include <string>
#include <vector>

namespace grevit::cli {

struct Command {
  const char* name;
  const char* summary;
  int (*run)(const std::vector<std::string>& args);
};

const std::vector<Command>& commands();

int cmd_gen(const std::vector<std::string>& args);
int cmd_eval(const std::vector<std::string>& args);
int cmd_train(const std::vector<std::string>& args);
int cmd_render(const std::vector<std::string>& args);
int cmd_view(const std::vector<std::string>& args);
int cmd_serve(const std::vector<std::string>& args);

// Finds the folder of the shipped data sets: $GREVIT_DATA_DIR, ./data, <exe dir>/../data,
// <exe dir>/../../data, <exe dir>/../share/grevit/data (first one that exists). Throws
// bpp::InputError listing the places it looked.
std::string find_data_dir();

}  // namespace grevit::cli
