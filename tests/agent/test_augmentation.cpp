// Augmentation tests: every symmetry and every crop checked against the environment on transitions
// of played episodes, the REFERENCE section 6 formulas on hand-made cases, the group laws, the
// canonical orientation of equal-sided blocks, and argument errors.
#include <gtest/gtest.h>

#include <set>
#include <string>
#include <vector>

#include "bpp/agent/augmentation.h"
#include "bpp/rng.h"
#include "bpp/sequences.h"

using namespace grevit::bpp;
using namespace grevit::bpp::agent;

namespace {

// Plays one episode with uniformly random feasible actions and records every transition.
std::vector<Transition> play(const Bin& bin, Dataset dataset, uint64_t seed, int num_orientations) {
  Environment env(bin, num_orientations);
  env.reset(generate_sequence(dataset, bin, seed));
  Rng rng(seed * 7919 + 13);
  std::vector<Transition> out;
  while (!env.done()) {
    Transition t;
    t.state = env.state();
    t.block = env.current_block();
    std::vector<int> feasible;
    for (int a = 0; a < env.num_actions(); ++a)
      if (env.mask()[a]) feasible.push_back(a);
    t.action = feasible[rng.below(feasible.size())];
    t.reward = static_cast<float>(env.step(t.action));
    t.next_state = env.state();
    if (env.step_index() < env.sequence().size()) t.next_block = env.current_block();
    t.done = env.done();
    out.push_back(t);
  }
  return out;
}

struct Played {
  std::vector<Transition> transitions;
  int num_orientations;
};

// Transitions of several seeds and datasets on 10x10x10, 7x7x7 and the non-square 8x6x10, in both
// orientation modes.
const std::vector<Played>& played() {
  static const std::vector<Played> all = [] {
    std::vector<Played> v;
    for (const Bin bin : {Bin{10, 10, 10}, Bin{7, 7, 7}, Bin{8, 6, 10}})
      for (int n : {6, 2}) {
        Played p{{}, n};
        for (Dataset d : {Dataset::Random, Dataset::Cut1, Dataset::Cut2})
          for (uint64_t seed = 1; seed <= 6; ++seed) {
            auto ts = play(bin, d, seed + 100 * static_cast<uint64_t>(n), n);
            p.transitions.insert(p.transitions.end(), ts.begin(), ts.end());
          }
        v.push_back(std::move(p));
      }
    return v;
  }();
  return all;
}

State random_state(const Bin& bin, uint64_t seed) {
  Rng rng(seed);
  State s(bin);
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, rng.uniform_int(0, bin.Z));
  return s;
}

int count(const std::vector<uint8_t>& mask) {
  int c = 0;
  for (uint8_t m : mask) c += m;
  return c;
}

// The environment's view of a transformed transition: the action is feasible in the state and
// applying it gives the next state.
void expect_consistent(const Transition& t, int n, const std::string& what) {
  const auto mask = feasibility_mask(t.state, t.block, n);
  ASSERT_EQ(mask.size(), static_cast<size_t>(t.state.bin.num_actions())) << what;
  ASSERT_EQ(mask[t.action], 1) << what << " action " << t.action;
  State s = t.state;
  apply_action(s, t.block, t.action, n);
  ASSERT_TRUE(s == t.next_state) << what;
}

}  // namespace

TEST(Augmentation, PlayedEpisodesAreLongEnough) {
  size_t total = 0;
  for (const Played& p : played()) {
    EXPECT_GT(p.transitions.size(), 30u);
    total += p.transitions.size();
  }
  EXPECT_GT(total, 500u);
}

