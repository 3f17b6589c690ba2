// Fuzzes the grevit flag parser: the input, split at NUL bytes, is a command line for a
// subcommand with flags of every kind; parsing and reading each flag either succeed or throw
// UsageError (bpp::InputError for a bin that fails validation is turned into UsageError too).
#include <cstddef>
#include <cstdint>
#include <iostream>
#include <string>
#include <vector>

#include "flags.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace grevit::cli;
  std::vector<std::string> args;
  std::string current;
  for (size_t i = 0; i < size; ++i) {
    if (data[i] == 0) {
      args.push_back(current);
      current.clear();
    } else {
      current += static_cast<char>(data[i]);
    }
  }
  if (!current.empty()) args.push_back(current);
  Flags flags("fuzz", "a subcommand with flags of every kind",
              {{"bin", "X,Y,Z", "bin", false, "10,10,10"},
               {"count", "N", "an integer", false, ""},
               {"rate", "R", "a number", false, "0.5"},
               {"seed", "S", "a u64", false, "1"},
               {"policy", "NAMES", "a list", true, ""},
               {"resume", "", "a switch", false, ""}});
  std::cout.setstate(std::ios::failbit);  // --help prints; keep the fuzzer's output quiet
  try {
    if (!flags.parse(args)) return 0;
    (void)flags.get_bin("bin");
    if (flags.has("count")) (void)flags.get_int("count", -5, 1000000);
    (void)flags.get_double("rate", -1.0, 1e6);
    (void)flags.get_u64("seed");
    (void)flags.get_list("policy");
    (void)flags.has("resume");
  } catch (const UsageError&) {
  }
  return 0;
}
