// A small causal transformer language model over the characters of a text file: token and
// position embeddings, two pre-LayerNorm blocks (masked multi-head self-attention, then an MLP,
// each added back to its input), a final LayerNorm and a linear head, trained with cross-entropy
// on the next character of the text's first nine tenths. The program fails (exit 1) unless the
// loss over those ends well below the unigram entropy (what a model that ignores the context can
// reach) and the loss over the held-out last tenth ends below it, and prints a sample drawn
// character by character from the model.
//   char_transformer [--text FILE] [--threads N]
#include <omp.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <grevit/nn/all.h>

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace T = grevit::tensor;

namespace {

constexpr int64_t kContext = 32, kFeatures = 64, kHeads = 4, kBlocks = 2;
constexpr int64_t kBatch = 16;
constexpr int kSteps = 600;
// The final loss must be at most this fraction of the unigram entropy.
constexpr double kLossBar = 0.6;

// Characters <-> ids: the distinct bytes of the text, in byte order.
struct Vocabulary {
  std::vector<unsigned char> chars;
  std::array<int64_t, 256> id{};
  explicit Vocabulary(const std::string& text) {
    std::array<bool, 256> seen{};
    for (unsigned char c : text) seen[c] = true;
    for (int c = 0; c < 256; ++c)
      if (seen[c]) {
        id[c] = static_cast<int64_t>(chars.size());
        chars.push_back(static_cast<unsigned char>(c));
      }
  }
  int64_t size() const { return static_cast<int64_t>(chars.size()); }
};

class Block : public nn::Module {
 public:
  explicit Block(T::Rng& rng)
      : norm1_(register_module("norm1", std::make_shared<nn::LayerNorm>(kFeatures))),
        attention_(register_module("attention", std::make_shared<nn::MultiheadAttention>(kFeatures, kHeads, rng))),
        norm2_(register_module("norm2", std::make_shared<nn::LayerNorm>(kFeatures))),
        mlp_(register_module("mlp", std::make_shared<nn::MLP>(std::vector<int64_t>{kFeatures, 4 * kFeatures, kFeatures},
                                                                nn::Activation::GELU, rng))) {}
  ag::Variable forward(const ag::Variable& x, const T::Tensor& mask) const {
    const ag::Variable h = norm1_->forward(x);
    const ag::Variable y = x + attention_->forward(h, h, h, mask);
    return mlp_->forward_residual(norm2_->forward(y), y);
  }

 private:
  std::shared_ptr<nn::LayerNorm> norm1_;
  std::shared_ptr<nn::MultiheadAttention> attention_;
  std::shared_ptr<nn::LayerNorm> norm2_;
  std::shared_ptr<nn::MLP> mlp_;
};

class CharModel : public nn::Module {
 public:
  CharModel(int64_t vocab, T::Rng& rng)
      : embed_(register_module("embed", std::make_shared<nn::Embedding>(vocab, kFeatures, rng))),
        position_(register_module("position", std::make_shared<nn::PositionalTable>(kContext, kFeatures, rng))),
        norm_(register_module("norm", std::make_shared<nn::LayerNorm>(kFeatures))),
        head_(register_module("head", std::make_shared<nn::Linear>(kFeatures, vocab, rng))) {
    for (int64_t b = 0; b < kBlocks; ++b)
      blocks_.push_back(register_module("block" + std::to_string(b), std::make_shared<Block>(rng)));
  }
  // ids: batch rows of `length` <= kContext ids each -> logits [batch, length, vocab].
  ag::Variable forward(const std::vector<int64_t>& ids, int64_t batch, int64_t length) const {
    // Embedding rows start standard normal; scaled down they do not swamp the positions.
    ag::Variable x = position_->forward(embed_->forward(ids, {batch, length}) * 0.1f);
    const T::Tensor mask = nn::causal_mask(length);
    for (const auto& block : blocks_) x = block->forward(x, mask);
    return head_->forward(norm_->forward(x));
  }

