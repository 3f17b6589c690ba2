// The lookahead planner's batched search (several leaves per critic call), its transposition
// table and its lazy search, against a reference of the one-node-at-a-time search and a
// brute-force search of the whole tree.
#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "bpp/agent/agent.h"
#include "bpp/agent/planner.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"
#include "planning_situations.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;
using namespace grevit::bpp::agent::fixtures;

std::shared_ptr<const GREViTNetwork> shipped_critic() {
  return load_model(GREVIT_SOURCE_DIR "/models/grevit-bin10.safetensors");
}

// The search as it was before batching, written out from its description: one node expanded per
// iteration (all its top-M children evaluated by the per-state critic), the tree policy
// value + w_c sqrt(ln(N + 1) / (n + 1)) over unfinished children, max backup; a fresh tree at
// every decision. It shares no search code with the planner.
struct ReferenceSearch {
  const GREViTPolicy& critic;
  int top, expansions;
  float q_weight, exploration;

  struct Node {
    State state;
    size_t depth = 0;
    float reward = 0.0f, value = 0.0f;  // float, as the planner's: the same sums, the same ties
    int visits = 0;
    bool complete = false;
    std::vector<int> actions;
    std::vector<int> children;
  };
  std::vector<Node> nodes;

  void evaluate(Node& n, const std::vector<Block>& blocks) const {
    const auto mask = feasibility_mask(n.state, blocks[n.depth], kNumOrientations);
    if (std::count(mask.begin(), mask.end(), 1) == 0) {
      n.complete = true;
      n.value = n.reward;
      return;
    }
    const auto q = critic.q_values(n.state, blocks[n.depth], mask.data());
    for (size_t a = 0; a < mask.size(); ++a)
      if (mask[a]) n.actions.push_back(static_cast<int>(a));
    std::stable_sort(n.actions.begin(), n.actions.end(),
                     [&](int x, int y) { return q[static_cast<size_t>(x)] > q[static_cast<size_t>(y)]; });
    if (n.actions.size() > static_cast<size_t>(top)) n.actions.resize(static_cast<size_t>(top));
    n.value = n.reward + q_weight * q[static_cast<size_t>(n.actions.front())];
    n.complete = n.depth + 1 == blocks.size();
  }

  int choose(const State& state, const std::vector<Block>& blocks) {
    nodes.assign(1, Node{});
    nodes[0].state = state;
    evaluate(nodes[0], blocks);
    for (int e = 0; e < expansions && !nodes[0].complete && nodes[0].actions.size() > 1; ++e) {
      std::vector<int> path{0};
      while (!nodes[static_cast<size_t>(path.back())].children.empty()) {
        const Node& n = nodes[static_cast<size_t>(path.back())];
        int best = -1;
        double best_u = 0.0;
        for (int c : n.children) {
          const Node& ch = nodes[static_cast<size_t>(c)];
          if (ch.complete) continue;
          const double u = ch.value + exploration * std::sqrt(std::log(n.visits + 1.0) / (ch.visits + 1.0));
          if (best < 0 || u > best_u) best = c, best_u = u;
        }
        path.push_back(best);
      }
      const int leaf = path.back();
      for (int a : std::vector<int>(nodes[static_cast<size_t>(leaf)].actions)) {
        Node child;
        const Node& parent = nodes[static_cast<size_t>(leaf)];
        child.state = parent.state;
        child.depth = parent.depth + 1;
        child.reward = parent.reward + static_cast<float>(blocks[parent.depth].volume() /
                                                          static_cast<double>(parent.state.bin.volume()));
        const Action act = decode_action(parent.state.bin, a);
        apply_placement(child.state, oriented(blocks[parent.depth], act.o), act.x, act.y);
        evaluate(child, blocks);
        nodes.push_back(std::move(child));
        nodes[static_cast<size_t>(leaf)].children.push_back(static_cast<int>(nodes.size()) - 1);
      }
      for (auto it = path.rbegin(); it != path.rend(); ++it) {
        Node& n = nodes[static_cast<size_t>(*it)];
        ++n.visits;
        n.value = -std::numeric_limits<float>::infinity();
        n.complete = true;
        for (int c : n.children) {
          n.value = std::max(n.value, nodes[static_cast<size_t>(c)].value);
          n.complete = n.complete && nodes[static_cast<size_t>(c)].complete;
        }
      }
    }
    const Node& root = nodes[0];
    if (root.children.empty()) return root.actions.front();
    size_t best = 0;
    for (size_t i = 1; i < root.children.size(); ++i)
      if (nodes[static_cast<size_t>(root.children[i])].value > nodes[static_cast<size_t>(root.children[best])].value)
        best = i;
    return root.actions[best];
  }
};

