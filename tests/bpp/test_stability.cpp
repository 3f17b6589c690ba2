// The stability rules as a unit (bpp/stability.h): PCT's stacking tree against hand-built towers,
// its load arithmetic against numpy's least squares, and every rule's mask against a brute-force
// check of each placement.
#include <gtest/gtest.h>

#include <random>

#include "bpp/environment.h"
#include "bpp/heuristics.h"
#include "bpp/policy.h"

namespace grevit::bpp {
namespace {

Bin pct_bin(int X, int Y, int Z) { return Bin{X, Y, Z, Stability::Pct}; }

// Places extents (w, l, h) at (x, y) after checking the placement is feasible.
Placement place(State& s, Dims d, int x, int y) {
  EXPECT_GE(feasible_resting_height(s, d, x, y), 0) << d.w << "x" << d.l << "x" << d.h << " at " << x << "," << y;
  return apply_placement(s, d, x, y);
}

// The same heightmap under the zhao rule.
State as_zhao(const State& s) {
  State z(Bin{s.bin.X, s.bin.Y, s.bin.Z, Stability::Zhao});
  for (int x = 0; x < s.bin.X; ++x)
    for (int y = 0; y < s.bin.Y; ++y) z.set_height(x, y, s.height(x, y));
  return z;
}

TEST(Stability, RuleNamesParseAndBadNamesAreRefused) {
  EXPECT_EQ(parse_stability("zhao"), Stability::Zhao);
  EXPECT_EQ(parse_stability("pct"), Stability::Pct);
  EXPECT_EQ(parse_stability("none"), Stability::None);
  for (Stability r : {Stability::Zhao, Stability::Pct, Stability::None}) EXPECT_EQ(parse_stability(stability_name(r)), r);
  try {
    parse_stability("PCT2");
    FAIL();
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("'PCT2'"), std::string::npos) << m;
    EXPECT_NE(m.find("zhao"), std::string::npos) << m;
    EXPECT_NE(m.find("none"), std::string::npos) << m;
  }
}

// A lid on four corner posts: PCT's hull of the four contacts covers the lid's centre, so it
// stands; Zhao's rule sees 4 of 25 cells supported and refuses it.
TEST(Stability, PctAcceptsALidOnFourPostsThatZhaoRefuses) {
  State s(pct_bin(10, 10, 10));
  for (auto [x, y] : {std::pair{0, 0}, {4, 0}, {0, 4}, {4, 4}}) place(s, {1, 1, 2}, x, y);
  const Dims lid{5, 5, 1};
  EXPECT_EQ(feasible_resting_height(s, lid, 0, 0), 2);
  EXPECT_FALSE(evaluate_placement(as_zhao(s), lid, 0, 0).stable);
  // One post is not enough for either rule: the lid's centre is outside the post's contact.
  State one(pct_bin(10, 10, 10));
  place(one, {1, 1, 2}, 0, 0);
  EXPECT_LT(feasible_resting_height(one, lid, 0, 0), 0);
  EXPECT_FALSE(evaluate_placement(as_zhao(one), lid, 0, 0).stable);
}

// A plank B (3 long) overhanging its support A (2 long) stands under PCT (its centre 1.5 is inside
// the shrunk contact [0.1, 1.9]); a light box C on B's overhang is fine, a heavy one moves B's
// centre of mass past 1.9: refused only because B, lower down, would tip. Zhao's rule, which
// looks at C's footprint alone (fully supported), accepts both.
TEST(Stability, PctRefusesABoxThatWouldTipTheBoxUnderIt) {
  State s(pct_bin(6, 2, 10));
  place(s, {2, 2, 1}, 0, 0);  // A on the floor
  place(s, {3, 2, 1}, 0, 0);  // B on A, overhanging by one cell
  ASSERT_EQ(s.stack.num_boxes(), 2);
  const Dims light{1, 2, 1}, heavy{1, 2, 3};
  EXPECT_EQ(feasible_resting_height(s, light, 2, 0), 2);
  EXPECT_LT(feasible_resting_height(s, heavy, 2, 0), 0);
  EXPECT_TRUE(evaluate_placement(as_zhao(s), heavy, 2, 0).feasible);
  EXPECT_TRUE(evaluate_placement(as_zhao(s), light, 2, 0).feasible);
  // C's own centre is inside its contact with B: placed beside the overhang (over A) it stands.
  EXPECT_EQ(feasible_resting_height(s, heavy, 0, 0), 2);
  // Mass tips B, not shape: the heavy box's shape at density 0.5 weighs 3, and B's centre stays
  // at (6 * 1.5 + 3 * 2.5) / 9 = 1.83 < 1.9.
  EXPECT_EQ(feasible_resting_height(s, Dims{1, 2, 3, 0.5}, 2, 0), 2);
  // A test changes nothing; a placement hands its load down.
  const State before = s;
  (void)feasibility_mask(s, Block{1, 2, 3}, 2);
  EXPECT_TRUE(s == before);
  EXPECT_DOUBLE_EQ(s.stack.stack_mass(1), 6.0);
  place(s, light, 2, 0);
  EXPECT_DOUBLE_EQ(s.stack.stack_mass(1), 8.0);
  EXPECT_DOUBLE_EQ(s.stack.stack_centre_x(1), (6 * 1.5 + 2 * 2.5) / 8);
  EXPECT_DOUBLE_EQ(s.stack.stack_mass(0), 12.0);  // A carries B and C
  // B's centre is now at 1.75; a second light box on the overhang would move it to exactly 1.9,
  // onto the hull's edge, which counts as outside.
  EXPECT_LT(feasible_resting_height(s, light, 2, 0), 0);
}

// Zhao's rule refuses a block whose centre sits above a void even when a support under its far end
// carries it; both rules refuse a block hanging off a single short support.
TEST(Stability, BothRulesRefuseAnOverhangAndZhaoAloneRefusesABridge) {
  State s(pct_bin(6, 2, 10));
  place(s, {1, 2, 1}, 0, 0);
  place(s, {1, 2, 1}, 3, 0);
  const Dims bridge{4, 2, 1};
  EXPECT_EQ(feasible_resting_height(s, bridge, 0, 0), 1);        // PCT: hull [0.2, 3.8] holds 2
  EXPECT_FALSE(evaluate_placement(as_zhao(s), bridge, 0, 0).stable);  // Zhao: 4 of 8 cells, s = 0.5
  const Dims plank{3, 2, 1};
  EXPECT_LT(feasible_resting_height(s, plank, 0, 0), 0);          // centre 1.5 outside [0.05, 0.95]
  EXPECT_FALSE(evaluate_placement(as_zhao(s), plank, 0, 0).stable);
}

TEST(Stability, LoadSharesFollowPctsArithmetic) {
  using stability_detail::load_shares;
  using C = StackingTree::Contact;
  double share[4];
  bool at_centres = false;
  // One support: all of it, at the load's own centre.
  C one[1] = {{0, 0, 0, 2, 2}};
  load_shares(one, 1, 5.0, 5.0, share, &at_centres);
  EXPECT_EQ(share[0], 1.0);
  EXPECT_FALSE(at_centres);
  // The centre strictly inside one contact: all to it.
  C two[2] = {{0, 0, 0, 1, 1}, {1, 3, 0, 4, 1}};
  load_shares(two, 2, 3.5, 0.5, share, &at_centres);
  EXPECT_EQ(share[0], 0.0);
  EXPECT_EQ(share[1], 1.0);
  // Between two contacts: the lever rule at the contact centres 0.5 and 3.5.
  load_shares(two, 2, 1.5, 0.5, share, &at_centres);
  EXPECT_TRUE(at_centres);
  EXPECT_NEAR(share[0], 2.0 / 3, 1e-15);
  EXPECT_NEAR(share[1], 1.0 / 3, 1e-15);
  // Three and four contacts: numpy.linalg.lstsq on PCT's equations gives these (PCT's signs make
  // the shares differ from a physical lever split; four symmetric posts get 0.1 each).
  C three[3] = {{0, 0, 0, 2, 2}, {1, 2, 0, 4, 2}, {2, 0, 2, 4, 4}};
  load_shares(three, 3, 2.0, 1.0, share, &at_centres);  // on the border of two contacts: in none
  EXPECT_NEAR(share[0], 0.24347826086956528, 1e-12);
  EXPECT_NEAR(share[1], 0.24347826086956517, 1e-12);
  EXPECT_NEAR(share[2], -0.04347826086956519, 1e-12);
  C four[4] = {{0, 0, 0, 1, 1}, {1, 3, 0, 4, 1}, {2, 0, 3, 1, 4}, {3, 3, 3, 4, 4}};
  load_shares(four, 4, 2.0, 2.0, share, &at_centres);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(share[i], 0.1, 1e-12);
  C skew[3] = {{0, 0, 0, 1, 2}, {1, 1, 0, 3, 1}, {2, 2, 1, 3, 3}};
  load_shares(skew, 3, 1.25, 1.5, share, &at_centres);
  EXPECT_NEAR(share[0], 0.2599096562175218, 1e-12);
  EXPECT_NEAR(share[1], 0.021175049787784964, 1e-12);
  EXPECT_NEAR(share[2], 0.06390835563864813, 1e-12);
}

TEST(Stability, TheShrunkHullIsStrict) {
  using stability_detail::shrunk_hull;
  using stability_detail::strictly_inside;
  // One contact [0, 10] x [0, 2]: shrunk by 10% toward (5, 1): [0.5, 9.5] x [0.1, 1.9].
  const auto hull = shrunk_hull({{0, 0, 0, 10, 2}});
  ASSERT_EQ(hull.size(), 4u);
  const int n = static_cast<int>(hull.size());
  EXPECT_TRUE(strictly_inside(hull.data(), n, 0.6, 1.0));
  EXPECT_FALSE(strictly_inside(hull.data(), n, 0.5, 1.0));  // on the edge: outside
  EXPECT_FALSE(strictly_inside(hull.data(), n, 0.4, 1.0));
  EXPECT_FALSE(strictly_inside(hull.data(), n, 5.0, 1.9));
  // Collinear corners of side-by-side contacts are not vertices: the hull is the rectangle.
  EXPECT_EQ(shrunk_hull({{0, 0, 0, 2, 2}, {1, 2, 0, 4, 2}}).size(), 4u);
}

// Every rule's mask, first feasible action and single-placement check agree with evaluating each
// placement on its own, on random episodes (HM plays them, so bins fill up and stacks get deep).
TEST(Stability, MasksMatchThePlacementCheckUnderEveryRule) {
  std::mt19937 rng(7);
  for (Stability rule : {Stability::Pct, Stability::None, Stability::Zhao}) {
    for (int episode = 0; episode < 12; ++episode) {
      const Bin bin{6 + episode % 5, 5 + episode % 4, 8, rule};
      const int orientations = episode % 2 ? 2 : 6;
      std::vector<Block> seq;
      for (int i = 0; i < 60; ++i) {
        std::uniform_int_distribution<int> side(1, 4);
        std::uniform_real_distribution<double> density(0.05, 1.0);
        seq.push_back({side(rng), side(rng), side(rng), rule == Stability::Pct ? density(rng) : 1.0});
      }
      Environment env(bin, orientations);
      env.reset(seq);
      HeightmapMinimization hm(false);
      hm.reset(bin, orientations);
      while (!env.done()) {
        const State& s = env.state();
        const Block& b = env.current_block();
        const std::vector<uint8_t> mask = feasibility_mask(s, b, orientations);
        int expected_first = -1, count = 0;
        for (int a = 0; a < bin.num_actions(); ++a) {
          const Action act = decode_action(bin, a);
          const bool offered = orientation_offered(b, act.o, orientations);
          const PlacementCheck c = evaluate_placement(s, b, act.o, act.x, act.y);
          const bool feasible = offered && c.inside && c.feasible;
          ASSERT_EQ(mask[static_cast<size_t>(a)] != 0, feasible) << stability_name(rule) << " action " << a;
          ASSERT_EQ(feasible_resting_height(s, oriented(b, act.o), act.x, act.y) >= 0, c.inside && c.feasible);
          count += feasible;
        }
        // The first-only scan: orientations ascending, x and y from the far corner.
        for (int o = 0; o < orientations && expected_first < 0; ++o)
          for (int x = bin.X - 1; x >= 0 && expected_first < 0; --x)
            for (int y = bin.Y - 1; y >= 0 && expected_first < 0; --y)
              if (mask[static_cast<size_t>(encode_action(bin, o, x, y))]) expected_first = encode_action(bin, o, x, y);
        ASSERT_EQ(first_feasible_action(s, b, orientations), expected_first);
        ASSERT_EQ(env.num_feasible(), count);
        env.step(hm.choose(s, b, mask.data()));
      }
      if (rule == Stability::Pct) {
        EXPECT_EQ(env.state().stack.num_boxes(), static_cast<int>(env.placements().size()));
      }
    }
  }
}

// Under the none rule a block rests anywhere it fits: a 1x1 column holds a 3x3 lid.
TEST(Stability, NoneAcceptsAnythingThatFits) {
  State s(Bin{4, 4, 4, Stability::None});
  apply_placement(s, {1, 1, 3}, 0, 0);
  EXPECT_EQ(feasible_resting_height(s, {3, 3, 1}, 0, 0), 3);
  EXPECT_LT(feasible_resting_height(s, {3, 3, 2}, 0, 0), 0);  // above the bin's height
  EXPECT_LT(feasible_resting_height(s, {3, 3, 1}, 2, 0), 0);  // outside the bin
}

}  // namespace
}  // namespace grevit::bpp