TEST(Augmentation, SymmetriesAgreeWithTheEnvironment) {
  int checked = 0;
  for (const Played& p : played()) {
    const int n = p.num_orientations;
    for (const Transition& t : p.transitions) {
      const Bin& bin = t.state.bin;
      const auto mask = feasibility_mask(t.state, t.block, n);
      const int feasible = count(mask);
      const int next_feasible = count(feasibility_mask(t.next_state, t.next_block, n));
      for (Symmetry s : symmetries_for(bin)) {
        const std::string what = symmetry_name(s) + " bin " + to_string(bin) + " n=" + std::to_string(n);
        const Transition u = transform(t, s, n);
        EXPECT_TRUE(u.state == transform_state(t.state, s)) << what;
        EXPECT_TRUE(u.next_state == transform_state(t.next_state, s)) << what;
        EXPECT_EQ(u.reward, t.reward) << what;
        EXPECT_EQ(u.done, t.done) << what;
        EXPECT_TRUE(u.block == t.block) << what;
        EXPECT_TRUE(u.next_block == t.next_block) << what;
        EXPECT_TRUE(u.state.bin == bin) << what;
        expect_consistent(u, n, what);
        if (n == 2) {
          EXPECT_LT(decode_action(bin, u.action).o, 2) << what;
        }
        // Same resting height for the transformed placement.
        const Action a = decode_action(bin, t.action), b = decode_action(bin, u.action);
        EXPECT_EQ(evaluate_placement(t.state, t.block, a.o, a.x, a.y).z,
                  evaluate_placement(u.state, u.block, b.o, b.x, b.y).z)
            << what;

        // The feasible sets map bijectively.
        const auto umask = feasibility_mask(u.state, t.block, n);
        EXPECT_EQ(count(umask), feasible) << what;
        std::set<int> images;
        for (int act = 0; act < bin.num_actions(); ++act) {
          if (!mask[act]) continue;
          const int img = transform_action(bin, t.block, act, s, n);
          ASSERT_GE(img, 0);
          ASSERT_LT(img, bin.num_actions());
          EXPECT_EQ(umask[img], 1) << what << " action " << act << " -> " << img;
          images.insert(img);
        }
        EXPECT_EQ(static_cast<int>(images.size()), feasible) << what;

        // The next block's feasibility (and so done) is preserved.
        EXPECT_EQ(count(feasibility_mask(u.next_state, t.next_block, n)), next_feasible) << what;
        ++checked;
      }
    }
  }
  EXPECT_GT(checked, 3000);
}

TEST(Augmentation, DoneMatchesNextBlockFeasibility) {
  // Sanity of the recorded transitions themselves (done = exhausted or next block infeasible).
  for (const Played& p : played())
    for (const Transition& t : p.transitions) {
      const int next_feasible = count(feasibility_mask(t.next_state, t.next_block, p.num_orientations));
      if (!t.done) {
        EXPECT_GT(next_feasible, 0);
      }
    }
}

