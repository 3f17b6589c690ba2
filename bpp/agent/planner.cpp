#include "bpp/agent/planner.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "bpp/agent/agent.h"

namespace grevit::bpp::agent {

namespace {
// One critic call holds every new node of an iteration: a bound on its memory (the critic's
// time per state is lowest at far smaller batches anyway, planner.h).
constexpr int kMaxLeavesPerCall = 256;
// Table entries before it is emptied (a few hundred bytes each): some decisions' worth.
constexpr size_t kTranspositionCapacity = size_t{1} << 16;
}  // namespace

void PlannerConfig::validate() const {
  auto bad = [](const std::string& what) { throw InputError("planner: " + what); };
  if (lookahead < 1 || lookahead > 64) bad("lookahead " + std::to_string(lookahead) + " is not in 1..64");
  if (expansions < 0) bad("expansions " + std::to_string(expansions) + " must be >= 0");
  if (lazy_nodes < 0) bad("lazy nodes " + std::to_string(lazy_nodes) + " must be >= 0");
  if (lazy_group < 1) bad("lazy group " + std::to_string(lazy_group) + " must be >= 1");
  if (leaves_per_call < 1 || leaves_per_call > kMaxLeavesPerCall)
    bad("leaves per call " + std::to_string(leaves_per_call) + " is not in 1.." + std::to_string(kMaxLeavesPerCall));
  if (top_actions < 1) bad("top actions " + std::to_string(top_actions) + " must be >= 1");
  if (!(q_weight >= 0.0f && q_weight <= 1.0f)) bad("Q weight " + std::to_string(q_weight) + " is not in [0, 1]");
  if (!(exploration >= 0.0f) || !std::isfinite(exploration))
    bad("exploration " + std::to_string(exploration) + " must be a finite number >= 0");
  if (symmetries < 1 || symmetries > 8) bad("symmetries " + std::to_string(symmetries) + " is not in 1..8");
}

PlannerConfig PlannerConfig::lazy_search(int lookahead) {
  PlannerConfig c;
  c.lookahead = lookahead;
  c.lazy_nodes = 160;
  c.leaves_per_call = 8;
  c.exploration = 0.04f;
  return c;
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
  transpositions_.clear();  // the orientations may differ now, and the last episode's states will not come again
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
      if (c < 0) continue;  // a child the lazy search has not reached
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
      if (n.actions.empty()) continue;  // the bin closes there
      n.terminal = n.complete = n.depth == last;
      if (!lazy() || n.terminal) continue;
      n.children.assign(n.actions.size(), -1);
    }
    refresh_from_children(n);
  }
  return true;
}

float MctsPlanner::child_value(const Node& n, size_t i) const {
  const int c = n.children[i];
  return c >= 0 ? nodes_[static_cast<size_t>(c)].value : n.reward + config_.q_weight * n.q[i];
}

void MctsPlanner::refresh_from_children(Node& n) const {
  n.value = -std::numeric_limits<float>::infinity();
  n.complete = true;
  for (size_t i = 0; i < n.children.size(); ++i) {
    n.value = std::max(n.value, child_value(n, i));
    n.complete = n.complete && n.children[i] >= 0 && nodes_[static_cast<size_t>(n.children[i])].complete;
  }
}

void MctsPlanner::preview(const Block* upcoming, size_t count) { upcoming_.assign(upcoming, upcoming + count); }

std::string MctsPlanner::transposition_key(const Node& n) const {
  if (!config_.transpositions || n.state.bin.stability == Stability::Pct) return {};
  const Block& b = blocks_[static_cast<size_t>(n.depth)];
  // Under the zhao and none rules the bin and the heightmap are the whole state.
  const int sides[7] = {n.state.bin.X, n.state.bin.Y, n.state.bin.Z, static_cast<int>(n.state.bin.stability),
                        b.x, b.y, b.z};
  std::string key(reinterpret_cast<const char*>(n.state.h.data()), static_cast<size_t>(n.state.h.size()));
  key.append(reinterpret_cast<const char*>(sides), sizeof sides);
  key.append(reinterpret_cast<const char*>(&b.density), sizeof b.density);
  return key;
}

void MctsPlanner::apply_evaluation(Node& n, const Evaluation& e) const {
  n.actions = e.actions;
  n.q = e.q;
  if (n.actions.empty()) {  // the block fits nowhere: the bin is closed there
    n.terminal = n.complete = true;
    n.value = n.reward;
    return;
  }
  n.value = n.reward + config_.q_weight * n.q.front();
  n.terminal = n.complete = n.depth == static_cast<int>(blocks_.size()) - 1;
  if (lazy() && !n.terminal) n.children.assign(n.actions.size(), -1);
}

