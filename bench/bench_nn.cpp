// Linear layers, LayerNorm and GELU at the GREViT critic's token shapes (B*6*N = 38400 tokens),
// with plain Eigen GEMMs of the same shapes in the same run as the yardstick.
//
//   build/bench/bench_nn --benchmark_counters_tabular=true
//
// GFLOP/s counts 2*M*N*K per GEMM; the Linear forward+backward does three GEMMs (y = x W^T,
// dx = dy W, dW = dy^T x), and is compared with the same three GEMMs done by Eigen alone.
#include <benchmark/benchmark.h>

#include "bench/bench_main.h"

#include <Eigen/Core>

#include "autograd/functions.h"
#include "nn/layers.h"
#include "tensor/gemm_bf16.h"
#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

using namespace grevit;
using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

constexpr int64_t kTokens = 38400;  // 64 states x 6 orientations x 100 cells

void set_gflops(benchmark::State& state, double flops) {
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

// Plain Eigen: y = x W^T (one GEMM).
void BM_EigenGemm_Forward(benchmark::State& state) {
  const int64_t M = kTokens, K = state.range(0), N = state.range(1);
  RowMatrix x = RowMatrix::Random(M, K), w = RowMatrix::Random(N, K), y(M, N);
  for (auto _ : state) {
    y.noalias() = x * w.transpose();
    benchmark::DoNotOptimize(y.data());
  }
  set_gflops(state, 2.0 * M * N * K);
}

// Plain Eigen: a square n x n x n GEMM, the machine's GEMM rate on a shape that suits it (the
// yardstick for "what fraction of this machine's GEMM rate does an update reach").
void BM_EigenGemm_Square(benchmark::State& state) {
  const int64_t n = state.range(0);
  RowMatrix a = RowMatrix::Random(n, n), b = RowMatrix::Random(n, n), c(n, n);
  for (auto _ : state) {
    c.noalias() = a * b;
    benchmark::DoNotOptimize(c.data());
  }
  set_gflops(state, 2.0 * n * n * n);
}

// Plain Eigen: the three GEMMs of a linear layer's forward and backward.
void BM_EigenGemm_ForwardBackward(benchmark::State& state) {
  const int64_t M = kTokens, K = state.range(0), N = state.range(1);
  RowMatrix x = RowMatrix::Random(M, K), w = RowMatrix::Random(N, K), y(M, N), dy = RowMatrix::Random(M, N);
  RowMatrix dx(M, K), dw(N, K);
  for (auto _ : state) {
    y.noalias() = x * w.transpose();
    dx.noalias() = dy * w;
    dw.noalias() = dy.transpose() * x;
    benchmark::DoNotOptimize(y.data());
    benchmark::DoNotOptimize(dx.data());
    benchmark::DoNotOptimize(dw.data());
  }
  set_gflops(state, 3 * 2.0 * M * N * K);
}

void BM_Linear_Forward(benchmark::State& state) {
  const int64_t K = state.range(0), N = state.range(1);
  tensor::Rng rng(1);
  nn::Linear layer(K, N, rng);
  autograd::Variable x(tensor::randn({kTokens, K}, rng));
  autograd::NoGradGuard no_grad;
  for (auto _ : state) benchmark::DoNotOptimize(layer.forward(x).value().data());
  set_gflops(state, 2.0 * kTokens * N * K);
}

// Through autograd: forward, then backward with a given output gradient (dx, dW and db).
void BM_Linear_ForwardBackward(benchmark::State& state) {
  const int64_t K = state.range(0), N = state.range(1);
  tensor::Rng rng(1);
  nn::Linear layer(K, N, rng);
  autograd::Variable x(tensor::randn({kTokens, K}, rng), true);
  const tensor::Tensor dy = tensor::randn({kTokens, N}, rng);
  for (auto _ : state) {
    layer.zero_grad();
    x.zero_grad();
    autograd::Variable y = layer.forward(x);
    y.backward(dy);
    benchmark::DoNotOptimize(layer.weight().grad().data());
  }
  set_gflops(state, 3 * 2.0 * kTokens * N * K);
}

// The same two with the linear layers' products in bf16 (tensor/gemm_bf16.h; skipped on a CPU
// without AVX512-BF16). GREVIT_LINEAR_PRECISION=bf16 runs any other benchmark that way.
template <void (*Fp32Benchmark)(benchmark::State&)>
void WithBf16(benchmark::State& state) {
  if (!tensor::cpu_has_bf16_dot()) {
    state.SkipWithError("this CPU has no AVX512-BF16");
    return;
  }
  const tensor::LinearPrecision saved = tensor::linear_precision();
  tensor::set_linear_precision(tensor::LinearPrecision::bf16);
  Fp32Benchmark(state);
  tensor::set_linear_precision(saved);
}
void BM_Linear_Forward_Bf16(benchmark::State& state) { WithBf16<BM_Linear_Forward>(state); }
void BM_Linear_ForwardBackward_Bf16(benchmark::State& state) { WithBf16<BM_Linear_ForwardBackward>(state); }

// The critic's MLP: 64 -> 128 -> 64 with GELU, forward and backward.
void BM_MLP_ForwardBackward(benchmark::State& state) {
  const int64_t d = state.range(0), hidden = state.range(1);
  tensor::Rng rng(1);
  nn::MLP mlp({d, hidden, d}, nn::Activation::GELU, rng);
  autograd::Variable x(tensor::randn({kTokens, d}, rng), true);
  const tensor::Tensor dy = tensor::randn({kTokens, d}, rng);
  for (auto _ : state) {
    mlp.zero_grad();
    x.zero_grad();
    mlp.forward(x).backward(dy);
    benchmark::DoNotOptimize(x.grad().data());
  }
  set_gflops(state, 2 * 3 * 2.0 * kTokens * d * hidden);
}

void set_bytes(benchmark::State& state, double bytes) {
  state.counters["GB/s"] = benchmark::Counter(bytes * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_LayerNorm_ForwardBackward(benchmark::State& state) {
  const int64_t d = state.range(0);
  tensor::Rng rng(1);
  nn::LayerNorm norm(d);
  autograd::Variable x(tensor::randn({kTokens, d}, rng), true);
  const tensor::Tensor dy = tensor::randn({kTokens, d}, rng);
  for (auto _ : state) {
    norm.zero_grad();
    x.zero_grad();
    norm.forward(x).backward(dy);
    benchmark::DoNotOptimize(x.grad().data());
  }
  // forward reads x, writes y; backward reads x and dy, writes dx
  set_bytes(state, 5.0 * kTokens * d * sizeof(float));
}

void BM_GELU_ForwardBackward(benchmark::State& state) {
  const int64_t d = state.range(0);
  tensor::Rng rng(1);
  autograd::Variable x(tensor::randn({kTokens, d}, rng), true);
  const tensor::Tensor dy = tensor::randn({kTokens, d}, rng);
  for (auto _ : state) {
    x.zero_grad();
    autograd::gelu(x).backward(dy);
    benchmark::DoNotOptimize(x.grad().data());
  }
  set_bytes(state, 5.0 * kTokens * d * sizeof(float));
}

}  // namespace

BENCHMARK(BM_EigenGemm_Square)->Arg(1024)->Arg(2048)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_EigenGemm_Forward)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Linear_Forward)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_EigenGemm_ForwardBackward)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Linear_ForwardBackward)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Linear_Forward_Bf16)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Linear_ForwardBackward_Bf16)->Args({64, 192})->Args({64, 128})->Args({128, 64})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_MLP_ForwardBackward)->Args({64, 128})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_LayerNorm_ForwardBackward)->Arg(64)->Arg(128)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_GELU_ForwardBackward)->Arg(64)->Arg(128)->Unit(benchmark::kMillisecond)->UseRealTime();

GREVIT_BENCHMARK_MAIN()
