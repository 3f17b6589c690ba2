// Heuristics on hand-made states.
#include <gtest/gtest.h>

#include <algorithm>

#include "bpp/heuristics.h"
#include "bpp/sequences.h"

using namespace grevit::bpp;

namespace {

State flat(Bin bin, int h) {
  State s(bin);
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, h);
  return s;
}

int choose(PlacementPolicy& p, const State& s, const Block& b, int n_orient) {
  const auto m = feasibility_mask(s, b, n_orient);
  p.reset(s.bin, n_orient);
  const int a = p.choose(s, b, m.data());
  EXPECT_TRUE(a >= 0 && m[static_cast<size_t>(a)]) << p.name() << " chose " << a;
  return a;
}

}  // namespace

TEST(Heuristics, HMAvoidsVoidsDBLGoesLowest) {
  // Bin 5x5x5 at height 1 with a one-cell pit at (1,1). Block 3x3x1 (one distinct orientation in
  // two-orientation mode). Footprints covering the pit are feasible (8/9 supported, >= 3 corners) but
  // leave a void: HM picks the first void-free one by x + y, (0,2) (action 2, before (2,0) = 10); DBL
  // sees z = 1 everywhere and takes x + y = 0: (0,0), action 0.
  State s = flat({5, 5, 5}, 1);
  s.set_height(1, 1, 0);
  HeightmapMinimization hm;
  DeepestBottomLeft dbl;
  EXPECT_EQ(choose(hm, s, {3, 3, 1}, 2), 2);
  EXPECT_EQ(choose(dbl, s, {3, 3, 1}, 2), 0);
}

TEST(Heuristics, DBLPrefersLowestZHMBreaksTiesByXPlusY) {
  // Bin 4x4x4 at height 2 with a 2x2 pit (height 0) at (2,2). Block 2x2x1: every full-support
  // placement increases the heightmap by 4, so HM takes x + y = 0; DBL drops into the pit.
  State s = flat({4, 4, 4}, 2);
  for (int x = 2; x < 4; ++x)
    for (int y = 2; y < 4; ++y) s.set_height(x, y, 0);
  HeightmapMinimization hm;
  DeepestBottomLeft dbl;
  EXPECT_EQ(choose(hm, s, {2, 2, 1}, 2), 0);
  EXPECT_EQ(choose(dbl, s, {2, 2, 1}, 2), encode_action(s.bin, 0, 2, 2));
}

TEST(Heuristics, HMTieBreakIsLowerActionIndex) {
  // Empty bin, block 2x3x1 (2 orientations): o0 at (0,0) and o1 at (0,0) tie on increase and x + y.
  const State s(Bin{6, 6, 6});
  HeightmapMinimization hm;
  EXPECT_EQ(choose(hm, s, {2, 3, 1}, 2), 0);
  EXPECT_EQ(choose(hm, s, {2, 3, 4}, 6), 0);
}

TEST(Heuristics, CornerPointsOfTheStaircase) {
  State s(Bin{6, 6, 6});
  CornerPoints cp;
  EXPECT_EQ(choose(cp, s, {2, 2, 2}, 6), 0);  // empty bin: only (0,0)
  // A 2x2x2 block at the origin: level-0 corners (2,0) and (0,2) (x + y tie -> lower index (0,2)).
  for (int x = 0; x < 2; ++x)
    for (int y = 0; y < 2; ++y) s.set_height(x, y, 2);
  EXPECT_EQ(choose(cp, s, {2, 2, 2}, 6), encode_action(s.bin, 0, 0, 2));
  // Lowest resting z first: raise the cells (0..1, 2..3) to 1 and the block dropped at (0,2) rests
  // at 1, so CP takes (2,0), which rests on the floor (candidates (2,0), (0,4), (0,2), (0,0)).
  State u = s;
  for (int x = 0; x < 2; ++x)
    for (int y = 2; y < 4; ++y) u.set_height(x, y, 1);
  EXPECT_EQ(choose(cp, u, {2, 2, 2}, 6), encode_action(u.bin, 0, 2, 0));
  // One cell of height 1 at the far corner (5,5): every cell is "behind" it, so level 0 has no
  // corner point (Martello's staircase envelope). Level 1's only corner point is (0,0); the block
  // is dropped there and rests on the floor.
  State t(Bin{6, 6, 6});
  t.set_height(5, 5, 1);
  EXPECT_EQ(choose(cp, t, {2, 2, 2}, 6), 0);
}

