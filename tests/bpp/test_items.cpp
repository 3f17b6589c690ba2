// Item distributions (bpp/items.h): the JSON format, what each kind generates, the refusals.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <tuple>
#include <map>
#include <set>

#include "bpp/items.h"

using namespace grevit::bpp;

namespace {

const std::string kItems = std::string(GREVIT_SOURCE_DIR) + "/data/items/";

ItemDistribution parse(const std::string& text) { return ItemDistribution::parse(text, "test.json"); }

long volume(const std::vector<Block>& seq) {
  long v = 0;
  for (const auto& b : seq) v += b.volume();
  return v;
}

// The message of the InputError that `f` throws ("" when it throws none).
template <class F>
std::string error_of(F f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(Items, TheShippedFilesOfTheBuiltInDatasetsGiveTheBuiltInSequences) {
  for (const Bin bin : {Bin{10, 10, 10}, Bin{8, 8, 8}, Bin{7, 7, 7}, Bin{10, 6, 8}}) {
    for (Dataset d : {Dataset::Random, Dataset::Cut1, Dataset::Cut2}) {
      const ItemDistribution file = ItemDistribution::read_file(kItems + dataset_name(d) + ".json");
      EXPECT_EQ(file, ItemDistribution::builtin(d));
      EXPECT_EQ(file.sequences(bin, 20, 77), generate_sequences(d, bin, 20, 77)) << dataset_name(d) << " " << to_string(bin);
    }
  }
}

TEST(Items, UniformSidesPerAxisAndTheDefaultLengthFillTheBin) {
  const ItemDistribution d = parse(R"({"kind": "uniform", "sides": {"x": [1, 2], "y": [3, 4], "z": [5, 6]}})");
  const Bin bin{10, 10, 12};
  const auto seq = d.sequence(bin, 3);
  // ceil(volume / smallest block volume) = ceil(1200 / (1 * 3 * 5)) = 80: never runs out before the bin is full.
  ASSERT_EQ(seq.size(), 80u);
  std::set<int> xs, ys, zs;
  for (const auto& b : seq) {
    xs.insert(b.x);
    ys.insert(b.y);
    zs.insert(b.z);
  }
  EXPECT_EQ(xs, (std::set<int>{1, 2}));
  EXPECT_EQ(ys, (std::set<int>{3, 4}));
  EXPECT_EQ(zs, (std::set<int>{5, 6}));
  EXPECT_EQ(parse(R"({"kind": "uniform", "sides": [2, 3], "length": 7})").sequence(bin, 1).size(), 7u);
  EXPECT_TRUE(d.contains(Block{2, 3, 5}, bin));
  EXPECT_TRUE(d.contains(Block{3, 2, 5}, bin));  // x and y swapped
  EXPECT_FALSE(d.contains(Block{3, 3, 5}, bin));
  EXPECT_EQ(d.largest_side(bin), 6);
}

TEST(Items, ACatalogueDrawsItsBoxesByWeight) {
  const ItemDistribution d = parse(R"({"kind": "catalogue", "length": 4000, "boxes": [
      {"size": [2, 3, 4], "weight": 3}, {"size": [5, 5, 2]}, {"size": [1, 1, 1], "weight": 0}]})");
  const auto seq = d.sequence(Bin{12, 12, 12}, 9);
  ASSERT_EQ(seq.size(), 4000u);
  std::map<int, int> by_x;
  for (const auto& b : seq) {
    ASSERT_TRUE((b == Block{2, 3, 4}) || (b == Block{5, 5, 2})) << b.x << "x" << b.y << "x" << b.z;
    ++by_x[b.x];
  }
  // 3 : 1, within a few standard deviations (sd of the share ~ 0.007 for 4000 draws).
  EXPECT_NEAR(by_x[2] / 4000.0, 0.75, 0.03);
  EXPECT_FALSE(d.contains(Block{1, 1, 1}, Bin{12, 12, 12}));  // weight 0 is never drawn
  EXPECT_TRUE(d.contains(Block{3, 2, 4}, Bin{12, 12, 12}));
  // Default length: ceil(1728 / 24) (the smallest box that can be drawn is 2x3x4).
  EXPECT_EQ(parse(R"({"kind": "catalogue", "boxes": [{"size": [2, 3, 4]}, {"size": [1, 1, 1], "weight": 0}]})")
                .sequence(Bin{12, 12, 12}, 1)
                .size(),
            72u);
}

