// Environment, stability rule and feasibility mask tests (the mask against an independent brute force).
#include <gtest/gtest.h>

#include <random>

#include "bpp/environment.h"

using namespace grevit::bpp;

namespace {

// Heightmap helper: all cells `base`, then the listed cells set to `low`.
State make_state(Bin bin, int base, const std::vector<std::pair<int, int>>& low_cells, int low = 0) {
  State s(bin);
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, base);
  for (auto [x, y] : low_cells) s.set_height(x, y, low);
  return s;
}

}  // namespace

TEST(Stability, FullSupportIsFeasible) {
  const State s = make_state({6, 6, 6}, 1, {});
  const auto c = evaluate_placement(s, Dims{3, 2, 2}, 1, 1);
  EXPECT_TRUE(c.feasible);
  EXPECT_EQ(c.z, 1);
  EXPECT_EQ(c.supported, 6);
  EXPECT_EQ(c.corners, 4);
  EXPECT_DOUBLE_EQ(c.support, 1.0);
}

TEST(Stability, Condition1ExactlyPoint95IsRejected) {
  // 5x8 = 40 cells, two corners low: k = 2, s = 38/40 = 0.95 exactly -> rejected.
  const State s = make_state({16, 16, 16}, 1, {{0, 0}, {4, 7}});
  const auto c = evaluate_placement(s, Dims{5, 8, 1}, 0, 0);
  EXPECT_EQ(c.corners, 2);
  EXPECT_EQ(c.supported, 38);
  EXPECT_FALSE(c.stable);
  // 7x7 = 49 cells, two corners low: s = 47/49 > 0.95 with k = 2 -> accepted (condition 1 alone).
  const State s2 = make_state({16, 16, 16}, 1, {{0, 0}, {6, 6}});
  const auto c2 = evaluate_placement(s2, Dims{7, 7, 1}, 0, 0);
  EXPECT_EQ(c2.corners, 2);
  EXPECT_TRUE(c2.feasible);
  // 8x8 = 64 cells, four corners low (k = 0): 60/64 = 0.9375 -> rejected; 6x7 with 2 corners: 40/42 > .95.
  const State s3 = make_state({16, 16, 16}, 1, {{0, 0}, {7, 0}, {0, 7}, {7, 7}});
  EXPECT_FALSE(evaluate_placement(s3, Dims{8, 8, 1}, 0, 0).stable);
}

TEST(Stability, Condition2ThreeCornersAndPoint85) {
  // 4x5 = 20 cells; one corner + two interior cells low: k = 3, s = 17/20 = 0.85 exactly -> rejected.
  const State s = make_state({8, 8, 8}, 1, {{0, 0}, {1, 1}, {2, 2}});
  const auto c = evaluate_placement(s, Dims{4, 5, 1}, 0, 0);
  EXPECT_EQ(c.corners, 3);
  EXPECT_EQ(c.supported, 17);
  EXPECT_FALSE(c.stable);
  // one corner + one interior low: s = 18/20 = 0.9 > 0.85 with k = 3 -> accepted.
  const State s2 = make_state({8, 8, 8}, 1, {{0, 0}, {1, 1}});
  const auto c2 = evaluate_placement(s2, Dims{4, 5, 1}, 0, 0);
  EXPECT_EQ(c2.corners, 3);
  EXPECT_TRUE(c2.feasible);
  // 19 of 20 supported but the low cell is a corner: k = 3, s = 0.95 -> accepted by condition 2 only.
  const State s3 = make_state({8, 8, 8}, 1, {{3, 4}});
  const auto c3 = evaluate_placement(s3, Dims{4, 5, 1}, 0, 0);
  EXPECT_EQ(c3.corners, 3);
  EXPECT_TRUE(c3.stable);
  // two corners low with s = 0.9 (18/20): k = 2 -> rejected (needs > 0.95).
  const State s4 = make_state({8, 8, 8}, 1, {{0, 0}, {3, 4}});
  EXPECT_FALSE(evaluate_placement(s4, Dims{4, 5, 1}, 0, 0).stable);
}