TEST(Augmentation, ReferenceFormulasHandMade) {
  const Bin bin{10, 10, 10};
  const Block block{2, 3, 4};  // o0 = (2, 3, 4): footprint 2 x 3; o1 = (3, 2, 4)
  auto at = [&](int o, int x, int y) { return encode_action(bin, o, x, y); };
  // Footprint 2x3 at (0, 0).
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::identity, 6), at(0, 0, 0));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::rot90, 6), at(1, 7, 0));  // x' = 10-0-3
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::rot180, 6), at(0, 8, 7));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::rot270, 6), at(1, 0, 8));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::mirror_x, 6), at(0, 8, 0));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::mirror_y, 6), at(0, 0, 7));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::transpose, 6), at(1, 0, 0));
  EXPECT_EQ(transform_action(bin, block, at(0, 0, 0), Symmetry::anti_transpose, 6), at(1, 7, 8));
  // Footprint 2x3 at (1, 2): rot90 x' = X - y - l = 5, y' = x = 1; rot180 x' = X-x-w = 7,
  // y' = X-y-l = 5; rot270 x' = y = 2, y' = X - x - w = 7.
  EXPECT_EQ(transform_action(bin, block, at(0, 1, 2), Symmetry::rot90, 6), at(1, 5, 1));
  EXPECT_EQ(transform_action(bin, block, at(0, 1, 2), Symmetry::rot180, 6), at(0, 7, 5));
  EXPECT_EQ(transform_action(bin, block, at(0, 1, 2), Symmetry::rot270, 6), at(1, 2, 7));
  // o2 = (2, 4, 3) turns into o3 = (4, 2, 3).
  EXPECT_EQ(transform_action(bin, block, at(2, 1, 2), Symmetry::rot90, 6), at(3, 10 - 2 - 4, 1));
  // o5 = (4, 3, 2) -> o4 = (3, 4, 2) under rot90: x' = 10 - 2 - 3 = 5, y' = 1.
  EXPECT_EQ(transform_action(bin, block, at(5, 1, 2), Symmetry::rot90, 6), at(4, 5, 1));

  // Heightmap formulas of REFERENCE section 6 (square X x X).
  const State s = random_state(bin, 5);
  const State r90 = transform_state(s, Symmetry::rot90);
  const State r180 = transform_state(s, Symmetry::rot180);
  const State r270 = transform_state(s, Symmetry::rot270);
  const State mx = transform_state(s, Symmetry::mirror_x);
  const int X = bin.X;
  for (int u = 0; u < X; ++u)
    for (int v = 0; v < X; ++v) {
      EXPECT_EQ(r90.height(u, v), s.height(v, X - 1 - u));
      EXPECT_EQ(r180.height(u, v), s.height(X - 1 - u, X - 1 - v));
      EXPECT_EQ(r270.height(u, v), s.height(X - 1 - v, u));
      EXPECT_EQ(mx.height(u, v), s.height(X - 1 - u, v));
    }

  // The placed block covers the mapped cells: place 2x3 at (1, 2) on an empty bin, rotate.
  State empty(bin);
  State placed = empty;
  apply_action(placed, block, at(0, 1, 2), 6);
  State turned = transform_state(empty, Symmetry::rot90);
  apply_action(turned, block, at(1, 5, 1), 6);
  EXPECT_TRUE(turned == transform_state(placed, Symmetry::rot90));
}

TEST(Augmentation, NonSquareBinRect) {
  const Bin bin{8, 6, 10};
  const Block block{2, 3, 4};
  const auto sy = symmetries_for(bin);
  EXPECT_EQ(sy, (std::vector<Symmetry>{Symmetry::identity, Symmetry::rot180, Symmetry::mirror_x,
                                       Symmetry::mirror_y}));
  EXPECT_EQ(symmetries_for(Bin{7, 7, 3}).size(), 8u);
  // rot180 on 8x6: x' = 8 - 1 - 2 = 5, y' = 6 - 2 - 3 = 1.
  EXPECT_EQ(transform_action(bin, block, encode_action(bin, 0, 1, 2), Symmetry::rot180, 6),
            encode_action(bin, 0, 5, 1));
  EXPECT_EQ(transform_action(bin, block, encode_action(bin, 0, 1, 2), Symmetry::mirror_y, 6),
            encode_action(bin, 0, 1, 1));
  const State s = random_state(bin, 3);
  for (Symmetry bad : {Symmetry::rot90, Symmetry::rot270, Symmetry::transpose, Symmetry::anti_transpose}) {
    EXPECT_FALSE(symmetry_valid(bin, bad));
    try {
      (void)transform_state(s, bad);
      ADD_FAILURE() << "no throw for " << symmetry_name(bad);
    } catch (const std::invalid_argument& e) {
      const std::string msg = e.what();
      EXPECT_NE(msg.find(symmetry_name(bad)), std::string::npos) << msg;
      EXPECT_NE(msg.find("8x6x10"), std::string::npos) << msg;
    }
    EXPECT_THROW((void)transform_action(bin, block, 0, bad, 6), std::invalid_argument);
    EXPECT_THROW(check_symmetry(bin, bad), std::invalid_argument);
    Transition t;
    t.state = s;
    t.next_state = s;
    t.block = block;
    EXPECT_THROW((void)transform(t, bad, 6), std::invalid_argument);
  }
}

