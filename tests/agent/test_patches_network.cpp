// Patches on hand-made states, and the GREViT network's shapes, pair handling and bin sizes.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "bpp/agent/agent.h"
#include "bpp/agent/patches.h"
#include "nn/safetensors.h"
#include "tensor/ops.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;

TEST(Patches, PatchSideIsHalfTheLongerSide) {
  EXPECT_EQ(patch_side_for(Bin{10, 10, 10}), 5);
  EXPECT_EQ(patch_side_for(Bin{9, 9, 9}), 4);
  EXPECT_EQ(patch_side_for(Bin{7, 10, 5}), 5);
  EXPECT_EQ(patch_side_for(Bin{3, 2, 4}), 1);
  // An item distribution with longer sides than floor(max side / 2) gets a patch that holds them,
  // up to the bin's floor.
  EXPECT_EQ(patch_side_for(Bin{10, 10, 10}, 4), 5);
  EXPECT_EQ(patch_side_for(Bin{10, 10, 10}, 7), 7);
  EXPECT_EQ(patch_side_for(Bin{8, 8, 12}, 12), 8);
}

TEST(Patches, ABlockLongerThanHalfTheBinFitsItsPatchWhole) {
  // A 7 x 6 footprint on a 10 x 10 bin: L_p = 5 clips it to 5 x 5, the distribution's L_p = 7 holds
  // every one of its 42 cells.
  const Block b{7, 6, 3};
  auto cells = [&](int patch_side) {
    std::vector<float> p(static_cast<size_t>(patch_side * patch_side));
    block_patch(b, 0, 10, patch_side, 10, p.data());
    return static_cast<int>(std::count_if(p.begin(), p.end(), [](float v) { return v != 0.0f; }));
  };
  EXPECT_EQ(cells(patch_side_for(Bin{10, 10, 10})), 25);
  EXPECT_EQ(cells(patch_side_for(Bin{10, 10, 10}, 7)), 42);
}

TEST(Patches, StatePatchesOverlapWithMinusOneOutside) {
  // 4x4 bin, Z = 4, L_p = 2. Heights: h[x][y] = x + y (capped at 4).
  State s(Bin{4, 4, 4});
  for (int x = 0; x < 4; ++x)
    for (int y = 0; y < 4; ++y) s.set_height(x, y, std::min(x + y, 4));
  std::vector<float> p(16 * 4);
  state_patches(s, 2, 0, p.data());
  auto patch = [&](int x, int y) { return std::vector<float>(p.begin() + (x * 4 + y) * 4, p.begin() + (x * 4 + y) * 4 + 4); };
  // Cell (0,0): heights (0,0) (0,1) (1,0) (1,1) = 0 1 1 2, divided by Z.
  EXPECT_EQ(patch(0, 0), (std::vector<float>{0.0f, 0.25f, 0.25f, 0.5f}));
  // Cell (1,2): (1,2)=3 (1,3)=4 (2,2)=4 (2,3)=4 (capped).
  EXPECT_EQ(patch(1, 2), (std::vector<float>{0.75f, 1.0f, 1.0f, 1.0f}));
  // Cell (3,3): only itself is inside the bin.
  EXPECT_EQ(patch(3, 3), (std::vector<float>{1.0f, -1.0f, -1.0f, -1.0f}));
  // Cell (3,0): the +x neighbours are outside.
  EXPECT_EQ(patch(3, 0), (std::vector<float>{0.75f, 1.0f, -1.0f, -1.0f}));
}

TEST(Patches, BlockPatchPerOrientation) {
  const Block b{2, 3, 4};  // o0 = (2,3,4), o3 = (4,2,3) -> w clipped to L_p
  std::vector<float> p(9);
  block_patch(b, 0, 10, 3, 0, p.data());
  EXPECT_EQ(p, (std::vector<float>{0.4f, 0.4f, 0.4f, 0.4f, 0.4f, 0.4f, 0, 0, 0}));
  block_patch(b, 1, 10, 3, 0, p.data());  // (3,2,4)
  EXPECT_EQ(p, (std::vector<float>{0.4f, 0.4f, 0, 0.4f, 0.4f, 0, 0.4f, 0.4f, 0}));
  block_patch(b, 3, 10, 3, 0, p.data());  // (4,2,3): rows clipped to 3
  EXPECT_EQ(p, (std::vector<float>{0.3f, 0.3f, 0, 0.3f, 0.3f, 0, 0.3f, 0.3f, 0}));
}

