// grevit-plan (bpp/agent/expectimax_planner.h): its values against the critic's Q computed here,
// its choice on a situation where the next block's fit decides, and its determinism.
#include <gtest/gtest.h>
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>

#include "bpp/agent/agent.h"
#include "bpp/agent/expectimax_planner.h"
#include "bpp/agent/trainer.h"
#include "bpp/items.h"
#include "planning_situations.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;
using namespace grevit::bpp::agent::fixtures;

// max_a Q(s, b, a) over the feasible actions, from the greedy policy's Q; nullopt-like -1 when
// b fits nowhere.
double best_q(const std::shared_ptr<const GREViTNetwork>& critic, const State& s, const Block& b, int orientations) {
  const auto mask = feasibility_mask(s, b, orientations);
  if (std::count(mask.begin(), mask.end(), 1) == 0) return -1.0;
  const auto q = GREViTPolicy(critic).q_values(s, b, mask.data());
  double best = -1e9;
  for (size_t a = 0; a < mask.size(); ++a)
    if (mask[a]) best = std::max(best, static_cast<double>(q[a]));
  return best;
}

// A small critic whose every parameter is drawn at random (random_critic's head starts at zero,
// so its Q is the same for every action): Q differs between actions and states.
std::shared_ptr<const GREViTNetwork> varied_critic(uint64_t seed) {
  tensor::Rng rng(seed);
  const NetworkConfig c{.features = 8, .heads = 2, .layers = 2, .radius = 1, .mlp_hidden = 16, .patch_side = 3,
                        .max_side = 6};
  auto net = std::make_shared<GREViTNetwork>(c, rng);
  for (auto p : net->parameters()) {
    const tensor::Tensor t = tensor::randn(p.shape(), rng, 0.5f);
    std::copy(t.data(), t.data() + t.numel(), p.value().data());
  }
  return net;
}

State after(const State& s, const Block& b, int action) {
  State out = s;
  const Action act = decode_action(s.bin, action);
  apply_placement(out, oriented(b, act.o), act.x, act.y);
  return out;
}

// A 4x4x4 bin whose half x >= 2 stands at height 2, the other half empty; one orientation. The
// block now is 2x2x2, the next one 2x2x4: it fits only on a 2x2 patch of the empty half. Placing
// the 2x2x2 at (0, 1) leaves no such patch (the bin closes after it); every other placement
// leaves one.
struct NextBlockDecides {
  State state{Bin{4, 4, 4}};
  Block now{2, 2, 2};
  Block next{2, 2, 4};
  int blocking_action = 0;
  NextBlockDecides() {
    for (int x = 2; x < 4; ++x)
      for (int y = 0; y < 4; ++y) state.set_height(x, y, 2);
    blocking_action = encode_action(state.bin, 0, 0, 1);
  }
};

TEST(ExpectimaxPlanner, APreviewedNextBlockIsValuedByTheCriticsBestQAfterEachCandidate) {
  const NextBlockDecides sit;
  const auto mask = feasibility_mask(sit.state, sit.now, 1);
  ASSERT_EQ(mask[static_cast<size_t>(sit.blocking_action)], 1);
  ASSERT_LT(best_q(varied_critic(1), after(sit.state, sit.now, sit.blocking_action), sit.next, 1), 0)
      << "the situation must close the bin after the blocking action";
  int greedy_blocked = 0;
  for (uint64_t seed = 1; seed <= 40; ++seed) {
    const auto critic = varied_critic(seed);
    ExpectimaxPlannerConfig c;
    c.lookahead = 2;
    c.depth = 1;                                 // the previewed block is the whole future
    c.candidates = sit.state.bin.num_actions();  // every feasible action
    c.q_mix = 0.0f;                              // the planned value alone decides
    c.symmetries = 1;                            // the candidates' Q is the greedy policy's
    ExpectimaxPlanner planner(critic, c);
    planner.reset(sit.state.bin, 1);
    planner.preview(&sit.next, 1);
    const int chosen = planner.choose(sit.state, sit.now, mask.data());
    EXPECT_EQ(planner.last_futures(), 1) << "a previewed next block is the one future";
    const double reward = static_cast<double>(sit.now.volume()) / sit.state.bin.volume();
    const auto& cands = planner.last_candidates();
    ASSERT_EQ(cands.size(), static_cast<size_t>(std::count(mask.begin(), mask.end(), 1)));
    for (size_t k = 0; k < cands.size(); ++k) {
      const double leaf = best_q(critic, after(sit.state, sit.now, cands[k]), sit.next, 1);
      const double expected = reward + std::max(leaf, 0.0);  // the bin closes: the reward alone
      EXPECT_NEAR(planner.last_values()[k], expected, 1e-5) << "seed " << seed << " action " << cands[k];
    }
    EXPECT_NE(chosen, sit.blocking_action) << "seed " << seed;
    const int greedy = GREViTPolicy(critic).choose(sit.state, sit.now, mask.data());
    if (greedy == sit.blocking_action) {
      ++greedy_blocked;
      const size_t g = static_cast<size_t>(std::find(cands.begin(), cands.end(), greedy) - cands.begin());
      const size_t p = static_cast<size_t>(std::find(cands.begin(), cands.end(), chosen) - cands.begin());
      EXPECT_GT(planner.last_values()[p], planner.last_values()[g]) << "seed " << seed;
    }
  }
  EXPECT_GE(greedy_blocked, 1) << "no critic made greedy close the bin: the check would not discriminate";
}

