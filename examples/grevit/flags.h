// The flags of the grevit subcommands, declared as FlagSpec lists and parsed by CLI11:
// "--name value" or "--name=value", switches without a value, --help. Unknown flags, missing
// required flags and malformed values throw UsageError (exit code 2) with a message naming the
// flag, the value and what was expected.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "bpp/environment.h"
#include "tensor/thread_binding.h"

namespace grevit::cli {

class UsageError : public std::runtime_error {
 public:
  explicit UsageError(const std::string& what) : std::runtime_error(what) {}
};

struct FlagSpec {
  std::string name;        // without the leading "--"
  std::string value_name;  // e.g. "X,Y,Z"; empty for a switch
  std::string help;
  bool required = false;
  std::string default_value;  // shown in --help; returned by get() when absent (if not empty)
};

class Flags {
 public:
  Flags(std::string command, std::string summary, std::vector<FlagSpec> specs);

  // Parses the arguments after the subcommand. Returns false when --help was asked for (the help
  // text has been printed to stdout). Throws UsageError on bad usage.
  bool parse(const std::vector<std::string>& args);

  bool has(const std::string& name) const;  // given on the command line
  std::string get(const std::string& name) const;  // value, or its default; throws if neither
  std::optional<std::string> get_optional(const std::string& name) const;
  long get_int(const std::string& name, long min_value, long max_value) const;
  double get_double(const std::string& name, double min_value, double max_value) const;
  uint64_t get_u64(const std::string& name) const;
  bpp::Bin get_bin(const std::string& name) const;
  // Comma-separated list (no empty items).
  std::vector<std::string> get_list(const std::string& name) const;

  std::string help() const;
  const std::string& command() const { return command_; }
  const std::vector<FlagSpec>& specs() const { return specs_; }

 private:
  const FlagSpec* find(const std::string& name) const;
  std::string command_, summary_;
  std::vector<FlagSpec> specs_;
  std::map<std::string, std::string> values_;
};

// Runs `body` and turns what it throws into the programs' exit codes, with the message on stderr:
// 2 for UsageError, 1 for bad input (bpp::InputError), running out of memory or any other error.
// Otherwise returns body's own code.
int run_reporting_errors(const std::function<int()>& body);

// --orientations: 1, 2 or 6 (default 6 when the flag has that default). Throws UsageError.
int orientations_flag(const Flags& flags);

// --bind-threads auto|on|off (tensor/thread_binding.h); without it GREVIT_BIND_THREADS, else auto.
// `what` says which threads it binds. Throws UsageError naming the flag or the variable.
FlagSpec bind_threads_flag_spec(const std::string& what);
tensor::ThreadBinding thread_binding_flag(const Flags& flags);

// The --stability flag (zhao, the default; pct; none), and --bin with the rule it names.
FlagSpec stability_flag_spec();
bpp::Bin bin_flag(const Flags& flags);

}  // namespace grevit::cli
