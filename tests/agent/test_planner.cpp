// The lookahead planner (MCTS over previewed blocks) against a brute-force search of the same tree.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <utility>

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

// The value of the whole top-M tree, searched recursively with the per-state critic (GREViTPolicy),
// sharing no search code with the planner.
struct BruteForce {
  const GREViTPolicy& critic;
  const std::vector<Block>& blocks;  // the previewed ones only
  int top;
  float q_weight;

  std::vector<int> top_actions(const std::vector<float>& q, const std::vector<uint8_t>& mask) const {
    std::vector<int> a;
    for (size_t i = 0; i < mask.size(); ++i)
      if (mask[i]) a.push_back(static_cast<int>(i));
    std::stable_sort(a.begin(), a.end(), [&](int x, int y) { return q[static_cast<size_t>(x)] > q[static_cast<size_t>(y)]; });
    if (a.size() > static_cast<size_t>(top)) a.resize(static_cast<size_t>(top));
    return a;
  }
  // Best reachable value from `s` with blocks[d] to place, `reward` placed so far.
  double value(const State& s, size_t d, double reward) const {
    const auto mask = feasibility_mask(s, blocks[d], kNumOrientations);
    if (std::count(mask.begin(), mask.end(), 1) == 0) return reward;
    const auto q = critic.q_values(s, blocks[d], mask.data());
    const auto acts = top_actions(q, mask);
    if (d + 1 == blocks.size()) return reward + q_weight * q[static_cast<size_t>(acts[0])];
    double best = -1e9;
    for (int a : acts) best = std::max(best, child_value(s, d, reward, a));
    return best;
  }
  double child_value(const State& s, size_t d, double reward, int a) const {
    State next = s;
    const Action act = decode_action(s.bin, a);
    apply_placement(next, oriented(blocks[d], act.o), act.x, act.y);
    return value(next, d + 1, reward + static_cast<double>(blocks[d].volume()) / s.bin.volume());
  }
  // The root's best action (the first of equal values, in Q order) and its value.
  std::pair<int, double> best_root_action(const State& s, const std::vector<uint8_t>& mask) const {
    const auto q = critic.q_values(s, blocks[0], mask.data());
    double best = -1e9;
    int best_action = -1;
    for (int a : top_actions(q, mask)) {
      const double v = child_value(s, 0, 0.0, a);
      if (v > best + 1e-6) best = v, best_action = a;
    }
    return {best_action, best};
  }
};

// One decision of the planner's full search of the top-3 tree over the situation's current block
// and the two after it (a budget of 1,000 expansions, which that tree never uses up), with the
// critic's weight in the leaves and the floor symmetries of each node's Q as given.
struct FullSearch {
  int chosen;
  float value;
  PlannerStats stats;
};
FullSearch full_search_of_three(const std::shared_ptr<const GREViTNetwork>& critic, const Bin& bin, const Situation& sit,
                                const std::vector<uint8_t>& mask, float q_weight, int symmetries) {
  PlannerConfig c;
  c.lookahead = 3;
  c.top_actions = 3;
  c.expansions = 1000;
  c.q_weight = q_weight;
  c.symmetries = symmetries;
  MctsPlanner planner(critic, c);
  planner.reset(bin, kNumOrientations);
  planner.preview(sit.blocks.data() + 1, 2);
  const int chosen = planner.choose(sit.state, sit.blocks[0], mask.data());
  return {chosen, planner.last_value(), planner.last_stats()};
}

TEST(Planner, FullSearchFindsTheBruteForceOptimumOfTheTopMTree) {
  // The shipped critic: its Q varies with the state as a trained one does, so plans differ from
  // the greedy choice (a random critic's nearly flat Q never made them differ).
  const Bin bin{10, 10, 10};
  const std::shared_ptr<const GREViTNetwork> critic = load_model(GREVIT_SOURCE_DIR "/models/grevit-bin10.safetensors");
  GREViTPolicy greedy(critic);
  int planned_differently = 0;
  for (const float w : {1.0f, 0.7f}) {
    for (uint64_t seed : {1u, 2u, 3u, 4u, 5u, 6u}) {
      const Situation sit = situation(bin, seed, 8);
      ASSERT_GE(sit.blocks.size(), 3u);
      const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
      const FullSearch search = full_search_of_three(critic, bin, sit, mask, w, 1);
      EXPECT_TRUE(search.stats.searched_to_the_end);
      // Root + its 3 children expanded (their children are the last previewed block's nodes).
      EXPECT_LE(search.stats.expansions, 4);

      const std::vector<Block> previewed(sit.blocks.begin(), sit.blocks.begin() + 3);
      const auto [best_action, best] = BruteForce{greedy, previewed, 3, w}.best_root_action(sit.state, mask);
      EXPECT_NEAR(search.value, best, 1e-4) << "seed " << seed << " w " << w;
      EXPECT_EQ(search.chosen, best_action) << "seed " << seed << " w " << w;
      // The test discriminates only where the plan differs from the greedy choice and from the
      // plan that follows the highest Q below the root.
      const int greedy_action = greedy.choose(sit.state, sit.blocks[0], mask.data());
      if (best_action != greedy_action) ++planned_differently;
    }
  }
  EXPECT_GE(planned_differently, 2);
}