 private:
  std::shared_ptr<nn::Embedding> embed_;
  std::shared_ptr<nn::PositionalTable> position_;
  std::vector<std::shared_ptr<Block>> blocks_;
  std::shared_ptr<nn::LayerNorm> norm_;
  std::shared_ptr<nn::Linear> head_;
};

// -sum p log p of the character frequencies, in nats (as cross_entropy's loss).
double unigram_entropy(const std::vector<int64_t>& ids, int64_t vocab) {
  std::vector<double> counts(static_cast<size_t>(vocab), 0.0);
  for (int64_t id : ids) counts[static_cast<size_t>(id)] += 1.0;
  double h = 0.0;
  for (double c : counts)
    if (c > 0) h -= c / static_cast<double>(ids.size()) * std::log(c / static_cast<double>(ids.size()));
  return h;
}

// The mean next-character loss over every full window of the text, windows side by side.
double text_loss(const CharModel& model, const std::vector<int64_t>& ids) {
  ag::NoGradGuard no_grad;
  const int64_t windows = (static_cast<int64_t>(ids.size()) - 1) / kContext;
  std::vector<int64_t> inputs, targets;
  for (int64_t w = 0; w < windows; ++w)
    for (int64_t i = 0; i < kContext; ++i) {
      inputs.push_back(ids[static_cast<size_t>(w * kContext + i)]);
      targets.push_back(ids[static_cast<size_t>(w * kContext + i + 1)]);
    }
  return nn::cross_entropy(model.forward(inputs, windows, kContext), targets).item();
}

// False when the path cannot be opened or read (missing, a directory, no permission).
bool read_file(const std::string& path, std::string& out) {
  std::error_code error;
  if (std::filesystem::is_directory(path, error)) return false;
  std::ifstream file(path, std::ios::binary);
  if (!file) return false;
  std::ostringstream contents;
  contents << file.rdbuf();  // sets contents' failbit for an empty file, which is not an error here
  out = contents.str();
  return !file.bad();
}

int usage_error(const char* message, const char* argument) {
  std::fprintf(stderr, "char_transformer: %s '%s' (usage: char_transformer [--text FILE] [--threads 1..256])\n",
               message, argument);
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::string text_path = GREVIT_EXAMPLE_TEXT;
  int threads = 1;
  for (int i = 1; i < argc; ++i) {
    const bool has_value = i + 1 < argc;
    if (std::strcmp(argv[i], "--text") == 0 && has_value) {
      text_path = argv[++i];
    } else if (std::strcmp(argv[i], "--threads") == 0 && has_value) {
      char* end = nullptr;
      const long v = std::strtol(argv[++i], &end, 10);
      if (end == argv[i] || *end != '\0' || v < 1 || v > 256) return usage_error("bad thread count", argv[i]);
      threads = static_cast<int>(v);
    } else {
      return usage_error("unexpected argument", argv[i]);
    }
  }
  omp_set_num_threads(threads);

  std::string text;
  if (!read_file(text_path, text)) {
    std::fprintf(stderr, "char_transformer: cannot read the text file '%s'\n", text_path.c_str());
    return 2;
  }
  // The held-out tenth must hold one window and its next character.
  constexpr int64_t kMinimumText = 10 * (kContext + 1);
  if (static_cast<int64_t>(text.size()) < kMinimumText) {
    std::fprintf(stderr, "char_transformer: the text file '%s' has %zu bytes; training needs %lld or more\n",
                 text_path.c_str(), text.size(), static_cast<long long>(kMinimumText));
    return 2;
  }
  const Vocabulary vocab(text);
  std::vector<int64_t> ids;
  for (unsigned char c : text) ids.push_back(vocab.id[c]);
  const double unigram = unigram_entropy(ids, vocab.size());
  std::printf("%zu characters, %lld distinct, unigram entropy %.3f nats\n", text.size(),
              static_cast<long long>(vocab.size()), unigram);

  T::Rng rng(7);
  CharModel model(vocab.size(), rng);
  nn::AdamW optimiser(model.parameters(), {.lr = 3e-3f, .weight_decay = 0.01f});
  nn::LrScheduler schedule(optimiser, nn::linear_warmup(50, nn::cosine_decay(kSteps - 50, 0.1f)));
  // The last tenth of the text is held out: the model never trains on it.
  const auto split = ids.end() - static_cast<std::ptrdiff_t>(ids.size() / 10);
  const std::vector<int64_t> train(ids.begin(), split), held_out(split, ids.end());
  const uint64_t starts = train.size() - kContext;  // a window and its next character fit
  for (int step = 1; step <= kSteps; ++step) {
    std::vector<int64_t> inputs, targets;
    for (int64_t b = 0; b < kBatch; ++b) {
      const size_t start = static_cast<size_t>(rng.below(starts));
      inputs.insert(inputs.end(), train.begin() + start, train.begin() + start + kContext);
      targets.insert(targets.end(), train.begin() + start + 1, train.begin() + start + kContext + 1);
    }
    ag::Variable loss = nn::cross_entropy(model.forward(inputs, kBatch, kContext), targets);
    optimiser.zero_grad();
    loss.backward();
    nn::clip_grad_norm(model.parameters(), 1.0f);
    optimiser.step();
    schedule.step();
    if (step % 100 == 0) std::printf("step %4d  batch loss %.3f\n", step, static_cast<double>(loss.item()));
  }

  const double final_loss = text_loss(model, train), held_out_loss = text_loss(model, held_out);
  std::printf("loss over the training text %.3f nats (bar %.3f), over the held-out text %.3f\n", final_loss,
              kLossBar * unigram, held_out_loss);

  // Sampling: each next character drawn from the softmax of the last position's logits, the
  // context the last kContext characters so far.
  ag::NoGradGuard no_grad;
  std::vector<int64_t> sample(ids.begin(), ids.begin() + 8);
  while (sample.size() < 240) {
    const int64_t length = std::min<int64_t>(static_cast<int64_t>(sample.size()), kContext);
    const std::vector<int64_t> window(sample.end() - length, sample.end());
    const T::Tensor logits = model.forward(window, 1, length).value();
    const T::Tensor last = T::slice(logits.reshape({length, vocab.size()}), 0, length - 1, length);
    sample.push_back(T::multinomial(T::softmax(last), 1, rng)[0]);
  }
  std::string sampled;
  for (int64_t id : sample) sampled += static_cast<char>(vocab.chars[static_cast<size_t>(id)]);
  std::printf("sample:\n%s\n", sampled.c_str());
  return final_loss <= kLossBar * unigram && held_out_loss < unigram ? 0 : 1;
}