TEST(Items, TheRobotSetFillsTheBinExactlyWithEightBlocksOfSidesThreeToFive) {
  const ItemDistribution d = ItemDistribution::read_file(kItems + "robot-8.json");
  const Bin bin{8, 8, 8};
  d.validate_for(bin, 2);
  std::set<std::vector<int>> orders;
  for (uint64_t s = 0; s < 200; ++s) {
    const auto seq = d.sequence(bin, s);
    ASSERT_EQ(seq.size(), 8u);
    EXPECT_EQ(volume(seq), 512);
    for (const auto& b : seq) {
      EXPECT_TRUE(b.x >= 3 && b.x <= 5 && b.y >= 3 && b.y <= 5 && b.z >= 3 && b.z <= 5);
      EXPECT_TRUE(d.contains(b, bin));
    }
    std::vector<int> heights;
    for (const auto& b : seq) heights.push_back(b.z);
    orders.insert(heights);
  }
  EXPECT_GT(orders.size(), 50u);  // random arrival order, not one fixed pattern
  // Grid cuts: every axis split once, shared by the whole bin, so there are at most 2 x 2 x 2
  // distinct sizes up to the x/y swap, all from one cut per axis.
  const auto seq = d.sequence(bin, 11);
  std::set<int> zs;
  for (const auto& b : seq) zs.insert(b.z);
  EXPECT_LE(zs.size(), 2u);
  if (zs.size() == 2) {
    EXPECT_EQ(*zs.begin() + *zs.rbegin(), 8);
  }
  // The future after k blocks is the rest of a fresh sequence: 8 - k blocks.
  EXPECT_EQ(d.future(bin, 5, 3).size(), 5u);
  EXPECT_TRUE(d.future(bin, 5, 8).empty());
}

TEST(Items, APerfectFillWithACountSplitsFurtherUntilItHasThatMany) {
  const ItemDistribution d = parse(R"({"kind": "perfect-fill", "sides": [2, 5], "count": 30, "order": "bottom-up"})");
  const Bin bin{10, 10, 10};
  for (uint64_t s = 0; s < 20; ++s) {
    const auto seq = d.sequence(bin, s);
    ASSERT_EQ(seq.size(), 30u);
    EXPECT_EQ(volume(seq), 1000);
    for (const auto& b : seq) EXPECT_TRUE(std::max({b.x, b.y, b.z}) <= 5 && std::min({b.x, b.y, b.z}) >= 2);
  }
  // No x/y swap with swap_xy false and stacking order: deterministic and volume-exact too.
  const ItemDistribution ns = parse(R"({"kind": "perfect-fill", "order": "stacking", "swap_xy": false})");
  EXPECT_EQ(volume(ns.sequence(Bin{6, 8, 8}, 4)), 6 * 8 * 8);
}

TEST(Items, AMixtureDrawsEachSequenceFromOneOfItsParts) {
  const ItemDistribution d = parse(R"({"kind": "mixture", "weights": [1, 0],
      "of": [{"kind": "uniform", "sides": [3, 3]}, {"kind": "uniform", "sides": [2, 2]}]})");
  for (uint64_t s = 0; s < 10; ++s)
    for (const auto& b : d.sequence(Bin{9, 9, 9}, s)) EXPECT_EQ(b, (Block{3, 3, 3}));
  const ItemDistribution mixed = ItemDistribution::builtin_mixed();
  std::set<size_t> lengths;
  for (uint64_t s = 0; s < 30; ++s) lengths.insert(mixed.sequence(Bin{10, 10, 10}, s).size());
  EXPECT_GT(lengths.size(), 2u);  // Random (125 blocks) and cut sequences of varying length
}

