// Fits one linear layer to y = 2x + 1 with the installed autograd/nn and checks the result.
#include <cmath>
#include <cstdio>

#include "autograd/functions.h"
#include "nn/layers.h"
#include "nn/optim.h"

int main() {
  using namespace grevit;
  tensor::Rng rng(3);
  nn::Linear layer(1, 1, rng);
  nn::Adam adam(layer.parameters(), {.lr = 0.05f});
  const tensor::Tensor x = tensor::Tensor::from_vector({4, 1}, {-1.0f, 0.0f, 1.0f, 2.0f});
  const tensor::Tensor y = tensor::Tensor::from_vector({4, 1}, {-1.0f, 1.0f, 3.0f, 5.0f});
  float loss_value = 0.0f;
  for (int i = 0; i < 2000; ++i) {
    adam.zero_grad();
    autograd::Variable err = autograd::sub(layer.forward(autograd::Variable(x)), autograd::Variable(y));
    autograd::Variable loss = autograd::mean_all(autograd::mul(err, err));
    loss.backward();
    adam.step();
    loss_value = loss.value().item();
  }
  const float w = layer.weight().value().item(), b = layer.bias().value().item();
  std::printf("consumer: w=%.4f b=%.4f loss=%.2e\n", static_cast<double>(w), static_cast<double>(b),
              static_cast<double>(loss_value));
  return std::fabs(w - 2.0f) < 1e-2f && std::fabs(b - 1.0f) < 1e-2f ? 0 : 1;
}
