// The any-bin network (NetworkConfig::reference_side): scaled patches, placement features read on
// the cells, wall distances, the spread attention stencil, and the property they exist for: a bin
// k times larger, with every box k times larger, reads exactly as the small one.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "bpp/agent/agent.h"
#include "bpp/agent/network.h"
#include "bpp/agent/patches.h"
#include "planning_situations.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;
using fixtures::expect_setting_travels;
using fixtures::with_config;

NetworkConfig anybin_config() {
  return NetworkConfig{.features = 16, .heads = 2, .layers = 2, .radius = 2, .mlp_hidden = 24, .patch_side = 5,
                       .max_side = 10, .sigmoid_output = false, .placement_features = true, .height_scale = 10,
                       .reference_side = 10};
}

State random_state(const Bin& bin, int max_height, uint64_t seed) {
  tensor::Rng rng(seed);
  State s(bin);
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, static_cast<int>(rng.below(static_cast<uint64_t>(max_height) + 1)));
  return s;
}

// The small state drawn k times finer: every cell a k x k square, every height k times.
State upscaled(const State& small, int k) {
  const Bin& b = small.bin;
  State big(Bin{b.X * k, b.Y * k, b.Z * k});
  for (int x = 0; x < b.X * k; ++x)
    for (int y = 0; y < b.Y * k; ++y) big.set_height(x, y, small.height(x / k, y / k) * k);
  return big;
}

TEST(ScaledPatches, AtScaleOneTheyAreTheCellPatches) {
  const Bin bin{10, 10, 10};
  const State s = random_state(bin, 6, 3);
  const Block b{3, 2, 4};
  const PatchBatch cells = make_patch_batch({&s}, {b}, 5, 10);
  const PatchBatch scaled = make_patch_batch({&s}, {b}, 5, 10, 10);
  EXPECT_EQ(scaled.scale, 1.0f);
  ASSERT_EQ(cells.state_patches.size(), scaled.state_patches.size());
  for (size_t i = 0; i < cells.state_patches.size(); ++i)
    ASSERT_FLOAT_EQ(cells.state_patches[i], scaled.state_patches[i]) << i;
  for (size_t i = 0; i < cells.block_patches.size(); ++i)
    ASSERT_FLOAT_EQ(cells.block_patches[i], scaled.block_patches[i]) << i;
}

TEST(ScaledPatches, SamplesAreTheHighestCellOfTheirSquare) {
  // Bin 20 x 20 x 20 read with R = 10: s = 2, each sample a 2 x 2 square, heights over 20.
  const Bin bin{20, 20, 20};
  const State s = random_state(bin, 12, 5);
  const int L = 5;
  const PatchBatch batch = make_patch_batch({&s}, {Block{4, 6, 2}}, L, 10, 10);
  ASSERT_EQ(batch.scale, 2.0f);
  for (int i = 0; i < bin.X; ++i)
    for (int j = 0; j < bin.Y; ++j)
      for (int u = 0; u < L; ++u)
        for (int v = 0; v < L; ++v) {
          const int x = i + 2 * u, y = j + 2 * v;
          float expected = -1.0f;
          if (x < bin.X && y < bin.Y) {
            int m = 0;
            for (int xx = x; xx < std::min(bin.X, x + 2); ++xx)
              for (int yy = y; yy < std::min(bin.Y, y + 2); ++yy) m = std::max(m, s.height(xx, yy));
            expected = static_cast<float>(m) / 20.0f;
          }
          ASSERT_FLOAT_EQ(batch.state_patches[static_cast<size_t>(((i * bin.Y + j) * L + u) * L + v)], expected)
              << i << "," << j << " sample " << u << "," << v;
        }
  // The block 4 x 6 x 2 covers samples 0..1 along x and 0..2 along y, heights 2 / 20.
  for (int u = 0; u < L; ++u)
    for (int v = 0; v < L; ++v)
      EXPECT_FLOAT_EQ(batch.block_patches[static_cast<size_t>(u * L + v)], u < 2 && v < 3 ? 0.1f : 0.0f);
  // An odd footprint half covers its last sample: 3 x 5 covers 1.5 x 2.5 samples.
  const PatchBatch odd = make_patch_batch({&s}, {Block{3, 5, 2}}, L, 10, 10);
  EXPECT_FLOAT_EQ(odd.block_patches[static_cast<size_t>(1 * L + 2)], 0.1f * 0.5f * 0.5f);
  EXPECT_FLOAT_EQ(odd.block_patches[static_cast<size_t>(0 * L + 1)], 0.1f);
}