TEST(Planner, TreeSymmetriesSearchTheTreeOfTheSymmetricCritic) {
  // PlannerConfig::symmetries: every node's Q is the mean over the floor's symmetries, so the
  // search is the full search of the top-M tree that the symmetric critic (a model recording
  // critic.symmetries = 8, played by GREViTPolicy) defines, and not the plain critic's tree.
  const Bin bin{10, 10, 10};
  const std::shared_ptr<const GREViTNetwork> critic = load_model(GREVIT_SOURCE_DIR "/models/grevit-bin10.safetensors");
  NetworkConfig sc = critic->config();
  sc.symmetries = 8;
  const GREViTPolicy symmetric(with_config(*critic, sc), kNumOrientations);
  int differs_from_plain = 0;
  for (uint64_t seed : {1u, 2u, 3u}) {
    const Situation sit = situation(bin, seed, 8);
    ASSERT_GE(sit.blocks.size(), 3u);
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    const FullSearch search = full_search_of_three(critic, bin, sit, mask, 1.0f, 8);
    ASSERT_TRUE(search.stats.searched_to_the_end);
    const std::vector<Block> previewed(sit.blocks.begin(), sit.blocks.begin() + 3);
    const auto [best_action, best] = BruteForce{symmetric, previewed, 3, 1.0f}.best_root_action(sit.state, mask);
    EXPECT_NEAR(search.value, best, 1e-4) << "seed " << seed;
    EXPECT_EQ(search.chosen, best_action) << "seed " << seed;
    const float plain_value = full_search_of_three(critic, bin, sit, mask, 1.0f, 1).value;
    if (std::abs(search.value - plain_value) > 1e-4f) ++differs_from_plain;
  }
  EXPECT_GE(differs_from_plain, 2);  // the setting changes what the search finds
}

TEST(Planner, WithoutLookaheadOrBudgetItIsTheGreedyCritic) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(5);
  GREViTPolicy greedy(critic);
  for (const auto& [k, budget] : {std::pair{1, 32}, std::pair{4, 0}}) {
    PlannerConfig c;
    c.lookahead = k;
    c.expansions = budget;
    MctsPlanner planner(critic, c);
    for (uint64_t seed : {4u, 5u}) {
      const Situation sit = situation(bin, seed, 3);
      planner.reset(bin, kNumOrientations);
      planner.preview(sit.blocks.data() + 1, std::min<size_t>(3, sit.blocks.size() - 1));
      const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
      EXPECT_EQ(planner.choose(sit.state, sit.blocks[0], mask.data()), greedy.choose(sit.state, sit.blocks[0], mask.data()));
    }
  }
}

TEST(Planner, EpisodesAreFeasibleDeterministicAndUseTheBudget) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(7);
  PlannerConfig c;
  c.lookahead = 4;
  c.expansions = 5;
  c.top_actions = 4;
  MctsPlanner a(critic, c), b(critic, c);
  for (Dataset d : {Dataset::Random, Dataset::Cut2}) {
    const auto seq = generate_sequence(d, bin, 11);
    const auto ra = run_episode(a, bin, seq);  // throws on an infeasible action
    const auto rb = run_episode(b, bin, seq);
    EXPECT_EQ(ra.placements, rb.placements);
    EXPECT_GT(ra.ratio, 0.0);
  }
  // Mid-episode with 3 blocks previewed after the current one, the budget of 5 is spent (the
  // top-4 tree over 4 blocks has 1 + 4 + 16 expandable nodes).
  const Situation sit = situation(bin, 12, 1);
  ASSERT_GE(sit.blocks.size(), 4u);
  a.reset(bin, kNumOrientations);
  a.preview(sit.blocks.data() + 1, 3);
  const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
  const int chosen = a.choose(sit.state, sit.blocks[0], mask.data());
  EXPECT_TRUE(mask[static_cast<size_t>(chosen)]);
  EXPECT_EQ(a.last_stats().expansions, 5);
  EXPECT_FALSE(a.last_stats().searched_to_the_end);
  EXPECT_EQ(a.last_stats().nodes, 1 + 5 * 4);
}