void MctsPlanner::evaluate_new_nodes(size_t first) {
  // Nodes found in the table (or twice in this batch) are evaluated once; of the rest, the ones
  // whose block fits nowhere need no critic.
  if (first >= nodes_.size()) return;
  const Bin& bin = nodes_[first].state.bin;
  const int A = bin.num_actions();
  std::vector<size_t> live;                        // nodes for the critic, one per distinct pair
  std::vector<std::string> live_keys;
  std::vector<std::vector<uint8_t>> masks;
  std::vector<std::pair<size_t, size_t>> repeats;  // (node, index into live) for a pair already in this batch
  std::unordered_map<std::string, size_t> in_batch;
  for (size_t i = first; i < nodes_.size(); ++i) {
    Node& n = nodes_[i];
    std::string key = transposition_key(n);
    if (!key.empty()) {
      if (auto hit = transpositions_.find(key); hit != transpositions_.end()) {
        apply_evaluation(n, hit->second);
        ++stats_.transposition_hits;
        continue;
      }
      if (auto seen = in_batch.find(key); seen != in_batch.end()) {
        repeats.emplace_back(i, seen->second);
        ++stats_.transposition_hits;
        continue;
      }
    }
    std::vector<uint8_t> m(static_cast<size_t>(A));
    if (feasibility_mask(n.state, blocks_[static_cast<size_t>(n.depth)], num_orientations_, m.data()) == 0) {
      apply_evaluation(n, Evaluation{});
      if (!key.empty()) transpositions_.emplace(std::move(key), Evaluation{});
      continue;
    }
    // A model that decides among flush placements does so at every node of its search.
    if (critic_->config().flush_placements) keep_flush_actions(n.state, blocks_[static_cast<size_t>(n.depth)], m.data());
    if (!key.empty()) in_batch.emplace(key, live.size());
    live.push_back(i);
    live_keys.push_back(std::move(key));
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
  // The turned states of a symmetric evaluation go to the critic in the same one call.
  const std::vector<float> q =
      q_values_over_symmetries(*critic_, states, blocks, mask_ptrs, num_orientations_, config_.symmetries).to_vector();
  ++stats_.critic_calls;
  stats_.evaluated_states += static_cast<int>(live.size());
  std::vector<Evaluation> evaluations(live.size());
  for (size_t k = 0; k < live.size(); ++k) {
    const float* row = q.data() + k * static_cast<size_t>(A);
    Evaluation& e = evaluations[k];
    e.actions = highest_q_actions(row, masks[k].data(), A, config_.top_actions);
    for (int a : e.actions) e.q.push_back(row[a]);
    apply_evaluation(nodes_[live[k]], e);
  }
  for (const auto& [node, k] : repeats) apply_evaluation(nodes_[node], evaluations[k]);
  for (size_t k = 0; k < live.size(); ++k)
    if (!live_keys[k].empty()) transpositions_.emplace(std::move(live_keys[k]), std::move(evaluations[k]));
}

void MctsPlanner::expand(const std::vector<int>& leaves) {
  const size_t first = nodes_.size();
  const Bin bin = nodes_[first - 1].state.bin;  // a copy: push_back moves nodes_
  for (int index : leaves) {
    const int depth = nodes_[static_cast<size_t>(index)].depth;
    const Block& block = blocks_[static_cast<size_t>(depth)];
    const float block_share = static_cast<float>(block.volume() / static_cast<double>(bin.volume()));
    const std::vector<int> actions = nodes_[static_cast<size_t>(index)].actions;
    std::vector<int> children;
    for (int a : actions) {
      const Node& parent = nodes_[static_cast<size_t>(index)];  // re-read: push_back may move nodes_
      Node child;
      child.state = parent.state;
      child.depth = depth + 1;
      child.reward = parent.reward + block_share;
      const Action act = decode_action(bin, a);
      apply_placement(child.state, oriented(block, act.o), act.x, act.y);
      children.push_back(static_cast<int>(nodes_.size()));
      nodes_.push_back(std::move(child));
    }
    nodes_[static_cast<size_t>(index)].children = std::move(children);
    ++stats_.expansions;
  }
  evaluate_new_nodes(first);
}

int MctsPlanner::add_child(int parent, size_t slot) {
  const Node& p = nodes_[static_cast<size_t>(parent)];
  const Block& block = blocks_[static_cast<size_t>(p.depth)];
  Node child;
  child.state = p.state;
  child.depth = p.depth + 1;
  child.reward = p.reward + static_cast<float>(block.volume() / static_cast<double>(p.state.bin.volume()));
  const Action act = decode_action(p.state.bin, p.actions[slot]);
  apply_placement(child.state, oriented(block, act.o), act.x, act.y);
  const int index = static_cast<int>(nodes_.size());
  nodes_.push_back(std::move(child));  // moves nodes_: p is not read after this
  return index;
}

bool MctsPlanner::select_leaf(std::vector<int>& passed, std::vector<int>& leaves, int room) {
  if (nodes_[0].in_flight) return false;
  std::vector<int> path{0};
  int cur = 0;
  while (!nodes_[static_cast<size_t>(cur)].children.empty()) {
    const Node& n = nodes_[static_cast<size_t>(cur)];
    const double log_n = std::log(static_cast<double>(n.visits) + 1.0);
    int best = -1;
    double best_u = -std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < n.children.size(); ++i) {
      const int c = n.children[i];
      int visits = 0;
      if (c >= 0) {
        const Node& ch = nodes_[static_cast<size_t>(c)];
        if (ch.complete || ch.in_flight) continue;
        visits = ch.visits;
      }
      const double u = child_value(n, i) + config_.exploration * std::sqrt(log_n / (visits + 1.0));
      // The first available child stands until one scores higher: a critic that gives NaN
      // (a diverged model) makes every comparison false, and no child may then be chosen.
      if (best < 0 || u > best_u) best_u = u, best = static_cast<int>(i);
    }
    if (best < 0) throw std::logic_error("MctsPlanner: an open node without an open child");
    const size_t slot = static_cast<size_t>(best);
    if (n.children[slot] < 0) {
      // The lazy search reaches this child for the first time: it and the next unreached
      // siblings of highest Q, lazy_group in all, are this descent's leaves.
      const int parent = cur;
      const size_t slots = n.children.size();
      int group = 0;
      const int most = std::max(1, std::min(config_.lazy_group, room));
      for (size_t k = 0; k <= slots && group < most; ++k) {
        const size_t i = k == 0 ? slot : k - 1;
        if (k > 0 && (i == slot || nodes_[static_cast<size_t>(parent)].children[i] >= 0)) continue;
        const int child = add_child(parent, i);
        nodes_[static_cast<size_t>(parent)].children[i] = child;
        nodes_[static_cast<size_t>(child)].in_flight = true;
        leaves.push_back(child);
        ++group;
      }
      cur = nodes_[static_cast<size_t>(parent)].children[slot];
      path.push_back(cur);
      break;
    }
    cur = n.children[slot];
    path.push_back(cur);
  }
  // The leaf is in flight, and so is every ancestor left with nothing else to search.
  if (!nodes_[static_cast<size_t>(cur)].in_flight) leaves.push_back(cur);  // an eager leaf
  nodes_[static_cast<size_t>(cur)].in_flight = true;
  for (size_t i = path.size() - 1; i-- > 0;) {
    Node& n = nodes_[static_cast<size_t>(path[i])];
    const bool open = std::any_of(n.children.begin(), n.children.end(), [this](int c) {
      if (c < 0) return true;
      const Node& ch = nodes_[static_cast<size_t>(c)];
      return !ch.complete && !ch.in_flight;
    });
    if (open) break;
    n.in_flight = true;
  }
  for (int p : path) ++nodes_[static_cast<size_t>(p)].visits;
  passed.insert(passed.end(), path.begin(), path.end());
  return true;
}