TEST(ScaledPatches, PlacementFeaturesMatchTheEnvironmentOnAnyScale) {
  for (const Bin bin : {Bin{10, 10, 10}, Bin{25, 18, 20}, Bin{7, 6, 6}}) {
    const int L = 5, R = 10, S = 10;
    const float s = patch_scale(bin, R, S), unit = s * static_cast<float>(S);
    const State st = random_state(bin, bin.Z / 3, 11);
    const Block b{bin.X / 3, bin.Y / 4 + 1, bin.Z / 2};
    PatchBatch batch = make_patch_batch({&st}, {b}, L, S, R);
    for (int o = 0; o < kNumOrientations; ++o) batch.pairs.push_back({0, o});
    const tensor::Tensor f = placement_features(batch);
    for (int o = 0; o < kNumOrientations; ++o)
      for (int x = 0; x < bin.X; ++x)
        for (int y = 0; y < bin.Y; ++y) {
          const PlacementCheck c = evaluate_placement(st, b, o, x, y);
          const float* r = f.data() + (static_cast<int64_t>(o) * bin.cells() + x * bin.Y + y) * kPlacementFeatures;
          if (!c.inside) {
            for (int k = 0; k < kPlacementFeatures; ++k) ASSERT_EQ(r[k], 0.0f);
            continue;
          }
          const Dims d = oriented(b, o);
          const float z = (static_cast<float>(c.z) + unit - static_cast<float>(bin.Z)) / unit;
          ASSERT_NEAR(r[0], z, 1e-6f) << to_string(bin) << " o " << o << " at " << x << "," << y;
          ASSERT_NEAR(r[1], z + static_cast<float>(d.h) / unit, 1e-6f);
          long holes = 0;
          for (int i = x; i < x + d.w; ++i)
            for (int j = y; j < y + d.l; ++j) holes += c.z - st.height(i, j);
          ASSERT_NEAR(r[2], static_cast<float>(holes) / unit / (static_cast<float>(L) * s * static_cast<float>(L) * s),
                      1e-5f);
          ASSERT_FLOAT_EQ(r[3], static_cast<float>(c.support));
          ASSERT_FLOAT_EQ(r[4], static_cast<float>(c.corners) / 4.0f);
          ASSERT_EQ(r[5], c.fits_height ? 1.0f : 0.0f);
        }
  }
}

TEST(ScaledPatches, WallDistancesAreInUnitsOfTheReferenceBin) {
  // Bin 30 x 20 x 30 read with R = 10: s = 3, distances over s R = 30 cells, from the cell's min
  // corner (so a bin k times larger gives the same distances at cell (k i, k j)).
  const State s(Bin{30, 20, 30});
  const PatchBatch batch = make_patch_batch({&s}, {Block{3, 3, 3}}, 5, 10, 10);
  ASSERT_EQ(batch.walls.size(), 600u * kWallFeatures);
  const float* w = batch.walls.data() + (6 * 20 + 4) * kWallFeatures;
  EXPECT_FLOAT_EQ(w[0], 6.0f / 30.0f);
  EXPECT_FLOAT_EQ(w[1], 24.0f / 30.0f);
  EXPECT_FLOAT_EQ(w[2], 4.0f / 30.0f);
  EXPECT_FLOAT_EQ(w[3], 16.0f / 30.0f);
  EXPECT_TRUE(make_patch_batch({&s}, {Block{3, 3, 3}}, 5, 30).walls.empty());  // cell patches carry none
}

