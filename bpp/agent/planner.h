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
// skipping subtrees already searched to the end, to a node not yet expanded. The decision is the
// root child of highest value (ties: the higher Q). No rollouts, as in the paper.
//
// Two searches share the tree. The eager one (the default, and the paper's) expands the node the
// tree policy reaches: all its M children are evaluated together, and `expansions` such
// expansions are a decision's budget. The lazy one (lazy_nodes > 0) scores a child by its
// parent's Q until the search first reaches it, value = R_parent + w_q * Q(parent, block, a) (the
// paper's U without its exploration term; the parent's leaf value is the best of these), and
// evaluates only the child reached (with lazy_group - 1 of its unreached siblings of highest Q):
// `lazy_nodes` new nodes a decision, about M times fewer critic evaluations per node reached.
// lazy_nodes = 160, leaves_per_call = 8, exploration = 0.04 (chosen on validation sequences,
// seeds 900-902, never the shipped test sets) packs as the eager default does at K = 8 (60
// sequences of each bin-10 distribution: 0.873 / 0.875 / 0.880 against 0.873 / 0.872 / 0.882)
// in about half its time per decision (bench_agent, BM_LazyPlannerDecision/8).
//
// Batched across the tree: an iteration descends up to B times (leaves_per_call) before
// evaluating anything. A descent counts a visit on every node it passes at once (so the next
// descent's exploration terms see it) and marks its leaf in flight; a node whose unfinished
// children are all in flight is in flight too, and later descents of the iteration go around
// it, so the leaves differ. Then every new node of the iteration is evaluated in one critic call
// and values and completeness are backed up over the nodes passed. The budget counts expansions
// (eager) or nodes (lazy), not calls. B = 1 is the one-node-at-a-time search. On the 2-core
// AMD EPYC of docs/results, one thread, the critic's time per state is lowest at 8 to 16 states
// a call (one eager expansion's children) and grows beyond: a K = 8 episode of the eager search
// took 1.5x the CPU time with B = 4 (32 states a call) and 1.9x with B = 8, so the eager search
// keeps B = 1; the lazy search, one state per leaf, is best at B = 8.
//
// Transpositions: the critic's evaluation of a (heightmap, block) pair, its top-M actions and
// their Q, is kept in a table and reused wherever the pair comes again: placing a then b and b
// then a can leave the same heightmap, and then the whole subtree below it is evaluated from the
// table. The table outlives a decision (cleared by reset() and when it grows past its capacity);
// under the pct rule, where a state is more than its heightmap, it is not used. It changes no
// decision where the critic's output for a state does not depend on the batch it is evaluated
// in, as for the shipped model in tests/agent/test_batched_planner.cpp.
//
// The chosen child's subtree is kept: at the next decision it is the tree (shifted one block
// down, its last level now expandable with the newly previewed block), so the search accumulates
// over decisions instead of restarting. Everything is deterministic: the same calls give the same
// decisions, whatever the number of threads.
//
// Difference from the paper's formula in the eager search: its U = R + w_q Q(s, b, a) + w_c sqrt(log N / M) scores a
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
#include <unordered_map>
#include <vector>

#include "bpp/agent/network.h"
#include "bpp/policy.h"

namespace grevit::bpp::agent {

struct PlannerConfig {
  int lookahead = 8;         // k: blocks seen at each decision, the current one included (1 = greedy)
  int expansions = 32;       // node expansions per decision (the eager search)
  // > 0: the lazy search instead, adding this many nodes per decision (a child is evaluated
  // when the search first reaches it, scored by its parent's Q until then); 0: the eager search
  int lazy_nodes = 0;
  int lazy_group = 1;        // the lazy search evaluates a reached child with up to this many - 1 unreached siblings
  int leaves_per_call = 1;   // B: leaves expanded per iteration, all their children in one critic call
  int top_actions = 8;       // M: children per node, the feasible actions of highest Q
  float q_weight = 1.0f;     // w_q: weight of the critic's Q against the volume already placed
  float exploration = 0.02f; // w_c, in packing-ratio units
  bool reuse_tree = true;    // start each decision from the chosen child's subtree of the last one
  bool transpositions = true;  // reuse the critic's evaluation of a (heightmap, block) seen before
  // The critic's Q at every node: the mean over this many symmetries of the bin floor
  // (q_values_over_symmetries, agent.h; 1 = the plain critic), at as many times the critic's work.
  int symmetries = 1;
  // Throws InputError naming the bad value.
  void validate() const;
  // A default-constructed config is the eager search (32 expansions of the top 8, one leaf per
  // call). lazy_search() is the lazy one at the setting chosen on validation sequences (160
  // nodes, 8 leaves per call, exploration 0.04; docs/planning.md): as good at about half the
  // time, and what `grevit eval --lookahead K`, the service and Python play unless told otherwise.
  static PlannerConfig lazy_search(int lookahead);
};

struct PlannerStats {
  int expansions = 0;    // expansions made for the last decision
  int nodes = 0;         // nodes in its tree, the root included
  int critic_calls = 0;  // batched critic evaluations (root included)
  int evaluated_states = 0;    // states those calls evaluated
  int transposition_hits = 0;  // new nodes evaluated from the transposition table instead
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
    bool in_flight = false; // this iteration's descents go around it (its leaf, or all its unfinished children, chosen)
    std::vector<int> actions;  // the top-M feasible actions, highest Q first
    std::vector<float> q;      // their Q
    // Node indices, in the order of actions: empty until expanded (eager) or evaluated (lazy:
    // then -1 for each child not yet reached)
    std::vector<int> children;
  };

  // The critic's verdict on a (heightmap, block) pair: its top-M feasible actions, highest Q
  // first, and their Q; no actions when the block fits nowhere.
  struct Evaluation {
    std::vector<int> actions;
    std::vector<float> q;
  };

  // Evaluates nodes [first, nodes_.size()) with at most one critic call, for the pairs the
  // transposition table lacks: their top-M actions, Q and leaf value.
  void evaluate_new_nodes(size_t first);
  bool lazy() const { return config_.lazy_nodes > 0; }
  // Child i of an evaluated node: its value, or before the lazy search reaches it, the
  // parent's reward plus w_q times the parent's Q of the action leading there.
  float child_value(const Node& n, size_t i) const;
  // Appends the node reached from `parent` by its action in `slot` (not yet evaluated); returns its index.
  int add_child(int parent, size_t slot);
  // Sets a node's actions, Q, leaf value and terminality from its evaluation.
  void apply_evaluation(Node& n, const Evaluation& e) const;
  // The transposition table's key of a node (its heightmap and block), or empty when the table is off.
  std::string transposition_key(const Node& n) const;
  // Descends from the root by the tree policy to a node not yet expanded (eager) or a child not
  // yet reached (lazy: added as a node, with lazy_group - 1 siblings) and not in flight, counting
  // a visit on every node passed and marking the leaves (and ancestors left with nothing else to
  // search this iteration) in flight; appends the nodes passed to `passed` and the leaves to
  // `leaves`. False when the root itself is in flight.
  // `room`: how many more nodes this batch takes.
  bool select_leaf(std::vector<int>& passed, std::vector<int>& leaves, int room);
  // Adds the children of every leaf, then evaluates them all at once.
  void expand(const std::vector<int>& leaves);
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
  // Evaluations by transposition_key(), across decisions of an episode.
  std::unordered_map<std::string, Evaluation> transpositions_;
  PlannerStats stats_;
  float last_value_ = 0.0f;
};

}  // namespace grevit::bpp::agent