TEST(Augmentation, GroupLaws) {
  const Bin bin{9, 9, 9};
  const State s = random_state(bin, 11);
  auto apply = [](State st, std::initializer_list<Symmetry> seq) {
    for (Symmetry x : seq) st = transform_state(st, x);
    return st;
  };
  using S = Symmetry;
  EXPECT_TRUE(apply(s, {S::rot90, S::rot90, S::rot90, S::rot90}) == s);
  EXPECT_TRUE(apply(s, {S::rot90, S::rot270}) == s);
  EXPECT_TRUE(apply(s, {S::rot270, S::rot90}) == s);
  EXPECT_TRUE(apply(s, {S::mirror_x, S::mirror_x}) == s);
  EXPECT_TRUE(apply(s, {S::mirror_y, S::mirror_y}) == s);
  EXPECT_TRUE(apply(s, {S::transpose, S::transpose}) == s);
  EXPECT_TRUE(apply(s, {S::anti_transpose, S::anti_transpose}) == s);
  EXPECT_TRUE(apply(s, {S::rot90, S::rot90}) == transform_state(s, S::rot180));
  EXPECT_TRUE(apply(s, {S::rot90, S::rot90, S::rot90}) == transform_state(s, S::rot270));
  EXPECT_TRUE(apply(s, {S::mirror_x, S::mirror_y}) == transform_state(s, S::rot180));
  EXPECT_FALSE(transform_state(s, S::rot90) == s);
  EXPECT_EQ(compose(S::rot90, S::rot90), S::rot180);
  EXPECT_EQ(compose(S::rot90, S::rot270), S::identity);
  EXPECT_EQ(compose(S::mirror_x, S::mirror_y), S::rot180);
  EXPECT_EQ(inverse(S::rot90), S::rot270);
  EXPECT_EQ(inverse(S::transpose), S::transpose);

  // The whole composition table against the state and action transforms.
  const Block block{2, 3, 4};
  std::set<std::pair<int, int>> pairs;
  for (S a : all_symmetries())
    for (S b : all_symmetries()) {
      const S c = compose(a, b);
      EXPECT_TRUE(apply(s, {a, b}) == transform_state(s, c)) << symmetry_name(a) << " then " << symmetry_name(b);
      for (int act : {encode_action(bin, 0, 1, 2), encode_action(bin, 3, 4, 0), encode_action(bin, 5, 0, 5)}) {
        const int ab = transform_action(bin, block, transform_action(bin, block, act, a, 6), b, 6);
        EXPECT_EQ(ab, transform_action(bin, block, act, c, 6));
      }
      EXPECT_EQ(compose(a, inverse(a)), S::identity);
      EXPECT_EQ(compose(inverse(a), a), S::identity);
    }
  // Each row of the table is a permutation (a group).
  for (S a : all_symmetries()) {
    std::set<S> row;
    for (S b : all_symmetries()) row.insert(compose(a, b));
    EXPECT_EQ(row.size(), 8u);
  }
}