TEST(AnyBinNetwork, ABinKTimesLargerReadsAsTheSmallOne) {
  // The same heightmap and block drawn k times finer: at every cell (k i, k j) of the large bin
  // the network gives exactly (up to float rounding) what it gives at (i, j) of the small one,
  // because every input there is the same (patches over k x k squares, features, walls) and the
  // attention stencil, spread k cells apart, meets only such cells.
  tensor::Rng rng(7);
  GREViTNetwork net(anybin_config(), rng);
  // A random head (it starts at zero, which would make every output equal).
  for (autograd::Variable p : net.parameters())
    if (p.value().numel() <= 17)
      for (int64_t i = 0; i < p.value().numel(); ++i) p.value().data()[i] = 0.3f * static_cast<float>(rng.normal());
  const State small = random_state(Bin{10, 10, 10}, 6, 17);
  const Block b{3, 2, 4};
  PatchBatch sb = make_patch_batch(net.config(), {&small}, {b});
  for (int o = 0; o < kNumOrientations; ++o) sb.pairs.push_back({0, o});
  autograd::NoGradGuard no_grad;
  const tensor::Tensor q_small = net.forward(sb).value();
  for (const int k : {2, 3}) {
    const State big = upscaled(small, k);
    PatchBatch bb = make_patch_batch(net.config(), {&big}, {Block{3 * k, 2 * k, 4 * k}});
    ASSERT_EQ(bb.scale, static_cast<float>(k));
    bb.pairs = sb.pairs;
    const tensor::Tensor q_big = net.forward(bb).value();
    const int Nb = big.bin.cells(), Ns = small.bin.cells();
    float largest = 0.0f;
    for (int o = 0; o < kNumOrientations; ++o)
      for (int i = 0; i < 10; ++i)
        for (int j = 0; j < 10; ++j) {
          const float a = q_small.data()[o * Ns + i * 10 + j], c = q_big.data()[o * Nb + (k * i) * big.bin.Y + k * j];
          largest = std::max(largest, std::abs(a));
          ASSERT_NEAR(a, c, 2e-5f) << "k " << k << " o " << o << " cell " << i << "," << j;
        }
    EXPECT_GT(largest, 0.05f);  // the outputs are not all zero
  }
}

TEST(AnyBinNetwork, ReadsBinsBeyondItsTrainingSideAndSavesItsSetting) {
  const NetworkConfig c = anybin_config();
  EXPECT_EQ(c.cannot_read(Bin{100, 100, 100}), "");
  EXPECT_EQ(c.cannot_read(Bin{100, 40, 255}), "");
  NetworkConfig cells = c;
  cells.reference_side = 0;
  EXPECT_NE(cells.cannot_read(Bin{12, 10, 10}).find("larger than the training bin"), std::string::npos);
  EXPECT_NE(cells.cannot_read(Bin{10, 10, 12}).find("taller"), std::string::npos);
  // The setting travels in the metadata; models written before it read as 0.
  const auto m = c.to_metadata("critic.");
  EXPECT_EQ(m.at("critic.reference_side"), "10");
  EXPECT_EQ(NetworkConfig::from_metadata(m, "critic.", "test"), c);
  EXPECT_EQ(cells.to_metadata("critic.").count("critic.reference_side"), 0u);
  auto broken = m;
  broken["critic.placement_features"] = "0";
  EXPECT_THROW(NetworkConfig::from_metadata(broken, "critic.", "test"), std::runtime_error);
  tensor::Rng rng(1);
  GREViTNetwork net(c, rng);
  int64_t floats = 0;
  for (const auto& p : net.parameters()) floats += p.value().numel();
  EXPECT_EQ(c.parameter_count(), floats);
  // A batch of cell patches is refused by the scaled network, and the reverse.
  const State s(Bin{10, 10, 10});
  PatchBatch plain = make_patch_batch({&s}, {Block{2, 2, 2}}, 5, 10);
  plain.pairs = {{0, 0}};
  EXPECT_THROW(net.forward(plain), std::invalid_argument);
  EXPECT_THROW(make_patch_batch({&s}, {Block{2, 2, 2}}, 5, 0, 10), std::invalid_argument);
}

