// A tour of the autograd/nn API: fit y = sin(3x) * x on [-1, 1] with a small MLP and Adam, and
// print the loss as it falls. Run: build/examples/train_mlp [steps]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "autograd/functions.h"
#include "nn/layers.h"
#include "nn/optim.h"

using namespace grevit;

int main(int argc, char** argv) {
  int steps = 2000;
  if (argc > 1) {
    char* end = nullptr;
    const long v = std::strtol(argv[1], &end, 10);
    if (*end != '\0' || v < 1 || v > 1000000) {
      std::fprintf(stderr, "train_mlp: steps must be an integer in 1..1000000, got '%s'\n", argv[1]);
      return 2;
    }
    steps = static_cast<int>(v);
  }
  tensor::Rng rng(42);
  const int64_t n = 256;
  tensor::Tensor x = tensor::uniform({n, 1}, rng, -1.0f, 1.0f), y = tensor::Tensor::empty({n, 1});
  for (int64_t i = 0; i < n; ++i) y.data()[i] = std::sin(3.0f * x.data()[i]) * x.data()[i];

  nn::MLP model({1, 32, 32, 1}, nn::Activation::Tanh, rng);
  nn::Adam optimiser(model.parameters(), {.lr = 1e-2f});
  const autograd::Variable input(x), target(y);
  for (int step = 1; step <= steps; ++step) {
    optimiser.zero_grad();
    autograd::Variable err = autograd::sub(model.forward(input), target);
    autograd::Variable loss = autograd::mean_all(autograd::mul(err, err));
    loss.backward();
    optimiser.step();
    if (step == 1 || step % (steps / 10 > 0 ? steps / 10 : 1) == 0)
      std::printf("step %5d  mse %.6f\n", step, static_cast<double>(loss.value().item()));
  }
  return 0;
}
