#include "tensor/random.h"

#include <cmath>
#include <string>

namespace grevit::tensor {

namespace {
uint64_t splitmix64(uint64_t& x) {
  uint64_t z = (x += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
}  // namespace

void Rng::seed_with(uint64_t seed) {
  uint64_t x = seed;
  for (auto& s : s_) s = splitmix64(x);
}

uint64_t Rng::next_u64() {
  const uint64_t result = rotl(s_[1] * 5, 7) * 9;
  const uint64_t t = s_[1] << 17;
  s_[2] ^= s_[0];
  s_[3] ^= s_[1];
  s_[1] ^= s_[2];
  s_[0] ^= s_[3];
  s_[2] ^= t;
  s_[3] = rotl(s_[3], 45);
  return result;
}

float Rng::uniform() { return static_cast<float>(next_u64() >> 40) * (1.0f / 16777216.0f); }

uint64_t Rng::below(uint64_t n) {
  if (n == 0) return 0;
  const uint64_t limit = UINT64_MAX - UINT64_MAX % n;
  uint64_t v;
  do v = next_u64();
  while (v >= limit);
  return v % n;
}

float Rng::normal() {
  // 1 - u keeps the logarithm's argument in (0, 1].
  const double u1 = 1.0 - static_cast<double>(next_u64() >> 11) * (1.0 / 9007199254740992.0);
  const double u2 = static_cast<double>(next_u64() >> 11) * (1.0 / 9007199254740992.0);
  return static_cast<float>(std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2));
}

Tensor randn(const Shape& shape, Rng& rng, float stddev) {
  Tensor t = Tensor::empty(shape);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] = rng.normal() * stddev;
  return t;
}

Tensor uniform(const Shape& shape, Rng& rng, float lo, float hi) {
  Tensor t = Tensor::empty(shape);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] = lo + (hi - lo) * rng.uniform();
  return t;
}

std::vector<int64_t> multinomial(const Tensor& weights, int64_t samples, Rng& rng, bool replacement) {
  if (!weights.defined()) throw ShapeError("multinomial: undefined weights");
  if (weights.ndim() != 1 && weights.ndim() != 2)
    throw ShapeError("multinomial: weights must be [C] or [rows, C], got " + shape_string(weights.shape()));
  if (samples < 0) throw ShapeError("multinomial: samples must be non-negative, got " + std::to_string(samples));
  const int64_t C = weights.dim(-1), rows = weights.ndim() == 2 ? weights.dim(0) : 1;
  const float* w = weights.data();
  std::vector<int64_t> out;
  out.reserve(static_cast<size_t>(rows * samples));
  std::vector<double> row(static_cast<size_t>(C));
  for (int64_t r = 0; r < rows; ++r) {
    double total = 0.0;
    int64_t positive = 0;
    for (int64_t c = 0; c < C; ++c) {
      const float v = w[r * C + c];
      if (!std::isfinite(v) || v < 0.0f)
        throw ShapeError("multinomial: weight " + std::to_string(v) + " at row " + std::to_string(r) + ", column " +
                         std::to_string(c) + "; weights must be finite and non-negative");
      row[static_cast<size_t>(c)] = v;
      total += v;
      positive += v > 0.0f ? 1 : 0;
    }
    if (!(total > 0.0)) throw ShapeError("multinomial: the weights of row " + std::to_string(r) + " sum to zero");
    if (!replacement && samples > positive)
      throw ShapeError("multinomial: " + std::to_string(samples) + " draws without replacement from row " +
                       std::to_string(r) + ", which has only " + std::to_string(positive) + " positive weights");
    for (int64_t s = 0; s < samples; ++s) {
      // Inverse CDF in double; the last positive category takes any rounding remainder.
      const double u = static_cast<double>(rng.next_u64() >> 11) * (1.0 / 9007199254740992.0) * total;
      double acc = 0.0;
      int64_t pick = -1;
      for (int64_t c = 0; c < C; ++c) {
        if (row[static_cast<size_t>(c)] <= 0.0) continue;
        pick = c;
        acc += row[static_cast<size_t>(c)];
        if (u < acc) break;
      }
      out.push_back(pick);
      if (!replacement) {
        total -= row[static_cast<size_t>(pick)];
        row[static_cast<size_t>(pick)] = 0.0;
      }
    }
  }
  return out;
}

}  // namespace grevit::tensor