TEST(ExpectimaxPlanner, SampledNextBlocksFromAOneBoxCatalogueAreThatBox) {
  // Every sampled future of a one-box catalogue is the box, so (no preview) each value is the
  // reward plus the critic's best Q for the box after the candidate; the F draws merge into one.
  const Bin bin{6, 6, 6};
  const Situation sit = situation(bin, 3, 4);
  const auto items = std::make_shared<const ItemDistribution>(ItemDistribution::parse(
      R"({"kind": "catalogue", "boxes": [{"size": [3, 2, 2]}]})", "test catalogue"));
  const auto critic = varied_critic(5);
  ExpectimaxPlannerConfig c;
  c.candidates = 6;
  c.futures = 9;
  c.depth = 1;
  c.futures_from = items;
  ExpectimaxPlanner planner(critic, c);
  planner.reset(bin, kNumOrientations);
  const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
  (void)planner.choose(sit.state, sit.blocks[0], mask.data());
  EXPECT_EQ(planner.last_futures(), 1);
  const double reward = static_cast<double>(sit.blocks[0].volume()) / bin.volume();
  const auto& cands = planner.last_candidates();
  ASSERT_EQ(cands.size(), 6u);
  for (size_t k = 0; k < cands.size(); ++k) {
    const double leaf = best_q(critic, after(sit.state, sit.blocks[0], cands[k]), Block{3, 2, 2}, kNumOrientations);
    EXPECT_NEAR(planner.last_values()[k], reward + std::max(leaf, 0.0), 1e-5);
  }
}

TEST(ExpectimaxPlanner, FuturesSharingThePreviewArePlayedThroughItOnceAndValuedAsEachAlone) {
  // Lookahead 2, depth 2: each future is the previewed block, then one drawn from a two-box
  // catalogue. After a candidate every future places the previewed block alike (the critic's
  // greedy action), so that level is valued once per candidate, not once per future; and each
  // value is still r + v(next) + w Q*(s2, A) + (1 - w) Q*(s2, B), s2 the state after the greedy
  // placement, with one w for every candidate (they share the futures), a multiple of 1 / F.
  const Bin bin{6, 6, 6};
  const Situation sit = situation(bin, 3, 4);
  const Block now = sit.blocks[0];
  // Sides in ascending order: the planner plays every block of a future in that order under
  // six orientations, and the action indices below are that block's.
  const Block next{2, 3, 3}, box_a{2, 2, 3}, box_b{1, 3, 3};
  const auto items = std::make_shared<const ItemDistribution>(ItemDistribution::parse(
      R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 3]}, {"size": [1, 3, 3]}]})", "test catalogue"));
  const auto critic = varied_critic(9);
  ExpectimaxPlannerConfig c;
  c.lookahead = 2;
  c.depth = 2;
  c.candidates = 5;
  c.futures = 8;
  c.q_mix = 0.0f;
  c.symmetries = 1;
  c.futures_from = items;
  ExpectimaxPlanner planner(critic, c);
  planner.reset(bin, kNumOrientations);
  planner.preview(&next, 1);
  const auto mask = feasibility_mask(sit.state, now, kNumOrientations);
  (void)planner.choose(sit.state, now, mask.data());
  const auto& cands = planner.last_candidates();
  ASSERT_EQ(cands.size(), 5u);
  ASSERT_EQ(planner.last_futures(), 2) << "both boxes drawn among the 8 futures";
  EXPECT_EQ(planner.last_states_valued(), 1 + 5 + 5 * 2) << "the decision, the preview once per candidate, the leaves";

  const double volume = bin.volume();
  const double reward = now.volume() / volume + next.volume() / volume;
  std::vector<double> leaf_a, leaf_b;
  for (int a : cands) {
    const State s1 = after(sit.state, now, a);
    const auto m1 = feasibility_mask(s1, next, kNumOrientations);
    ASSERT_GT(std::count(m1.begin(), m1.end(), 1), 0);
    const State s2 = after(s1, next, GREViTPolicy(critic).choose(s1, next, m1.data()));
    leaf_a.push_back(std::max(best_q(critic, s2, box_a, kNumOrientations), 0.0));
    leaf_b.push_back(std::max(best_q(critic, s2, box_b, kNumOrientations), 0.0));
  }
  size_t widest = 0;  // the candidate whose two leaves differ most gives w
  for (size_t k = 0; k < cands.size(); ++k)
    if (std::abs(leaf_a[k] - leaf_b[k]) > std::abs(leaf_a[widest] - leaf_b[widest])) widest = k;
  ASSERT_GT(std::abs(leaf_a[widest] - leaf_b[widest]), 1e-3);
  const double w = (planner.last_values()[widest] - reward - leaf_b[widest]) / (leaf_a[widest] - leaf_b[widest]);
  EXPECT_NEAR(w * c.futures, std::round(w * c.futures), 1e-3) << "w = " << w;
  EXPECT_GT(w, 0.0);
  EXPECT_LT(w, 1.0);
  for (size_t k = 0; k < cands.size(); ++k)
    EXPECT_NEAR(planner.last_values()[k], reward + w * leaf_a[k] + (1 - w) * leaf_b[k], 1e-5) << "candidate " << k;
}

