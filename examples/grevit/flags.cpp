#include "flags.h"

#include <cstdlib>
#include <exception>
#include <iostream>
#include <new>
#include <sstream>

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

bool Flags::parse(const std::vector<std::string>& args) {
  values_.clear();
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--help" || a == "-h") {
      std::cout << help();
      return false;
    }
    if (a.rfind("--", 0) != 0 || a.size() == 2) {
      throw UsageError("grevit " + command_ + ": unexpected argument '" + a + "' (flags look like --name value)");
    }
    std::string name = a.substr(2), value;
    bool inline_value = false;
    if (const size_t eq = name.find('='); eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
      inline_value = true;
    }
    const FlagSpec* spec = find(name);
    if (!spec) {
      std::string valid;
      for (const auto& s : specs_) valid += (valid.empty() ? "--" : ", --") + s.name;
      throw UsageError("grevit " + command_ + ": unknown flag --" + name + "; valid flags: " + valid + ", --help");
    }
    if (values_.count(name)) throw UsageError("grevit " + command_ + ": flag --" + name + " given twice");
    if (spec->value_name.empty()) {
      if (inline_value) throw UsageError("grevit " + command_ + ": flag --" + name + " takes no value");
      value.assign(1, '1');
    } else if (!inline_value) {
      if (i + 1 >= args.size()) {
        throw UsageError("grevit " + command_ + ": flag --" + name + " needs a value (" + spec->value_name + ")");
      }
      value = args[++i];
    }
    values_[name] = value;
  }
  for (const auto& s : specs_) {
    if (s.required && !values_.count(s.name)) {
      throw UsageError("grevit " + command_ + ": missing required flag --" + s.name + " " + s.value_name +
                       " (see grevit " + command_ + " --help)");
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
