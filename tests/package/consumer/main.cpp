// Fits one linear layer to y = 2x + 1 with the installed autograd/nn, fills an rl replay buffer,
// and checks the installed version header against the package version CMake found.
#include <grevit/autograd/functions.h>
#include <grevit/nn/layers.h>
#include <grevit/nn/optim.h>
#include <grevit/rl/replay_buffer.h>
#include <grevit/version.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

// The project sets no standard: this holds only if the grevit targets carry cxx_std_20.
static_assert(__cplusplus >= 202002L, "the grevit targets must bring C++20 to their consumers");

int main() {
  using namespace grevit;
  const std::string from_numbers = std::to_string(GREVIT_VERSION_MAJOR) + "." + std::to_string(GREVIT_VERSION_MINOR) +
                                   "." + std::to_string(GREVIT_VERSION_PATCH);
  std::printf("consumer: grevit %s (package %s)\n", GREVIT_VERSION_STRING, GREVIT_PACKAGE_VERSION);
  if (from_numbers != GREVIT_VERSION_STRING || std::strcmp(GREVIT_VERSION_STRING, GREVIT_PACKAGE_VERSION) != 0) {
    std::fprintf(stderr, "consumer: version mismatch: header %s, its numbers %s, package %s\n", GREVIT_VERSION_STRING,
                 from_numbers.c_str(), GREVIT_PACKAGE_VERSION);
    return 1;
  }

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
  if (!(std::fabs(w - 2.0f) < 1e-2f && std::fabs(b - 1.0f) < 1e-2f)) return 1;

  // Three transitions into a two-slot buffer: the oldest is overwritten.
  rl::ReplayBuffer buffer(2, 2, 3);
  const std::vector<float> obs = {0.5f, -0.5f}, mask = {1.0f, 0.0f, 1.0f};
  for (int i = 0; i < 3; ++i) buffer.add(obs, mask, i % 3, 1.0f, obs, mask, i == 2);
  std::printf("consumer: replay buffer size=%lld added=%lld\n", static_cast<long long>(buffer.size()),
              static_cast<long long>(buffer.total_added()));
  return buffer.size() == 2 && buffer.total_added() == 3 ? 0 : 1;
}
