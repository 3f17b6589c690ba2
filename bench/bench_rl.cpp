// The discrete Tsallis actor loss (one autograd op: forward + closed-form backward) at the
// training shape B = 64 states x A = 600 actions, beside the same loss composed from generic
// autograd ops (softmax, pow, mul, sum) as the yardstick; and replay-buffer batch sampling.
//
//   build/bench/bench_rl --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>

#include "bench/bench_main.h"

#include <vector>

#include "autograd/functions.h"
#include "rl/replay_buffer.h"
#include "rl/tsallis.h"
#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

using namespace grevit;
using tensor::Tensor;

struct Inputs {
  Tensor z, Q, mask;
};
Inputs make_inputs(int64_t B, int64_t A) {
  tensor::Rng rng(1);
  Inputs in{tensor::randn({B, A}, rng), tensor::randn({B, A}, rng), Tensor::empty({B, A})};
  for (int64_t i = 0; i < B * A; ++i) in.mask.data()[i] = rng.uniform() < 0.5f ? 1.0f : 0.0f;
  for (int64_t b = 0; b < B; ++b) in.mask.data()[b * A] = 1.0f;
  return in;
}

void BM_TsallisActorLoss(benchmark::State& state) {
  const int64_t B = state.range(0), A = state.range(1);
  const float q = static_cast<float>(state.range(2)) / 10.0f;
  const Inputs in = make_inputs(B, A);
  for (auto _ : state) {
    autograd::Variable z(in.z, true);
    autograd::Variable loss = rl::tsallis_actor_loss(z, in.Q, in.mask, 0.2f, q);
    loss.backward();
    benchmark::DoNotOptimize(z.grad().data());
  }
  state.SetItemsProcessed(state.iterations() * B * A);
}
BENCHMARK(BM_TsallisActorLoss)->Args({64, 600, 20})->Args({64, 600, 15})->Args({64, 600, 10})->Unit(benchmark::kMicrosecond);

// The same J for q = 2 from generic ops: pi = softmax; J = mean_b sum_a alpha (pi^2 - pi) - pi Q.
void BM_ComposedActorLossQ2(benchmark::State& state) {
  const int64_t B = state.range(0), A = state.range(1);
  const Inputs in = make_inputs(B, A);
  const autograd::Variable Q(in.Q);
  for (auto _ : state) {
    autograd::Variable z(in.z, true);
    autograd::Variable pi = autograd::softmax(z, in.mask);
    autograd::Variable plnp = autograd::sub(autograd::mul(pi, pi), pi);
    autograd::Variable j = autograd::sub(autograd::mul_scalar(plnp, 0.2f), autograd::mul(pi, Q));
    autograd::Variable loss = autograd::mul_scalar(autograd::sum_all(j), 1.0f / static_cast<float>(B));
    loss.backward();
    benchmark::DoNotOptimize(z.grad().data());
  }
  state.SetItemsProcessed(state.iterations() * B * A);
}
BENCHMARK(BM_ComposedActorLossQ2)->Args({64, 600})->Unit(benchmark::kMicrosecond);

void BM_ReplaySampleBatch(benchmark::State& state) {
  const int64_t obs = state.range(0), A = state.range(1), B = 64;
  rl::ReplayBuffer buf(10000, obs, A);
  std::vector<float> o(static_cast<size_t>(obs), 0.5f), m(static_cast<size_t>(A), 1.0f);
  for (int64_t t = 0; t < buf.capacity(); ++t) buf.add(o, m, t % A, 1.0f, o, m, false);
  tensor::Rng rng(3);
  for (auto _ : state) {
    rl::ReplayBuffer::Batch b = buf.sample_batch(B, rng);
    benchmark::DoNotOptimize(b.observations.data());
  }
  state.SetItemsProcessed(state.iterations() * B);
}
BENCHMARK(BM_ReplaySampleBatch)->Args({606, 600})->Unit(benchmark::kMicrosecond);

}  // namespace

GREVIT_BENCHMARK_MAIN()