TEST(Planner, ACriticGivingNaNOrInfinityDoesNotBreakTheSearch) {
  // A diverged training run writes such a model. The search used to select child -1 when every
  // value compared false (NaN) and read outside its node vector.
  const Bin bin{6, 6, 6};
  for (const float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity()}) {
    tensor::Rng rng(3);
    NetworkConfig c{.features = 8, .heads = 2, .layers = 1, .radius = 1, .mlp_hidden = 16, .patch_side = 3,
                    .max_side = 6};
    c.sigmoid_output = false;  // a sigmoid would squash an infinite head to 0 or 1
    auto net = std::make_shared<GREViTNetwork>(c, rng);
    for (auto& [name, p] : net->named_parameters())
      if (name == "head.bias") p.value().data()[0] = bad;
    PlannerConfig pc;
    pc.lookahead = 3;
    pc.expansions = 6;
    pc.top_actions = 3;
    MctsPlanner planner(net, pc);
    const auto seq = generate_sequence(Dataset::Random, bin, 5);
    const EpisodeResult r = run_episode(planner, bin, seq);  // throws on an infeasible action
    EXPECT_GT(r.placements.size(), 0u) << bad;
  }
}

TEST(Planner, BadSettingsAreRefusedByName) {
  const auto critic = random_critic(1);
  auto refused = [&](PlannerConfig c, const std::string& word) {
    try {
      MctsPlanner p(critic, c);
      ADD_FAILURE() << "accepted a bad " << word;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  };
  PlannerConfig c;
  c.lookahead = 0;
  refused(c, "lookahead");
  c = PlannerConfig{};
  c.top_actions = 0;
  refused(c, "top actions");
  c = PlannerConfig{};
  c.q_weight = 1.5f;
  refused(c, "Q weight");
  c = PlannerConfig{};
  c.exploration = -1.0f;
  refused(c, "exploration");
  c = PlannerConfig{};
  c.expansions = -1;
  refused(c, "expansions");
  c = PlannerConfig{};
  c.symmetries = 9;
  refused(c, "symmetries");
}

}  // namespace

namespace {

TEST(Planner, ReusingTheChosenSubtreeKeepsFullSearchDecisionsAndSavesCriticCalls) {
  // With budgets that search the whole top-M tree, starting from the kept subtree must reach the
  // same decisions as searching from scratch, with fewer critic calls.
  const Bin bin{10, 10, 10};
  const std::shared_ptr<const GREViTNetwork> critic = load_model(GREVIT_SOURCE_DIR "/models/grevit-bin10.safetensors");
  PlannerConfig c;
  c.lookahead = 3;
  c.top_actions = 3;
  c.expansions = 1000;
  c.leaves_per_call = 1;  // one call per expansion, as the counts below assume
  PlannerConfig fresh_config = c;
  fresh_config.reuse_tree = false;
  fresh_config.transpositions = false;  // from scratch: the table would answer for the tree it dropped
  MctsPlanner reusing(critic, c), fresh(critic, fresh_config);
  const auto seq = generate_sequence(Dataset::Cut2, bin, 21);
  Environment env(bin);
  env.reset(seq);
  reusing.reset(bin, kNumOrientations);
  fresh.reset(bin, kNumOrientations);
  int calls_reusing = 0, calls_fresh = 0, reused = 0;
  while (!env.done()) {
    const size_t next = env.step_index() + 1;
    const size_t count = std::min<size_t>(2, seq.size() - next);
    reusing.preview(seq.data() + next, count);
    fresh.preview(seq.data() + next, count);
    const int a = reusing.choose(env.state(), env.current_block(), env.mask().data());
    const int b = fresh.choose(env.state(), env.current_block(), env.mask().data());
    ASSERT_EQ(a, b) << "step " << env.step_index();
    EXPECT_NEAR(reusing.last_value(), fresh.last_value(), 1e-4);
    EXPECT_TRUE(reusing.last_stats().searched_to_the_end);
    calls_reusing += reusing.last_stats().critic_calls;
    calls_fresh += fresh.last_stats().critic_calls;
    reused += reusing.last_stats().reused ? 1 : 0;
    EXPECT_FALSE(fresh.last_stats().reused);
    env.step(a);
  }
  EXPECT_EQ(reused, static_cast<int>(env.step_index()) - 1);  // every decision after the first
  // k = 3, M = 3: 3 calls per decision instead of 5 (root, its children, their children).
  EXPECT_LT(calls_reusing * 3, calls_fresh * 2);
}

}  // namespace
