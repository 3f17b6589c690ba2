// Embedding, Dropout, the causal mask, MultiheadAttention, public register_parameter and
// register_buffer (saved and loaded with the module), and the umbrella header.
#include "nn/all.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace T = grevit::tensor;
namespace fs = std::filesystem;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;

TEST(Embedding, LooksUpRowsAndAddsTheirGradients) {
  Rng rng(1);
  nn::Embedding table(4, 3, rng);
  ASSERT_EQ(table.weight().shape(), (Shape{4, 3}));
  const std::vector<float> w = table.weight().value().to_vector();
  const Variable out = table.forward({2, 0, 2, 3}, {2, 2});
  ASSERT_EQ(out.shape(), (Shape{2, 2, 3}));
  const std::vector<int> ids{2, 0, 2, 3};
  for (size_t k = 0; k < 4; ++k)
    for (size_t f = 0; f < 3; ++f)
      EXPECT_EQ(out.value().data()[k * 3 + f], w[static_cast<size_t>(ids[k]) * 3 + f]) << k << ", " << f;
  ag::sum_all(out).backward();
  // Row 2 was used twice, row 1 never.
  EXPECT_EQ(table.weight().grad().to_vector(), (std::vector<float>{1, 1, 1, 0, 0, 0, 2, 2, 2, 1, 1, 1}));
  EXPECT_EQ(table.forward({1}).shape(), (Shape{1, 3}));
  EXPECT_EQ(table.forward({1}, {}).shape(), (Shape{3}));
  EXPECT_EQ(table.parameters().size(), 1u);
}

TEST(Embedding, RefusesBadIds) {
  Rng rng(2);
  nn::Embedding table(4, 3, rng);
  std::string m = error_message<std::invalid_argument>([&] { table.forward({0, 4}); });
  EXPECT_TRUE(contains(m, "id 4") && contains(m, "position 1") && contains(m, "[0, 4)")) << m;
  m = error_message<std::invalid_argument>([&] { table.forward({0, 1, 2}, {2, 2}); });
  EXPECT_TRUE(contains(m, "3 ids") && contains(m, "[2, 2]")) << m;
  EXPECT_THROW(nn::Embedding(0, 3, rng), std::invalid_argument);
}

TEST(Embedding, GradChecksThroughTheTable) {
  Rng rng(3);
  nn::Embedding table(5, 2, rng);
  const auto r = ag::gradcheck_parameters([&] { return ag::tanh(table.forward({4, 1, 4}, {3})); }, table.parameters());
  EXPECT_TRUE(r.ok) << r.message;
}

TEST(Dropout, TrainingZeroesAboutPAndScalesTheRest) {
  nn::Dropout drop(0.25f, 11);
  const Variable x(Tensor::full({10000}, 2.0f));
  const std::vector<float> y = drop.forward(x).value().to_vector();
  int64_t zeros = 0;
  double total = 0.0;
  for (float v : y) {
    if (v == 0.0f)
      ++zeros;
    else
      EXPECT_FLOAT_EQ(v, 2.0f / 0.75f);
    total += v;
  }
  EXPECT_NEAR(static_cast<double>(zeros) / 10000.0, 0.25, 0.015);
  EXPECT_NEAR(total / 10000.0, 2.0, 0.05);  // inverted scaling keeps the mean
}

TEST(Dropout, EvalIsTheIdentityAndSeedsRepeat) {
  nn::Dropout a(0.5f, 7), b(0.5f, 7), c(0.5f, 8);
  const Variable x(Tensor::ones({64}));
  const std::vector<float> ya = a.forward(x).value().to_vector();
  EXPECT_EQ(ya, b.forward(x).value().to_vector());   // same seed, same mask
  EXPECT_NE(ya, c.forward(x).value().to_vector());   // another seed, another mask
  EXPECT_NE(ya, a.forward(x).value().to_vector());   // the generator moves on
  a.eval();
  EXPECT_EQ(a.forward(x).id(), x.id());  // no op at all
  EXPECT_EQ(nn::Dropout(0.0f).forward(x).id(), x.id());
  for (float v : nn::Dropout(1.0f).forward(x).value().to_vector()) EXPECT_EQ(v, 0.0f);
  EXPECT_THROW(nn::Dropout(1.5f), std::invalid_argument);
  EXPECT_THROW(nn::Dropout(-0.1f), std::invalid_argument);
}