TEST(AnyBinNetwork, GradientsReachTheWallEmbedding) {
  tensor::Rng rng(3);
  GREViTNetwork net(anybin_config(), rng);
  for (autograd::Variable p : net.parameters())
    if (p.value().numel() <= 17)
      for (int64_t i = 0; i < p.value().numel(); ++i) p.value().data()[i] = 0.3f * static_cast<float>(rng.normal());
  const State s = random_state(Bin{14, 12, 14}, 5, 9);
  PatchBatch batch = make_patch_batch(net.config(), {&s}, {Block{3, 4, 2}});
  batch.pairs = {{0, 0}, {0, 3}};
  autograd::sum_all(net.forward(batch)).backward();
  for (const auto& [name, p] : net.named_parameters())
    if (name.rfind("wall_embed", 0) == 0) {
      float total = 0.0f;
      for (int64_t i = 0; i < p.grad().numel(); ++i) total += std::abs(p.grad().data()[i]);
      EXPECT_GT(total, 0.0f) << name;
    }
}

}  // namespace

namespace {

TEST(AnyBinNetwork, FlushPlacementsTravelInTheMetadataAndNarrowTheDecision) {
  NetworkConfig c = anybin_config();
  c.flush_placements = true;
  expect_setting_travels(anybin_config(), c, "flush_placements", "1", {"2"});
  tensor::Rng rng(2);
  const auto flush = std::make_shared<const GREViTNetwork>(c, rng);
  c.flush_placements = false;
  const GREViTNetwork all(c, rng);
  const State s(Bin{12, 12, 12});
  const Block b{2, 3, 2};
  const std::vector<uint8_t> feasible = feasibility_mask(s, b, 6);
  std::vector<uint8_t> storage;
  EXPECT_EQ(decision_mask(all, s, b, feasible.data(), storage), feasible.data());
  const uint8_t* narrowed = decision_mask(*flush, s, b, feasible.data(), storage);
  std::vector<uint8_t> expected = feasible;
  keep_flush_actions(s, b, expected.data());
  EXPECT_TRUE(std::equal(expected.begin(), expected.end(), narrowed));
  // The greedy policy of the flush model picks a flush action on the empty floor: a corner.
  GREViTPolicy policy(flush);
  const Action a = decode_action(s.bin, policy.choose(s, b, feasible.data()));
  const Dims d = oriented(b, a.o);
  EXPECT_TRUE(a.x == 0 || a.x + d.w == 12);
  EXPECT_TRUE(a.y == 0 || a.y + d.l == 12);
}

}  // namespace

