#include "policies.h"

#include <algorithm>
#include <map>
#include <mutex>
#include <sstream>

#include "bpp/agent/agent.h"
#include "bpp/agent/expectimax_planner.h"
#include "bpp/agent/planner.h"
#include "bpp/agent/rollout_planner.h"
#include "bpp/heuristics.h"
#include "nn/safetensors.h"

namespace grevit::cli {

namespace {

struct LoadedModel {
  std::shared_ptr<const bpp::agent::GREViTNetwork> network;
  std::map<std::string, std::string> metadata;
};

// One loaded model per file (and --flush-placements / --lattice-reading overrides), shared
// read-only by every thread's policy. flush, lattice: "" keeps the model's own setting, "on" /
// "off" replaces it.
const LoadedModel& load_model_once(const std::string& path, const std::string& flush = "",
                                   const std::string& lattice = "", const std::string& symmetries = "") {
  static std::mutex mutex;
  static std::map<std::string, LoadedModel> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto& entry = cache[path + '\n' + flush + '\n' + lattice + '\n' + symmetries];
  if (!entry.network) {
    try {
      nn::SafetensorsFile f = nn::load_safetensors(path);
      if (!flush.empty()) f.metadata["critic.flush_placements"] = flush == "on" ? "1" : "0";
      if (!lattice.empty()) f.metadata["critic.lattice_reading"] = lattice == "on" ? "1" : "0";
      if (!symmetries.empty()) f.metadata["critic.symmetries"] = symmetries;
      entry.network = bpp::agent::load_model(f.tensors, f.metadata, path);
      entry.metadata = std::move(f.metadata);
    } catch (const std::runtime_error& e) {
      throw bpp::InputError(e.what());
    }
  }
  return entry;
}

// --model as loaded with --flush-placements and --lattice-reading: one load serves the
// policies, the stability check and the planners' items.
const LoadedModel& model_of(const Flags& flags) {
  auto on_off = [&](const std::string& flag) {
    if (!flags.has(flag)) return std::string();
    const std::string v = flags.get(flag);
    if (v != "on" && v != "off") throw UsageError("--" + flag + ": expected on or off, got '" + v + "'");
    return v;
  };
  const std::string symmetries =
      flags.has("critic-symmetries") ? std::to_string(flags.get_int("critic-symmetries", 1, 8)) : "";
  return load_model_once(flags.get("model"), on_off("flush-placements"), on_off("lattice-reading"), symmetries);
}

// One parsed items file per path.
std::shared_ptr<const bpp::ItemDistribution> read_items_once(const std::string& path) {
  static std::mutex mutex;
  static std::map<std::string, std::shared_ptr<const bpp::ItemDistribution>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto& entry = cache[path];
  if (!entry) entry = std::make_shared<const bpp::ItemDistribution>(bpp::ItemDistribution::read_file(path));
  return entry;
}

}  // namespace

std::shared_ptr<const bpp::agent::GREViTNetwork> grevit_model(const Flags& flags) {
  if (!flags.has("model"))
    throw UsageError("--policy grevit and grevit-plan need --model FILE (a model written by grevit train)");
  return model_of(flags).network;
}

bpp::Stability model_stability(const std::map<std::string, std::string>& metadata, const std::string& origin) {
  const auto it = metadata.find("stability");
  if (it == metadata.end()) return bpp::Stability::Zhao;
  try {
    return bpp::parse_stability(it->second);
  } catch (const bpp::InputError& e) {
    throw bpp::InputError(origin + ": metadata 'stability': " + e.what());
  }
}

void check_model_stability(const Flags& flags, const bpp::Bin& bin) {
  if (!flags.has("model") || flags.has("any-stability")) return;
  const std::string path = flags.get("model");
  const bpp::Stability trained = model_stability(model_of(flags).metadata, path);
  if (trained != bin.stability)
    throw UsageError("grevit " + flags.command() + ": the model " + path + " was trained under the " +
                     bpp::stability_name(trained) + " stability rule, not " + bpp::stability_name(bin.stability) +
                     " (--stability); pass --any-stability to play it under " + bpp::stability_name(bin.stability) +
                     " anyway");
}

std::shared_ptr<const bpp::ItemDistribution> planner_items(const Flags& flags) {
  if (flags.has("items")) return read_items_once(flags.get("items"));
  if (!flags.has("model")) return nullptr;
  const LoadedModel& m = model_of(flags);
  auto it = m.metadata.find("items");
  if (it == m.metadata.end()) return nullptr;
  return std::make_shared<const bpp::ItemDistribution>(
      bpp::ItemDistribution::parse(it->second, flags.get("model") + " (metadata 'items')"));
}

namespace {
std::string format_setting(float v) {  // 0.04, not to_string's 0.040000
  std::ostringstream out;
  out << v;
  return out.str();
}
}  // namespace

std::vector<FlagSpec> policy_flag_specs() {
  const bpp::agent::PlannerConfig d;  // the eager search's settings
  const bpp::agent::PlannerConfig lazy = bpp::agent::PlannerConfig::lazy_search(1);
  const bpp::agent::RolloutPlannerConfig r;
  const bpp::agent::ExpectimaxPlannerConfig e;
  const bpp::agent::ExpectimaxPlannerConfig ep = bpp::agent::ExpectimaxPlannerConfig::for_lookahead(2);  // with a preview
  return {{"model", "FILE", "model file for --policy grevit (written by grevit train, e.g. models/grevit.safetensors)",
           false, ""},
          {"any-stability", "", "play --model under --stability even when it was trained under another rule", false, ""},
          {"flush-placements", "on|off", "decide only among flush placements (the block against a wall or a taller "
           "column along x and along y), or among all feasible ones; default: the model's own setting (on for "
           "models/grevit-anybin.safetensors)", false, ""},
          {"lattice-reading", "on|off", "an any-bin model reads a state whose heightmap, floor and block lie on a "
           "lattice of p cells as the bin p times smaller (exactly), or always cell by cell; default: the model's own "
           "setting (on for models/grevit-anybin.safetensors)", false, ""},
          {"critic-symmetries", "N", "the greedy critic's Q is the mean of the model's over N symmetries of the bin "
           "floor (1..8; still one greedy choice per block); default: the model's own setting (8 for "
           "models/grevit-pct-s*.safetensors, 1 unless a model records one)", false, ""},
          {"lookahead", "K", "blocks grevit sees per decision, the current one included; K > 1 plans with MCTS over "
           "them, or with --futures puts them at the head of every rollout; grevit-plan plays them at the head of "
           "every future (heuristics never look ahead)", false, "1"},
          {"search", "lazy|eager", "the MCTS of --lookahead K > 1: lazy (the default) evaluates a child only when the "
           "search first reaches it (scored by its parent's Q until then), --lazy-nodes new nodes a decision; eager "
           "evaluates all M children of each node it expands, --expansions of them; the lazy search packs about as "
           "well in about half the time", false, ""},
          {"expansions", "N", "the eager MCTS's node expansions per decision, each evaluating the node's M children "
           "(default " + std::to_string(d.expansions) + "; implies --search eager)", false, ""},
          {"lazy-nodes", "N", "the lazy MCTS's new nodes per decision (default " +
           std::to_string(lazy.lazy_nodes) + ")", false, ""},
          {"lazy-group", "G", "the lazy MCTS evaluates a child it reaches with up to G - 1 of its unreached siblings "
           "of highest Q", false, std::to_string(d.lazy_group)},
          {"leaves-per-call", "B", "MCTS leaves selected per iteration, all their new nodes evaluated in one critic "
           "call (default " + std::to_string(lazy.leaves_per_call) + " lazy, " + std::to_string(d.leaves_per_call) +
           " eager)", false, ""},
          {"top-actions", "M", "MCTS children per node (default " + std::to_string(d.top_actions) +
           "), the rollout planner's candidates (default " + std::to_string(r.candidates) +
           ") or grevit-plan's (default " + std::to_string(e.candidates) + ", " + std::to_string(ep.candidates) +
           " with --lookahead K > 1): the M feasible actions of highest Q",
           false, ""},
          {"q-weight", "W", "MCTS leaf value = placed volume + W * Q, W in [0, 1]", false, "1"},
          {"exploration", "C", "MCTS exploration weight, in packing-ratio units (default " + format_setting(lazy.exploration) +
           " lazy, " + format_setting(d.exploration) + " eager)", false, ""},
          {"futures", "F", "F > 0: plan by rollouts instead of MCTS: each of the top M actions is scored by the "
           "volume a heuristic packs on F futures (the preview, then Random blocks); 32 is a good value. With "
           "--policy grevit-plan: the sampled next blocks per decision (default " + std::to_string(e.futures) + ")",
           false, ""},
          {"depth", "D", "grevit-plan: blocks per sampled future; the first D - 1 placed greedily by the critic, the "
           "last one's best Q the leaf value (default " + std::to_string(e.depth) + "; with --lookahead K: K for K = 2.." +
           std::to_string(ep.kLongestLookaheadThatSamples) + ", the preview and one sampled block; K - 1, the preview "
           "itself, for K > " + std::to_string(ep.kLongestLookaheadThatSamples) + ")", false, ""},
          {"symmetries", "S", "grevit-plan: the decision's Q is the mean over S symmetries of the bin floor (1..8)",
           false, ""},
          {"leaf-symmetries", "S", "grevit-plan: the futures' Q is the mean over S symmetries (1..8; default " +
           std::to_string(e.leaf_symmetries) + ", " + std::to_string(ep.leaf_symmetries) + " with --lookahead K > 1)",
           false, ""},
          {"beam", "B", "grevit-plan: paths kept per candidate and future while its blocks are placed (1..64): 1 "
           "places each greedily by the critic, B > 1 keeps the B of highest gained volume + Q among each one's B best "
           "actions, and the future's value is its best path's (default " + std::to_string(e.beam) + ", " +
           std::to_string(ep.beam) + " with --lookahead K > 1)", false, ""},
          {"tree-symmetries", "S", "MCTS (--lookahead K > 1): the critic's Q at every node of the search is the mean "
           "over S symmetries of the bin floor (1..8), at S times the critic's work", false, ""},
          {"q-mix", "W", "grevit-plan: decide on W * Q + (1 - W) * planned value, W in [0, 1] (default " +
           format_setting(e.q_mix) + ")", false, ""},
          {"rollout-policy", "NAME", "the heuristic that plays the rollout planner's futures (hm-full, hm, dbl-full, "
           "dbl, cp)", false, "hm-full"},
          {"items", "FILE", "the item distribution the rollout planner draws its futures from (default: the "
           "model's own, else Random blocks); also grevit-plan's sampled blocks", false, ""}};
}

Flags policy_options(const std::vector<std::pair<std::string, std::string>>& options, const std::string& context) {
  std::vector<std::string> args;
  for (const auto& [name, value] : options) {
    std::string flag = name;
    std::replace(flag.begin(), flag.end(), '_', '-');
    args.push_back("--" + flag + "=" + value);
  }
  Flags flags(context, "policy settings", policy_flag_specs());
  flags.parse(args);
  return flags;
}

bpp::agent::RolloutPlannerConfig rollout_planner_config(const Flags& flags) {
  for (const char* mcts_only :
       {"search", "expansions", "lazy-nodes", "lazy-group", "leaves-per-call", "q-weight", "exploration",
        "tree-symmetries"})
    if (flags.has(mcts_only))
      throw UsageError(std::string("--") + mcts_only + " sets the MCTS planner; with --futures the rollout planner "
                       "decides (its settings: --lookahead, --top-actions, --futures, --rollout-policy)");
  bpp::agent::RolloutPlannerConfig c;
  c.lookahead = static_cast<int>(flags.get_int("lookahead", 1, 64));
  if (flags.has("top-actions")) c.candidates = static_cast<int>(flags.get_int("top-actions", 1, 6 * 32 * 32));
  c.futures = static_cast<int>(flags.get_int("futures", 1, 100000));
  c.base_policy = flags.get("rollout-policy");
  c.futures_from = planner_items(flags);
  c.validate();
  return c;
}

bool uses_rollout_planner(const Flags& flags) {
  return flags.has("futures") && flags.get_int("futures", 0, 100000) > 0;
}

bpp::agent::ExpectimaxPlannerConfig expectimax_planner_config(const Flags& flags) {
  for (const char* other :
       {"search", "expansions", "lazy-nodes", "lazy-group", "leaves-per-call", "q-weight", "exploration",
        "tree-symmetries", "rollout-policy"})
    if (flags.has(other))
      throw UsageError(std::string("--") + other + " is a setting of --policy grevit's planners; grevit-plan's "
                       "settings are --lookahead, --top-actions, --futures, --depth, --q-mix, --symmetries, --leaf-symmetries, --beam, --items");
  bpp::agent::ExpectimaxPlannerConfig c =
      bpp::agent::ExpectimaxPlannerConfig::for_lookahead(static_cast<int>(flags.get_int("lookahead", 1, 64)));
  if (flags.has("top-actions")) c.candidates = static_cast<int>(flags.get_int("top-actions", 1, 6 * 32 * 32));
  if (flags.has("futures")) c.futures = static_cast<int>(flags.get_int("futures", 1, 100000));
  if (flags.has("depth")) c.depth = static_cast<int>(flags.get_int("depth", 1, 64));
  if (flags.has("symmetries")) c.symmetries = static_cast<int>(flags.get_int("symmetries", 1, 8));
  if (flags.has("leaf-symmetries")) c.leaf_symmetries = static_cast<int>(flags.get_int("leaf-symmetries", 1, 8));
  if (flags.has("beam")) c.beam = static_cast<int>(flags.get_int("beam", 1, 64));
  if (flags.has("q-mix")) c.q_mix = static_cast<float>(flags.get_double("q-mix", 0.0, 1.0));
  c.futures_from = planner_items(flags);
  c.validate();
  return c;
}

bpp::agent::PlannerConfig planner_config(const Flags& flags) {
  const int lookahead = static_cast<int>(flags.get_int("lookahead", 1, 64));
  // The search: --search, else eager when only its budget is given, else lazy.
  bool eager = flags.has("expansions") && !flags.has("lazy-nodes");
  if (flags.has("search")) {
    const std::string search = flags.get("search");
    if (search != "lazy" && search != "eager")
      throw UsageError("--search '" + search + "': expected lazy or eager");
    eager = search == "eager";
  }
  for (const char* lazy_only : {"lazy-nodes", "lazy-group"})
    if (eager && flags.has(lazy_only))
      throw UsageError(std::string("--") + lazy_only + " sets the lazy search, not --search eager");
  if (!eager && flags.has("expansions"))
    throw UsageError("--expansions is the eager search's budget; the lazy search's is --lazy-nodes (or give "
                     "--search eager)");
  bpp::agent::PlannerConfig c = eager ? bpp::agent::PlannerConfig{} : bpp::agent::PlannerConfig::lazy_search(lookahead);
  c.lookahead = lookahead;
  if (flags.has("expansions")) c.expansions = static_cast<int>(flags.get_int("expansions", 0, 100000));
  if (flags.has("lazy-nodes")) c.lazy_nodes = static_cast<int>(flags.get_int("lazy-nodes", 1, 1000000));
  c.lazy_group = static_cast<int>(flags.get_int("lazy-group", 1, 6 * 32 * 32));
  if (flags.has("leaves-per-call")) c.leaves_per_call = static_cast<int>(flags.get_int("leaves-per-call", 1, 256));
  if (flags.has("top-actions")) c.top_actions = static_cast<int>(flags.get_int("top-actions", 1, 6 * 32 * 32));
  c.q_weight = static_cast<float>(flags.get_double("q-weight", 0.0, 1.0));
  if (flags.has("exploration")) c.exploration = static_cast<float>(flags.get_double("exploration", 0.0, 100.0));
  if (flags.has("tree-symmetries")) c.symmetries = static_cast<int>(flags.get_int("tree-symmetries", 1, 8));
  return c;
}

std::vector<std::string> policy_names() {
  std::vector<std::string> names = bpp::heuristic_names();
  names.push_back("grevit");
  names.push_back("grevit-plan");
  return names;
}

std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags) {
  return make_policy(name, flags, nullptr);
}