TEST(Dropout, GradientIsTheMask) {
  nn::Dropout drop(0.5f, 3);
  Variable x(Tensor::ones({32}), true);
  const Variable y = drop.forward(x);
  ag::sum_all(y).backward();
  EXPECT_EQ(x.grad().to_vector(), y.value().to_vector());  // x = 1: the output is the mask
}

TEST(CausalMask, LowerTriangle) {
  EXPECT_EQ(nn::causal_mask(3).to_vector(), (std::vector<float>{1, 0, 0, 1, 1, 0, 1, 1, 1}));
  EXPECT_EQ(nn::causal_mask(0).numel(), 0);
  EXPECT_THROW(nn::causal_mask(-1), std::invalid_argument);
}

// Every projection the identity with a zero bias, so the module computes plain attention.
void make_identity(nn::MultiheadAttention& mha) {
  for (auto& [name, p] : mha.named_parameters()) {
    float* w = p.update_in_place();
    std::memset(w, 0, static_cast<size_t>(p.value().numel()) * sizeof(float));
    if (p.value().ndim() == 2)
      for (int64_t i = 0; i < p.dim(0); ++i) w[i * p.dim(1) + i] = 1.0f;
  }
}

TEST(MultiheadAttention, HandComputedWithIdentityProjections) {
  Rng rng(4);
  nn::MultiheadAttention mha(2, 1, rng);
  EXPECT_EQ(mha.parameters().size(), 8u);
  make_identity(mha);
  // Query {1, 0}; keys {1, 0} and {0, 1}: scores {1, 0} / sqrt(2); values {1, 2} and {3, 4}.
  const Variable q(Tensor::from_vector({1, 1, 2}, {1, 0}));
  const Variable k(Tensor::from_vector({1, 2, 2}, {1, 0, 0, 1}));
  const Variable v(Tensor::from_vector({1, 2, 2}, {1, 2, 3, 4}));
  const double e = std::exp(1.0 / std::sqrt(2.0)), w0 = e / (e + 1.0);
  const std::vector<float> out = mha.forward(q, k, v).value().to_vector();
  ASSERT_EQ(out.size(), 2u);
  EXPECT_NEAR(out[0], w0 * 1 + (1 - w0) * 3, 1e-5);
  EXPECT_NEAR(out[1], w0 * 2 + (1 - w0) * 4, 1e-5);
  // A shared mask that hides key 0 leaves value 1 alone.
  const std::vector<float> masked = mha.forward(q, k, v, Tensor::from_vector({1, 2}, {0, 1})).value().to_vector();
  EXPECT_NEAR(masked[0], 3.0f, 1e-6f);
  EXPECT_NEAR(masked[1], 4.0f, 1e-6f);
}

TEST(MultiheadAttention, PerBatchMaskAffectsOnlyItsBatchEntry) {
  Rng rng(5);
  nn::MultiheadAttention mha(4, 2, rng);
  const Tensor q = T::randn({2, 3, 4}, rng), kv = T::randn({2, 5, 4}, rng);
  const Tensor plain = mha.forward(Variable(q), Variable(kv), Variable(kv)).value();
  // Batch entry 0 sees every key; entry 1 only keys 0 and 1 (its sequence is shorter).
  Tensor mask = Tensor::ones({2, 3, 5});
  for (int i = 0; i < 3; ++i)
    for (int j = 2; j < 5; ++j) mask.data()[(1 * 3 + i) * 5 + j] = 0.0f;
  const Tensor masked = mha.forward(Variable(q), Variable(kv), Variable(kv), mask).value();
  EXPECT_TRUE(T::allclose(masked.rows(0, 1), plain.rows(0, 1)));
  EXPECT_FALSE(T::allclose(masked.rows(1, 2), plain.rows(1, 2)));
  // Entry 1 then ignores its padded keys entirely: changing them changes nothing.
  Tensor kv2 = kv.clone();
  for (int j = 2; j < 5; ++j)
    for (int f = 0; f < 4; ++f) kv2.data()[(1 * 5 + j) * 4 + f] = 100.0f;
  const Tensor masked2 = mha.forward(Variable(q), Variable(kv2), Variable(kv2), mask).value();
  EXPECT_TRUE(T::allclose(masked2, masked, 1e-5f, 1e-6f));
  EXPECT_THROW(mha.forward(Variable(q), Variable(kv), Variable(kv), Tensor::ones({3, 3, 5})), T::ShapeError);
}