TEST(Stability, Condition3FourCornersAndHalf) {
  // 4x4 = 16 cells, all 4 corners supported, 8 interior/edge cells low: s = 8/16 = 0.5 -> rejected.
  std::vector<std::pair<int, int>> low{{0, 1}, {0, 2}, {1, 0}, {1, 1}, {1, 2}, {1, 3}, {2, 1}, {2, 2}};
  const State s = make_state({8, 8, 8}, 1, low);
  const auto c = evaluate_placement(s, Dims{4, 4, 1}, 0, 0);
  EXPECT_EQ(c.corners, 4);
  EXPECT_EQ(c.supported, 8);
  EXPECT_FALSE(c.stable);
  // 7 low: s = 9/16 > 0.5 with k = 4 -> accepted.
  low.pop_back();
  const State s2 = make_state({8, 8, 8}, 1, low);
  const auto c2 = evaluate_placement(s2, Dims{4, 4, 1}, 0, 0);
  EXPECT_EQ(c2.supported, 9);
  EXPECT_TRUE(c2.feasible);
  // same 9/16 but one corner low (k = 3): needs > 0.85 -> rejected.
  std::vector<std::pair<int, int>> low3{{0, 0}, {0, 1}, {0, 2}, {1, 0}, {1, 1}, {1, 2}, {2, 1}};
  const State s3 = make_state({8, 8, 8}, 1, low3);
  const auto c3 = evaluate_placement(s3, Dims{4, 4, 1}, 0, 0);
  EXPECT_EQ(c3.corners, 3);
  EXPECT_FALSE(c3.stable);
}

TEST(Stability, RuleExactArithmetic) {
  EXPECT_FALSE(support_rule(19, 20, 2));  // 0.95 exactly
  EXPECT_TRUE(support_rule(39, 40, 0));   // 0.975
  EXPECT_TRUE(support_rule(19, 20, 3));   // 0.95 > 0.85 with 3 corners
  EXPECT_FALSE(support_rule(17, 20, 3));  // 0.85 exactly
  EXPECT_TRUE(support_rule(18, 20, 3));
  EXPECT_FALSE(support_rule(18, 20, 2));
  EXPECT_FALSE(support_rule(8, 16, 4));  // 0.5 exactly
  EXPECT_TRUE(support_rule(9, 16, 4));
  EXPECT_FALSE(support_rule(9, 16, 3));
}

TEST(Stability, WallsAndCeiling) {
  const State s(Bin{5, 6, 4});
  EXPECT_TRUE(evaluate_placement(s, Dims{2, 3, 4}, 3, 3).feasible);   // touches x and y walls, z+h == Z
  EXPECT_FALSE(evaluate_placement(s, Dims{2, 3, 1}, 4, 0).inside);    // x + w > X
  EXPECT_FALSE(evaluate_placement(s, Dims{2, 3, 1}, 0, 4).inside);    // y + l > Y
  EXPECT_FALSE(evaluate_placement(s, Dims{2, 3, 5}, 0, 0).feasible);  // z + h > Z
  State t = s;
  t.set_height(0, 0, 2);
  t.set_height(0, 1, 2);
  t.set_height(1, 0, 2);
  t.set_height(1, 1, 2);
  EXPECT_TRUE(evaluate_placement(t, Dims{2, 2, 2}, 0, 0).feasible);   // 2 + 2 == 4
  EXPECT_FALSE(evaluate_placement(t, Dims{2, 2, 3}, 0, 0).feasible);  // 2 + 3 > 4
}