namespace {

NetworkConfig lattice_config() {
  NetworkConfig c = anybin_config();
  c.reference_side = 8;  // bin 10 reads at s = 1.25: a bin k times larger is no multiple of it
  c.lattice_reading = true;
  return c;
}

TEST(LatticeReading, PitchIsTheCoarsestLatticeOfStateAndBlockUpToTheScale) {
  const State small = random_state(Bin{10, 10, 10}, 6, 4);
  EXPECT_EQ(lattice_pitch(small, Block{2, 2, 2}, 1.25f), 1);  // s < 2: never coarser
  const State big = upscaled(small, 6);
  EXPECT_EQ(lattice_pitch(big, Block{12, 6, 18}, 7.5f), 6);
  EXPECT_EQ(lattice_pitch(big, Block{12, 6, 18}, 5.0f), 3);   // at most s: the largest divisor below it
  EXPECT_EQ(lattice_pitch(big, Block{12, 6, 9}, 7.5f), 3);    // a side of 9: the lattice of 3
  EXPECT_EQ(lattice_pitch(big, Block{12, 5, 18}, 7.5f), 1);
  State broken = big;
  broken.set_height(7, 13, broken.height(7, 13) + 1);  // one cell off its square's height
  EXPECT_EQ(lattice_pitch(broken, Block{12, 6, 18}, 7.5f), 1);
  EXPECT_EQ(lattice_pitch(State(Bin{60, 30, 60}), Block{10, 20, 30}, 7.5f), 5);  // empty: the floor's and block's gcd
}

TEST(LatticeReading, ABinKTimesLargerReadsExactlyAsTheSmallOneWhateverTheScale) {
  tensor::Rng rng(11);
  GREViTNetwork net(lattice_config(), rng);
  for (autograd::Variable p : net.parameters())
    if (p.value().numel() <= 17)
      for (int64_t i = 0; i < p.value().numel(); ++i) p.value().data()[i] = 0.3f * static_cast<float>(rng.normal());
  NetworkConfig plain_config = lattice_config();
  plain_config.lattice_reading = false;
  const auto plain = with_config(net, plain_config);
  const State small = random_state(Bin{10, 10, 10}, 6, 23);
  const Block b{3, 2, 4};
  const std::vector<uint8_t> all_small(static_cast<size_t>(small.bin.num_actions()), 1);
  const tensor::Tensor q_small = evaluate_all_actions(net, {&small}, {b}, {all_small.data()}, 0.0f);
  for (const int k : {3, 10}) {
    const State big = upscaled(small, k);
    const Block bb{3 * k, 2 * k, 4 * k};
    const std::vector<uint8_t> all_big(static_cast<size_t>(big.bin.num_actions()), 1);
    const tensor::Tensor q_big = evaluate_all_actions(net, {&big}, {bb}, {all_big.data()}, 0.0f);
    const tensor::Tensor q_cells = evaluate_all_actions(*plain, {&big}, {bb}, {all_big.data()}, 0.0f);
    const int Nb = big.bin.cells(), Ns = small.bin.cells();
    float cell_reading_gap = 0.0f;
    for (int o = 0; o < kNumOrientations; ++o)
      for (int i = 0; i < 10; ++i)
        for (int j = 0; j < 10; ++j) {
          const int at = o * Nb + (k * i) * big.bin.Y + k * j;
          const float a = q_small.data()[o * Ns + i * 10 + j];
          ASSERT_NEAR(a, q_big.data()[at], 2e-5f) << "k " << k << " o " << o << " cell " << i << "," << j;
          cell_reading_gap = std::max(cell_reading_gap, std::abs(a - q_cells.data()[at]));
        }
    // Read cell by cell (s = 1.25 k, rounded on the fine grid) the large bin is another state.
    EXPECT_GT(cell_reading_gap, 1e-3f) << "k " << k;
    // In a batch beside a state off the lattice each state keeps its own reading.
    const State rough = random_state(big.bin, 4 * k, 5);
    const tensor::Tensor q_pair =
        evaluate_all_actions(net, {&rough, &big}, {bb, bb}, {all_big.data(), all_big.data()}, 0.0f);
    const tensor::Tensor q_rough = evaluate_all_actions(net, {&rough}, {bb}, {all_big.data()}, 0.0f);
    const int A = big.bin.num_actions();
    for (int a = 0; a < A; ++a) {
      ASSERT_EQ(q_pair.data()[a], q_rough.data()[a]) << a;
      ASSERT_EQ(q_pair.data()[A + a], q_big.data()[a]) << a;
    }
  }
}

TEST(LatticeReading, TravelsInTheMetadataAndTheStencilFollowsThePitch) {
  NetworkConfig c = anybin_config();
  c.lattice_reading = true;
  expect_setting_travels(anybin_config(), c, "lattice_reading", "1", {"yes"});
  // Offsets p round(k s / p): at s = 12.5 and p = 10 those of s = 1.25, ten times.
  for (int k = -3; k <= 3; ++k) EXPECT_EQ(nn::kernels::grid_offset(k, 12.5f, 10), 10 * nn::kernels::grid_offset(k, 1.25f));
  EXPECT_EQ(nn::kernels::grid_offset(1, 12.5f), 13);  // cell by cell
  EXPECT_THROW(nn::kernels::make_grid_neighbourhood(20, 20, 1, 2.5f, 3), std::invalid_argument);  // s < p
  const State s(Bin{30, 30, 30});
  EXPECT_THROW(make_patch_batch({&s}, {Block{3, 3, 3}}, 5, 10, 0, 3), std::invalid_argument);   // no scaled patches
  EXPECT_THROW(make_patch_batch({&s}, {Block{3, 3, 3}}, 5, 10, 8, 4), std::invalid_argument);   // s = 3.75 < 4
  EXPECT_EQ(make_patch_batch({&s}, {Block{3, 3, 3}}, 5, 10, 8, 3).pitch, 3);
}

}  // namespace