std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags,
                                                  std::shared_ptr<const bpp::agent::GREViTNetwork> model) {
  return make_policy(name, flags, std::move(model), nullptr);
}

std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags,
                                                  std::shared_ptr<const bpp::agent::GREViTNetwork> model,
                                                  std::shared_ptr<const bpp::ItemDistribution> model_items) {
  for (const auto& h : bpp::heuristic_names()) {
    if (name == h) return bpp::make_heuristic(name);
  }
  if (name == "grevit-plan") {
    bpp::agent::ExpectimaxPlannerConfig c = expectimax_planner_config(flags);
    if (model_items && !flags.has("items")) c.futures_from = std::move(model_items);
    return std::make_unique<bpp::agent::ExpectimaxPlanner>(model ? model : grevit_model(flags), c);
  }
  if (name == "grevit") {
    for (const char* plan_only : {"depth", "q-mix", "symmetries", "leaf-symmetries", "beam"})
      if (flags.has(plan_only))
        throw UsageError(std::string("--") + plan_only + " is a setting of --policy grevit-plan, not of grevit");
    auto critic = [&] { return model ? model : grevit_model(flags); };
    if (uses_rollout_planner(flags)) {
      bpp::agent::RolloutPlannerConfig c = rollout_planner_config(flags);
      if (model_items && !flags.has("items")) c.futures_from = std::move(model_items);
      return std::make_unique<bpp::agent::RolloutPlanner>(critic(), c);
    }
    if (flags.has("rollout-policy")) throw UsageError("--rollout-policy needs --futures F (F > 0)");
    if (flags.has("items")) throw UsageError("--items sets the rollout planner's futures: it needs --futures F (F > 0)");
    const bpp::agent::PlannerConfig c = planner_config(flags);
    if (c.lookahead > 1) return std::make_unique<bpp::agent::MctsPlanner>(critic(), c);
    if (flags.has("tree-symmetries"))
      throw UsageError("--tree-symmetries is a setting of MCTS (--lookahead K > 1); the greedy critic's is "
                       "--critic-symmetries");
    return std::make_unique<bpp::agent::GREViTPolicy>(critic());
  }
  std::string valid;
  for (const auto& n : policy_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw UsageError("unknown policy '" + name + "'; valid policies: " + valid + " (or all)");
}

}  // namespace grevit::cli