TEST(Items, JsonRoundTripsToAnEqualDistribution) {
  for (const std::string text :
       {R"({"kind": "uniform", "sides": {"x": [1, 2], "y": [3, 4], "z": [5, 6]}, "length": 9, "name": "a"})",
        R"({"kind": "catalogue", "boxes": [{"size": [2, 3, 4], "weight": 0.5}]})",
        R"({"kind": "perfect-fill", "sides": [3, 5], "count": 8, "order": "random", "swap_xy": false})",
        R"({"kind": "perfect-fill", "sides": [3, 5], "count": 8, "cuts": "grid"})",
        R"({"kind": "mixture", "of": [{"kind": "uniform"}, {"kind": "perfect-fill"}], "weights": [2, 1]})"}) {
    const ItemDistribution d = parse(text);
    const ItemDistribution again = ItemDistribution::parse(d.to_json(), "again");
    EXPECT_EQ(again, d) << text;
    EXPECT_EQ(again.sequences(Bin{10, 10, 10}, 5, 1), d.sequences(Bin{10, 10, 10}, 5, 1)) << text;
  }
}

TEST(Items, MalformedFilesAreRefusedNamingTheField) {
  const std::vector<std::pair<std::string, std::string>> cases{
      {"{", "not valid JSON"},
      {"555e5555555555", "not valid JSON"},  // a number out of range: found by fuzz_items
      {R"({"kind": "uniform", "length": 1e99999})", "not valid JSON"},
      {"[1, 2]", "expected an object"},
      {R"({"sides": [2, 3]})", "'kind'"},
      {R"({"kind": "gaussian"})", "'kind': 'gaussian'"},
      {R"({"kind": "uniform", "sidez": [2, 3]})", "'sidez': unknown field"},
      {R"({"kind": "uniform", "sides": [4, 2]})", "'sides': lo 4 is above hi 2"},
      {R"({"kind": "uniform", "sides": [0, 2]})", "'sides[0]'"},
      {R"({"kind": "uniform", "sides": [2, 256]})", "'sides[1]'"},
      {R"({"kind": "uniform", "sides": [2, "3"]})", "'sides[1]'"},
      {R"({"kind": "uniform", "sides": {"x": [1, 2], "y": [1, 2]}})", "missing the range of z"},
      {R"({"kind": "uniform", "length": 0})", "'length'"},
      {R"({"kind": "catalogue", "boxes": []})", "'boxes'"},
      {R"({"kind": "catalogue", "boxes": [{"size": [2, 2]}]})", "'boxes[0].size'"},
      {R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2], "weight": -1}]})", "'boxes[0].weight'"},
      {R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2], "weight": 0}]})", "every weight is 0"},
      {R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2], "colour": 1}]})", "'boxes[0].colour'"},
      {R"({"kind": "perfect-fill", "order": "sideways"})", "'order': 'sideways'"},
      {R"({"kind": "perfect-fill", "sides": {"x": [1, 2], "y": [1, 2], "z": [1, 2]}})", "'sides'"},
      {R"({"kind": "perfect-fill", "swap_xy": 1})", "'swap_xy'"},
      {R"({"kind": "perfect-fill", "cuts": "grid"})", "'cuts': grid cuts need 'count'"},
      {R"({"kind": "perfect-fill", "count": 8, "cuts": "voronoi"})", "'cuts': 'voronoi'"},
      {R"({"kind": "mixture", "of": []})", "'of'"},
      {R"({"kind": "mixture", "of": [{"kind": "uniform", "sides": [9, 1]}]})", "'of[0].sides'"},
      {R"({"kind": "mixture", "of": [{"kind": "uniform"}], "weights": [1, 2]})", "'weights'"},
  };
  for (const auto& c : cases) {
    const std::string& text = c.first;
    const std::string& expected = c.second;
    const std::string msg = error_of([&] { (void)parse(text); });
    EXPECT_NE(msg.find("test.json"), std::string::npos) << text << " -> " << msg;
    EXPECT_NE(msg.find(expected), std::string::npos) << text << " -> " << msg;
  }
  EXPECT_NE(error_of([] { (void)ItemDistribution::read_file("/nonexistent/items.json"); }).find("cannot open"),
            std::string::npos);
  EXPECT_NE(error_of([] { (void)ItemDistribution::read_file("/tmp"); }).find("/tmp: is a directory"), std::string::npos);
}