TEST(Patches, HeightsAreMeasuredFromTheLidInUnitsOfTheModelsScale) {
  // Scale 6 on a 4-high bin: the lid at 1, a cell of height H reads (H + 2) / 6.
  State s(Bin{4, 4, 4});
  s.set_height(0, 0, 3);
  std::vector<float> p(16 * 4);
  state_patches(s, 2, 6, p.data());
  EXPECT_FLOAT_EQ(p[0], 5.0f / 6.0f);
  EXPECT_FLOAT_EQ(p[1], 2.0f / 6.0f);
  std::vector<float> b(4);
  block_patch(Block{1, 1, 3}, 0, 4, 2, 6, b.data());
  EXPECT_FLOAT_EQ(b[0], 0.5f);
  // A 6x6x8 bin and a 6x6x10 bin whose floor is two cells higher have the same free space above
  // them: with scale 10 they read the same.
  State low(Bin{6, 6, 8}), high(Bin{6, 6, 10});
  tensor::Rng rng(3);
  for (int x = 0; x < 6; ++x)
    for (int y = 0; y < 6; ++y) {
      const int h = static_cast<int>(rng.below(9));
      low.set_height(x, y, h);
      high.set_height(x, y, h + 2);
    }
  const PatchBatch a = make_patch_batch({&low}, {Block{2, 3, 4}}, 3, 10);
  const PatchBatch c = make_patch_batch({&high}, {Block{2, 3, 4}}, 3, 10);
  EXPECT_EQ(a.state_patches, c.state_patches);
  EXPECT_EQ(a.block_patches, c.block_patches);
  // A bin taller than the scale is refused: the model never saw such heights.
  State tall(Bin{4, 4, 12});
  EXPECT_THROW(make_patch_batch({&tall}, {Block{1, 1, 1}}, 2, 10), std::invalid_argument);
}

TEST(Patches, FeasibleOrientationsSkipDuplicatesAndBlocked) {
  const Bin bin{10, 10, 10};
  State s(bin);
  std::vector<const State*> states{&s, &s};
  std::vector<Block> blocks{{2, 2, 2}, {2, 3, 4}};
  PatchBatch batch = make_patch_batch(states, blocks, 5, 10);
  const auto m0 = feasibility_mask(s, blocks[0], 6), m1 = feasibility_mask(s, blocks[1], 6);
  add_feasible_orientations(batch, {m0.data(), m1.data()});
  // The cube offers one orientation, the 2x3x4 block all six.
  ASSERT_EQ(batch.pairs.size(), 7u);
  EXPECT_EQ(batch.pairs[0].sample, 0);
  EXPECT_EQ(batch.pairs[0].orientation, 0);
  for (int o = 0; o < 6; ++o) EXPECT_EQ(batch.pairs[static_cast<size_t>(1 + o)].orientation, o);
}

NetworkConfig tiny_config() {
  return NetworkConfig{.features = 8, .heads = 2, .layers = 2, .radius = 1, .mlp_hidden = 16, .patch_side = 3,
                       .max_side = 6};
}

TEST(Network, OneOutputPerPairAndCellOnAnyBinUpToTheTrainingSize) {
  tensor::Rng rng(1);
  GREViTNetwork net(tiny_config(), rng);
  for (const Bin bin : {Bin{6, 6, 6}, Bin{4, 5, 6}, Bin{1, 1, 3}}) {
    State s(bin);
    PatchBatch batch = make_patch_batch({&s}, {Block{1, 1, 1}}, 3, 10);
    batch.pairs = {{0, 0}, {0, 2}};
    autograd::NoGradGuard g;
    EXPECT_EQ(net.forward(batch).shape(), (tensor::Shape{2, bin.cells()}));
  }
  State big(Bin{7, 6, 6});
  PatchBatch batch = make_patch_batch({&big}, {Block{1, 1, 1}}, 3, 10);
  batch.pairs = {{0, 0}};
  EXPECT_THROW(net.forward(batch), std::invalid_argument);
}