TEST(ExpectimaxPlanner, WithAPreviewItsDefaultsPlayThePreviewThenOneSampledBlockUpToFiveBlocksSeen) {
  // for_lookahead(k): the k - 1 previewed blocks are placed once per candidate (one path through
  // them, shared by every future); up to k = 5 one sampled block follows them (F futures, depth
  // k), beyond it the future is the preview alone (one future, depth k - 1).
  const Bin bin{6, 6, 6};
  const Situation sit = situation(bin, 5, 4);
  EXPECT_EQ(ExpectimaxPlannerConfig::for_lookahead(1).depth, ExpectimaxPlannerConfig{}.depth);
  for (const int k : {4, 5, 6}) {
    const ExpectimaxPlannerConfig c = ExpectimaxPlannerConfig::for_lookahead(k);
    const int previewed = k - 1;
    const bool samples = k <= 5;
    EXPECT_EQ(c.depth, samples ? k : k - 1) << "k = " << k;
    ASSERT_GE(sit.blocks.size(), static_cast<size_t>(k));
    ExpectimaxPlanner planner(varied_critic(3), c);
    planner.reset(bin, kNumOrientations);
    planner.preview(sit.blocks.data() + 1, static_cast<size_t>(previewed));
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    (void)planner.choose(sit.state, sit.blocks[0], mask.data());
    const int candidates = static_cast<int>(planner.last_candidates().size());
    ASSERT_EQ(candidates, c.candidates) << "k = " << k;
    // The decision's state, then at most one state per candidate and previewed level (fewer
    // where a candidate's path closes the bin), then with sampling one per candidate and
    // distinct sampled block.
    const int preview_states = previewed * candidates;
    if (samples) {
      EXPECT_GT(planner.last_futures(), 1) << "k = " << k;
      EXPECT_GT(planner.last_states_valued(), 1 + preview_states) << "k = " << k << ": the sampled block is valued";
      EXPECT_LE(planner.last_states_valued(), 1 + preview_states + planner.last_futures() * candidates);
    } else {
      EXPECT_EQ(planner.last_futures(), 1) << "k = " << k;
      EXPECT_GT(planner.last_states_valued(), 1 + candidates) << "k = " << k << ": the preview's levels are played";
      EXPECT_LE(planner.last_states_valued(), 1 + preview_states) << "k = " << k;
    }
  }
}