TEST(Orientation, PairedConvention) {
  const Block b{2, 3, 4};
  EXPECT_EQ(oriented(b, 0), (Dims{2, 3, 4}));
  EXPECT_EQ(oriented(b, 1), (Dims{3, 2, 4}));
  EXPECT_EQ(oriented(b, 2), (Dims{2, 4, 3}));
  EXPECT_EQ(oriented(b, 3), (Dims{4, 2, 3}));
  EXPECT_EQ(oriented(b, 4), (Dims{3, 4, 2}));
  EXPECT_EQ(oriented(b, 5), (Dims{4, 3, 2}));
  for (int o = 0; o < 6; ++o) {  // o ^ 1 swaps the footprint, keeps the height
    EXPECT_EQ(oriented(b, o).w, oriented(b, o ^ 1).l);
    EXPECT_EQ(oriented(b, o).h, oriented(b, o ^ 1).h);
  }
}

TEST(Mask, DuplicateOrientationsOfEqualSidedBlocks) {
  const State s(Bin{6, 6, 6});
  auto count_orient = [&](const Block& b, int n) {
    const auto m = feasibility_mask(s, b, n);
    std::vector<int> per(6, 0);
    for (int a = 0; a < 216; ++a) per[static_cast<size_t>(a / 36)] += m[static_cast<size_t>(a)];
    return per;
  };
  EXPECT_EQ(count_orient({3, 3, 3}, 6), (std::vector<int>{16, 0, 0, 0, 0, 0}));
  EXPECT_EQ(count_orient({2, 2, 3}, 6), (std::vector<int>{25, 0, 20, 20, 0, 0}));  // o0, o2, o3 only
  EXPECT_EQ(count_orient({2, 2, 3}, 2), (std::vector<int>{25, 0, 0, 0, 0, 0}));
  EXPECT_EQ(count_orient({2, 3, 4}, 2), (std::vector<int>{20, 20, 0, 0, 0, 0}));
  // (2,3,3): o2 = o0, o3 = o1, o5 = o4.
  EXPECT_EQ(count_orient({2, 3, 3}, 6), (std::vector<int>{20, 20, 0, 0, 16, 0}));
  EXPECT_TRUE(orientation_offered({2, 3, 3}, 4, 6));
  EXPECT_FALSE(orientation_offered({2, 3, 3}, 5, 6));
  EXPECT_FALSE(orientation_offered({2, 3, 4}, 2, 2));
  // The bit sets per pattern of equal sides agree with comparing every lower orientation's triple.
  for (int a = 1; a <= 3; ++a)
    for (int b = 1; b <= 3; ++b)
      for (int c = 1; c <= 3; ++c)
        for (const int n : {1, 2, 6})
          for (int o = -1; o <= 6; ++o) {
            const Block blk{a, b, c};
            bool expected = o >= 0 && o < n && o < 6;
            for (int p = 0; expected && p < o; ++p) expected = !(oriented(blk, p) == oriented(blk, o));
            EXPECT_EQ(orientation_offered(blk, o, n), expected) << a << b << c << " o" << o << " of " << n;
          }
  // One orientation: the block as it arrives, o0 only.
  EXPECT_EQ(count_orient({2, 3, 4}, 1), (std::vector<int>{20, 0, 0, 0, 0, 0}));
  EXPECT_FALSE(orientation_offered({2, 3, 4}, 1, 1));
  EXPECT_NO_THROW(validate_orientations(1));
  EXPECT_THROW(validate_orientations(3), InputError);
  EXPECT_THROW(validate_orientations(0), InputError);
}