TEST(Items, BlocksThatCannotFitTheBinOrACutThatCannotBeMadeAreRefused) {
  const Bin bin{10, 10, 10};
  EXPECT_NE(error_of([&] { parse(R"({"kind": "uniform", "sides": [2, 11]})").validate_for(bin, 6); })
                .find("does not fit bin 10x10x10"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              parse(R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2]}, {"size": [12, 2, 2]}]})")
                  .validate_for(bin, 6);
            }).find("'boxes[1].size' 12x2x2"),
            std::string::npos);
  // A 4 x 4 x 8 block fits a 10 x 10 x 5 bin lying down (6 orientations), not standing (1 or 2).
  const ItemDistribution tall = parse(R"({"kind": "catalogue", "boxes": [{"size": [4, 4, 8]}]})");
  EXPECT_EQ(error_of([&] { tall.validate_for(Bin{10, 10, 5}, 6); }), "");
  EXPECT_NE(error_of([&] { tall.validate_for(Bin{10, 10, 5}, 2); }).find("2 allowed orientations"), std::string::npos);
  // One orientation: a 6 x 3 block does not fit a 4 x 8 floor as it arrives, only turned.
  const ItemDistribution wide = parse(R"({"kind": "catalogue", "boxes": [{"size": [6, 3, 2]}]})");
  EXPECT_EQ(error_of([&] { wide.validate_for(Bin{4, 8, 4}, 2); }), "");
  EXPECT_NE(error_of([&] { wide.validate_for(Bin{4, 8, 4}, 1); }).find("1 allowed orientation"), std::string::npos);
  // Sides 3..5 cut every side of a 10-cube at least once: at least 8 blocks, never 7.
  EXPECT_NE(error_of([&] { parse(R"({"kind": "perfect-fill", "sides": [3, 5], "count": 7})").validate_for(bin, 6); })
                .find("exactly 7 blocks"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              parse(R"({"kind": "perfect-fill", "sides": [3, 5], "count": 5, "cuts": "grid"})").validate_for(bin, 6);
            }).find("no grid of exactly 5 blocks"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse(R"({"kind": "perfect-fill", "sides": [4, 4]})").validate_for(bin, 6); })
                .find("cannot be cut"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse(R"({"kind": "uniform"})").validate_for(Bin{3, 10, 10}, 6); }).find("at least 4"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse(R"({"kind": "uniform"})").validate_for(bin, 3); }).find("orientations = 3"),
            std::string::npos);
}

