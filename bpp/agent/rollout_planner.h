// Simulation planning with the GREViT critic: the critic proposes, heuristic rollouts decide.
//
// At each decision the critic ranks the feasible actions of the current block and keeps its M
// best (the candidates). Each candidate is placed, and a base heuristic (HM by default) then plays
// F futures from there; the candidate's value is the mean volume packed, its own block included.
// The decision is the candidate of highest value (ties: the higher Q). This is Bertsekas' rollout
// algorithm restricted to the critic's candidates, the same policy improvement over the base
// heuristic that the critic was trained to approximate (`grevit train --targets rollout`), here
// estimated by simulation at play time instead of read from the critic.
//
// A future is what the policy knows of the sequence followed by what it does not: the previewed
// blocks in their order (lookahead k: the k - 1 blocks after the current one), then i.i.d. blocks
// of the Random distribution for the bin (REFERENCE section 2), whatever the dataset, or the
// futures of an item distribution (bpp/items.h: a model trained on one keeps it). When fewer
// than k - 1 blocks are previewed, the sequence ends after them and the futures are exactly the
// preview. All candidates share the same F futures (common random numbers: their differences
// carry far less noise than their values), and the futures are drawn from a seed hashed from the
// decision's heightmap, blocks and the planner's seed: the same decision always sees the same
// futures, whichever thread or episode order reaches it.
//
// Against the tree search (planner.h): it spends its time on long cheap rollouts (a heuristic
// decision costs microseconds) where the tree spends it on critic evaluations (most of a
// millisecond each), and it plans the previewed blocks only through the base heuristic.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/network.h"
#include "bpp/items.h"
#include "bpp/policy.h"

namespace grevit::bpp::agent {

struct RolloutPlannerConfig {
  int lookahead = 1;                     // k: blocks seen at each decision, the current one included
  int candidates = 32;                   // M: the feasible actions of highest Q that are rolled out
  int futures = 32;                      // F: sampled futures per decision, shared by the candidates
  std::string base_policy = "hm-full";   // the heuristic that plays the futures (rollout.h names)
  uint64_t seed = 1;                     // mixed into every decision's futures
  // Where the futures after the preview come from; null: i.i.d. blocks of the built-in Random.
  std::shared_ptr<const ItemDistribution> futures_from;
  // Throws InputError naming the bad value.
  void validate() const;
};

class RolloutPlanner : public PlacementPolicy {
 public:
  RolloutPlanner(std::shared_ptr<const GREViTNetwork> critic, RolloutPlannerConfig config);
  std::string name() const override { return "grevit"; }
  void reset(const Bin& bin, int num_orientations) override;
  int lookahead() const override { return config_.lookahead; }
  void preview(const Block* upcoming, size_t count) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;

  const RolloutPlannerConfig& config() const { return config_; }
  // Polled before each rollout, from the OpenMP threads (it must be thread-safe): once it returns
  // true the decision ends early, choose() returns kNoPlacement and the planner's state is as
  // before the call. The service's wall-clock cap and its check for a client that has left.
  void set_stop(std::function<bool()> stop) { stop_ = std::move(stop); }
  // The last decision's candidates (highest Q first) and their values (mean packed volume from the
  // decision on, as a fraction of the bin).
  const std::vector<int>& last_candidates() const { return candidates_; }
  const std::vector<float>& last_values() const { return values_; }

 private:
  std::shared_ptr<const GREViTNetwork> critic_;
  RolloutPlannerConfig config_;
  std::vector<std::unique_ptr<PlacementPolicy>> bases_;  // the base heuristic, one per OpenMP thread
  int num_orientations_ = kNumOrientations;
  std::vector<Block> upcoming_;
  size_t decisions_ = 0;  // blocks placed so far in this episode (a perfect fill's futures need it)
  std::vector<int> candidates_;
  std::vector<float> values_;
  std::vector<uint8_t> scratch_masks_;  // one 6*X*Y mask buffer per thread
  std::function<bool()> stop_;
};

}  // namespace grevit::bpp::agent
