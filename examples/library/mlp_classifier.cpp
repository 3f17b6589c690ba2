// An MLP classifier on three interleaved spirals: the data is generated here with a fixed seed,
// trained full-batch with cross-entropy and Adam, and the program fails (exit 1) unless the
// training accuracy reaches kAccuracyBar.
//   mlp_classifier [--threads N]
#include <omp.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <numbers>
#include <vector>

#include <grevit/nn/all.h>

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace T = grevit::tensor;

namespace {

constexpr int64_t kClasses = 3;
constexpr int64_t kPointsPerClass = 200;
constexpr int kSteps = 1500;
constexpr double kAccuracyBar = 0.95;

struct Dataset {
  T::Tensor points;             // [n, 2]
  std::vector<int64_t> labels;  // n class indices
};

// Arm c turns 1.5 times around the origin from its own starting angle, the radius growing with
// the angle; a little Gaussian noise keeps the arms from being perfectly thin curves.
Dataset make_spirals(T::Rng& rng) {
  const int64_t n = kClasses * kPointsPerClass;
  Dataset d{T::Tensor::empty({n, 2}), {}};
  float* xy = d.points.data();
  for (int64_t c = 0; c < kClasses; ++c) {
    for (int64_t i = 0; i < kPointsPerClass; ++i) {
      const float t = static_cast<float>(i) / kPointsPerClass;  // 0 at the centre, 1 at the rim
      const float angle = 3.0f * std::numbers::pi_v<float> * t +
                          2.0f * std::numbers::pi_v<float> * static_cast<float>(c) / kClasses;
      const int64_t row = c * kPointsPerClass + i;
      xy[2 * row] = t * std::cos(angle) + 0.02f * rng.normal();
      xy[2 * row + 1] = t * std::sin(angle) + 0.02f * rng.normal();
      d.labels.push_back(c);
    }
  }
  return d;
}

double accuracy(const T::Tensor& logits, const std::vector<int64_t>& labels) {
  const std::vector<int64_t> predicted = T::max(logits, 1).indices;
  int64_t right = 0;
  for (size_t i = 0; i < labels.size(); ++i) right += predicted[i] == labels[i];
  return static_cast<double>(right) / static_cast<double>(labels.size());
}

}  // namespace

int main(int argc, char** argv) {
  int threads = 1;
  for (int i = 1; i < argc; i += 2) {
    char* end = nullptr;
    const long v = i + 1 < argc ? std::strtol(argv[i + 1], &end, 10) : 0;
    if (std::strcmp(argv[i], "--threads") != 0 || end == nullptr || end == argv[i + 1] || *end != '\0' || v < 1 ||
        v > 256) {
      std::fprintf(stderr, "mlp_classifier: bad argument '%s'%s%s (usage: mlp_classifier [--threads 1..256])\n",
                   argv[i], i + 1 < argc ? " " : "", i + 1 < argc ? argv[i + 1] : "");
      return 2;
    }
    threads = static_cast<int>(v);
  }
  omp_set_num_threads(threads);

  T::Rng rng(2024);
  const Dataset data = make_spirals(rng);
  const ag::Variable inputs(data.points);

  nn::MLP model({2, 64, 64, kClasses}, nn::Activation::ReLU, rng);
  nn::Adam optimiser(model.parameters(), {.lr = 1e-2f});
  nn::LrScheduler schedule(optimiser, nn::cosine_decay(kSteps));
  for (int step = 1; step <= kSteps; ++step) {
    ag::Variable logits = model.forward(inputs);
    ag::Variable loss = nn::cross_entropy(logits, data.labels);
    optimiser.zero_grad();
    loss.backward();
    optimiser.step();
    schedule.step();
    if (step % 300 == 0)
      std::printf("step %4d  loss %.4f  accuracy %.3f\n", step, static_cast<double>(loss.item()),
                  accuracy(logits.value(), data.labels));
  }

  ag::NoGradGuard no_grad;
  const double final_accuracy = accuracy(model.forward(inputs).value(), data.labels);
  std::printf("training accuracy %.3f (bar %.2f)\n", final_accuracy, kAccuracyBar);
  return final_accuracy >= kAccuracyBar ? 0 : 1;
}
