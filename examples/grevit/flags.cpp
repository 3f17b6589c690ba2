#include "flags.h"

#include <cstdlib>
#include <exception>
#include <iostream>
#include <new>
#include <sstream>

#include <CLI/CLI.hpp>

namespace grevit::cli {

Flags::Flags(std::string command, std::string summary, std::vector<FlagSpec> specs)
    : command_(std::move(command)), summary_(std::move(summary)), specs_(std::move(specs)) {}

const FlagSpec* Flags::find(const std::string& name) const {
  for (const auto& s : specs_)
    if (s.name == name) return &s;
  return nullptr;
}

std::string Flags::help() const {
  std::ostringstream o;
  o << "usage: grevit " << command_;
  for (const auto& s : specs_) {
    if (!s.required) continue;
    o << " --" << s.name << (s.value_name.empty() ? "" : " " + s.value_name);
  }
  o << " [options]\n\n" << summary_ << "\n\nflags:\n";
  for (const auto& s : specs_) {
    std::string left = "  --" + s.name + (s.value_name.empty() ? "" : " " + s.value_name);
    if (left.size() < 28) left.resize(28, ' ');
    else left += "  ";
    // A description's later lines start under its first.
    std::string text = s.help;
    for (size_t at = text.find('\n'); at != std::string::npos; at = text.find('\n', at + 1))
      text.insert(at + 1, std::string(28, ' '));
    o << left << text;
    if (s.required) o << " (required)";
    else if (!s.default_value.empty()) o << " (default " << s.default_value << ")";
    o << "\n";
  }
  o << "  --help                    show this help\n";
  return o.str();
}

namespace {

// CLI11 reads "--name=" (an empty inline value) as "--name" and takes the next argument as its
// value; the flags here give such a flag the empty value instead (which the typed getters then
// refuse by name). An argument never holds a NUL byte, so a trailing NUL marks the empty value
// through CLI11's parsing and is taken off again in the values it returns.
constexpr char kEmptyValueMark = '\0';

std::string mark_empty_inline_value(const std::string& arg) {
  const bool empty_inline = arg.size() > 3 && arg.rfind("--", 0) == 0 && arg.find('=') == arg.size() - 1;
  return empty_inline ? arg + kEmptyValueMark : arg;
}

std::string unmark_empty_inline_value(std::string value) {
  if (!value.empty() && value.back() == kEmptyValueMark) value.pop_back();
  return value;
}

}  // namespace

bool Flags::parse(const std::vector<std::string>& args) {
  values_.clear();
  const std::string context = "grevit " + command_;
  CLI::App app(summary_, context);
  app.set_help_flag("-h,--help", "show this help");
  // Every option is kept as its text (the getters check and convert it). Each may be given once,
  // and required flags must be given: both are checked below, after CLI11 has found the unknown
  // and incomplete ones, so that the messages name the flag as the project's other errors do.
  // Defaults are not CLI11's: get() falls back to the spec's, and has() says "given".
  std::vector<std::pair<const FlagSpec*, CLI::Option*>> options;
  for (const auto& s : specs_) {
    CLI::Option* option = s.value_name.empty() ? app.add_flag("--" + s.name, s.help)
                                               : app.add_option("--" + s.name, s.help)->type_name(s.value_name);
    option->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    options.emplace_back(&s, option);
  }
  // CLI11 parses a vector of arguments given last first.
  std::vector<std::string> reversed;
  reversed.reserve(args.size());
  for (auto it = args.rbegin(); it != args.rend(); ++it) reversed.push_back(mark_empty_inline_value(*it));
  try {
    app.parse(std::move(reversed));
  } catch (const CLI::CallForHelp&) {  // -h or --help: wins over unknown, repeated and missing flags
    std::cout << help();
    return false;
  } catch (const CLI::ArgumentMismatch& e) {
    // An option of one value is short of it only when it is the last argument.
    const std::string last = args.empty() ? std::string() : args.back();
    if (last.rfind("--", 0) == 0) {
      if (const FlagSpec* spec = find(last.substr(2)); spec && !spec->value_name.empty())
        throw UsageError(context + ": flag --" + spec->name + " needs a value (" + spec->value_name + ")");
    }
    throw UsageError(context + ": " + e.what());
  } catch (const CLI::ExtrasError&) {
    const std::string extra = unmark_empty_inline_value(app.remaining().empty() ? std::string() : app.remaining().front());
    if (extra.rfind("--", 0) != 0 || extra.size() == 2)
      throw UsageError(context + ": unexpected argument '" + extra + "' (flags look like --name value)");
    std::string valid;
    for (const auto& s : specs_) valid += (valid.empty() ? "--" : ", --") + s.name;
    throw UsageError(context + ": unknown flag " + extra.substr(0, extra.find('=')) + "; valid flags: " + valid +
                     ", --help");
  } catch (const CLI::ParseError& e) {
    throw UsageError(context + ": " + e.what());
  }
  for (const auto& [spec, option] : options) {
    if (option->count() == 0) continue;
    if (option->count() > 1) throw UsageError(context + ": flag --" + spec->name + " given twice");
    const std::string value = unmark_empty_inline_value(option->results().front());
    if (spec->value_name.empty()) {
      // CLI11 records a bare switch as "true" and "--name=text" as the text.
      if (value != "true") throw UsageError(context + ": flag --" + spec->name + " takes no value");
      values_[spec->name] = "1";
    } else {
      values_[spec->name] = value;
    }
  }
  for (const auto& s : specs_) {
    if (s.required && !values_.count(s.name)) {
      throw UsageError(context + ": missing required flag --" + s.name + " " + s.value_name + " (see " + context +
                       " --help)");
    }
  }
  return true;
}

bool Flags::has(const std::string& name) const { return values_.count(name) != 0; }

std::optional<std::string> Flags::get_optional(const std::string& name) const {
  if (auto it = values_.find(name); it != values_.end()) return it->second;
  if (const FlagSpec* s = find(name); s && !s->default_value.empty()) return s->default_value;
  return std::nullopt;
}

std::string Flags::get(const std::string& name) const {
  auto v = get_optional(name);
  if (!v) throw UsageError("grevit " + command_ + ": missing flag --" + name);
  return *v;
}

double Flags::get_double(const std::string& name, double min_value, double max_value) const {
  const std::string v = get(name);
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0' || !(x >= min_value && x <= max_value))
    throw UsageError("grevit " + command_ + ": --" + name + " '" + v + "': expected a number in [" +
                     std::to_string(min_value) + ", " + std::to_string(max_value) + "]");
  return x;
}

long Flags::get_int(const std::string& name, long min_value, long max_value) const {
  const std::string v = get(name);
  const std::string expected = "an integer in " + std::to_string(min_value) + ".." + std::to_string(max_value);
  size_t used = 0;
  long x = 0;
  bool ok = !v.empty() && v.size() <= 18 && v.find_first_not_of("-0123456789") == std::string::npos;
  if (ok) {
    try {
      x = std::stol(v, &used);
    } catch (const std::exception&) {
      ok = false;
    }
  }
  if (!ok || used != v.size() || x < min_value || x > max_value) {
    throw UsageError("grevit " + command_ + ": --" + name + " '" + v + "': expected " + expected);
  }
  return x;
}

uint64_t Flags::get_u64(const std::string& name) const {
  const std::string v = get(name);
  if (v.empty() || v.size() > 19 || v.find_first_not_of("0123456789") != std::string::npos) {
    throw UsageError("grevit " + command_ + ": --" + name + " '" + v +
                     "': expected a non-negative integer (at most 19 digits)");
  }
  return std::stoull(v);
}

bpp::Bin Flags::get_bin(const std::string& name) const {
  const std::string v = get(name);
  try {
    return bpp::parse_bin(v);
  } catch (const bpp::InputError& e) {
    throw UsageError("grevit " + command_ + ": --" + name + ": " + e.what());
  }
}

std::vector<std::string> Flags::get_list(const std::string& name) const {
  const std::string v = get(name);
  std::vector<std::string> items;
  size_t pos = 0;
  while (true) {
    const size_t c = v.find(',', pos);
    std::string item = v.substr(pos, c == std::string::npos ? std::string::npos : c - pos);
    if (item.empty()) {
      throw UsageError("grevit " + command_ + ": --" + name + " '" + v + "': expected a comma-separated list without empty items");
    }
    items.push_back(item);
    if (c == std::string::npos) break;
    pos = c + 1;
  }
  return items;
}

int orientations_flag(const Flags& flags) {
  const std::string v = flags.get("orientations");
  if (v == "1" || v == "2" || v == "6") return std::stoi(v);
  throw UsageError("grevit " + flags.command() + ": --orientations '" + v +
                   "': expected 1 (blocks as they arrive), 2 (turned about the vertical axis) or 6 (all)");
}

FlagSpec bind_threads_flag_spec(const std::string& what) {
  return {"bind-threads", "auto|on|off",
          "one CPU for each " + what + ", so that a busy neighbour cannot make the kernel stack them on one\n"
          "core (auto: when --threads equals the CPUs this process may use; docs/speed.md; default:\n"
          "GREVIT_BIND_THREADS, else auto)",
          false, ""};
}

tensor::ThreadBinding thread_binding_flag(const Flags& flags) {
  try {
    if (flags.has("bind-threads")) return tensor::parse_thread_binding(flags.get("bind-threads"));
  } catch (const std::invalid_argument& e) {
    throw UsageError("grevit " + flags.command() + ": --bind-threads " + e.what());
  }
  try {
    return tensor::thread_binding_from_environment(tensor::ThreadBinding::automatic);
  } catch (const std::invalid_argument& e) {
    throw UsageError("grevit " + flags.command() + ": " + e.what());
  }
}

FlagSpec stability_flag_spec() {
  return {"stability", "zhao|pct|none",
          "stability rule: zhao (Zhao et al.'s support fractions, the paper's), pct (PCT's stacking tree, "
          "weighing blocks by their density) or none (PCT's setting 2)",
          false, "zhao"};
}

bpp::Bin bin_flag(const Flags& flags) {
  bpp::Bin bin = flags.get_bin("bin");
  try {
    bin.stability = bpp::parse_stability(flags.get("stability"));
  } catch (const bpp::InputError& e) {
    throw UsageError("grevit " + flags.command() + ": --stability: " + e.what());
  }
  return bin;
}

int run_reporting_errors(const std::function<int()>& body) {
  try {
    return body();
  } catch (const UsageError& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 2;
  } catch (const bpp::InputError& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  } catch (const std::bad_alloc&) {
    std::cerr << "error: out of memory\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  } catch (...) {
    std::cerr << "error: unknown exception\n";
    return 1;
  }
}

}  // namespace grevit::cli