namespace {

// `depth` mixtures, each the only part of the one above it, around a uniform distribution.
std::string nested_mixtures(int depth) {
  std::string text;
  for (int i = 0; i < depth; ++i) text += R"({"kind": "mixture", "of": [)";
  text += R"({"kind": "uniform"})";
  for (int i = 0; i < depth; ++i) text += "]}";
  return text;
}

template <class F>
double seconds_of(F f) {
  const auto t0 = std::chrono::steady_clock::now();
  f();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

TEST(Items, DeepNestingIsRefusedQuicklyWithoutExhaustingTheStack) {
  // 40,000 mixtures overflowed the stack; 10,000 took 793 MB of path strings.
  for (int depth : {10000, 40000}) {
    std::string msg;
    const double s = seconds_of([&] { msg = error_of([&] { (void)parse(nested_mixtures(depth)); }); });
    EXPECT_NE(msg.find("test.json"), std::string::npos) << msg;
    EXPECT_NE(msg.find("nested deeper than"), std::string::npos) << msg;
    EXPECT_LT(s, 1.0) << depth;
  }
  // A mixture 20 levels deep is still an items file.
  EXPECT_EQ(error_of([] { (void)parse(nested_mixtures(20)); }), "");
  // A "sides" value nested 300,000 deep crashed in the message's dump.
  const std::string deep_sides = R"({"kind": "uniform", "sides": )" + std::string(300000, '[') + std::string(300000, ']') + "}";
  EXPECT_NE(error_of([&] { (void)parse(deep_sides); }).find("nested deeper than"), std::string::npos);
}

TEST(Items, MessagesShowAtMostTheStartOfAValue) {
  std::string big = "[";
  for (int i = 0; i < 100000; ++i) big += (i ? ",7" : "7");
  big += "]";
  const std::string msg = error_of([&] { (void)parse(R"({"kind": "uniform", "sides": )" + big + "}"); });
  EXPECT_NE(msg.find("'sides'"), std::string::npos) << msg.substr(0, 300);
  EXPECT_NE(msg.find("[7,7,7"), std::string::npos) << msg.substr(0, 300);
  EXPECT_LT(msg.size(), 400u) << msg.substr(0, 300);
  const std::string kind = error_of([] { (void)parse(R"({"kind": ")" + std::string(100000, 'g') + "\"}"); });
  EXPECT_NE(kind.find("'kind': 'ggg"), std::string::npos) << kind.substr(0, 300);
  EXPECT_LT(kind.size(), 400u);
}

TEST(Items, DuplicateKeysAreRefusedNamingTheKey) {
  EXPECT_NE(error_of([] { (void)parse(R"({"kind": "uniform", "kind": "catalogue"})"); }).find("'kind' appears twice"),
            std::string::npos);
  const std::string msg = error_of([] {
    (void)parse(R"({"kind": "mixture", "of": [{"kind": "uniform"}, {"kind": "uniform", "sides": {"x": [1, 2], "x": [2, 3]}}]})");
  });
  EXPECT_NE(msg.find("'of[1].sides.x' appears twice"), std::string::npos) << msg;
  // The same key in two objects is no duplicate.
  EXPECT_EQ(error_of([] { (void)parse(R"({"kind": "mixture", "of": [{"kind": "uniform"}, {"kind": "uniform"}]})"); }), "");
}

TEST(Items, APerfectFillOfManyPiecesIsQuick) {
  // 32 ^ 3 unit blocks: every cut of every piece stays in reach, so the old scan of all pieces per
  // cut took minutes.
  const ItemDistribution unit = parse(R"({"kind": "perfect-fill", "sides": [1, 1], "count": 32768})");
  std::vector<Block> seq;
  const double s = seconds_of([&] { seq = unit.sequence(Bin{32, 32, 32}, 5); });
  EXPECT_EQ(seq.size(), 32768u);
  EXPECT_LT(s, 5.0);
}

TEST(Items, APerfectFillWithACountDrawsAsBefore) {
  // The same draws as the scan over every piece (these sums are from it): cut sequences of a
  // seed are data (training runs, items files), so a faster search must not change them.
  auto digest = [](const std::vector<Block>& q) {
    uint64_t h = 1469598103934665603ull;
    for (const auto& b : q)
      for (int v : {b.x, b.y, b.z}) h = (h ^ static_cast<uint64_t>(v)) * 1099511628211ull;
    return h;
  };
  const ItemDistribution a = parse(R"({"kind": "perfect-fill", "sides": [2, 5], "count": 30, "order": "bottom-up"})");
  const ItemDistribution b = parse(R"({"kind": "perfect-fill", "sides": [2, 5], "count": 12, "order": "random"})");
  const ItemDistribution c = parse(R"({"kind": "perfect-fill", "sides": [1, 4], "count": 200, "order": "stacking"})");
  std::vector<uint64_t> got;
  for (uint64_t seed : {1, 2, 3}) {
    got.push_back(digest(a.sequence(Bin{10, 10, 10}, seed)));
    got.push_back(digest(b.sequence(Bin{10, 10, 10}, seed)));
    got.push_back(digest(c.sequence(Bin{12, 9, 10}, seed)));
  }
  const std::vector<uint64_t> before{0x2f2862845a9f6311ull, 0xf28935570bf21819ull, 0x4ffceb6a81e6952bull,
                                     0xa953b8932d7f6f6full, 0x473a6a9471d3b421ull, 0x0a5ba2afa6f74ca0ull,
                                     0xf005c62e4e6a3861ull, 0x81a227855a7f6575ull, 0xd355a0cf76bc37d6ull};
  EXPECT_EQ(got, before);
}

TEST(Items, DensitiesAreDrawnInTheirRangeFromTheirOwnStream) {
  const Bin bin{10, 10, 10};
  const ItemDistribution plain = parse(R"({"kind": "uniform", "sides": [1, 5], "length": 150})");
  const ItemDistribution dense = parse(R"({"kind": "uniform", "sides": [1, 5], "length": 150, "density": [0, 1]})");
  const auto a = plain.sequence(bin, 7), b = dense.sequence(bin, 7);
  ASSERT_EQ(a.size(), b.size());
  double lo = 2, hi = -1;
  std::set<double> distinct;
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].x, b[i].x);  // the same sizes: densities have a stream of their own
    EXPECT_EQ(a[i].y, b[i].y);
    EXPECT_EQ(a[i].z, b[i].z);
    EXPECT_EQ(a[i].density, 1.0);
    EXPECT_GT(b[i].density, 0.0);
    EXPECT_LE(b[i].density, 1.0);
    lo = std::min(lo, b[i].density);
    hi = std::max(hi, b[i].density);
    distinct.insert(b[i].density);
  }
  EXPECT_LT(lo, 0.1);
  EXPECT_GT(hi, 0.9);
  EXPECT_GT(distinct.size(), 140u);
  EXPECT_TRUE(dense.sequence(bin, 7) == b);  // same seed, same densities
  EXPECT_TRUE(parse(dense.to_json()) == dense);
  // One density for all, per catalogue box, and perfect fills.
  for (const Block& k : parse(R"({"kind": "uniform", "density": 0.25})").sequence(bin, 3)) EXPECT_EQ(k.density, 0.25);
  const ItemDistribution cat = parse(R"({"kind": "catalogue", "density": [2, 2],
      "boxes": [{"size": [2, 2, 2], "density": 0.5}, {"size": [3, 3, 3]}]})");
  for (const Block& k : cat.sequence(bin, 5)) EXPECT_EQ(k.density, k.x == 2 ? 0.5 : 2.0);
  EXPECT_TRUE(parse(cat.to_json()) == cat);
  for (const Block& k : parse(R"({"kind": "perfect-fill", "density": [0.5, 0.75]})").sequence(bin, 9)) {
    EXPECT_GT(k.density, 0.5);
    EXPECT_LE(k.density, 0.75);
  }
  // Bad densities are refused naming the field.
  for (const auto& [text, field] : std::vector<std::pair<std::string, std::string>>{
           {R"({"kind": "uniform", "density": [1, 0.5]})", "'density'"},
           {R"({"kind": "uniform", "density": [0, 0]})", "'density'"},
           {R"({"kind": "uniform", "density": -1})", "'density'"},
           {R"({"kind": "uniform", "density": "heavy"})", "'density'"},
           {R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2], "density": 0}]})", "'boxes[0].density'"}}) {
    try {
      parse(text);
      ADD_FAILURE() << text;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << text << " -> " << e.what();
    }
  }
}

