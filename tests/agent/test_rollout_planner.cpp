// The rollout planner (critic candidates scored by heuristic rollouts) against values computed
// here from the environment and the heuristic alone.
#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <memory>

#include "bpp/agent/agent.h"
#include "bpp/agent/rollout_planner.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"
#include "planning_situations.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;
using namespace grevit::bpp::agent::fixtures;

// Volume HM packs from `s` playing `blocks` in order until one fits nowhere: an Environment run,
// no rollout code.
long hm_volume(const State& s, const std::vector<Block>& blocks) {
  auto hm = make_heuristic("hm-full");
  State st = s;
  long v = 0;
  for (const Block& b : blocks) {
    const auto mask = feasibility_mask(st, b, kNumOrientations);
    if (std::count(mask.begin(), mask.end(), 1) == 0) break;
    const Action a = decode_action(st.bin, hm->choose(st, b, mask.data()));
    apply_placement(st, oriented(b, a.o), a.x, a.y);
    v += b.volume();
  }
  return v;
}

TEST(RolloutPlanner, WhenThePreviewShowsTheEndItPicksTheExactBestOfItsCandidates) {
  // Lookahead 8 but only 5 blocks previewed: the sequence ends after them, so the one future is
  // known and every candidate's value is exact. With all feasible actions as candidates the
  // choice is the best action for HM's play of the rest.
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(3);
  int beats_greedy = 0;
  for (uint64_t seed : {1u, 2u, 3u, 4u, 5u}) {
    const Situation sit = situation(bin, seed, 5);
    ASSERT_GE(sit.blocks.size(), 6u);
    const std::vector<Block> preview(sit.blocks.begin() + 1, sit.blocks.begin() + 6);
    RolloutPlannerConfig c;
    c.lookahead = 8;
    c.candidates = 6 * 36;
    c.futures = 7;
    RolloutPlanner planner(critic, c);
    planner.reset(bin, kNumOrientations);
    planner.preview(preview.data(), preview.size());
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    const int chosen = planner.choose(sit.state, sit.blocks[0], mask.data());

    double best = -1;
    for (int a = 0; a < bin.num_actions(); ++a) {
      if (!mask[static_cast<size_t>(a)]) continue;
      State after = sit.state;
      const Action act = decode_action(bin, a);
      apply_placement(after, oriented(sit.blocks[0], act.o), act.x, act.y);
      best = std::max(best, static_cast<double>(sit.blocks[0].volume() + hm_volume(after, preview)) / bin.volume());
    }
    const auto& cands = planner.last_candidates();
    ASSERT_EQ(cands.size(), static_cast<size_t>(std::count(mask.begin(), mask.end(), 1)));
    const size_t k = static_cast<size_t>(std::find(cands.begin(), cands.end(), chosen) - cands.begin());
    ASSERT_LT(k, cands.size());
    EXPECT_NEAR(planner.last_values()[k], best, 1e-6) << "seed " << seed;
    EXPECT_NEAR(*std::max_element(planner.last_values().begin(), planner.last_values().end()), best, 1e-6);
    const int greedy = GREViTPolicy(critic).choose(sit.state, sit.blocks[0], mask.data());
    const size_t g = static_cast<size_t>(std::find(cands.begin(), cands.end(), greedy) - cands.begin());
    if (planner.last_values()[g] < best - 1e-6) ++beats_greedy;
  }
  EXPECT_GE(beats_greedy, 1);  // the check discriminates: the critic's own choice is not always best
}

TEST(RolloutPlanner, OneCandidateIsTheGreedyCritic) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(5);
  GREViTPolicy greedy(critic);
  RolloutPlannerConfig c;
  c.candidates = 1;
  c.futures = 3;
  RolloutPlanner planner(critic, c);
  for (uint64_t seed : {4u, 5u, 6u}) {
    const Situation sit = situation(bin, seed, 3);
    planner.reset(bin, kNumOrientations);
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    EXPECT_EQ(planner.choose(sit.state, sit.blocks[0], mask.data()), greedy.choose(sit.state, sit.blocks[0], mask.data()));
  }
}

TEST(RolloutPlanner, ADecisionDependsOnlyOnItsStateSoEpisodesAreDeterministic) {
  const Bin bin{6, 6, 6};
  const auto critic = random_critic(7);
  RolloutPlannerConfig c;
  c.lookahead = 3;
  c.candidates = 4;
  c.futures = 4;
  RolloutPlanner a(critic, c), b(critic, c);
  for (Dataset d : {Dataset::Random, Dataset::Cut1, Dataset::Cut2}) {
    const auto seq = generate_sequence(d, bin, 21);
    const auto ra = run_episode(a, bin, seq);  // throws on an infeasible action
    const auto rb = run_episode(b, bin, seq);
    EXPECT_EQ(ra.placements, rb.placements);
    EXPECT_GT(ra.ratio, 0.0);
  }
  // The same decision after a different history gives the same values; another seed, other futures.
  const Situation sit = situation(bin, 9, 3);
  const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
  a.reset(bin, kNumOrientations);
  a.preview(sit.blocks.data() + 1, 2);
  a.choose(sit.state, sit.blocks[0], mask.data());
  const std::vector<float> first = a.last_values();
  b.reset(bin, kNumOrientations);
  b.preview(sit.blocks.data() + 1, 2);
  b.choose(sit.state, sit.blocks[0], mask.data());
  EXPECT_EQ(b.last_values(), first);
  // Candidates spread over OpenMP threads: the same values on two threads as on one.
  const int threads_before = omp_get_max_threads();
  omp_set_num_threads(2);
  b.preview(sit.blocks.data() + 1, 2);
  b.choose(sit.state, sit.blocks[0], mask.data());
  omp_set_num_threads(threads_before);
  EXPECT_EQ(b.last_values(), first);
  c.seed = 2;
  RolloutPlanner other(critic, c);
  other.reset(bin, kNumOrientations);
  other.preview(sit.blocks.data() + 1, 2);
  other.choose(sit.state, sit.blocks[0], mask.data());
  EXPECT_EQ(other.last_candidates(), a.last_candidates());
  EXPECT_NE(other.last_values(), first);
}

TEST(RolloutPlanner, BadSettingsAreRefusedByName) {
  const auto critic = random_critic(1);
  auto refused = [&](RolloutPlannerConfig c, const std::string& word) {
    try {
      RolloutPlanner p(critic, c);
      ADD_FAILURE() << "accepted a bad " << word;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  };
  RolloutPlannerConfig c;
  c.lookahead = 0;
  refused(c, "lookahead");
  c = RolloutPlannerConfig{};
  c.candidates = 0;
  refused(c, "candidates");
  c = RolloutPlannerConfig{};
  c.futures = 0;
  refused(c, "futures");
  c = RolloutPlannerConfig{};
  c.base_policy = "ep";  // keeps a point list across steps: not a rollout policy
  refused(c, "'ep'");
}

}  // namespace
