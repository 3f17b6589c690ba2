// Planning with the GREViT critic over sampled next blocks (the policy `grevit-plan`): the critic
// proposes, and the critic's own value of what may come next decides.
//
// What the critic's Q is: the models here are trained on rollout targets (rollout.h), so
// Q(s, b, a) estimates the packing ratio gained from this decision on, block b's own volume
// included, when b is placed by a and the later blocks are packed well. So, for the state s'_a
// that placing b by a leaves and a next block b',
//   Q(s, b, a) ~ r(a) + E_b' [ V(s'_a, b') ],  r(a) = vol(b) / vol(bin),
// and max_a' Q(s'_a, b', a') is the critic's estimate of V(s'_a, b'). The planner computes the
// right-hand side instead of reading the left: one step of expectimax with the critic at the
// leaves,
//   value(a) = r(a) + mean_f max_a' Q(s'_a, b_f, a'),
// over F next blocks b_f drawn from the item distribution, for the M feasible actions of highest
// Q (the candidates). A b_f that fits nowhere in s'_a closes the bin there: its term is 0. The
// critic is asked about each s'_a against concrete next blocks, which it was trained on, instead
// of about the average over next blocks folded into one Q, which is where its errors are largest
// (a placement that leaves a hole only some blocks fill).
//
// depth D > 1 (the default is 2) plays each sampled future further, D blocks long: blocks 1..D-1
// are placed greedily by the critic (the feasible action of highest Q), their volumes added, and
// the D-th block's max Q is the leaf. Each level is one batched critic call over all M * F states.
//
// The decision: value(a) mixed with the critic's own Q as  q_mix * Q(s, b, a) + (1 - q_mix) * value(a)
// (q_mix 0: the planner's value alone); the best candidate (ties: the higher Q).
//
// Futures: the previewed blocks first (lookahead k: the k - 1 blocks after the current one), then
// sampled ones up to D blocks. When the preview covers all D blocks the future is known and one
// future is played; when fewer than k - 1 blocks are previewed the sequence ends after them, and
// the future is exactly the preview (possibly empty: the value is r(a)). Sampled blocks are i.i.d.
// blocks of the built-in Random distribution for the bin, or the futures of an item distribution
// (bpp/items.h). All candidates share the same futures (common random numbers), drawn from a seed
// hashed from the decision (decision_seed.h), so the choice depends on the decision alone, not on
// the thread count or the order in which episodes reach it. Futures that are the same up to the
// allowed orientations of their blocks (all six: any permutation of the sides; two: x and y
// swapped) are evaluated once, with their multiplicity as weight; futures that share their first
// blocks (the preview) are played through them once per candidate.
//
// Against the other planners: the rollout planner (rollout_planner.h) values candidates by
// heuristic playouts, which pack far less than the critic; the MCTS planner (planner.h) searches
// previewed blocks only and, without a preview, is the greedy critic.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/augmentation.h"
#include "bpp/agent/network.h"
#include "bpp/items.h"
#include "bpp/policy.h"

namespace grevit::bpp::agent {

struct ExpectimaxPlannerConfig {
  int lookahead = 1;     // k: blocks seen at each decision, the current one included
  // The defaults are the settings chosen on validation sequences (docs/planning.md).
  int candidates = 4;    // M: the feasible actions of highest Q that are valued
  int futures = 8;       // F: sampled futures per decision, shared by the candidates
  int depth = 2;         // D: blocks per future; the last one's max Q is the leaf value
  // Paths kept per (candidate, future) while its blocks are placed: 1 places each greedily; B > 1
  // keeps the B of highest gained + Q among the B best actions of each, and values the future by
  // its best path (a beam search through the future's blocks).
  int beam = 1;
  float q_mix = 0.3f;    // weight of the critic's own Q(s, b, a) in the decision, in [0, 1]
  // The decision's own Q (the candidates and q_mix) is the mean of the critic's over this many
  // symmetries of the bin floor (augmentation.h: identity, rot180, mirror_x, mirror_y, then the
  // four that swap the axes, where valid); the futures' Q over leaf_symmetries of them.
  int symmetries = 8;
  int leaf_symmetries = 1;
  uint64_t seed = 1;     // mixed into every decision's futures
  // Where sampled blocks come from; null: i.i.d. blocks of the built-in Random.
  std::shared_ptr<const ItemDistribution> futures_from;
  // Throws InputError naming the bad value.
  void validate() const;
  // The settings chosen on validation sequences for k blocks seen, the current one included
  // (docs/planning.md, at k = 2 to 5 and 8): for k = 1 the defaults above; with a preview, from each
  // of the 8 candidates of highest Q, the previewed blocks placed greedily and the future's Q over
  // 2 symmetries; for k <= 5 one sampled block after the preview (depth k), for k > 5 the future
  // is the preview itself (depth k - 1, the last previewed block's best Q the leaf, as in the
  // MCTS, so nothing is sampled). What `grevit eval --policy grevit-plan --lookahead k`, the
  // service and Python play unless told otherwise.
  static ExpectimaxPlannerConfig for_lookahead(int k);
  // The largest k for which for_lookahead(k) samples a block after the preview.
  static constexpr int kLongestLookaheadThatSamples = 5;
};

class ExpectimaxPlanner : public PlacementPolicy {
 public:
  ExpectimaxPlanner(std::shared_ptr<const GREViTNetwork> critic, ExpectimaxPlannerConfig config);
  std::string name() const override { return "grevit-plan"; }
  void reset(const Bin& bin, int num_orientations) override;
  int lookahead() const override { return config_.lookahead; }
  void preview(const Block* upcoming, size_t count) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;

  const ExpectimaxPlannerConfig& config() const { return config_; }
  // Polled before each critic call: once it returns true the decision ends early, choose()
  // returns kNoPlacement and the planner's state is as before the call (the service's
  // wall-clock cap and its check for a client that has left).
  void set_stop(std::function<bool()> stop) { stop_ = std::move(stop); }
  // The last decision's candidates (highest Q first), their Q and their planned values (packing
  // ratio from the decision on, before mixing with Q), and the number of distinct futures played.
  const std::vector<int>& last_candidates() const { return candidates_; }
  const std::vector<float>& last_q() const { return candidate_q_; }
  const std::vector<float>& last_values() const { return values_; }
  int last_futures() const { return last_futures_; }
  int last_critic_calls() const { return critic_calls_; }
  // The (state, block) pairs the critic valued for the last decision, each counted once whatever
  // its number of symmetries.
  int last_states_valued() const { return states_valued_; }

 private:
  struct Future {
    std::vector<Block> blocks;
    double weight = 1.0;
  };
  std::vector<Future> futures_for(const State& state, const Block& block) const;
  // Q of every action of each (state, block) in the states' own frame, averaged over the
  // symmetries; -inf where mask is 0. Rows of 6*X*Y.
  std::vector<float> evaluate(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                              const std::vector<const uint8_t*>& masks, int symmetries);

  std::shared_ptr<const GREViTNetwork> critic_;
  ExpectimaxPlannerConfig config_;
  int num_orientations_ = kNumOrientations;
  std::vector<Block> upcoming_;
  size_t decisions_ = 0;  // blocks placed so far in this episode (an item distribution's futures need it)
  std::vector<int> candidates_;
  std::vector<float> candidate_q_, values_;
  int last_futures_ = 0, critic_calls_ = 0, states_valued_ = 0;
  std::function<bool()> stop_;
};

}  // namespace grevit::bpp::agent