namespace {

// Brute-force reference, written independently of the library.
int bf_dims(const Block& b, int o, int which) {
  const int t[6][3] = {{b.x, b.y, b.z}, {b.y, b.x, b.z}, {b.x, b.z, b.y},
                       {b.z, b.x, b.y}, {b.y, b.z, b.x}, {b.z, b.y, b.x}};
  return t[o][which];
}

std::vector<uint8_t> brute_mask(const State& s, const Block& b, int n_orient, std::vector<int>* zs) {
  const int X = s.bin.X, Y = s.bin.Y, Z = s.bin.Z;
  std::vector<uint8_t> m(static_cast<size_t>(6 * X * Y), 0);
  if (zs) zs->assign(m.size(), 0);
  for (int o = 0; o < n_orient; ++o) {
    const int w = bf_dims(b, o, 0), l = bf_dims(b, o, 1), h = bf_dims(b, o, 2);
    bool dup = false;
    for (int p = 0; p < o; ++p)
      if (bf_dims(b, p, 0) == w && bf_dims(b, p, 1) == l && bf_dims(b, p, 2) == h) dup = true;
    if (dup) continue;
    for (int x = 0; x + w <= X; ++x) {
      for (int y = 0; y + l <= Y; ++y) {
        int z = -1;
        for (int i = 0; i < w; ++i)
          for (int j = 0; j < l; ++j) z = std::max(z, s.height(x + i, y + j));
        if (zs) (*zs)[static_cast<size_t>(o * X * Y + x * Y + y)] = z;
        if (z + h > Z) continue;
        int eq = 0;
        for (int i = 0; i < w; ++i)
          for (int j = 0; j < l; ++j) eq += s.height(x + i, y + j) == z;
        const int k = (s.height(x, y) == z) + (s.height(x + w - 1, y) == z) + (s.height(x, y + l - 1) == z) +
                      (s.height(x + w - 1, y + l - 1) == z);
        const double sup = static_cast<double>(eq) / (w * l);
        const bool ok = sup > 0.95 || (k >= 3 && sup > 0.85) || (k == 4 && sup > 0.50);
        m[static_cast<size_t>(o * X * Y + x * Y + y)] = ok;
      }
    }
  }
  return m;
}

}  // namespace

TEST(Mask, MatchesBruteForceOnRandomStates) {
  std::mt19937 rng(12345);
  int states = 0, feasible_total = 0;
  int wide_states = 0;
  for (int episode = 0; episode < 360; ++episode) {
    // The last 60 episodes: bins up to 32 wide and blocks up to 14 (footprints over 120 cells),
    // where the scan goes one position at a time instead of a row of lanes.
    const bool wide = episode >= 300;
    const int side = wide ? 21 : 12, base = wide ? 12 : 4;
    const Bin bin{base + static_cast<int>(rng() % side), base + static_cast<int>(rng() % side),
                  4 + static_cast<int>(rng() % 12)};
    const int n_orient = (episode % 3 == 0) ? 2 : 6;
    const int smax = 1 + static_cast<int>(rng() % (wide ? 14 : 6));
    Environment env(bin, n_orient);
    std::vector<Block> seq;
    for (int i = 0; i < 200; ++i) {
      seq.push_back({1 + static_cast<int>(rng() % static_cast<unsigned>(smax)),
                     1 + static_cast<int>(rng() % static_cast<unsigned>(smax)),
                     1 + static_cast<int>(rng() % static_cast<unsigned>(smax))});
    }
    env.reset(seq);
    while (true) {
      if (env.step_index() >= seq.size()) break;
      const Block& b = env.current_block();
      std::vector<int> zs;
      const auto ref = brute_mask(env.state(), b, n_orient, &zs);
      std::vector<uint8_t> got(ref.size()), z_out(ref.size());
      const int n = feasibility_mask(env.state(), b, n_orient, got.data(), z_out.data());
      ASSERT_EQ(got, ref) << "bin " << to_string(bin) << " block " << b.x << "x" << b.y << "x" << b.z << " step "
                          << env.step_index();
      int cnt = 0;
      for (size_t a = 0; a < ref.size(); ++a) {
        cnt += ref[a];
        const Action act = decode_action(bin, static_cast<int>(a));
        if (ref[a]) {
          ASSERT_EQ(z_out[a], zs[a]);
          ASSERT_TRUE(evaluate_placement(env.state(), b, act.o, act.x, act.y).feasible);
        }
        // The one-placement check decides as the scan, and gives the resting height.
        if (orientation_offered(b, act.o, n_orient)) {
          const int z = feasible_resting_height(env.state(), oriented(b, act.o), act.x, act.y);
          ASSERT_EQ(z >= 0, ref[a] == 1) << "action " << a << " bin " << to_string(bin);
          if (z >= 0) {
            ASSERT_EQ(z, zs[a]);
          }
        }
      }
      ASSERT_EQ(n, cnt);
      ASSERT_EQ(env.mask(), ref);
      // The first-only scan returns the first allowed action in its order: o ascending, then x and
      // y descending (from the bin's far corner).
      int first = -1;
      for (int o = 0; o < 6 && first < 0; ++o)
        for (int x = bin.X - 1; x >= 0 && first < 0; --x)
          for (int y = bin.Y - 1; y >= 0 && first < 0; --y)
            if (ref[static_cast<size_t>(encode_action(bin, o, x, y))]) first = encode_action(bin, o, x, y);
      ASSERT_EQ(first_feasible_action(env.state(), b, n_orient), first);
      ++states;
      wide_states += bin.Y > 16;
      feasible_total += cnt;
      if (env.done()) break;
      // random feasible action
      std::vector<int> acts;
      for (size_t a = 0; a < ref.size(); ++a)
        if (ref[a]) acts.push_back(static_cast<int>(a));
      env.step(acts[rng() % acts.size()]);
    }
  }
  EXPECT_GT(states, 1000);
  EXPECT_GT(wide_states, 200);
  EXPECT_GT(feasible_total, 10000);
}