TEST(ExpectimaxPlanner, ABeamKeepsTheBestActionsOfThePreviewAndValuesItsBestPath) {
  // Lookahead 3, depth 2, beam 2: after each candidate the first previewed block is placed by
  // both of its two actions of highest Q, and the second block's best Q after each is the leaf;
  // the value is the reward plus the better of the two paths. Beam 1 is the greedy path alone,
  // so a beam never values a candidate lower.
  const Bin bin{6, 6, 6};
  const Situation sit = situation(bin, 7, 4);
  const Block now = sit.blocks[0];
  const Block preview[2] = {Block{2, 2, 3}, Block{1, 3, 3}};  // sides ascending: six orientations
  const auto critic = varied_critic(11);
  ExpectimaxPlannerConfig c;
  c.lookahead = 3;
  c.depth = 2;
  c.candidates = 4;
  c.q_mix = 0.0f;
  c.symmetries = 1;
  const auto mask = feasibility_mask(sit.state, now, kNumOrientations);
  auto plan = [&](int beam) {
    c.beam = beam;
    auto planner = std::make_unique<ExpectimaxPlanner>(critic, c);
    planner->reset(bin, kNumOrientations);
    planner->preview(preview, 2);
    (void)planner->choose(sit.state, now, mask.data());
    return planner;
  };
  const auto greedy = plan(1), beam = plan(2);
  const auto& cands = beam->last_candidates();
  ASSERT_EQ(cands.size(), 4u);
  ASSERT_EQ(greedy->last_candidates(), cands);
  EXPECT_EQ(beam->last_states_valued(), 1 + 4 + 4 * 2) << "the decision, the first block per candidate, two leaves each";

  const double volume = bin.volume();
  const double reward = now.volume() / volume, gained = preview[0].volume() / volume;
  int beam_differs = 0;
  for (size_t k = 0; k < cands.size(); ++k) {
    const State s1 = after(sit.state, now, cands[k]);
    const auto m1 = feasibility_mask(s1, preview[0], kNumOrientations);
    const auto q1 = GREViTPolicy(critic).q_values(s1, preview[0], m1.data());
    std::vector<int> order;
    for (size_t a = 0; a < m1.size(); ++a)
      if (m1[a]) order.push_back(static_cast<int>(a));
    ASSERT_GE(order.size(), 2u);
    std::stable_sort(order.begin(), order.end(), [&](int x, int y) { return q1[static_cast<size_t>(x)] > q1[static_cast<size_t>(y)]; });
    double path[2];
    for (int j = 0; j < 2; ++j) {
      const double leaf = best_q(critic, after(s1, preview[0], order[static_cast<size_t>(j)]), preview[1], kNumOrientations);
      path[j] = reward + gained + std::max(leaf, 0.0);
    }
    EXPECT_NEAR(greedy->last_values()[k], path[0], 1e-5) << "candidate " << k;
    EXPECT_NEAR(beam->last_values()[k], std::max(path[0], path[1]), 1e-5) << "candidate " << k;
    EXPECT_GE(beam->last_values()[k], greedy->last_values()[k]);
    if (path[1] > path[0] + 1e-4) ++beam_differs;
  }
  EXPECT_GE(beam_differs, 1) << "no candidate's second path was better: the check would not discriminate";
}

TEST(ExpectimaxPlanner, QMixOneIsTheGreedyCritic) {
  const Bin bin{6, 6, 6};
  const auto critic = varied_critic(2);
  ExpectimaxPlannerConfig c;
  c.q_mix = 1.0f;
  c.symmetries = 1;
  for (uint64_t seed : {1u, 2u, 3u}) {
    const Situation sit = situation(bin, seed, 3);
    ExpectimaxPlanner planner(critic, c);
    planner.reset(bin, kNumOrientations);
    const auto mask = feasibility_mask(sit.state, sit.blocks[0], kNumOrientations);
    EXPECT_EQ(planner.choose(sit.state, sit.blocks[0], mask.data()),
              GREViTPolicy(critic).choose(sit.state, sit.blocks[0], mask.data()));
  }
}