TEST(Augmentation, EqualSidedBlocksUseCanonicalOrientations) {
  const Bin bin{10, 10, 10};
  using S = Symmetry;
  // (2,2,2): every orientation is o0.
  for (S s : all_symmetries()) EXPECT_EQ(transform_orientation(Block{2, 2, 2}, 0, s, 6), 0);
  // (2,2,3): o0 = o1 = (2,2,3); o2 = o4 = (2,3,2); o3 = o5 = (3,2,2). Offered: o0, o2, o3.
  const Block b223{2, 2, 3};
  EXPECT_EQ(transform_orientation(b223, 0, S::rot90, 6), 0);  // not o1 (a duplicate)
  EXPECT_EQ(transform_orientation(b223, 2, S::rot90, 6), 3);
  EXPECT_EQ(transform_orientation(b223, 3, S::rot90, 6), 2);
  EXPECT_EQ(transform_orientation(b223, 0, S::rot90, 2), 0);
  // (2,3,3): o0 = o2 = (2,3,3); o1 = o3 = (3,2,3); o4 = o5 = (3,3,2). Offered: o0, o1, o4.
  const Block b233{2, 3, 3};
  EXPECT_EQ(transform_orientation(b233, 4, S::rot90, 6), 4);  // o5 is a duplicate of o4
  EXPECT_EQ(transform_orientation(b233, 0, S::transpose, 6), 1);
  EXPECT_EQ(transform_orientation(b233, 1, S::rot270, 6), 0);
  // (3,2,2): o0 = o2 = (3,2,2); o1 = o3 = (2,3,2); o4 = o5 = (2,2,3). Offered: o0, o1, o4.
  const Block b322{3, 2, 2};
  EXPECT_EQ(transform_orientation(b322, 4, S::anti_transpose, 6), 4);
  EXPECT_EQ(transform_orientation(b322, 1, S::rot90, 6), 0);
  EXPECT_THROW((void)transform_orientation(b322, 2, S::rot90, 2), std::invalid_argument);
  EXPECT_THROW((void)transform_orientation(b322, 0, S::rot90, 3), std::invalid_argument);

  // On an empty bin every offered action of each equal-sided block maps to an offered, feasible one.
  for (const Block b : {Block{2, 2, 2}, b223, b233, b322, Block{3, 3, 3}, Block{2, 3, 2}})
    for (int n : {2, 6}) {
      const State empty(bin);
      const auto mask = feasibility_mask(empty, b, n);
      for (S s : all_symmetries()) {
        const auto umask = feasibility_mask(transform_state(empty, s), b, n);
        std::set<int> images;
        for (int act = 0; act < bin.num_actions(); ++act) {
          if (!mask[act]) continue;
          const int img = transform_action(bin, b, act, s, n);
          const int o = decode_action(bin, img).o;
          EXPECT_TRUE(orientation_offered(b, o, n)) << symmetry_name(s) << " o" << o;
          EXPECT_EQ(umask[img], 1);
          images.insert(img);
        }
        EXPECT_EQ(static_cast<int>(images.size()), count(mask));
      }
    }
}

TEST(Augmentation, ActionArgumentErrors) {
  const Bin bin{10, 10, 10};
  const Block block{2, 3, 4};
  EXPECT_THROW((void)transform_action(bin, block, -1, Symmetry::rot90, 6), std::invalid_argument);
  EXPECT_THROW((void)transform_action(bin, block, bin.num_actions(), Symmetry::rot90, 6), std::invalid_argument);
  EXPECT_THROW((void)transform_action(bin, block, encode_action(bin, 2, 0, 0), Symmetry::rot90, 2),
               std::invalid_argument);
  EXPECT_THROW((void)transform_action(bin, block, encode_action(bin, 0, 9, 0), Symmetry::rot90, 6),
               std::invalid_argument);  // footprint leaves the bin
  EXPECT_THROW((void)transform_action(bin, block, 0, Symmetry::rot90, 4), std::invalid_argument);
  Transition t;
  t.state = State(bin);
  t.next_state = State(Bin{9, 9, 10});
  t.block = block;
  EXPECT_THROW((void)transform(t, Symmetry::identity, 6), std::invalid_argument);
  EXPECT_THROW((void)extract(t, 0, 0, 5, 5, 6), std::invalid_argument);
}