// first_feasible_action returns an action the mask allows, or -1 exactly when the mask is
// empty; an on-demand environment reused over many episodes ends every episode where the eager
// mask ends it (blocks of few sizes, most episodes ended by a block that fits nowhere).
TEST(Mask, FirstFeasibleActionAndOnDemandEndsAgreeWithTheMask) {
  std::mt19937 rng(4242);
  for (const int n_orient : {1, 2, 6}) {
    const Bin bin{6 + static_cast<int>(rng() % 6), 6 + static_cast<int>(rng() % 6), 5 + static_cast<int>(rng() % 6)};
    Environment eager(bin, n_orient), lazy(bin, n_orient);
    lazy.set_mask_on_demand(true);
    int checked = 0, ends = 0;
    for (int episode = 0; episode < 200; ++episode) {
      std::vector<Block> seq;
      for (int i = 0; i < 80; ++i)
        seq.push_back({2 + static_cast<int>(rng() % 3), 2 + static_cast<int>(rng() % 3), 1 + static_cast<int>(rng() % 4)});
      eager.reset(seq);
      lazy.reset(seq);
      while (true) {
        ASSERT_EQ(lazy.done(), eager.done()) << "episode " << episode << " step " << eager.step_index();
        if (eager.done()) break;
        const Block& b = eager.current_block();
        const int first = first_feasible_action(eager.state(), b, n_orient);
        if (eager.num_feasible() == 0) {
          EXPECT_EQ(first, -1);
        } else {
          ASSERT_GE(first, 0);
          EXPECT_EQ(eager.mask()[static_cast<size_t>(first)], 1) << "action " << first;
        }
        ++checked;
        std::vector<int> acts;
        for (int a = 0; a < eager.num_actions(); ++a)
          if (eager.mask()[static_cast<size_t>(a)]) acts.push_back(a);
        const int a = acts[rng() % acts.size()];
        eager.step(a);
        lazy.step(a);
      }
      ends += eager.step_index() < seq.size();
    }
    EXPECT_GT(checked, 500);
    EXPECT_GT(ends, 100);  // most episodes end by a block that fits nowhere
  }
}