TEST(ExpectimaxPlanner, SymmetryAveragedQOfTheEmptyBinIsTheSameForMirroredPlacements) {
  // On the empty square floor a placement and its image under a symmetry of the floor are the
  // same situation: with all eight symmetries averaged their Q agree; the plain critic's do not.
  const Bin bin{6, 6, 6};
  const auto critic = varied_critic(4);
  const State empty(bin);
  const Block b{2, 3, 2};
  const auto mask = feasibility_mask(empty, b, kNumOrientations);
  auto q_of_every_action = [&](int symmetries) {
    ExpectimaxPlannerConfig c;
    c.q_mix = 1.0f;
    c.symmetries = symmetries;
    c.candidates = bin.num_actions();
    ExpectimaxPlanner planner(critic, c);
    planner.reset(bin, kNumOrientations);
    (void)planner.choose(empty, b, mask.data());
    std::vector<float> q(static_cast<size_t>(bin.num_actions()), -1.0f);
    for (size_t k = 0; k < planner.last_candidates().size(); ++k)
      q[static_cast<size_t>(planner.last_candidates()[k])] = planner.last_q()[k];
    return q;
  };
  auto largest_gap = [&](const std::vector<float>& q) {
    double gap = 0;
    for (int a = 0; a < bin.num_actions(); ++a) {
      if (!mask[static_cast<size_t>(a)]) continue;
      for (Symmetry s : {Symmetry::mirror_x, Symmetry::rot90, Symmetry::anti_transpose}) {
        const int image = transform_action(bin, b, a, s, kNumOrientations);
        EXPECT_EQ(mask[static_cast<size_t>(image)], 1);
        gap = std::max(gap, std::abs(static_cast<double>(q[static_cast<size_t>(a)] - q[static_cast<size_t>(image)])));
      }
    }
    return gap;
  };
  EXPECT_LT(largest_gap(q_of_every_action(8)), 1e-5);
  EXPECT_GT(largest_gap(q_of_every_action(1)), 1e-4);
}

TEST(ExpectimaxPlanner, DecisionsDoNotDependOnTheThreadCount) {
  // A whole episode, once with one OpenMP thread and once with two: the same placements and the
  // same values at every step (the futures are hashed from the decision, not drawn from a stream
  // shared with the threads).
  const Bin bin{6, 6, 6};
  const auto critic = varied_critic(7);
  auto seq = generate_sequence(Dataset::Random, bin, 11);
  seq.resize(8);
  auto play = [&](int threads) {
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
    ExpectimaxPlannerConfig c;
    c.candidates = 4;
    c.futures = 6;
    c.depth = 2;
    ExpectimaxPlanner planner(critic, c);
    const EpisodeResult r = run_episode(planner, bin, seq);
    omp_set_num_threads(before);
    return r;
  };
  const EpisodeResult one = play(1), two = play(2);
  ASSERT_EQ(one.placements.size(), two.placements.size());
  ASSERT_GT(one.placements.size(), 4u);
  for (size_t i = 0; i < one.placements.size(); ++i) EXPECT_EQ(one.placements[i].action, two.placements[i].action);
  EXPECT_EQ(one.ratio, two.ratio);
  EXPECT_EQ(play(1).ratio, one.ratio);  // and the same again
}

TEST(ExpectimaxPlanner, BadSettingsAreRefusedWithTheirName) {
  const auto critic = varied_critic(1);
  auto refused = [&](ExpectimaxPlannerConfig c, const std::string& expected) {
    try {
      ExpectimaxPlanner planner(critic, c);
      ADD_FAILURE() << "accepted; expected an error with '" << expected << "'";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
    }
  };
  ExpectimaxPlannerConfig c;
  c.futures = 0;
  refused(c, "futures 0 must be >= 1");
  c = {};
  c.candidates = 0;
  refused(c, "candidates 0 must be >= 1");
  c = {};
  c.depth = 0;
  refused(c, "depth 0 is not in 1..64");
  c = {};
  c.lookahead = 65;
  refused(c, "lookahead 65 is not in 1..64");
  c = {};
  c.q_mix = 1.5f;
  refused(c, "Q mix");
  c = {};
  c.symmetries = 9;
  refused(c, "symmetries 9 is not in 1..8");
  c = {};
  c.leaf_symmetries = 0;
  refused(c, "leaf symmetries 0 is not in 1..8");
  c = {};
  c.beam = 0;
  refused(c, "beam 0 is not in 1..64");
  EXPECT_THROW(ExpectimaxPlanner(nullptr, ExpectimaxPlannerConfig{}), std::invalid_argument);
}

}  // namespace