TEST(Items, SideFractionsScaleTheSidesWithTheBinsSmallestFloorSide) {
  const ItemDistribution d = parse(R"({"kind": "uniform", "side_fractions": [0.1, 0.5], "name": "scaled"})");
  // Bin side B: sides max(1, ceil(0.1 B)) .. floor(0.5 B); 0.1 * 30 = 3.0000000000000004 still gives 3.
  const std::vector<std::tuple<Bin, int, int>> cases{{Bin{10, 10, 10}, 1, 5},  {Bin{20, 20, 20}, 2, 10},
                                                     {Bin{30, 30, 30}, 3, 15}, {Bin{100, 100, 100}, 10, 50},
                                                     {Bin{7, 7, 7}, 1, 3},     {Bin{40, 30, 60}, 3, 15}};
  for (const auto& [bin, lo, hi] : cases) {
    std::set<int> sides;
    for (const auto& seq : d.sequences(bin, 4, 11))
      for (const auto& b : seq) sides.insert({b.x, b.y, b.z});
    EXPECT_EQ(*sides.begin(), lo) << to_string(bin);
    EXPECT_EQ(*sides.rbegin(), hi) << to_string(bin);
    EXPECT_EQ(static_cast<int>(sides.size()), hi - lo + 1) << to_string(bin);  // every side drawn
    EXPECT_EQ(d.largest_side(bin), hi);
    EXPECT_TRUE(d.contains(Block{lo, hi, lo}, bin));
    EXPECT_FALSE(d.contains(Block{hi + 1, lo, lo}, bin));
    // The default length is ceil(volume / smallest block), resolved on this bin.
    EXPECT_EQ(d.sequence(bin, 1).size(), static_cast<size_t>((bin.volume() + lo * lo * lo - 1) / (lo * lo * lo)));
    EXPECT_NO_THROW(d.validate_for(bin, 6));
  }
  EXPECT_EQ(d.label(), "scaled");
  // The same as the cell ranges they resolve to, sequence for sequence.
  EXPECT_EQ(d.sequences(Bin{30, 30, 30}, 3, 5), parse(R"({"kind": "uniform", "sides": [3, 15]})").sequences(Bin{30, 30, 30}, 3, 5));
  // A planner's futures after the preview are drawn at the bin's scale too.
  for (const auto& b : d.future(Bin{50, 50, 50}, 9, 3)) {
    EXPECT_GE(std::min({b.x, b.y, b.z}), 5);
    EXPECT_LE(std::max({b.x, b.y, b.z}), 25);
  }
  const ItemDistribution again = ItemDistribution::parse(d.to_json(), "again");
  EXPECT_EQ(again, d);
  EXPECT_NE(d.to_json().find("side_fractions"), std::string::npos);
  EXPECT_EQ(again.sequences(Bin{20, 20, 20}, 3, 2), d.sequences(Bin{20, 20, 20}, 3, 2));
  const ItemDistribution odd = parse(R"({"kind": "mixture", "of": [{"kind": "uniform", "side_fractions": [0.123456789, 0.3], "length": 5}]})");
  EXPECT_EQ(ItemDistribution::parse(odd.to_json(), "again"), odd);
}