TEST(MultiheadAttention, CausalSelfAttentionIgnoresTheFuture) {
  Rng rng(6);
  nn::MultiheadAttention mha(4, 2, rng);
  Tensor x = T::randn({1, 4, 4}, rng);
  const Tensor mask = nn::causal_mask(4);
  const Tensor before = mha.forward(Variable(x), Variable(x), Variable(x), mask).value();
  for (int f = 0; f < 4; ++f) x.data()[3 * 4 + f] += 5.0f;  // change the last token only
  const Tensor after = mha.forward(Variable(x), Variable(x), Variable(x), mask).value();
  EXPECT_TRUE(T::allclose(T::slice(after, 1, 0, 3), T::slice(before, 1, 0, 3), 1e-5f, 1e-6f));
  EXPECT_FALSE(T::allclose(T::slice(after, 1, 3, 4), T::slice(before, 1, 3, 4)));
}

TEST(MultiheadAttention, GradChecks) {
  Rng rng(7);
  nn::MultiheadAttention mha(4, 2, rng);
  const Tensor q = T::randn({2, 2, 4}, rng), kv = T::randn({2, 3, 4}, rng);
  Tensor mask = Tensor::ones({2, 2, 3});
  mask.data()[5] = 0.0f;
  const auto rp = ag::gradcheck_parameters(
      [&] { return mha.forward(Variable(q), Variable(kv), Variable(kv), mask); }, mha.parameters());
  EXPECT_TRUE(rp.ok) << rp.message;
  const auto ri = ag::gradcheck(
      [&](const std::vector<Variable>& v) { return mha.forward(v[0], v[1], v[2], mask); }, {q, kv, kv.clone()});
  EXPECT_TRUE(ri.ok) << ri.message;
}

// A module assembled from outside, with a buffer beside its parameter.
class Counter : public nn::Module {
 public:
  Counter() {
    weight = register_parameter("weight", Tensor::from_vector({2}, {1, 2}));
    seen = register_buffer("seen", Tensor::zeros({3}));
  }
  Variable weight;
  Tensor seen;
};

class Buffers : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) / "test_nn_buffers" / ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

TEST_F(Buffers, SavedAndLoadedButNotParameters) {
  Counter a;
  ASSERT_EQ(a.parameters().size(), 1u);  // the buffer is no parameter
  a.seen.data()[1] = 7.0f;
  a.weight.update_in_place()[0] = 5.0f;
  const auto buffers = a.named_buffers();
  ASSERT_EQ(buffers.size(), 1u);
  EXPECT_EQ(buffers[0].first, "seen");
  nn::save_module(path("c.safetensors"), a);
  Counter b;
  nn::load_module(path("c.safetensors"), b);
  EXPECT_EQ(b.seen.to_vector(), (std::vector<float>{0, 7, 0}));  // the module's handle sees the load
  EXPECT_EQ(b.weight.value().to_vector(), (std::vector<float>{5, 2}));
  // A file without the buffer is refused by name.
  nn::Module only_weight;
  only_weight.register_parameter("weight", Tensor::zeros({2}));
  nn::save_module(path("w.safetensors"), only_weight);
  const std::string m = error_message<std::runtime_error>([&] { nn::load_module(path("w.safetensors"), b); });
  EXPECT_TRUE(contains(m, "'seen'") && contains(m, "missing")) << m;
}