TEST(BatchedPlanner, OneLeafPerCallWithoutTheTableIsTheSearchBeforeBatching) {
  const Bin bin{10, 10, 10};
  const auto critic = shipped_critic();
  GREViTPolicy per_state(critic);
  PlannerConfig c;
  c.lookahead = 4;
  c.top_actions = 4;
  c.expansions = 10;
  c.leaves_per_call = 1;
  c.transpositions = false;
  c.reuse_tree = false;  // the reference searches from a fresh tree at every decision
  MctsPlanner planner(critic, c);
  PlannerConfig with_table_config = c;
  with_table_config.transpositions = true;
  MctsPlanner with_table(critic, with_table_config);
  ReferenceSearch reference{per_state, c.top_actions, c.expansions, c.q_weight, c.exploration, {}};
  int decisions = 0, not_greedy = 0, hits = 0;
  for (uint64_t seed : {31u, 32u}) {
    const auto seq = generate_sequence(Dataset::Cut2, bin, seed);
    Environment env(bin);
    env.reset(seq);
    planner.reset(bin, kNumOrientations);
    with_table.reset(bin, kNumOrientations);
    while (!env.done()) {
      const size_t now = env.step_index();
      const size_t count = std::min<size_t>(3, seq.size() - now - 1);
      planner.preview(seq.data() + now + 1, count);
      with_table.preview(seq.data() + now + 1, count);
      const std::vector<Block> blocks(seq.begin() + static_cast<std::ptrdiff_t>(now),
                                      seq.begin() + static_cast<std::ptrdiff_t>(now + 1 + count));
      const int a = planner.choose(env.state(), env.current_block(), env.mask().data());
      ASSERT_EQ(a, reference.choose(env.state(), blocks)) << "seed " << seed << " step " << now;
      EXPECT_NEAR(planner.last_value(), reference.nodes[0].value, 1e-5);
      // The table answers with evaluations made in other batches: the same to the bit.
      ASSERT_EQ(with_table.choose(env.state(), env.current_block(), env.mask().data()), a);
      EXPECT_EQ(with_table.last_value(), planner.last_value());
      hits += with_table.last_stats().transposition_hits;
      if (a != per_state.choose(env.state(), env.current_block(), env.mask().data())) ++not_greedy;
      ++decisions;
      env.step(a);
    }
  }
  EXPECT_GT(decisions, 20);
  EXPECT_GE(not_greedy, 2);  // the search changed some decisions: the comparison discriminates
  EXPECT_GT(hits, 0);
}

// The value of the whole top-M tree, searched recursively with the per-state critic.
double brute_force_value(const GREViTPolicy& critic, const State& s, const std::vector<Block>& blocks, size_t d,
                         double reward, int top) {
  const auto mask = feasibility_mask(s, blocks[d], kNumOrientations);
  if (std::count(mask.begin(), mask.end(), 1) == 0) return reward;
  const auto q = critic.q_values(s, blocks[d], mask.data());
  std::vector<int> acts;
  for (size_t i = 0; i < mask.size(); ++i)
    if (mask[i]) acts.push_back(static_cast<int>(i));
  std::stable_sort(acts.begin(), acts.end(),
                   [&](int x, int y) { return q[static_cast<size_t>(x)] > q[static_cast<size_t>(y)]; });
  if (acts.size() > static_cast<size_t>(top)) acts.resize(static_cast<size_t>(top));
  if (d + 1 == blocks.size()) return reward + q[static_cast<size_t>(acts[0])];
  double best = -1e9;
  for (int a : acts) {
    State next = s;
    const Action act = decode_action(s.bin, a);
    apply_placement(next, oriented(blocks[d], act.o), act.x, act.y);
    best = std::max(best, brute_force_value(critic, next, blocks, d + 1,
                                            reward + static_cast<double>(blocks[d].volume()) / s.bin.volume(), top));
  }
  return best;
}