TEST(Augmentation, CropState) {
  const Bin bin{10, 8, 7};
  const State s = random_state(bin, 21);
  const State c = crop_state(s, 2, 3, 5, 4);
  EXPECT_TRUE(c.bin == (Bin{5, 4, 7}));
  for (int x = 0; x < 5; ++x)
    for (int y = 0; y < 4; ++y) EXPECT_EQ(c.height(x, y), s.height(2 + x, 3 + y));
  for (int i = 5 * 4; i < 5 * 4 + Heightmap::kPadding; ++i) EXPECT_EQ(c.h[static_cast<size_t>(i)], 0);  // the padding
  EXPECT_TRUE(crop_state(s, 0, 0, 10, 8) == s);

  auto expect_error = [&](int ox, int oy, int Xc, int Yc, const std::string& needle) {
    try {
      (void)crop_state(s, ox, oy, Xc, Yc);
      ADD_FAILURE() << "no throw for " << ox << "," << oy << " " << Xc << "x" << Yc;
    } catch (const std::invalid_argument& e) {
      const std::string msg = e.what();
      EXPECT_NE(msg.find(needle), std::string::npos) << msg;
      EXPECT_NE(msg.find("10x8x7"), std::string::npos) << msg;
    }
  };
  expect_error(0, 0, 0, 3, "sides must be >= 1");
  expect_error(0, 0, 3, -1, "sides must be >= 1");
  expect_error(-1, 0, 3, 3, "origin must be >= 0");
  expect_error(0, -2, 3, 3, "origin must be >= 0");
  expect_error(8, 0, 3, 3, "inside the bin");
  expect_error(0, 6, 3, 3, "inside the bin");
  expect_error(0, 0, 11, 8, "inside the bin");
}

TEST(Augmentation, ExtractionAgreesWithTheEnvironment) {
  Rng rng(77);
  int inside = 0, outside = 0, newly_done = 0;
  for (const Played& p : played()) {
    const int n = p.num_orientations;
    for (const Transition& t : p.transitions) {
      const Bin& bin = t.state.bin;
      const Action a = decode_action(bin, t.action);
      const Dims d = oriented(t.block, a.o);
      const int z = evaluate_placement(t.state, d, a.x, a.y).z;
      // The full crop is the identity.
      {
        auto full = extract(t, 0, 0, bin.X, bin.Y, n);
        ASSERT_TRUE(full.has_value());
        EXPECT_TRUE(full->state == t.state);
        EXPECT_EQ(full->action, t.action);
        EXPECT_EQ(full->done, t.done);
      }
      // The tight crop (exactly the footprint) and random crops.
      std::vector<std::array<int, 4>> crops = {{a.x, a.y, d.w, d.l}};
      for (int k = 0; k < 6; ++k) {
        const int Xc = rng.uniform_int(1, bin.X), Yc = rng.uniform_int(1, bin.Y);
        crops.push_back({rng.uniform_int(0, bin.X - Xc), rng.uniform_int(0, bin.Y - Yc), Xc, Yc});
      }
      for (const auto& [ox, oy, Xc, Yc] : crops) {
        const std::optional<Transition> e = extract(t, ox, oy, Xc, Yc, n);
        const bool contains = a.x >= ox && a.y >= oy && a.x + d.w <= ox + Xc && a.y + d.l <= oy + Yc;
        if (!contains) {
          EXPECT_FALSE(e.has_value());
          ++outside;
          continue;
        }
        ASSERT_TRUE(e.has_value()) << "feasible footprint inside the crop must stay feasible";
        ++inside;
        const Bin small{Xc, Yc, bin.Z};
        EXPECT_TRUE(e->state.bin == small);
        EXPECT_TRUE(e->state == crop_state(t.state, ox, oy, Xc, Yc));
        EXPECT_TRUE(e->next_state == crop_state(t.next_state, ox, oy, Xc, Yc));
        EXPECT_EQ(e->action, encode_action(small, a.o, a.x - ox, a.y - oy));
        EXPECT_EQ(e->reward, t.reward);
        EXPECT_TRUE(e->block == t.block);
        EXPECT_TRUE(e->next_block == t.next_block);
        expect_consistent(*e, n, "crop " + to_string(small));
        const Action b = decode_action(small, e->action);
        EXPECT_EQ(evaluate_placement(e->state, t.block, b.o, b.x, b.y).z, z);
        const int next_feasible = count(feasibility_mask(e->next_state, t.next_block, n));
        EXPECT_EQ(e->done, t.done || next_feasible == 0);
        if (e->done && !t.done) ++newly_done;
      }
    }
  }
  EXPECT_GT(inside, 1000);
  EXPECT_GT(outside, 1000);
  EXPECT_GT(newly_done, 10);  // small crops end episodes
}

