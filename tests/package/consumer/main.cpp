// Fits one linear layer to y = 2x + 1 with the installed autograd/nn, fills an rl replay buffer,
// checks the fused grid attention against its dense reference (both dispatched kernels), and
// checks the installed version header against the package version CMake found. It prints the
// instruction set the kernels ran with ("kernels: avx512"), which the package test checks on
// emulated older CPUs.
#include <grevit/autograd/functions.h>
#include <grevit/nn/layers.h>
#include <grevit/nn/neighbourhood_attention_kernel.h>
#include <grevit/nn/optim.h>
#include <grevit/rl/replay_buffer.h>
#include <grevit/tensor/cpu_isa.h>
#include <grevit/tensor/random.h>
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
  if (buffer.size() != 2 || buffer.total_added() != 3) return 1;

  // A 5 x 5 grid, radius 1, 4 heads of 16: the head size the AVX-512 build has a vector path for.
  const nn::kernels::GridNeighbourhood grid = nn::kernels::make_grid_neighbourhood(5, 5, 1);
  const nn::kernels::AttentionShape shape{.batch = 2, .tokens = 25, .heads = 4, .head_dim = 16};
  const int64_t width = shape.heads * shape.head_dim, rows = int64_t{shape.batch} * shape.tokens;
  const tensor::Tensor qkv = tensor::randn({rows, 3 * width}, rng);
  std::vector<float> fused(static_cast<size_t>(rows * width)), dense(fused.size());
  std::vector<float> fused_lse(static_cast<size_t>(rows * shape.heads)), dense_lse(fused_lse.size());
  const float* p = qkv.data();
  nn::kernels::neighbourhood_attention_forward(grid, shape, 0.25f, p, p + width, p + 2 * width, 3 * width, fused.data(),
                                               width, fused_lse.data());
  nn::kernels::dense_masked_attention_forward(grid, shape, 0.25f, p, p + width, p + 2 * width, 3 * width, dense.data(),
                                              width, dense_lse.data());
  float worst = 0.0f;
  for (size_t i = 0; i < fused.size(); ++i) worst = std::fmax(worst, std::fabs(fused[i] - dense[i]));
  std::printf("consumer: fused attention within %.1e of the dense reference\n", static_cast<double>(worst));
  std::printf("consumer: kernels: %s\n", tensor::cpu_isa_name(tensor::active_cpu_isa()));
  return worst < 1e-4f ? 0 : 1;
}
