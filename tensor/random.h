// grevit::tensor random numbers: a small, fast, seedable generator whose output is the same on
// every platform (the standard library's distributions are not), so a seed fixes a run exactly.
#pragma once

#include <cstdint>
#include <vector>

#include "tensor/tensor.h"

namespace grevit::tensor {

// xoshiro256** seeded through splitmix64.
class Rng {
 public:
  explicit Rng(uint64_t seed = 0) { seed_with(seed); }
  void seed_with(uint64_t seed);
  uint64_t next_u64();
  // Uniform in [0, 1) with 24 bits, and in [0, n) without modulo bias.
  float uniform();
  uint64_t below(uint64_t n);
  float normal();  // standard normal (Box-Muller, no cached second value: state is just s_)
  // The whole state, for checkpoints.
  struct State {
    uint64_t s[4];
  };
  State state() const { return {{s_[0], s_[1], s_[2], s_[3]}}; }
  void set_state(const State& st) {
    for (int i = 0; i < 4; ++i) s_[i] = st.s[i];
  }

 private:
  uint64_t s_[4];
};

Tensor randn(const Shape& shape, Rng& rng, float stddev = 1.0f);
Tensor uniform(const Shape& shape, Rng& rng, float lo, float hi);

// Draws `samples` category indices per row of `weights` ([C], or [rows, C]: one draw set per
// row), with probability proportional to the weights (they need not sum to one). Without
// replacement each row's draws are distinct, so samples may not exceed the row's positive
// weights. The result is row-major, rows * samples long. Weights must be finite and non-negative
// with a positive sum per row, else ShapeError. The same Rng state gives the same draws.
std::vector<int64_t> multinomial(const Tensor& weights, int64_t samples, Rng& rng, bool replacement = true);

}  // namespace grevit::tensor