TEST(Augmentation, ExtractionHandMade) {
  // A 3x2 block resting on a step at (4, 4) of a 10x10 bin; crop [3, 9) x [2, 7).
  const Bin bin{10, 10, 10};
  Transition t;
  t.state = State(bin);
  for (int x = 4; x < 7; ++x)
    for (int y = 4; y < 6; ++y) t.state.set_height(x, y, 2);
  t.block = Block{3, 2, 1};
  t.action = encode_action(bin, 0, 4, 4);
  t.next_state = t.state;
  apply_action(t.next_state, t.block, t.action, 6);
  t.next_block = Block{6, 1, 1};
  t.reward = 0.006f;
  t.done = false;
  const auto e = extract(t, 3, 2, 6, 5, 6);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->action, encode_action(Bin{6, 5, 10}, 0, 1, 2));
  EXPECT_EQ(e->next_state.height(1, 2), 3);
  EXPECT_EQ(e->reward, 0.006f);  // still a fraction of the original bin's volume
  EXPECT_FALSE(e->done);         // (6,1,1) fits the 6x5 crop lengthwise
  // A 5x5 crop: with two orientations the 6-long block no longer fits; with six it can stand up.
  EXPECT_TRUE(extract(t, 3, 2, 5, 5, 2)->done);
  EXPECT_FALSE(extract(t, 3, 2, 5, 5, 6)->done);
  EXPECT_FALSE(extract(t, 5, 2, 5, 5, 6).has_value());  // footprint starts at x = 4 < 5
  EXPECT_FALSE(extract(t, 3, 2, 3, 5, 6).has_value());  // footprint ends at x = 7 > 6
  EXPECT_FALSE(extract(t, 4, 5, 3, 3, 6).has_value());
  EXPECT_TRUE(extract(t, 4, 4, 3, 2, 6).has_value());
  t.done = true;
  EXPECT_TRUE(extract(t, 3, 2, 6, 5, 6)->done);  // done stays done
}