TEST(Network, OrientationsAreIndependentInputs) {
  // The row of a pair depends on that pair's orientation only, not on which other pairs share the batch.
  tensor::Rng rng(2);
  NetworkConfig c = tiny_config();
  GREViTNetwork net(c, rng);
  for (auto p : net.parameters()) {  // the head starts at zero: give it weights so outputs differ
    tensor::Rng r2(5);
    const tensor::Tensor t = tensor::randn(p.shape(), r2, 0.3f);
    std::copy(t.data(), t.data() + t.numel(), p.value().data());
  }
  State s(Bin{6, 6, 6});
  s.set_height(1, 1, 3);
  PatchBatch all = make_patch_batch({&s}, {Block{1, 2, 3}}, 3, 10);
  all.pairs = {{0, 0}, {0, 1}, {0, 4}};
  PatchBatch one = all;
  one.pairs = {{0, 4}};
  autograd::NoGradGuard g;
  const auto a = net.forward(all).value(), b = net.forward(one).value();
  for (int n = 0; n < 36; ++n) EXPECT_FLOAT_EQ(a.data()[2 * 36 + n], b.data()[n]);
  EXPECT_NE(a.data()[0], a.data()[36]);  // different orientations do differ
}

// Which tokens' outputs can depend on a cell: the cell's entries in every state patch are set to
// NaN, and a token whose output comes out NaN read that cell somewhere (every op of the network
// propagates NaN, and a token never touches a value outside its receptive field, so the test is
// exact: no output change can round away). Returns, per cell, how many of the 6 * X * Y tokens
// stayed finite (did not see it).
std::vector<int> tokens_blind_to_each_cell(const NetworkConfig& config, const Bin& bin) {
  tensor::Rng rng(11);
  GREViTNetwork net(config, rng);
  State s(bin);
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, static_cast<int>(rng.below(static_cast<uint64_t>(bin.Z / 2))));
  PatchBatch clean = make_patch_batch({&s}, {Block{2, 3, 4}}, config.patch_side, config.height_scale);
  for (int o = 0; o < kNumOrientations; ++o) clean.pairs.push_back({0, o});
  const int L = config.patch_side;
  std::vector<int> blind;
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y) {
      PatchBatch batch = clean;
      for (int i = std::max(0, x - L + 1); i <= x; ++i)  // the tokens whose patch holds (x, y)
        for (int j = std::max(0, y - L + 1); j <= y; ++j)
          batch.state_patches[static_cast<size_t>(((i * bin.Y + j) * L + (x - i)) * L + (y - j))] =
              std::numeric_limits<float>::quiet_NaN();
      autograd::NoGradGuard g;
      const std::vector<float> q = net.forward(batch).value().to_vector();
      blind.push_back(static_cast<int>(std::count_if(q.begin(), q.end(), [](float v) { return std::isfinite(v); })));
    }
  return blind;
}

TEST(Network, TheDefaultCriticSeesTheWholeTrainingBinFromEveryToken) {
  const std::vector<int> blind = tokens_blind_to_each_cell(AgentConfig{}.critic, Bin{10, 10, 10});
  for (size_t c = 0; c < blind.size(); ++c) EXPECT_EQ(blind[c], 0) << "cell (" << c / 10 << ", " << c % 10 << ")";
}

TEST(Network, AShallowCriticDoesNotSeeTheWholeBin) {
  // The coverage test above can fail: one radius-1 layer on L_p = 5 sees [i-1, i+5] x [j-1, j+5]
  // only, so the corner cell (9, 9) is invisible to the tokens with x < 4 or y < 4.
  NetworkConfig shallow = AgentConfig{}.critic;
  shallow.layers = 1;
  shallow.radius = 1;
  const std::vector<int> blind = tokens_blind_to_each_cell(shallow, Bin{10, 10, 10});
  const int tokens_left_of_4 = 6 * (100 - 6 * 6);  // tokens with x < 4 or y < 4, six orientations
  EXPECT_EQ(blind[99], tokens_left_of_4);
  EXPECT_EQ(blind[0], 6 * (100 - 2 * 2));  // cell (0, 0): only tokens with x, y <= 1 see it
}

TEST(Network, GradientsMatchFiniteDifferences) {
  tensor::Rng rng(3);
  NetworkConfig c = tiny_config();
  c.layers = 1;
  GREViTNetwork net(c, rng);
  for (auto p : net.parameters()) {
    tensor::Rng r2(p.value().numel());
    const tensor::Tensor t = tensor::randn(p.shape(), r2, 0.3f);
    std::copy(t.data(), t.data() + t.numel(), p.value().data());
  }
  State s(Bin{3, 3, 6});
  s.set_height(0, 1, 2);
  PatchBatch batch = make_patch_batch({&s, &s}, {Block{1, 2, 3}, Block{2, 1, 1}}, 3, 10);
  batch.pairs = {{0, 0}, {1, 3}, {0, 5}};
  const auto r = autograd::gradcheck_parameters([&] { return net.forward(batch); }, net.parameters(),
                                                {.eps = 1e-2f, .atol = 3e-3f, .rtol = 3e-2f}, 4);
  EXPECT_TRUE(r.ok) << r.message;
  EXPECT_GT(net.parameters().size(), 10u);
}

