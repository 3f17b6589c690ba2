#include "bpp/agent/planner.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "bpp/agent/agent.h"

namespace grevit::bpp::agent {

void PlannerConfig::validate() const {
  auto bad = [](const std::string& what) { throw InputError("planner: " + what); };
  if (lookahead < 1 || lookahead > 64) bad("lookahead " + std::to_string(lookahead) + " is not in 1..64");
  if (expansions < 0) bad("expansions " + std::to_string(expansions) + " must be >= 0");
  if (top_actions < 1) bad("top actions " + std::to_string(top_actions) + " must be >= 1");
  if (!(q_weight >= 0.0f && q_weight <= 1.0f)) bad("Q weight " + std::to_string(q_weight) + " is not in [0, 1]");
  if (!(exploration >= 0.0f) || !std::isfinite(exploration))
    bad("exploration " + std::to_string(exploration) + " must be a finite number >= 0");
}

MctsPlanner::MctsPlanner(std::shared_ptr<const GREViTNetwork> critic, PlannerConfig config)
    : critic_(std::move(critic)), config_(config) {
  if (!critic_) throw std::invalid_argument("MctsPlanner: no critic");
  config_.validate();
}

void MctsPlanner::reset(const Bin&, int num_orientations) {
  num_orientations_ = num_orientations;
  upcoming_.clear();
  kept_child_ = -1;
}

bool MctsPlanner::reuse_kept_subtree(const State& state) {
  if (kept_child_ < 0) return false;
  const Node& kept = nodes_[static_cast<size_t>(kept_child_)];
  if (!(kept.state.bin == state.bin) || kept.state.h != state.h) return false;
  // The subtree's depth d (new numbering) was built for kept_blocks_[d + 1].
  const size_t covered = kept_blocks_.size() - 1;
  if (blocks_.size() < covered) return false;
  for (size_t d = 0; d < covered; ++d)
    if (!(blocks_[d] == kept_blocks_[d + 1])) return false;
  // Copy the subtree breadth-first (parents before children), one block shallower, with rewards
  // and values measured from the new root.
  const float base = kept.reward;
  std::vector<Node> tree;
  std::vector<int> queue{kept_child_};
  for (size_t head = 0; head < queue.size(); ++head) {
    Node n = std::move(nodes_[static_cast<size_t>(queue[head])]);
    n.depth -= 1;
    n.reward -= base;
    n.value -= base;
    for (int& c : n.children) {
      queue.push_back(c);
      c = static_cast<int>(queue.size()) - 1;
    }
    tree.push_back(std::move(n));
  }
  nodes_ = std::move(tree);
  // Leaves of the old last level may now be expanded with the new block; then values and
  // completeness bottom-up (children come after their parent).
  const int last = static_cast<int>(blocks_.size()) - 1;
  for (auto it = nodes_.rbegin(); it != nodes_.rend(); ++it) {
    Node& n = *it;
    if (n.children.empty()) {
      if (!n.actions.empty()) n.terminal = n.complete = n.depth == last;  // no actions: the bin closes there
      continue;
    }
    refresh_from_children(n);
  }
  return true;
}

void MctsPlanner::refresh_from_children(Node& n) const {
  n.value = -std::numeric_limits<float>::infinity();
  n.complete = true;
  for (int c : n.children) {
    n.value = std::max(n.value, nodes_[static_cast<size_t>(c)].value);
    n.complete = n.complete && nodes_[static_cast<size_t>(c)].complete;
  }
}

void MctsPlanner::preview(const Block* upcoming, size_t count) { upcoming_.assign(upcoming, upcoming + count); }

void MctsPlanner::evaluate_new_nodes(size_t first) {
  // Masks of the new nodes' blocks; nodes whose block fits nowhere are terminal and need no critic.
  const Bin& bin = nodes_[first].state.bin;
  const int A = bin.num_actions();
  std::vector<size_t> live;
  std::vector<std::vector<uint8_t>> masks;
  for (size_t i = first; i < nodes_.size(); ++i) {
    Node& n = nodes_[i];
    std::vector<uint8_t> m(static_cast<size_t>(A));
    if (feasibility_mask(n.state, blocks_[static_cast<size_t>(n.depth)], num_orientations_, m.data()) == 0) {
      n.terminal = n.complete = true;
      n.value = n.reward;
      continue;
    }
    live.push_back(i);
    masks.push_back(std::move(m));
  }
  if (live.empty()) return;
  std::vector<const State*> states;
  std::vector<Block> blocks;
  std::vector<const uint8_t*> mask_ptrs;
  for (size_t k = 0; k < live.size(); ++k) {
    const Node& n = nodes_[live[k]];
    states.push_back(&n.state);
    blocks.push_back(blocks_[static_cast<size_t>(n.depth)]);
    mask_ptrs.push_back(masks[k].data());
  }
  const std::vector<float> q =
      evaluate_all_actions(*critic_, states, blocks, mask_ptrs, -std::numeric_limits<float>::infinity()).to_vector();
  ++stats_.critic_calls;
  const int last = static_cast<int>(blocks_.size()) - 1;
  for (size_t k = 0; k < live.size(); ++k) {
    Node& n = nodes_[live[k]];
    const float* row = q.data() + k * static_cast<size_t>(A);
    n.actions = highest_q_actions(row, masks[k].data(), A, config_.top_actions);
    n.q.clear();
    for (int a : n.actions) n.q.push_back(row[a]);
    n.value = n.reward + config_.q_weight * n.q.front();
    n.terminal = n.complete = n.depth == last;
  }
}

void MctsPlanner::expand(int index) {
  const size_t first = nodes_.size();
  const Bin bin = nodes_[static_cast<size_t>(index)].state.bin;  // a copy: push_back moves nodes_
  const float block_share =
      static_cast<float>(blocks_[static_cast<size_t>(nodes_[static_cast<size_t>(index)].depth)].volume() /
                         static_cast<double>(bin.volume()));
  const std::vector<int> actions = nodes_[static_cast<size_t>(index)].actions;
  std::vector<int> children;
  for (int a : actions) {
    const Node& parent = nodes_[static_cast<size_t>(index)];  // re-read: push_back may move nodes_
    Node child;
    child.state = parent.state;
    child.depth = parent.depth + 1;
    child.reward = parent.reward + block_share;
    const Action act = decode_action(bin, a);
    apply_placement(child.state, oriented(blocks_[static_cast<size_t>(parent.depth)], act.o), act.x, act.y);
    children.push_back(static_cast<int>(nodes_.size()));
    nodes_.push_back(std::move(child));
  }
  nodes_[static_cast<size_t>(index)].children = std::move(children);
  evaluate_new_nodes(first);
  ++stats_.expansions;
}

int MctsPlanner::choose(const State& state, const Block& block, const uint8_t* mask) {
  const int k = std::min<int>(config_.lookahead, 1 + static_cast<int>(upcoming_.size()));
  blocks_.assign(1, block);
  blocks_.insert(blocks_.end(), upcoming_.begin(), upcoming_.begin() + (k - 1));
  stats_ = PlannerStats{};
  stats_.reused = reuse_kept_subtree(state);
  kept_child_ = -1;
  if (!stats_.reused) {
    nodes_.clear();
    Node root;
    root.state = state;
    nodes_.push_back(std::move(root));
    evaluate_new_nodes(0);
  }
  const Node& r0 = nodes_[0];
  if (r0.actions.empty()) throw std::logic_error("MctsPlanner: no feasible action");
  // The root's mask is the caller's; ours must agree (same rule, same orientations).
  for (int a : r0.actions)
    if (!mask[a]) throw std::logic_error("MctsPlanner: the caller's mask disagrees with the planner's");

  for (int e = 0; e < config_.expansions && !nodes_[0].complete && nodes_[0].actions.size() > 1; ++e) {
    if (stop_ && stop_()) return kNoPlacement;  // kept_child_ is -1: the next decision starts afresh
    // Select: descend through expanded nodes to the first node not yet expanded.
    std::vector<int> path{0};
    int cur = 0;
    while (!nodes_[static_cast<size_t>(cur)].children.empty()) {
      const Node& n = nodes_[static_cast<size_t>(cur)];
      const double log_n = std::log(static_cast<double>(n.visits) + 1.0);
      int best = -1;
      double best_u = -std::numeric_limits<double>::infinity();
      for (int c : n.children) {
        const Node& ch = nodes_[static_cast<size_t>(c)];
        if (ch.complete) continue;
        const double u = ch.value + config_.exploration * std::sqrt(log_n / (ch.visits + 1.0));
        // The first incomplete child stands until one scores higher: a critic that gives NaN
        // (a diverged model) makes every comparison false, and no child may then be chosen.
        if (best < 0 || u > best_u) best_u = u, best = c;
      }
      cur = best;  // not -1: an incomplete node has an incomplete child
      path.push_back(cur);
    }
    expand(cur);
    // Back up: visits, max of the children's values, completeness.
    for (auto it = path.rbegin(); it != path.rend(); ++it) {
      Node& n = nodes_[static_cast<size_t>(*it)];
      ++n.visits;
      refresh_from_children(n);
    }
  }

  const Node& root_node = nodes_[0];
  stats_.nodes = static_cast<int>(nodes_.size());
  stats_.searched_to_the_end = root_node.complete;
  if (root_node.children.empty()) {  // greedy: no lookahead, a single action, or no budget
    last_value_ = root_node.value;
    return root_node.actions.front();
  }
  size_t best = 0;
  for (size_t i = 1; i < root_node.children.size(); ++i)
    if (nodes_[static_cast<size_t>(root_node.children[i])].value >
        nodes_[static_cast<size_t>(root_node.children[best])].value)
      best = i;  // strict: ties keep the higher Q
  last_value_ = nodes_[static_cast<size_t>(root_node.children[best])].value;
  if (config_.reuse_tree) {
    kept_child_ = root_node.children[best];
    kept_blocks_ = blocks_;
  }
  return root_node.actions[best];
}

}  // namespace grevit::bpp::agent
