// Lookahead planning with the GREViT critic (paper section V-C, REFERENCE section 7): when k blocks
// are previewed (the current one included), a Monte Carlo tree search over their placements.
//
// A node is a heightmap, the index d of the previewed block to place there, and the volume R
// placed on the way from the root (as a fraction of the bin). Its children are the placements of
// block d at its M highest-Q feasible actions. The block of the last previewed index is never
// expanded: its Q stands for the unknown future. A node's value starts as its leaf value
// R + w_q * max_a Q(node, block d, a) (R alone when block d fits nowhere: the bin is closed there)
// and, once its children exist, is the best of their values: transitions are deterministic and
// the arrival order fixed, so the best plan found below a node is what the node is worth (a max
// backup, not a mean). The tree policy descends to the child with the highest
//   value + w_c * sqrt(ln(N_parent + 1) / (N_child + 1)),
// skipping subtrees already searched to the end, and expands the node it reaches: all its M
// children in one batched critic call. The decision is the root child of highest value (ties: the
// higher Q). No rollouts, as in the paper. The chosen child's subtree is kept: at the next decision
// it is the tree (shifted one block down, its last level now expandable with the newly previewed
// block), so the search accumulates over decisions instead of restarting.
//
// Difference from the paper's formula: its U = R + w_q Q(s, b, a) + w_c sqrt(log N / M) scores a
// child by the reward to reach it and the parent's Q of the action leading there. Here the first
// two terms are the child's backed-up value: before the child is expanded, the reward to reach it
// plus w_q times the best Q of its own (next) block; the parent's Q(s, b, a) only picks the M
// children.
//
// rollout_planner.h plans with the same critic by heuristic rollouts instead; on the shipped test
// sets it packs more, in less time (docs/results.md).
#pragma once

#include <cstddef>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/network.h"
#include "bpp/policy.h"

namespace grevit::bpp::agent {

struct PlannerConfig {
  int lookahead = 8;         // k: blocks seen at each decision, the current one included (1 = greedy)
  int expansions = 32;       // node expansions per decision (one batched critic call each)
  int top_actions = 8;       // M: children per node, the feasible actions of highest Q
  float q_weight = 1.0f;     // w_q: weight of the critic's Q against the volume already placed
  float exploration = 0.02f; // w_c, in packing-ratio units
  bool reuse_tree = true;    // start each decision from the chosen child's subtree of the last one
  // Throws InputError naming the bad value.
  void validate() const;
};

struct PlannerStats {
  int expansions = 0;    // expansions made for the last decision
  int nodes = 0;         // nodes in its tree, the root included
  int critic_calls = 0;  // batched critic evaluations (root included)
  bool reused = false;   // the tree started from the subtree kept from the previous decision
  bool searched_to_the_end = false;  // the whole top-M tree was expanded before the budget ran out
};

class MctsPlanner : public PlacementPolicy {
 public:
  MctsPlanner(std::shared_ptr<const GREViTNetwork> critic, PlannerConfig config);
  std::string name() const override { return "grevit"; }
  void reset(const Bin& bin, int num_orientations) override;
  int lookahead() const override { return config_.lookahead; }
  void preview(const Block* upcoming, size_t count) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;
  // Polled before each expansion: once it returns true the decision ends early, choose() returns
  // kNoPlacement and the next decision searches from a fresh tree. The service's wall-clock cap
  // and its check for a client that has left.
  void set_stop(std::function<bool()> stop) { stop_ = std::move(stop); }

  const PlannerConfig& config() const { return config_; }
  const PlannerStats& last_stats() const { return stats_; }
  // The value the search assigned to the chosen action at the last decision (a packing-ratio
  // estimate of everything placed from that decision on).
  float last_value() const { return last_value_; }

 private:
  struct Node {
    State state;
    int depth = 0;          // index into blocks_ of the block to place at this node
    float reward = 0.0f;    // volume placed from the root to here / bin volume
    float value = 0.0f;     // best leaf value in the subtree
    int visits = 0;
    bool terminal = false;  // never expanded: last previewed block, or the block fits nowhere
    bool complete = false;  // terminal, or every child complete: nothing left to search below
    std::vector<int> actions;  // the top-M feasible actions, highest Q first
    std::vector<float> q;      // their Q
    std::vector<int> children; // node indices, in the order of actions (empty until expanded)
  };

  // Evaluates nodes [first, nodes_.size()) with one critic call: their top-M actions, Q and leaf value.
  void evaluate_new_nodes(size_t first);
  void expand(int node);
  // An expanded node's value (the best child's) and completeness (every child complete).
  void refresh_from_children(Node& n) const;
  // Makes the subtree kept from the last decision the new tree when it is this decision's (same
  // heightmap, same blocks at every depth it covers); returns false otherwise.
  bool reuse_kept_subtree(const State& state);

  std::function<bool()> stop_;

  std::shared_ptr<const GREViTNetwork> critic_;
  PlannerConfig config_;
  int num_orientations_ = kNumOrientations;
  std::vector<Block> blocks_;  // blocks_[0] = the current block, then the preview
  std::vector<Block> upcoming_;
  std::vector<Node> nodes_;
  // After a decision: the chosen root child (its subtree is the next decision's tree when the
  // next state and preview agree) and the blocks that tree was built for.
  int kept_child_ = -1;
  std::vector<Block> kept_blocks_;
  PlannerStats stats_;
  float last_value_ = 0.0f;
};

}  // namespace grevit::bpp::agent