TEST(Items, ASideStepScalesTheSmallBinsItemsWhole) {
  const ItemDistribution stepped = parse(R"({"kind": "uniform", "side_fractions": [0.1, 0.5], "side_step": 0.1})");
  const ItemDistribution plain = parse(R"({"kind": "uniform", "side_fractions": [0.1, 0.5]})");
  // Step 1 (bin 10): the very same sequences as without a step.
  EXPECT_EQ(stepped.sequences(Bin{10, 10, 10}, 5, 3), plain.sequences(Bin{10, 10, 10}, 5, 3));
  // Bin k * 10: every side is k times a side of bin 10's, and in the same order of draws.
  for (int k : {2, 3, 5, 10}) {
    const Bin bin{10 * k, 10 * k, 10 * k};
    const auto big = stepped.sequence(bin, 7);
    const auto small = plain.sequence(Bin{10, 10, 10}, 7);
    ASSERT_EQ(big.size(), small.size()) << k;  // ceil(volume / smallest) is the same count
    for (size_t i = 0; i < big.size(); ++i) {
      EXPECT_EQ(big[i].x, k * small[i].x);
      EXPECT_EQ(big[i].y, k * small[i].y);
      EXPECT_EQ(big[i].z, k * small[i].z);
    }
    EXPECT_EQ(stepped.largest_side(bin), 5 * k);
    EXPECT_TRUE(stepped.contains(Block{k, 5 * k, 2 * k}, bin));
    EXPECT_EQ(stepped.contains(Block{k + 1, 5 * k, 2 * k}, bin), false) << k;  // not a multiple of the step
  }
  // A step that does not divide the range's ends: the multiples inside it (bin 16: step 2, 1.6..8 -> 2..8).
  std::set<int> sides;
  for (const auto& seq : stepped.sequences(Bin{16, 16, 16}, 3, 1))
    for (const auto& b : seq) sides.insert({b.x, b.y, b.z});
  EXPECT_EQ(sides, (std::set<int>{2, 4, 6, 8}));
  EXPECT_EQ(ItemDistribution::parse(stepped.to_json(), "again"), stepped);
  // Refused: no fractions, not a fraction, or no multiple in the range.
  const std::vector<std::pair<std::string, std::string>> bad{
      {R"({"kind": "uniform", "sides": [1, 5], "side_step": 0.1})", "'side_step': needs 'side_fractions'"},
      {R"({"kind": "uniform", "side_fractions": [0.1, 0.5], "side_step": 0})", "'side_step': expected a fraction"},
      {R"({"kind": "uniform", "side_fractions": [0.1, 0.5], "side_step": "0.1"})", "'side_step': expected a fraction"},
  };
  for (const auto& c : bad) {
    const std::string text = c.first, expected = c.second;
    const std::string msg = error_of([&] { (void)parse(text); });
    EXPECT_NE(msg.find(expected), std::string::npos) << text << " -> " << msg;
  }
  const ItemDistribution coarse = parse(R"({"kind": "uniform", "side_fractions": [0.1, 0.3], "side_step": 0.4})");
  const std::string msg = error_of([&] { coarse.validate_for(Bin{10, 10, 10}, 6); });
  EXPECT_NE(msg.find("multiples of 4"), std::string::npos) << msg;
}

