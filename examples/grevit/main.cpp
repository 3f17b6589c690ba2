// grevit: command-line front end (sequence generation, heuristic and model evaluation).
#include <iostream>

#include "commands.h"
#include "flags.h"
#include "grevit/version.h"

namespace grevit::cli {

const std::vector<Command>& commands() {
  static const std::vector<Command> list{
      {"gen", "generate block sequences (random, cut1, cut2) into a sequence file", cmd_gen},
      {"eval", "evaluate placement policies on sequence files or the shipped data sets", cmd_eval},
      {"train", "train a GREViT agent (discrete Tsallis actor-critic) and write its model", cmd_train},
      {"render", "draw packed bins from a placements file as a PNG or SVG picture", cmd_render},
      {"view", "write an HTML page that shows packed bins in 3D in the browser (offline)", cmd_view},
      {"serve", "serve the packer over HTTP/JSON, one block at a time, journalled", cmd_serve},
  };
  return list;
}

namespace {

void print_usage(std::ostream& o) {
  o << "usage: grevit <command> [flags]   (grevit <command> --help for its flags)\n\ncommands:\n";
  for (const auto& c : commands()) {
    std::string n = c.name;
    n.resize(10, ' ');
    o << "  " << n << c.summary << "\n";
  }
  o << "\ngrevit --version prints the version.\n";
  o << "exit codes: 0 success, 1 bad input (e.g. a malformed file), 2 usage error\n";
}

}  // namespace
}  // namespace grevit::cli

int main(int argc, char** argv) {
  using namespace grevit;
  if (argc < 2) {
    cli::print_usage(std::cerr);
    return 2;
  }
  const std::string name = argv[1];
  if (name == "--help" || name == "-h" || name == "help") {
    cli::print_usage(std::cout);
    return 0;
  }
  if (name == "--version" || name == "version") {
    // From project(grevit VERSION ...) through the generated grevit/version.h.
    std::cout << "grevit " << GREVIT_VERSION_STRING << "\n";
    return 0;
  }
  const std::vector<std::string> args(argv + 2, argv + argc);
  return cli::run_reporting_errors([&] {
    for (const auto& c : cli::commands()) {
      if (name == c.name) return c.run(args);
    }
    std::string valid;
    for (const auto& c : cli::commands()) valid += (valid.empty() ? "" : ", ") + std::string(c.name);
    throw cli::UsageError("unknown command '" + name + "'; valid commands: " + valid);
  });
}
