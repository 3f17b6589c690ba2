// The one place where `grevit eval` (and later subcommands) turn a policy name into a policy.
// To add a policy (e.g. the learned "grevit" policy with --model FILE): add its flags to
// policy_flag_specs(), its name to policy_names() and a branch to make_policy().
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/expectimax_planner.h"
#include "bpp/agent/network.h"
#include "bpp/agent/planner.h"
#include "bpp/agent/rollout_planner.h"
#include "bpp/items.h"
#include "bpp/policy.h"
#include "flags.h"

namespace grevit::cli {

// Flags that policies read (added to the flags of every subcommand that builds policies).
std::vector<FlagSpec> policy_flag_specs();
// Valid --policy names, in table order.
std::vector<std::string> policy_names();
// Builds a fresh policy (one per thread: policies may keep per-episode state). Throws UsageError
// for an unknown name (listing the valid ones) or missing / bad policy flags.
std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags);
// The same with the critic given (the Python bindings' loaded model) instead of read from --model.
std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags,
                                                  std::shared_ptr<const bpp::agent::GREViTNetwork> model);
// The same with the critic and the item distribution of its metadata given (the service's models,
// loaded once at its start): the rollout planner draws its futures from `model_items` unless
// --items names a file, as --model FILE does for grevit eval.
std::unique_ptr<bpp::PlacementPolicy> make_policy(const std::string& name, const Flags& flags,
                                                  std::shared_ptr<const bpp::agent::GREViTNetwork> model,
                                                  std::shared_ptr<const bpp::ItemDistribution> model_items);

// Policy settings given as (name, value) pairs instead of command-line flags (the service's JSON
// fields, the Python keyword arguments): '_' in a name reads as '-' (top_actions = --top-actions),
// and they are parsed and later checked exactly as grevit eval's flags. `context` prefixes error
// messages. Throws UsageError naming an unknown setting (and listing the valid ones).
Flags policy_options(const std::vector<std::pair<std::string, std::string>>& options, const std::string& context);

// The planner settings of --lookahead, --expansions, --top-actions, --q-weight, --exploration.
bpp::agent::PlannerConfig planner_config(const Flags& flags);

// --futures F > 0: grevit plans by rollouts (bpp/agent/rollout_planner.h) with these settings of
// --lookahead, --top-actions, --futures, --rollout-policy; the MCTS-only flags are refused.
bool uses_rollout_planner(const Flags& flags);
bpp::agent::RolloutPlannerConfig rollout_planner_config(const Flags& flags);

// --policy grevit-plan (bpp/agent/expectimax_planner.h) with the settings of --lookahead,
// --top-actions, --futures, --depth, --q-mix and --items (their defaults: the chosen settings);
// the other planners' flags are refused.
bpp::agent::ExpectimaxPlannerConfig expectimax_planner_config(const Flags& flags);

// The critic named by --model (loaded once per file and shared). Throws UsageError without
// --model and bpp::InputError for a bad file.
std::shared_ptr<const bpp::agent::GREViTNetwork> grevit_model(const Flags& flags);

// The stability rule a model was trained under: its metadata "stability" (models written before
// the rule was recorded were all trained under zhao). Throws InputError for an unknown name.
bpp::Stability model_stability(const std::map<std::string, std::string>& metadata, const std::string& origin);
// With --model: throws UsageError when the model was trained under another rule than `bin`'s,
// naming both, unless --any-stability asks to play it anyway.
void check_model_stability(const Flags& flags, const bpp::Bin& bin);

// The item distribution of --items FILE, else the one in --model's metadata ("items", written by
// `grevit train --items`), else null (the built-in Random futures). Throws InputError for a bad file.
std::shared_ptr<const bpp::ItemDistribution> planner_items(const Flags& flags);

}  // namespace grevit::cli