// A mask computed on demand changes nothing but when it is computed: two environments, one on
// demand, stepped with the same actions on random bins (2 and 6 orientations) agree on done(),
// the mask and every action's feasibility at every step, and refuse the same infeasible actions.
TEST(Mask, OnDemandMaskDecidesAsTheEagerOne) {
  std::mt19937 rng(777);
  int states = 0, ended_by_fit = 0;
  for (int episode = 0; episode < 300; ++episode) {
    const Bin bin{3 + static_cast<int>(rng() % 10), 3 + static_cast<int>(rng() % 10), 3 + static_cast<int>(rng() % 10)};
    const int n_orient = (episode % 3 == 0) ? 2 : (episode % 3 == 1 ? 1 : 6);
    std::vector<Block> seq;
    for (int i = 0; i < 100; ++i)
      seq.push_back({1 + static_cast<int>(rng() % 5), 1 + static_cast<int>(rng() % 5), 1 + static_cast<int>(rng() % 5)});
    Environment eager(bin, n_orient), lazy(bin, n_orient);
    lazy.set_mask_on_demand(true);
    eager.reset(seq);
    lazy.reset(seq);
    while (true) {
      ASSERT_EQ(lazy.done(), eager.done()) << "step " << eager.step_index();
      ASSERT_EQ(any_feasible_action(eager.state(), seq[std::min(eager.step_index(), seq.size() - 1)], n_orient),
                eager.step_index() < seq.size() && eager.num_feasible() > 0);
      if (eager.done()) {
        ended_by_fit += eager.step_index() < seq.size();
        break;
      }
      // Every action's feasibility, asked before the mask exists (one placement each).
      Environment probe(bin, n_orient);
      probe.set_mask_on_demand(true);
      probe.reset(std::vector<Block>(seq.begin(), seq.end()));
      for (const Placement& p : eager.placements()) probe.step(p.action);
      for (int a = 0; a < eager.num_actions(); ++a)
        ASSERT_EQ(probe.action_feasible(a), eager.mask()[static_cast<size_t>(a)] != 0) << "action " << a;
      const int infeasible = [&] {
        for (int a = 0; a < eager.num_actions(); ++a)
          if (!eager.mask()[static_cast<size_t>(a)]) return a;
        return -1;
      }();
      if (infeasible >= 0) {
        EXPECT_THROW(probe.step(infeasible), std::invalid_argument);
      }
      std::vector<int> acts;
      for (int a = 0; a < eager.num_actions(); ++a)
        if (eager.mask()[static_cast<size_t>(a)]) acts.push_back(a);
      const int a = acts[rng() % acts.size()];
      if (episode % 2) {  // half the episodes read the mask
        ASSERT_EQ(lazy.mask(), eager.mask());
      }
      ASSERT_DOUBLE_EQ(lazy.step(a), eager.step(a));
      ++states;
    }
    EXPECT_EQ(lazy.placements(), eager.placements());
    EXPECT_EQ(lazy.num_feasible(), 0);
  }
  EXPECT_GT(states, 1000);
  EXPECT_GT(ended_by_fit, 100);
}

TEST(EnvironmentTest, StepRewardRatioHistoryDone) {
  Environment env(Bin{4, 4, 4});
  env.reset({{2, 2, 2}, {4, 4, 4}, {2, 2, 2}});
  EXPECT_FALSE(env.done());
  EXPECT_EQ(env.num_actions(), 96);
  const double r = env.step(encode_action(env.bin(), 0, 2, 2));
  EXPECT_DOUBLE_EQ(r, 8.0 / 64.0);
  EXPECT_EQ(env.placements().size(), 1u);
  EXPECT_EQ(env.placements()[0], (Placement{2, 2, 0, 2, 2, 2, 0, encode_action(env.bin(), 0, 2, 2)}));
  EXPECT_EQ(env.state().height(2, 2), 2);
  EXPECT_EQ(env.state().height(1, 1), 0);
  // 4x4x4 block no longer fits: episode over although blocks remain.
  EXPECT_TRUE(env.done());
  EXPECT_EQ(env.num_feasible(), 0);
  EXPECT_DOUBLE_EQ(env.ratio(), 8.0 / 64.0);
  EXPECT_THROW(env.step(0), std::logic_error);
  // Exhausting the sequence ends it too.
  env.reset({{2, 2, 2}});
  env.step(0);
  EXPECT_TRUE(env.done());
  // Infeasible action rejected.
  env.reset({{2, 2, 2}});
  EXPECT_THROW(env.step(encode_action(env.bin(), 0, 3, 3)), std::invalid_argument);
  EXPECT_THROW(env.step(-1), std::invalid_argument);
}