TEST(Heuristics, CandidateHeuristicsCloseTheBinWhenNoCandidateFits) {
  // A full column at the far corner (3,3) of a 4x4x4 bin hides every floor cell behind it at level
  // 0, and level 4 is the ceiling: CP has no candidate although a 1x1x1 block fits on the floor.
  State s(Bin{4, 4, 4});
  s.set_height(3, 3, 4);
  const Block b{1, 1, 1};
  const auto m = feasibility_mask(s, b, 6);
  ASSERT_GT(std::count(m.begin(), m.end(), 1), 0);
  CornerPoints cp;
  cp.reset(s.bin, 6);
  EXPECT_EQ(cp.choose(s, b, m.data()), kNoPlacement);
  // EP and EMS with an empty candidate list (every point / space used up) close the bin too.
  ExtremePoints ep;
  ep.reset(s.bin, 6);
  ep.observe(s, Placement{0, 0, 0, 4, 4, 4, 0, 0});  // a placement covering the whole bin
  EXPECT_TRUE(ep.points().empty());
  EXPECT_EQ(ep.choose(s, b, m.data()), kNoPlacement);
  EmptyMaximalSpaces ems;
  ems.reset(s.bin, 6);
  ems.observe(s, Placement{0, 0, 0, 4, 4, 4, 0, 0});
  EXPECT_TRUE(ems.spaces().empty());
  EXPECT_EQ(ems.choose(s, b, m.data()), kNoPlacement);
}

TEST(Heuristics, RunEpisodePreviewsTheNextBlocksToALookaheadPolicy) {
  // A policy with lookahead 3 records how many blocks it was shown before each decision.
  struct Recorder : PlacementPolicy {
    std::vector<std::vector<Block>> seen;
    std::string name() const override { return "recorder"; }
    int lookahead() const override { return 3; }
    void preview(const Block* upcoming, size_t count) override { seen.emplace_back(upcoming, upcoming + count); }
    int choose(const State& s, const Block&, const uint8_t* mask) override {
      for (int a = 0; a < s.bin.num_actions(); ++a)
        if (mask[a]) return a;
      return kNoPlacement;
    }
  } policy;
  const std::vector<Block> seq{{1, 1, 1}, {2, 1, 1}, {3, 1, 1}, {1, 2, 1}};
  const auto r = run_episode(policy, Bin{6, 6, 6}, seq);
  ASSERT_EQ(r.placements.size(), 4u);
  ASSERT_EQ(policy.seen.size(), 4u);
  EXPECT_EQ(policy.seen[0], (std::vector<Block>{seq[1], seq[2]}));
  EXPECT_EQ(policy.seen[1], (std::vector<Block>{seq[2], seq[3]}));
  EXPECT_EQ(policy.seen[2], (std::vector<Block>{seq[3]}));
  EXPECT_TRUE(policy.seen[3].empty());
}

TEST(Heuristics, RunEpisodeEndsWhenThePolicyClosesTheBin) {
  // A policy that places two blocks at the first feasible action and then closes the bin.
  struct TwoThenClose : PlacementPolicy {
    int placed = 0;
    std::string name() const override { return "two-then-close"; }
    void reset(const Bin&, int) override { placed = 0; }
    int choose(const State& s, const Block&, const uint8_t* mask) override {
      if (placed == 2) return kNoPlacement;
      ++placed;
      for (int a = 0; a < s.bin.num_actions(); ++a)
        if (mask[a]) return a;
      return kNoPlacement;
    }
  } policy;
  const Bin bin{6, 6, 6};
  const std::vector<Block> seq{{1, 1, 1}, {2, 1, 1}, {3, 1, 1}, {1, 1, 1}};
  const auto r = run_episode(policy, bin, seq);
  ASSERT_EQ(r.placements.size(), 2u);
  EXPECT_DOUBLE_EQ(r.ratio, 3.0 / 216.0);
}

TEST(Heuristics, ExtremePointsProjection) {
  ExtremePoints ep;
  ep.reset(Bin{6, 6, 6}, 6);
  Environment env(Bin{6, 6, 6});
  env.reset({{2, 2, 2}, {2, 2, 2}});
  env.step(0);
  ep.observe(env.state(), env.placements().back());
  using P = ExtremePoints::Point;
  const std::vector<P> expect{{2, 0, 0}, {0, 2, 0}, {0, 0, 2}};
  EXPECT_EQ(ep.points(), expect);
  // Second block: all three tie on merit 10; lowest z then x + y tie, then the lower action: (0,2).
  const int a = ep.choose(env.state(), env.current_block(), env.mask().data());
  EXPECT_EQ(a, encode_action(env.bin(), 0, 0, 2));
  // Projection along -y stops at a higher column: a 1x1x1 at (3,3) beside a wall of height 3 at y=1.
  ExtremePoints ep2;
  ep2.reset(Bin{6, 6, 6}, 6);
  State s(Bin{6, 6, 6});
  for (int x = 0; x < 6; ++x) s.set_height(x, 1, 3);
  s.set_height(3, 3, 1);
  Placement p{3, 3, 0, 1, 1, 1, 0, 0};
  ep2.observe(s, p);
  // (4,3,0) slides along -y at level 0 over (4,2) (height 0) and stops before (4,1) (height 3).
  const auto& pts = ep2.points();
  EXPECT_NE(std::find(pts.begin(), pts.end(), P{4, 2, 0}), pts.end());
  EXPECT_NE(std::find(pts.begin(), pts.end(), P{4, 3, 0}), pts.end());
}