TEST(Items, BadSideFractionsAreRefusedNamingTheField) {
  const std::vector<std::pair<std::string, std::string>> cases{
      {R"({"kind": "uniform", "side_fractions": [0, 0.5]})", "'side_fractions[0]': expected a fraction"},
      {R"({"kind": "uniform", "side_fractions": [0.1, 1.5]})", "'side_fractions[1]': expected a fraction"},
      {R"({"kind": "uniform", "side_fractions": [-0.1, 0.5]})", "'side_fractions[0]'"},
      {R"({"kind": "uniform", "side_fractions": [0.1, "0.5"]})", "'side_fractions[1]'"},
      {R"({"kind": "uniform", "side_fractions": [0.5, 0.1]})", "'side_fractions': lo 0.5 is above hi 0.1"},
      {R"({"kind": "uniform", "side_fractions": [0.5]})", "'side_fractions': expected [lo, hi]"},
      {R"({"kind": "uniform", "side_fractions": 0.5})", "'side_fractions': expected [lo, hi]"},
      {R"({"kind": "uniform", "sides": [2, 3], "side_fractions": [0.1, 0.5]})", "'side_fractions': give either"},
      {R"({"kind": "perfect-fill", "side_fractions": [0.1, 0.5]})", "'side_fractions': unknown field"},
  };
  for (const auto& c : cases) {
    const std::string text = c.first, expected = c.second;  // named copies: clang 14 cannot capture a binding
    const std::string msg = error_of([&] { (void)parse(text); });
    EXPECT_NE(msg.find(expected), std::string::npos) << text << " -> " << msg;
  }
  // A range holding no whole side on the bin: refused when the bin is met, naming the field.
  const ItemDistribution narrow = parse(R"({"kind": "uniform", "side_fractions": [0.3, 0.35]})");
  for (const auto& f : std::vector<std::function<void()>>{[&] { narrow.validate_for(Bin{2, 2, 2}, 6); },
                                                          [&] { (void)narrow.sequence(Bin{2, 5, 5}, 1); },
                                                          [&] { (void)narrow.future(Bin{2, 2, 2}, 1, 0); }}) {
    const std::string msg = error_of(f);
    EXPECT_NE(msg.find("'side_fractions'"), std::string::npos) << msg;
    EXPECT_NE(msg.find("holds no whole side"), std::string::npos) << msg;
  }
  EXPECT_NO_THROW(narrow.validate_for(Bin{20, 20, 20}, 6));  // 6..7 on a side of 20
  // A bin too low for the largest block, in the allowed orientations.
  const ItemDistribution d = parse(R"({"kind": "uniform", "side_fractions": [0.1, 0.5]})");
  const std::string low = error_of([&] { d.validate_for(Bin{40, 40, 10}, 2); });
  EXPECT_NE(low.find("'side_fractions': the largest block 20x20x20 does not fit"), std::string::npos) << low;
}

TEST(Items, TheShippedAnyBinSetScalesWithTheBinAndCannotRunOut) {
  const ItemDistribution d = ItemDistribution::read_file(kItems + "anybin.json");
  EXPECT_EQ(d.label(), "anybin");
  for (int side : {10, 20, 30, 50, 100}) {
    const Bin bin{side, side, side};
    d.validate_for(bin, 6);
    const auto seq = d.sequence(bin, 3);
    const int lo = std::max(1, (side + 9) / 10);
    // Enough blocks of the smallest size to fill the bin: the sequence never ends first.
    EXPECT_GE(static_cast<int64_t>(seq.size()) * lo * lo * lo, bin.volume()) << side;
    EXPECT_EQ(d.largest_side(bin), side / 2);
  }
}