TEST(Network, PairsToActionsPlacesRowsAndRoutesGradients) {
  const autograd::Variable out(tensor::Tensor::from_vector({2, 2}, {1, 2, 3, 4}), true);
  autograd::Variable full = pairs_to_actions(out, {{1, 5}, {0, 0}}, 2, -7.0f);
  ASSERT_EQ(full.shape(), (tensor::Shape{2, 12}));
  EXPECT_EQ(full.value().data()[0], 3.0f);
  EXPECT_EQ(full.value().data()[1], 4.0f);
  EXPECT_EQ(full.value().data()[12 + 10], 1.0f);
  EXPECT_EQ(full.value().data()[12 + 11], 2.0f);
  EXPECT_EQ(full.value().data()[5], -7.0f);
  tensor::Tensor g = tensor::Tensor::zeros({2, 12});
  g.data()[12 + 10] = 1.5f;
  g.data()[1] = 2.5f;
  g.data()[5] = 9.0f;  // a filled entry: its gradient goes nowhere
  full.backward(g);
  EXPECT_EQ(out.grad().to_vector(), (std::vector<float>{1.5f, 0.0f, 0.0f, 2.5f}));
}

TEST(Network, PlacementFeaturesMatchTheEnvironment) {
  // Every (orientation, cell) token of random mid-episode states: its features against the
  // environment's own evaluation of that placement.
  const Bin bin{7, 6, 6};  // low enough that some placements overflow it
  const int L = patch_side_for(bin);
  tensor::Rng rng(21);
  for (int trial = 0; trial < 20; ++trial) {
    State s(bin);
    for (int x = 0; x < bin.X; ++x)
      for (int y = 0; y < bin.Y; ++y) s.set_height(x, y, static_cast<int>(rng.below(3)) + (x > 3 ? 2 : 0));
    const Block b{1 + static_cast<int>(rng.below(3)), 2 + static_cast<int>(rng.below(2)), 1 + static_cast<int>(rng.below(3))};
    PatchBatch batch = make_patch_batch({&s}, {b}, L, 0);
    for (int o = 0; o < kNumOrientations; ++o) batch.pairs.push_back({0, o});
    const tensor::Tensor f = placement_features(batch);
    for (int o = 0; o < kNumOrientations; ++o)
      for (int x = 0; x < bin.X; ++x)
        for (int y = 0; y < bin.Y; ++y) {
          const PlacementCheck c = evaluate_placement(s, b, o, x, y);
          const float* r = f.data() + (static_cast<int64_t>(o) * bin.cells() + x * bin.Y + y) * kPlacementFeatures;
          if (!c.inside) {
            for (int k = 0; k < kPlacementFeatures; ++k) EXPECT_EQ(r[k], 0.0f);
            continue;
          }
          const Dims d = oriented(b, o);
          const float Z = static_cast<float>(bin.Z);
          EXPECT_FLOAT_EQ(r[0], static_cast<float>(c.z) / Z);
          EXPECT_FLOAT_EQ(r[1], static_cast<float>(c.z + d.h) / Z);
          long holes = 0;
          for (int i = x; i < x + d.w; ++i)
            for (int j = y; j < y + d.l; ++j) holes += c.z - s.height(i, j);
          EXPECT_NEAR(r[2], static_cast<float>(holes) / Z / static_cast<float>(L * L), 1e-6f);
          EXPECT_FLOAT_EQ(r[3], static_cast<float>(c.support));
          EXPECT_FLOAT_EQ(r[4], static_cast<float>(c.corners) / 4.0f);
          EXPECT_EQ(r[5], c.fits_height ? 1.0f : 0.0f);
        }
  }
}

