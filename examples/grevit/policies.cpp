#include "policies.h"

#include <map>
#include <mutex>

#include "bpp/agent/agent.h"
#include "bpp/heuristics.h"

namespace grevit::cli {

namespace {

// One loaded model per file, shared read-only by every thread's policy.
std::shared_ptr<const bpp::agent::GREViTNetwork> load_model_once(const std::string& path) {
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<const bpp::agent::GREViTNetwork>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto& entry = cache[path];
  if (!entry) {
    try {
      entry = bpp::agent::load_model(path);
    } catch (const std::runtime_error& e) {
      throw bpp::InputError(e.what());
    }
  }
  return entry;
}

}  // namespace

std::shared_ptr<const bpp::agent::GREViTNetwork> grevit_model(const Flags& flags) {
  if (!flags.has("model")) throw UsageError("--policy grevit needs --model FILE (a model written by grevit train)");
  return load_model_once(flags.get("model"));
}

std::vector<FlagSpec> policy_flag_specs() {
  return {{"model", "FILE", "model file for --policy grevit (written by grevit train, e.g. models/grevit.safetensors)",
           false, ""}};
}

std::vector<std::string> policy_names() {
  std::vector<std::string> names = bpp::heuristic_names();
  names.push_back("grevit");
  return names;
}

std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags) {
  for (const auto& h : bpp::heuristic_names()) {
    if (name == h) return bpp::make_heuristic(name);
  }
  if (name == "grevit") return std::make_unique<bpp::agent::GREViTPolicy>(grevit_model(flags));
  std::string valid;
  for (const auto& n : policy_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw UsageError("unknown policy '" + name + "'; valid policies: " + valid + " (or all)");
}

}  // namespace grevit::cli