TEST(EnvironmentTest, ActionEncoding) {
  const Bin bin{7, 5, 9};
  for (int a = 0; a < bin.num_actions(); ++a) {
    const Action d = decode_action(bin, a);
    EXPECT_EQ(encode_action(bin, d.o, d.x, d.y), a);
    EXPECT_EQ(a, d.o * 35 + d.x * 5 + d.y);
  }
}

TEST(EnvironmentTest, StateIsSmallValueType) {
  EXPECT_LE(sizeof(State), 1300u);  // a 32 x 32 heightmap inline, the pct rule's (empty) vectors
  State a(Bin{3, 3, 3});
  State b = a;
  b.set_height(1, 1, 2);
  EXPECT_EQ(a.height(1, 1), 0);
  EXPECT_EQ(b.height_sum(), 2);
  // A large bin's heightmap lives on the heap; copies are still independent values.
  State c(Bin{100, 100, 255});
  c.set_height(99, 99, 7);
  State d = c;
  d.set_height(99, 99, 9);
  EXPECT_EQ(c.height(99, 99), 7);
  EXPECT_EQ(d.height(99, 99), 9);
  EXPECT_EQ(d.height_sum(), 9);
  EXPECT_FALSE(c == d);
  d = c;
  EXPECT_TRUE(c == d);
}

TEST(EnvironmentTest, BadBinsAreRejected) {
  EXPECT_THROW(State(Bin{0, 10, 10}), InputError);
  EXPECT_THROW(State(Bin{10, 101, 10}), InputError);
  EXPECT_NO_THROW(State(Bin{100, 100, 255}));
  try {
    validate_bin(Bin{10, 10, 256});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("Z = 256"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("1..255"), std::string::npos);
  }
  try {
    validate_bin(Bin{101, 10, 10});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("X = 101"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("1..100"), std::string::npos);
  }
  EXPECT_EQ(parse_bin("10,9,8"), (Bin{10, 9, 8}));
  for (const char* bad : {"10,10", "10,10,10,10", "a,b,c", "10,,10", "-1,10,10", "0,10,10", "10,101,10", "10,10,256", ""}) {
    EXPECT_THROW(parse_bin(bad), InputError) << bad;
  }
  try {
    parse_bin("10,10");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'10,10'"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("X,Y,Z"), std::string::npos);
  }
  EXPECT_THROW(Environment(Bin{10, 10, 10}, 3), InputError);
}