TEST(BatchedPlanner, EverySearchWithBudgetForTheWholeTreeFindsTheBruteForceOptimum) {
  const Bin bin{10, 10, 10};
  const auto critic = shipped_critic();
  GREViTPolicy per_state(critic);
  for (uint64_t seed : {1u, 2u, 3u}) {
    const Situation sit = situation(bin, seed, 8);
    ASSERT_GE(sit.blocks.size(), 4u);
    const std::vector<Block> blocks(sit.blocks.begin(), sit.blocks.begin() + 4);
    const double optimum = brute_force_value(per_state, sit.state, blocks, 0, 0.0, 3);
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    // (lazy nodes, lazy group, leaves per call)
    for (const auto& [lazy_nodes, group, leaves] : {std::tuple{0, 1, 1}, std::tuple{0, 1, 3}, std::tuple{0, 1, 16},
                                                   std::tuple{1000, 1, 1}, std::tuple{1000, 1, 3},
                                                   std::tuple{1000, 2, 5}, std::tuple{1000, 1, 16}}) {
      PlannerConfig c;
      c.lookahead = 4;
      c.top_actions = 3;
      c.expansions = 1000;
      c.lazy_nodes = lazy_nodes;
      c.lazy_group = group;
      c.leaves_per_call = leaves;
      MctsPlanner planner(critic, c);
      planner.reset(bin, kNumOrientations);
      planner.preview(sit.blocks.data() + 1, 3);
      const int chosen = planner.choose(sit.state, sit.blocks[0], mask.data());
      EXPECT_TRUE(mask[static_cast<size_t>(chosen)]);
      EXPECT_TRUE(planner.last_stats().searched_to_the_end);
      EXPECT_NEAR(planner.last_value(), optimum, 1e-4) << "seed " << seed << " lazy " << lazy_nodes << " B " << leaves;
      if (leaves > 1) {
        EXPECT_LT(planner.last_stats().critic_calls, planner.last_stats().expansions);
      }
    }
  }
}

TEST(BatchedPlanner, BatchedAndLazyEpisodesAreFeasibleDeterministicAndIndependentOfThreads) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(9);
  const int threads_before = omp_get_max_threads();
  // (lazy nodes, lazy group, leaves per call)
  for (const auto& [lazy_nodes, group, leaves] :
       {std::tuple{0, 1, 1}, std::tuple{0, 1, 4}, std::tuple{20, 1, 1}, std::tuple{20, 1, 4}, std::tuple{20, 3, 4}}) {
    PlannerConfig c;
    c.lookahead = 4;
    c.expansions = 6;
    c.top_actions = 4;
    c.lazy_nodes = lazy_nodes;
    c.lazy_group = group;
    c.leaves_per_call = leaves;
    for (Dataset d : {Dataset::Random, Dataset::Cut2}) {
      const auto seq = generate_sequence(d, bin, 13);
      MctsPlanner a(critic, c), b(critic, c);
      omp_set_num_threads(1);
      const auto ra = run_episode(a, bin, seq);  // throws on an infeasible action
      omp_set_num_threads(2);
      const auto rb = run_episode(b, bin, seq);
      omp_set_num_threads(threads_before);
      EXPECT_EQ(ra.placements, rb.placements) << "lazy " << lazy_nodes << " group " << group << " B " << leaves;
      EXPECT_GT(ra.ratio, 0.0);
    }
  }
}

TEST(BatchedPlanner, ABatchSpendsTheBudgetOnDifferentLeavesInFewerCalls) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(7);
  const Situation sit = situation(bin, 12, 1);
  ASSERT_GE(sit.blocks.size(), 4u);
  const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
  PlannerConfig c;
  c.lookahead = 4;
  c.expansions = 8;
  c.top_actions = 4;
  c.leaves_per_call = 4;
  c.transpositions = false;
  MctsPlanner planner(critic, c);
  planner.reset(bin, kNumOrientations);
  planner.preview(sit.blocks.data() + 1, 3);
  planner.choose(sit.state, sit.blocks[0], mask.data());
  // The root's own call, then 8 distinct leaves of 4 children each in 3 calls: the root alone
  // (nothing else is open yet), its 4 children, then 3 of theirs.
  EXPECT_EQ(planner.last_stats().expansions, 8);
  EXPECT_EQ(planner.last_stats().nodes, 1 + 8 * 4);
  EXPECT_EQ(planner.last_stats().critic_calls, 1 + 3);

  // The lazy search adds one node per budget unit, 4 per call here, each evaluated alone (not
  // with its siblings): the root's call, then 10 nodes in 3 calls.
  c.lazy_nodes = 10;
  MctsPlanner lazy(critic, c);
  lazy.reset(bin, kNumOrientations);
  lazy.preview(sit.blocks.data() + 1, 3);
  lazy.choose(sit.state, sit.blocks[0], mask.data());
  EXPECT_EQ(lazy.last_stats().expansions, 10);
  EXPECT_EQ(lazy.last_stats().nodes, 1 + 10);
  EXPECT_EQ(lazy.last_stats().evaluated_states, 1 + 10);
  EXPECT_EQ(lazy.last_stats().critic_calls, 1 + 3);
}

