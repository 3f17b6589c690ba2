#include "policies.h"

#include "bpp/heuristics.h"

namespace grevit::cli {

std::vector<FlagSpec> policy_flag_specs() { return {}; }

std::vector<std::string> policy_names() { return bpp::heuristic_names(); }

std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags) {
  (void)flags;
  for (const auto& h : bpp::heuristic_names()) {
    if (name == h) return bpp::make_heuristic(name);
  }
  std::string valid;
  for (const auto& n : policy_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw UsageError("unknown policy '" + name + "'; valid policies: " + valid + " (or all)");
}

}  // namespace grevit::cli