TEST(Heuristics, EmptyMaximalSpacesSplit) {
  EmptyMaximalSpaces ems;
  ems.reset(Bin{6, 6, 6}, 6);
  Environment env(Bin{6, 6, 6});
  env.reset({{2, 2, 2}, {1, 1, 1}});
  EXPECT_EQ(ems.choose(env.state(), env.current_block(), env.mask().data()), 0);
  env.step(0);
  ems.observe(env.state(), env.placements().back());
  using S = EmptyMaximalSpaces::Space;
  const std::vector<S> expect{{2, 0, 0, 6, 6, 6}, {0, 2, 0, 6, 6, 6}, {0, 0, 2, 6, 6, 6}};
  EXPECT_EQ(ems.spaces(), expect);
  // All three spaces have volume 144; lower z1 first, then x1 + y1 tie, then smaller x1: (0,2,0).
  EXPECT_EQ(ems.choose(env.state(), env.current_block(), env.mask().data()), encode_action(env.bin(), 0, 0, 2));
}

TEST(Heuristics, PctReadingScansOnlyTheArrivalExtents) {
  // Bin 6x6x6 at height 2 with a trench of height 0 along x = 5. Block (3, 1, 2) arrives with
  // a = 3 along x. dbl-full drops o1 = (1, 3, 2) into the trench at (5, 0) (z = 0; o1 before o4 =
  // (1, 2, 3) at the same x + y by action index). PCT's dbl scans x only up to X - a = 3, never
  // sees the trench, and takes z = 2 at (0, 0) in o0.
  State s = flat({6, 6, 6}, 2);
  for (int y = 0; y < 6; ++y) s.set_height(5, y, 0);
  DeepestBottomLeft pct(true), full(false);
  EXPECT_EQ(full.name(), "dbl-full");
  EXPECT_EQ(choose(full, s, {3, 1, 2}, 6), encode_action(s.bin, 1, 5, 0));
  EXPECT_EQ(choose(pct, s, {3, 1, 2}, 6), encode_action(s.bin, 0, 0, 0));
  // Arriving as (1, 3, 2) instead, x = 5 is in range: both readings use the trench.
  EXPECT_EQ(choose(pct, s, {1, 3, 2}, 6), encode_action(s.bin, 0, 5, 0));
  // A block whose arrival extents leave no position in range falls back to the full reading
  // (PCT would end the episode).
  const State narrow(Bin{3, 6, 6});
  HeightmapMinimization hm(true), hm_full(false);
  EXPECT_EQ(choose(hm, narrow, {4, 1, 1}, 6), choose(hm_full, narrow, {4, 1, 1}, 6));
}

TEST(Heuristics, PctTieOrderPutsSmallerXBeforeOrientation) {
  // A checkerboard floor of heights 1 and 2 (every 2-cell footprint on it leaves a void) with two
  // 2-cell pits: o0 (2x1 footprint) at (2, 0) and o1 (1x2) at (0, 2) are the only placements that
  // add just the block's volume. Block (2, 1, 1).
  State s(Bin{6, 6, 6});
  for (int x = 0; x < 6; ++x)
    for (int y = 0; y < 6; ++y) s.set_height(x, y, 1 + (x + y) % 2);
  s.set_height(2, 0, 0);
  s.set_height(3, 0, 0);  // o0 at (2, 0) fills these two cells
  s.set_height(0, 2, 0);
  s.set_height(0, 3, 0);  // o1 at (0, 2) fills these two
  HeightmapMinimization pct(true), full(false);
  // Both increase the heightmap by exactly the volume (2) at x + y = 2; the full reading takes the
  // lower action index (o0 at (2, 0)), PCT's loops the smaller x (o1 at (0, 2)).
  EXPECT_EQ(choose(full, s, {2, 1, 1}, 2), encode_action(s.bin, 0, 2, 0));
  EXPECT_EQ(choose(pct, s, {2, 1, 1}, 2), encode_action(s.bin, 1, 0, 2));
}

TEST(Heuristics, AllProduceValidEpisodesAndFactoryErrors) {
  const Bin bin{10, 10, 10};
  for (const auto& name : heuristic_names()) {
    auto p = make_heuristic(name);
    EXPECT_EQ(p->name(), name);
    for (Dataset d : {Dataset::Random, Dataset::Cut1, Dataset::Cut2}) {
      for (uint64_t seed = 0; seed < 5; ++seed) {
        const auto r = run_episode(*p, bin, generate_sequence(d, bin, seed));
        // CP / EP / EMS may close the bin early (their candidates fail), HM and DBL may not.
        const bool candidates_only = name == "cp" || name == "ep" || name == "ems";
        EXPECT_GT(r.ratio, candidates_only ? 0.05 : 0.2) << name;
        EXPECT_LE(r.ratio, 1.0);
        const auto again = run_episode(*p, bin, generate_sequence(d, bin, seed));  // deterministic
        EXPECT_EQ(again.ratio, r.ratio);
        EXPECT_EQ(again.placements, r.placements);
      }
    }
  }
  try {
    make_heuristic("best");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'best'"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("cp, ep, ems, hm, dbl"), std::string::npos);
  }
}