TEST(BatchedPlanner, PlacementsThatCommuteAreEvaluatedOnceFromTheTable) {
  // Two equal blocks after the current one: placing the first at p and the second at q leaves
  // the heightmap of placing the first at q and the second at p when p and q do not overlap.
  const Bin bin{4, 4, 4};
  const auto critic = random_critic(3);
  const State empty(bin);
  const std::vector<Block> blocks{{2, 2, 1}, {2, 2, 1}, {1, 1, 1}};
  const auto mask = feasibility_mask(empty, blocks[0], kNumOrientations);
  const int feasible = static_cast<int>(std::count(mask.begin(), mask.end(), 1));
  ASSERT_GT(feasible, 8);
  PlannerConfig c;
  c.lookahead = 3;
  c.top_actions = feasible;  // every placement: the commuting pairs are all in the tree
  c.expansions = 1 + feasible;  // the root and all its children: the whole tree
  PlannerConfig without = c;
  without.transpositions = false;
  MctsPlanner with_table(critic, c), without_table(critic, without);
  int chosen[2];
  PlannerStats stats[2];
  float value[2];
  for (int k = 0; k < 2; ++k) {
    MctsPlanner& p = k == 0 ? with_table : without_table;
    p.reset(bin, kNumOrientations);
    p.preview(blocks.data() + 1, 2);
    chosen[k] = p.choose(empty, blocks[0], mask.data());
    stats[k] = p.last_stats();
    value[k] = p.last_value();
  }
  EXPECT_TRUE(stats[0].searched_to_the_end);
  EXPECT_EQ(stats[0].nodes, stats[1].nodes);
  EXPECT_EQ(stats[1].transposition_hits, 0);
  // Every (p, q) with disjoint footprints has its (q, p) twin; corner squares alone give several.
  EXPECT_GE(stats[0].transposition_hits, 4);
  EXPECT_EQ(stats[0].evaluated_states + stats[0].transposition_hits, stats[1].evaluated_states);
  EXPECT_EQ(chosen[0], chosen[1]);
  EXPECT_NEAR(value[0], value[1], 1e-6);

  // The table outlives the decision: the same decision again is answered from it alone.
  with_table.reset(bin, kNumOrientations);  // reset empties it
  with_table.preview(blocks.data() + 1, 2);
  with_table.choose(empty, blocks[0], mask.data());
  EXPECT_EQ(with_table.last_stats().evaluated_states, stats[0].evaluated_states);
  PlannerConfig no_reuse = c;
  no_reuse.reuse_tree = false;
  MctsPlanner again(critic, no_reuse);
  again.reset(bin, kNumOrientations);
  for (int k = 0; k < 2; ++k) {
    again.preview(blocks.data() + 1, 2);
    EXPECT_EQ(again.choose(empty, blocks[0], mask.data()), chosen[0]);
  }
  EXPECT_EQ(again.last_stats().evaluated_states, 0);
  EXPECT_EQ(again.last_stats().critic_calls, 0);
}

TEST(BatchedPlanner, BadBatchAndLazySettingsAreRefusedByName) {
  const auto critic = random_critic(1);
  for (const auto& [leaves, lazy, group, word] :
       {std::tuple{0, 0, 1, "leaves per call"}, std::tuple{257, 0, 1, "leaves per call"},
        std::tuple{1, -1, 1, "lazy nodes"}, std::tuple{1, 10, 0, "lazy group"}}) {
    PlannerConfig c;
    c.leaves_per_call = leaves;
    c.lazy_nodes = lazy;
    c.lazy_group = group;
    try {
      MctsPlanner p(critic, c);
      ADD_FAILURE() << "accepted a bad " << word;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  }
}

}  // namespace