int MctsPlanner::choose(const State& state, const Block& block, const uint8_t* mask) {
  const int k = std::min<int>(config_.lookahead, 1 + static_cast<int>(upcoming_.size()));
  blocks_.assign(1, block);
  blocks_.insert(blocks_.end(), upcoming_.begin(), upcoming_.begin() + (k - 1));
  stats_ = PlannerStats{};
  if (transpositions_.size() > kTranspositionCapacity) transpositions_.clear();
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

  std::vector<int> leaves, passed;
  const int budget = lazy() ? config_.lazy_nodes : config_.expansions;
  for (int spent = 0; spent < budget && !nodes_[0].complete && nodes_[0].actions.size() > 1;) {
    if (stop_ && stop_()) return kNoPlacement;  // kept_child_ is -1: the next decision starts afresh
    leaves.clear();
    passed.clear();
    const size_t first_new = nodes_.size();
    // Eager: B leaves; lazy: B new nodes (a descent may add a group of them).
    const int batch = std::min(config_.leaves_per_call, budget - spent);
    while (static_cast<int>(leaves.size()) < batch)
      if (!select_leaf(passed, leaves, batch - static_cast<int>(leaves.size()))) break;  // nothing left open
    if (leaves.empty()) break;  // not reached: an unfinished root always has an open leaf
    if (lazy()) {  // the leaves are the new children themselves
      evaluate_new_nodes(first_new);
      stats_.expansions += static_cast<int>(leaves.size());
    } else {
      expand(leaves);
    }
    spent += static_cast<int>(leaves.size());
    // Back up values and completeness over the nodes passed and the new leaves (a lazy group's
    // siblings are not on a path), children before parents (a child's index is above its parent's).
    passed.insert(passed.end(), leaves.begin(), leaves.end());
    std::sort(passed.begin(), passed.end(), std::greater<int>());
    passed.erase(std::unique(passed.begin(), passed.end()), passed.end());
    for (int p : passed) {
      Node& n = nodes_[static_cast<size_t>(p)];
      n.in_flight = false;
      if (!n.children.empty()) refresh_from_children(n);  // not a terminal node just evaluated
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
    if (child_value(root_node, i) > child_value(root_node, best)) best = i;  // strict: ties keep the higher Q
  last_value_ = child_value(root_node, best);
  if (config_.reuse_tree && root_node.children[best] >= 0) {
    kept_child_ = root_node.children[best];
    kept_blocks_ = blocks_;
  }
  return root_node.actions[best];
}

}  // namespace grevit::bpp::agent