TEST(Network, PlacementFeaturesAreSavedInTheModel) {
  AgentConfig config;
  config.critic = tiny_config();
  config.critic.placement_features = true;
  config.actor = tiny_config();
  GREViTAgent agent(config, 4);
  const std::string path = ::testing::TempDir() + "/grevit_model_features.safetensors";
  save_model(path, agent, {});
  auto net = load_model(path);
  EXPECT_TRUE(net->config().placement_features);
  const State s(Bin{4, 4, 4});
  const auto mask = feasibility_mask(s, Block{2, 1, 1}, kNumOrientations);
  const auto q1 = evaluate_all_actions(agent.critic(), {&s}, {Block{2, 1, 1}}, {mask.data()}, 0.0f);
  const auto q2 = evaluate_all_actions(*net, {&s}, {Block{2, 1, 1}}, {mask.data()}, 0.0f);
  EXPECT_TRUE(tensor::allclose(q1, q2, 0, 0));
}

TEST(Model, SaveAndLoadRoundTripAndRejectOtherFiles) {
  AgentConfig config;
  config.critic = tiny_config();
  config.actor = tiny_config();
  GREViTAgent agent(config, 4);
  const std::string path = ::testing::TempDir() + "/grevit_model_test.safetensors";
  save_model(path, agent, {{"note", "test"}});
  std::map<std::string, std::string> meta;
  auto net = load_model(path, &meta);
  EXPECT_EQ(net->config(), config.critic);
  EXPECT_EQ(meta.at("note"), "test");
  const auto a = agent.critic().state(), b = net->state();
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_TRUE(tensor::allclose(a[i].second, b[i].second, 0, 0)) << a[i].first;
  // A safetensors file that is not a model is refused with the file's name.
  const std::string other = ::testing::TempDir() + "/grevit_not_a_model.safetensors";
  nn::save_safetensors(other, {{"x", tensor::Tensor::zeros({2})}});
  try {
    load_model(other);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(other), std::string::npos);
  }
}

}  // namespace

namespace {

int64_t floats_of(const GREViTNetwork& net) {
  int64_t n = 0;
  for (const auto& p : net.parameters()) n += p.value().numel();
  return n;
}

}  // namespace

// load_model checks a file's tensors against parameter_count() before building the network: the
// count must be the built network's, for every kind of configuration.
TEST(Network, ParameterCountIsTheBuiltNetworks) {
  tensor::Rng rng(1);
  for (const NetworkConfig& c :
       {NetworkConfig{}, NetworkConfig{.features = 8, .heads = 2, .layers = 0, .radius = 0, .mlp_hidden = 3,
                                       .patch_side = 2, .max_side = 3},
        NetworkConfig{.features = 12, .heads = 3, .layers = 2, .radius = 5, .mlp_hidden = 7, .patch_side = 4,
                      .max_side = 7, .sigmoid_output = false, .placement_features = true, .height_scale = 0}})
    EXPECT_EQ(c.parameter_count(), floats_of(GREViTNetwork(c, rng))) << c.features;
}

TEST(Network, ModelMetadataIsBoundedAndCheckedAgainstTheTensors) {
  const std::string path = ::testing::TempDir() + "/grevit_bounded_model.safetensors";
  tensor::Rng rng(2);
  const NetworkConfig small{.features = 8, .heads = 2, .layers = 1, .radius = 1, .mlp_hidden = 8, .patch_side = 3,
                            .max_side = 6, .height_scale = 6};
  GREViTNetwork net(small, rng);
  auto meta = small.to_metadata("critic.");
  meta["format"] = "grevit-critic-1";
  auto error_with = [&](const std::string& key, const std::string& value) {
    auto m = meta;
    m[key] = value;
    nn::save_safetensors(path, net.state(), m);
    try {
      load_model(path);
    } catch (const std::runtime_error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_EQ(error_with("critic.layers", "1"), "");  // the file as written loads
  for (const auto& [key, value] : std::vector<std::pair<std::string, std::string>>{
           {"critic.layers", "100000"}, {"critic.radius", "2124266926"}, {"critic.mlp_hidden", "1000000"},
           {"critic.features", "4097"}, {"critic.features", "9"}, {"critic.max_side", "101"}, {"critic.layers", "-1"},
           {"critic.sigmoid_output", "2"}}) {
    const std::string m = error_with(key, value);
    EXPECT_NE(m.find("'" + key + "'"), std::string::npos) << key << " = " << value << ": " << m;
    EXPECT_NE(m.find(path), std::string::npos) << m;
  }
  // In bounds, but not what the tensors hold: refused before a network is built.
  const std::string m = error_with("critic.layers", "64");
  EXPECT_NE(m.find("describes a network of"), std::string::npos) << m;
}