namespace {

// The greedy critic of a model with NetworkConfig::symmetries > 1: its Q is the mean over the
// floor's symmetries, so it reads the same in every frame, which the plain critic does not.
TEST(SymmetricGreedy, ItsQIsTheSameInEveryFrameOfTheFloorAndItChoosesItsArgmax) {
  const auto plain = varied_critic(41);
  NetworkConfig c = plain->config();
  c.symmetries = 8;
  const std::shared_ptr<const GREViTNetwork> symmetric = with_config(*plain, c);
  const Bin bin{6, 6, 6};
  State s(bin);
  apply_placement(s, Dims{3, 2, 2}, 0, 0);
  apply_placement(s, Dims{2, 4, 1}, 4, 1);
  apply_placement(s, Dims{1, 1, 3}, 2, 5);
  const Block b{2, 3, 1};
  const auto mask = feasibility_mask(s, b, 6);
  GREViTPolicy sym_policy(symmetric, 6), plain_policy(plain, 6);
  const std::vector<float> q = sym_policy.q_values(s, b, mask.data());
  const std::vector<float> q_plain = plain_policy.q_values(s, b, mask.data());
  float plain_frame_gap = 0.0f, plain_vs_mean = 0.0f;
  for (const Symmetry g : all_symmetries()) {
    const State t = transform_state(s, g);
    const auto tm = feasibility_mask(t, b, 6);
    const std::vector<float> qt = sym_policy.q_values(t, b, tm.data());
    const std::vector<float> qt_plain = plain_policy.q_values(t, b, tm.data());
    for (size_t a = 0; a < mask.size(); ++a) {
      if (!mask[a]) continue;
      const size_t ta = static_cast<size_t>(transform_action(bin, b, static_cast<int>(a), g, 6));
      ASSERT_TRUE(tm[ta]) << symmetry_name(g) << " action " << a;
      ASSERT_NEAR(qt[ta], q[a], 1e-5f) << symmetry_name(g) << " action " << a;
      plain_frame_gap = std::max(plain_frame_gap, std::abs(qt_plain[ta] - q_plain[a]));
      plain_vs_mean = std::max(plain_vs_mean, std::abs(q_plain[a] - q[a]));
    }
  }
  EXPECT_GT(plain_frame_gap, 1e-3f);  // the network itself is not symmetric
  EXPECT_GT(plain_vs_mean, 1e-3f);
  // Its choice is the argmax of that mean (the lowest action among equals).
  size_t best = 0;
  for (size_t a = 0; a < mask.size(); ++a)
    if (mask[a] && (!mask[best] || q[a] > q[best])) best = a;
  EXPECT_EQ(sym_policy.choose(s, b, mask.data()), static_cast<int>(best));
  // One symmetry is the plain critic, bit for bit.
  const std::vector<float> one = symmetric_q_values(*plain, {&s}, {b}, {mask.data()}, 6, 1);
  for (size_t a = 0; a < mask.size(); ++a) {
    if (mask[a]) {
      ASSERT_EQ(one[a], q_plain[a]) << a;
    }
  }
  // The setting travels in the metadata, written only when not 1, and is bounded.
  expect_setting_travels(plain->config(), c, "symmetries", "8", {"0", "9", "x"});
}

}  // namespace

namespace {

TEST(SymmetricGreedy, BatchedEpisodesPlayAsThePolicyAlone) {
  // grevit eval's greedy path (for_each_greedy_episode, every sequence in lock-step) must make
  // the choices of GREViTPolicy played on each sequence alone, symmetric critic or not; two
  // orientations, so the axis-swapping symmetries turn the footprint by swapping o0 and o1.
  const auto plain = varied_critic(43);
  NetworkConfig c = plain->config();
  c.symmetries = 8;
  const std::shared_ptr<const GREViTNetwork> symmetric = with_config(*plain, c);
  const Bin bin{6, 6, 6};
  const int orientations = 2;
  std::vector<std::vector<Block>> sequences;
  tensor::Rng draw(5);
  for (int i = 0; i < 4; ++i) {
    std::vector<Block> seq;
    for (int k = 0; k < 30; ++k)
      seq.push_back(Block{1 + static_cast<int>(draw.below(3)), 1 + static_cast<int>(draw.below(3)), 1 + static_cast<int>(draw.below(3))});
    sequences.push_back(seq);
  }
  std::vector<std::vector<Placement>> played[2];
  int which = 0;
  for (const auto& net : {plain, symmetric}) {
    const std::vector<EpisodeResult> batched = run_greedy_episodes(*net, bin, sequences, orientations, 3);
    for (size_t i = 0; i < sequences.size(); ++i) {
      GREViTPolicy policy(net);
      policy.reset(bin, orientations);
      Environment env(bin, orientations);
      env.reset(sequences[i]);
      while (!env.done()) env.step(policy.choose(env.state(), env.current_block(), env.mask().data()));
      ASSERT_EQ(batched[i].placements, env.placements()) << "critic " << which << " sequence " << i;
      played[which].push_back(env.placements());
    }
    ++which;
  }
  EXPECT_NE(played[0], played[1]);  // the symmetric critic plays otherwise
}

}  // namespace