TEST(Augmentation, AugmentIsDeterministicAndConsistent) {
  AugmentOptions none;
  none.symmetries = false;
  AugmentOptions sym;  // defaults: symmetries, no extraction
  AugmentOptions crop;
  crop.extraction_probability = 1.0;
  crop.min_crop_side = 3;
  AugmentOptions around = crop;
  around.crop_around_action = true;

  int fell_back = 0, cropped = 0;
  for (const Played& p : played()) {
    const int n = p.num_orientations;
    for (size_t i = 0; i < p.transitions.size(); i += 3) {
      const Transition& t = p.transitions[i];
      const Bin& bin = t.state.bin;
      const uint64_t bits = 0x1234 + i;
      // No symmetry, no extraction: the identity.
      const Transition id = augment(t, bits, n, none);
      EXPECT_TRUE(id.state == t.state);
      EXPECT_EQ(id.action, t.action);
      // Symmetry only: equal to transform() with one of the valid symmetries.
      const Transition u = augment(t, bits, n, sym);
      bool matched = false;
      for (Symmetry s : symmetries_for(bin)) {
        const Transition v = transform(t, s, n);
        if (v.state == u.state && v.action == u.action && v.next_state == u.next_state) {
          matched = true;
        }
      }
      EXPECT_TRUE(matched);
      // Deterministic in the bits.
      const Transition u2 = augment(t, bits, n, crop);
      const Transition u3 = augment(t, bits, n, crop);
      EXPECT_TRUE(u2.state == u3.state && u2.action == u3.action && u2.next_state == u3.next_state);
      for (const Transition* x : {&u, &u2}) expect_consistent(*x, n, "augment");
      if (u2.state.bin == bin)
        ++fell_back;
      else
        ++cropped;
      EXPECT_EQ(u2.reward, t.reward);
      // Around the action: always a crop of sides >= min(3, side) containing the footprint.
      const Transition w = augment(t, bits + 99, n, around);
      expect_consistent(w, n, "augment around");
      EXPECT_GE(w.state.bin.X, std::min(3, bin.X));
      EXPECT_GE(w.state.bin.Y, std::min(3, bin.Y));
      EXPECT_LE(w.state.bin.X, bin.X);
      EXPECT_EQ(w.state.bin.Z, bin.Z);
      if (t.done) {
        EXPECT_TRUE(w.done);
      }
    }
  }
  // The symmetry is uniform over the valid ones: tally it on one transition whose eight images differ.
  {
    const Bin bin{10, 10, 10};
    Transition t;
    t.state = random_state(bin, 8);
    t.block = Block{2, 3, 4};
    t.action = encode_action(bin, 0, 1, 2);
    t.next_state = t.state;
    apply_placement(t.next_state, oriented(t.block, 0), 1, 2);
    std::vector<int> tally(kNumSymmetries, 0);
    for (uint64_t bits = 0; bits < 8000; ++bits) {
      const Transition u = augment(t, bits, 6, sym);
      int hits = 0;
      for (Symmetry s : all_symmetries())
        if (transform_state(t.state, s) == u.state && transform_action(bin, t.block, t.action, s, 6) == u.action) {
          ++tally[static_cast<int>(s)];
          ++hits;
        }
      EXPECT_EQ(hits, 1);
    }
    for (int c : tally) {
      EXPECT_GT(c, 850);
      EXPECT_LT(c, 1150);
    }
  }
  EXPECT_GT(fell_back, 10);  // uniform crops often miss the footprint
  EXPECT_GT(cropped, 10);

  const Transition& t = played()[0].transitions[0];
  AugmentOptions bad;
  bad.min_crop_side = 0;
  EXPECT_THROW((void)augment(t, 1, 6, bad), std::invalid_argument);
  bad = AugmentOptions{};
  bad.extraction_probability = 1.5;
  EXPECT_THROW((void)augment(t, 1, 6, bad), std::invalid_argument);
  bad.extraction_probability = -0.1;
  EXPECT_THROW((void)augment(t, 1, 6, bad), std::invalid_argument);
}

TEST(Augmentation, OneOrientationKeepsTheBlockAsItArrives) {
  // With one orientation a turn of the bin would need the block turned: augment() draws only the
  // symmetries that keep the axes, and transform_orientation() refuses the others.
  const Bin bin{10, 10, 10};
  Transition t;
  t.state = State(bin);
  t.state.set_height(0, 0, 3);  // so that the symmetries give different states
  t.state.set_height(9, 2, 1);
  t.block = Block{2, 3, 4};
  const auto mask = feasibility_mask(t.state, t.block, 1);
  int action = -1;
  for (int a = 0; a < bin.num_actions() && action < 0; ++a)
    if (mask[static_cast<size_t>(a)]) action = a;
  ASSERT_GE(action, 0);
  ASSERT_LT(action, bin.cells());  // o0 only
  t.action = action;
  t.next_state = t.state;
  apply_action(t.next_state, t.block, action, 1);
  std::set<int> seen;
  AugmentOptions options;
  options.extraction_probability = 0.5;
  for (uint64_t bits = 0; bits < 400; ++bits) {
    const Transition u = augment(t, bits, 1, options);
    EXPECT_EQ(decode_action(u.state.bin, u.action).o, 0);
    expect_consistent(u, 1, "one orientation");
    seen.insert(u.action);
  }
  EXPECT_GE(seen.size(), 4u);  // identity, rot180 and the two mirrors (plus crops) all occur
  EXPECT_THROW((void)transform_orientation(t.block, 0, Symmetry::rot90, 1), std::invalid_argument);
  EXPECT_EQ(transform_orientation(t.block, 0, Symmetry::rot180, 1), 0);
  // A block with a square footprint turns onto itself: o1 is o0.
  EXPECT_EQ(transform_orientation(Block{3, 3, 2}, 0, Symmetry::rot90, 1), 0);
}