// keep_flush_actions keeps a placement exactly when the block touches a wall or a taller column
// along x and along y; compared here with a direct reading of that rule on random heightmaps.
TEST(FlushActions, KeepsThePlacementsTouchingSomethingAlongXAndAlongY) {
  const Bin bin{12, 9, 12};
  std::mt19937 gen(5);
  int flush_cases = 0;
  for (int trial = 0; trial < 20; ++trial) {
    State s(bin);
    for (int x = 0; x < bin.X; ++x)
      for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, static_cast<int>(gen() % 4) * (trial % 2 == 0 ? 1 : 2));
    const Block block{2 + static_cast<int>(gen() % 3), 1 + static_cast<int>(gen() % 4), 2};
    std::vector<uint8_t> mask = feasibility_mask(s, block, 6);
    const std::vector<uint8_t> feasible = mask;
    const int kept = keep_flush_actions(s, block, mask.data());
    std::vector<uint8_t> expected(feasible.size(), 0);
    int expected_kept = 0, feasible_count = 0;
    for (int a = 0; a < bin.num_actions(); ++a) {
      if (!feasible[static_cast<size_t>(a)]) continue;
      ++feasible_count;
      const Action act = decode_action(bin, a);
      const Dims d = oriented(block, act.o);
      int z = 0;
      for (int i = act.x; i < act.x + d.w; ++i)
        for (int j = act.y; j < act.y + d.l; ++j) z = std::max(z, s.height(i, j));
      const auto above = [&](int i, int j) { return i >= 0 && i < bin.X && j >= 0 && j < bin.Y && s.height(i, j) > z; };
      bool x_side = act.x == 0 || act.x + d.w == bin.X, y_side = act.y == 0 || act.y + d.l == bin.Y;
      for (int j = act.y; j < act.y + d.l; ++j) x_side = x_side || above(act.x - 1, j) || above(act.x + d.w, j);
      for (int i = act.x; i < act.x + d.w; ++i) y_side = y_side || above(i, act.y - 1) || above(i, act.y + d.l);
      if (x_side && y_side) {
        expected[static_cast<size_t>(a)] = 1;
        ++expected_kept;
      }
    }
    if (expected_kept == 0) {  // nothing flush: the feasible mask as it was
      EXPECT_EQ(mask, feasible) << "trial " << trial;
      EXPECT_EQ(kept, feasible_count);
    } else {
      EXPECT_EQ(mask, expected) << "trial " << trial;
      EXPECT_EQ(kept, expected_kept);
    }
    flush_cases += expected_kept > 0 ? 1 : 0;
  }
  EXPECT_GE(flush_cases, 8);  // the rule was exercised, not only the fallback (11 of 20 here)
}

TEST(FlushActions, AnEmptyFloorKeepsItsCornersAndWallsOnly) {
  const Bin bin{10, 10, 10};
  const State s(bin);
  const Block block{2, 3, 2};
  std::vector<uint8_t> mask = feasibility_mask(s, block, 1);  // o0 only: 2 x 3 footprint
  keep_flush_actions(s, block, mask.data());
  // Flush along x: x = 0 or x = 8; along y: y = 0 or y = 7. So the four corners.
  int kept = 0;
  for (int a = 0; a < bin.num_actions(); ++a) kept += mask[static_cast<size_t>(a)];
  EXPECT_EQ(kept, 4);
  for (const auto& [x, y] : std::vector<std::pair<int, int>>{{0, 0}, {0, 7}, {8, 0}, {8, 7}})
    EXPECT_EQ(mask[static_cast<size_t>(encode_action(bin, 0, x, y))], 1) << x << "," << y;
  // A block beside a tall column is flush against it along x (and against the wall along y).
  State tower(bin);
  tower.set_height(5, 0, 6);
  std::vector<uint8_t> m2 = feasibility_mask(tower, block, 1);
  keep_flush_actions(tower, block, m2.data());
  EXPECT_EQ(m2[static_cast<size_t>(encode_action(bin, 0, 3, 0))], 1);  // x 3..4, touching x = 5
  EXPECT_EQ(m2[static_cast<size_t>(encode_action(bin, 0, 6, 0))], 1);  // x 6..7, touching x = 5
  EXPECT_EQ(m2[static_cast<size_t>(encode_action(bin, 0, 2, 0))], 0);  // a cell away from it
  // Nothing flush (an impossible case for a feasible mask on a real floor, made by hand): the
  // mask stays as it was.
  std::vector<uint8_t> only_middle(static_cast<size_t>(bin.num_actions()), 0);
  only_middle[static_cast<size_t>(encode_action(bin, 0, 4, 3))] = 1;
  EXPECT_EQ(keep_flush_actions(s, block, only_middle.data()), 1);
  EXPECT_EQ(only_middle[static_cast<size_t>(encode_action(bin, 0, 4, 3))], 1);
}