TEST_F(Buffers, NamesAreSharedWithParametersAndChildren) {
  nn::Module m;
  const Variable w = m.register_parameter("w", Tensor::zeros({1}));  // public now
  EXPECT_TRUE(w.requires_grad());
  std::string msg = error_message<std::invalid_argument>([&] { m.register_buffer("w", Tensor::zeros({1})); });
  EXPECT_TRUE(contains(msg, "'w'") && contains(msg, "parameter")) << msg;
  m.register_buffer("b", Tensor::zeros({1}));
  msg = error_message<std::invalid_argument>([&] { m.register_parameter("b", Tensor::zeros({1})); });
  EXPECT_TRUE(contains(msg, "'b'") && contains(msg, "buffer")) << msg;
  EXPECT_THROW(m.register_buffer("c", Tensor()), std::invalid_argument);
  EXPECT_THROW(m.register_buffer("a.b", Tensor::zeros({1})), std::invalid_argument);
}

TEST_F(Buffers, ChildrenAndSharedModulesListThemOnce) {
  class Parent : public nn::Module {
   public:
    Parent() {
      auto shared = std::make_shared<Counter>();
      register_module("left", shared);
      register_module("right", shared);
      register_module("other", std::make_shared<Counter>());
    }
  };
  Parent p;
  const auto buffers = p.named_buffers();
  ASSERT_EQ(buffers.size(), 2u);
  EXPECT_EQ(buffers[0].first, "left.seen");
  EXPECT_EQ(buffers[1].first, "other.seen");
  const auto state = p.state();  // parameters first, then buffers
  ASSERT_EQ(state.size(), 4u);
  EXPECT_EQ(state[0].first, "left.weight");
  EXPECT_EQ(state[2].first, "left.seen");
}

// The custom module of docs/library.md, trained with the pieces together: it must learn to tell
// sequences by which token they hold.
class Classifier : public nn::Module {
 public:
  Classifier(int64_t vocab, int64_t features, int64_t classes, Rng& rng)
      : embed_(register_module("embed", std::make_shared<nn::Embedding>(vocab, features, rng))),
        drop_(register_module("drop", std::make_shared<nn::Dropout>(0.1f, 7))),
        head_(register_module("head", std::make_shared<nn::Linear>(features, classes, rng))) {}
  Variable forward(const std::vector<int64_t>& ids, int64_t batch, int64_t length) const {
    Variable x = embed_->forward(ids, {batch, length});  // [B, L, F]
    return head_->forward(drop_->forward(ag::mean(x, 1)));  // [B, classes]
  }

 private:
  std::shared_ptr<nn::Embedding> embed_;
  std::shared_ptr<nn::Dropout> drop_;
  std::shared_ptr<nn::Linear> head_;
};

TEST(LibraryTogether, ClassifierLearnsWithAdamAndASchedule) {
  Rng rng(9);
  Classifier model(6, 8, 2, rng);
  // Class 1 sequences hold token 5 somewhere, class 0 ones never do; the rest is noise in 0..4.
  const int64_t B = 16, L = 4;
  std::vector<int64_t> ids, labels;
  for (int64_t b = 0; b < B; ++b) {
    const int64_t label = b % 2;
    for (int64_t l = 0; l < L; ++l) ids.push_back(static_cast<int64_t>(rng.below(5)));
    if (label == 1) ids[static_cast<size_t>(b * L + static_cast<int64_t>(rng.below(L)))] = 5;
    labels.push_back(label);
  }
  nn::Adam opt(model.parameters(), {.lr = 5e-2f});
  nn::LrScheduler schedule(opt, nn::linear_warmup(5, nn::cosine_decay(95)));
  float first = 0.0f, last = 0.0f;
  for (int step = 0; step < 100; ++step) {
    Variable loss = nn::cross_entropy(model.forward(ids, B, L), labels);
    if (step == 0) first = loss.item();
    last = loss.item();
    opt.zero_grad();
    loss.backward();
    opt.step();
    schedule.step();
  }
  EXPECT_LT(last, 0.1f * first) << "first " << first << ", last " << last;
  model.eval();
  const Tensor logits = model.forward(ids, B, L).value();
  int correct = 0;
  for (int64_t b = 0; b < B; ++b)
    correct += (logits.data()[b * 2 + 1] > logits.data()[b * 2]) == (labels[static_cast<size_t>(b)] == 1);
  EXPECT_EQ(correct, B);
}

}  // namespace
