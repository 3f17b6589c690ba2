// Fused grid-neighbourhood attention: see the header for the contract.
//
// Shape of the fused kernels (ideas from NATTEN's CPU kernels and FlashAttention's backward;
// the code is our own):
//  * forward, one (b, n) query token per iteration, all heads: scores against its <= (2r+1)^2
//    keys, softmax with a vectorisable exp, weighted sum of values, log-sum-exp saved;
//  * backward, phase 1 per query n: delta = <dout, out>, p = exp(s - lse), dS = p (dP - delta),
//    dq = scale * sum dS k; p and scale*dS are kept in a compact [N, H, max_keys] scratch;
//    phase 2 per key m: dk = sum scale*dS q and dv = sum p dout over the queries that see m,
//    read from the scratch through reverse_slot. By symmetry those queries are N(m), so this is
//    a gather: no atomics, no reduction across threads, a fixed order -> deterministic.
//  * per_sample schedule runs both phases for one sample in one iteration so the scratch
//    (~29 KB at N=100, H=4, r=1) and the sample's q/k/v/dout rows stay in L1/L2.
//
// Inner loops are written on compile-time head_dim (16, 32, 64 specialised, any other value via
// the runtime path) as plain loops the compiler vectorises; dot products reduce 16 lanes with a
// fixed pairwise tree (vectorisable without -ffast-math, and independent of the thread count).
#include "nn/neighbourhood_attention_kernel.h"

// GCC 12 reports false -Wmaybe-uninitialized inside Eigen's AVX-512 packet code once inlined;
// the suppression covers only the Eigen headers' own lines.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <Eigen/Core>
#pragma GCC diagnostic pop

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace grevit::nn::kernels {
namespace {

// Keys per query that fit the per-thread stack scratch (radius <= 3); larger radii use a heap
// scratch allocated once per call per thread.
constexpr int kStackKeys = 49;

inline float fmadd(float a, float b, float c) {
#if defined(__FMA__)
  return std::fma(a, b, c);
#else
  return a * b + c;
#endif
}

// exp(x) for the softmax arguments (x <= ~0 in practice; clamped to [-87, 88] so the result is a
// normal float). Cody-Waite reduction x = k ln2 + r, |r| <= ln2/2, degree-7 Taylor polynomial
// (relative error ~1e-8 before rounding), then scaling by 2^k through the exponent bits.
// Branch-free so loops over it vectorise; about 2 ulp against std::exp.
inline float fast_exp(float x) {
  x = std::min(std::max(x, -87.0f), 88.0f);
  const float t = x * 1.44269504088896341f;
  const float kn = (t + 12582912.0f) - 12582912.0f;  // round to nearest via 1.5 * 2^23
  float r = fmadd(kn, -0.693145751953125f, x);
  r = fmadd(kn, -1.42860682030941723212e-6f, r);
  float p = 1.0f / 5040.0f;
  p = fmadd(p, r, 1.0f / 720.0f);
  p = fmadd(p, r, 1.0f / 120.0f);
  p = fmadd(p, r, 1.0f / 24.0f);
  p = fmadd(p, r, 1.0f / 6.0f);
  p = fmadd(p, r, 0.5f);
  p = fmadd(p, r, 1.0f);
  p = fmadd(p, r, 1.0f);
  const int32_t bits = (static_cast<int32_t>(kn) + 127) << 23;
  return p * std::bit_cast<float>(bits);
}

// Pairwise sum of W lanes (W a power of two), in a fixed order; destroys a.
template <int W>
inline float tree_sum(float* a) {
  for (int w = W / 2; w >= 1; w /= 2)
    for (int l = 0; l < w; ++l) a[l] += a[l + w];
  return a[0];
}

// <a, b> over D (compile time, > 0) or d (D == 0) elements.
template <int D>
inline float dot(const float* a, const float* b, int d) {
  if constexpr (D > 0 && D % 16 == 0) {
    (void)d;
    float acc[16];
    for (int l = 0; l < 16; ++l) acc[l] = a[l] * b[l];
    for (int e0 = 16; e0 < D; e0 += 16)
      for (int l = 0; l < 16; ++l) acc[l] = fmadd(a[e0 + l], b[e0 + l], acc[l]);
    return tree_sum<16>(acc);
  } else {
    const int n = D > 0 ? D : d;
    float acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    int e = 0;
    for (; e + 8 <= n; e += 8)
      for (int l = 0; l < 8; ++l) acc[l] = fmadd(a[e + l], b[e + l], acc[l]);
    float tail = 0.0f;
    for (; e < n; ++e) tail = fmadd(a[e], b[e], tail);
    return tree_sum<8>(acc) + tail;
  }
}

// y += alpha * x over D (or d) elements.
template <int D>
inline void axpy(float alpha, const float* __restrict x, float* __restrict y, int d) {
  const int n = D > 0 ? D : d;
  for (int e = 0; e < n; ++e) y[e] = fmadd(alpha, x[e], y[e]);
}

// Everything one call needs, flattened so the token kernels take one argument.
struct Problem {
  const int32_t* keys;
  const int32_t* counts;
  const int32_t* reverse_slot;
  int N, H, dh, K;
  float scale;
  const float* q;
  const float* k;
  const float* v;
  int64_t qs;
  const float* out;
  const float* dout;
  int64_t os;
  const float* lse;
  float* fwd_out;  // forward outputs
  float* fwd_lse;
  float* dq;
  float* dk;
  float* dv;
  int64_t gs;
};

void check_arguments(const GridNeighbourhood& g, const AttentionShape& s, int64_t qkv_stride,
                     int64_t out_stride, const char* fn) {
  const std::string where = std::string(fn) + ": ";
  if (s.batch < 0 || s.heads < 1 || s.head_dim < 1)
    throw std::invalid_argument(where + "shape (batch " + std::to_string(s.batch) + ", heads " +
                                std::to_string(s.heads) + ", head_dim " +
                                std::to_string(s.head_dim) +
                                ") must have batch >= 0, heads >= 1, head_dim >= 1");
  if (s.tokens != g.tokens())
    throw std::invalid_argument(where + "shape.tokens is " + std::to_string(s.tokens) +
                                " but the neighbourhood grid has " + std::to_string(g.tokens()) +
                                " tokens");
  const size_t table = static_cast<size_t>(g.tokens()) * static_cast<size_t>(g.max_keys);
  if (g.max_keys < 1 || g.keys.size() != table || g.reverse_slot.size() != table ||
      g.counts.size() != static_cast<size_t>(g.tokens()))
    throw std::invalid_argument(where +
                                "neighbourhood tables are inconsistent; build them with "
                                "make_grid_neighbourhood");
  const int64_t width = static_cast<int64_t>(s.heads) * s.head_dim;
  if (qkv_stride < width || out_stride < width)
    throw std::invalid_argument(where + "strides (qkv " + std::to_string(qkv_stride) + ", out " +
                                std::to_string(out_stride) + ") must be >= heads * head_dim = " +
                                std::to_string(width));
}

Problem make_problem(const GridNeighbourhood& g, const AttentionShape& s, float scale) {
  Problem p{};
  p.keys = g.keys.data();
  p.counts = g.counts.data();
  p.reverse_slot = g.reverse_slot.data();
  p.N = s.tokens;
  p.H = s.heads;
  p.dh = s.head_dim;
  p.K = g.max_keys;
  p.scale = scale;
  return p;
}

// Per-thread score scratch: a stack array when the stencil is small, else one heap block per call.
struct ScoreScratch {
  float stack_buf[kStackKeys];
  std::vector<float> heap;
  float* s = stack_buf;
  explicit ScoreScratch(int K) {
    if (K > kStackKeys) {
      heap.resize(static_cast<size_t>(K));
      s = heap.data();
    }
  }
};

// ---------------------------------------------------------------- forward, one query token
template <int D>
void forward_token(const Problem& p, int64_t bn, float* __restrict sc, float* __restrict accbuf) {
  const int d = D > 0 ? D : p.dh;
  const int64_t b = bn / p.N;
  const int n = static_cast<int>(bn - b * p.N);
  const int c = p.counts[n];
  const int32_t* nk = p.keys + static_cast<int64_t>(n) * p.K;
  const int64_t base = b * p.N;
  const float* qn = p.q + bn * p.qs;
  float acc_local[D > 0 ? D : 1];
  float* __restrict acc = D > 0 ? acc_local : accbuf;
  for (int h = 0; h < p.H; ++h) {
    const int64_t ho = static_cast<int64_t>(h) * d;
    const float* qh = qn + ho;
    float mx = -std::numeric_limits<float>::infinity();
    for (int j = 0; j < c; ++j) {
      const float sj = p.scale * dot<D>(qh, p.k + (base + nk[j]) * p.qs + ho, d);
      sc[j] = sj;
      mx = std::max(mx, sj);
    }
    for (int j = 0; j < c; ++j) sc[j] = fast_exp(sc[j] - mx);
    float sum = 0.0f;
    for (int j = 0; j < c; ++j) sum += sc[j];
    for (int e = 0; e < d; ++e) acc[e] = 0.0f;
    for (int j = 0; j < c; ++j) axpy<D>(sc[j], p.v + (base + nk[j]) * p.qs + ho, acc, d);
    const float inv = 1.0f / sum;
    float* o = p.fwd_out + bn * p.os + ho;
    for (int e = 0; e < d; ++e) o[e] = acc[e] * inv;
    p.fwd_lse[bn * p.H + h] = mx + std::log(sum);
  }
}

template <int D>
void forward_all(const Problem& p, int64_t total) {
#pragma omp parallel
  {
    ScoreScratch scratch(p.K);
    std::vector<float> accbuf(D > 0 ? 0 : static_cast<size_t>(p.dh));
#pragma omp for schedule(static)
    for (int64_t bn = 0; bn < total; ++bn) forward_token<D>(p, bn, scratch.s, accbuf.data());
  }
}

// ---------------------------------------------------------------- backward phase 1, one query
// sp / sd: the sample's scratch, [N, H, K] each: p and scale * dS of every (query, head, slot).
template <int D>
void backward_query(const Problem& p, int64_t b, int n, float* __restrict sp, float* __restrict sd,
                    float* __restrict accbuf) {
  const int d = D > 0 ? D : p.dh;
  const int c = p.counts[n];
  const int32_t* nk = p.keys + static_cast<int64_t>(n) * p.K;
  const int64_t base = b * p.N;
  const int64_t bn = base + n;
  const float* qn = p.q + bn * p.qs;
  const float* on = p.out + bn * p.os;
  const float* gn = p.dout + bn * p.os;
  float acc_local[D > 0 ? D : 1];
  float* __restrict acc = D > 0 ? acc_local : accbuf;
  for (int h = 0; h < p.H; ++h) {
    const int64_t ho = static_cast<int64_t>(h) * d;
    const float* qh = qn + ho;
    const float* gh = gn + ho;
    const float delta = dot<D>(gh, on + ho, d);
    const float l = p.lse[bn * p.H + h];
    float* P = sp + (static_cast<int64_t>(n) * p.H + h) * p.K;
    float* S = sd + (static_cast<int64_t>(n) * p.H + h) * p.K;
    for (int j = 0; j < c; ++j) {
      const int64_t row = (base + nk[j]) * p.qs + ho;
      P[j] = p.scale * dot<D>(qh, p.k + row, d) - l;
      S[j] = dot<D>(gh, p.v + row, d);
    }
    for (int j = 0; j < c; ++j) {
      const float pj = fast_exp(P[j]);
      P[j] = pj;
      S[j] = p.scale * (pj * (S[j] - delta));
    }
    for (int e = 0; e < d; ++e) acc[e] = 0.0f;
    for (int j = 0; j < c; ++j) axpy<D>(S[j], p.k + (base + nk[j]) * p.qs + ho, acc, d);
    float* o = p.dq + bn * p.gs + ho;
    for (int e = 0; e < d; ++e) o[e] = acc[e];
  }
}

// ---------------------------------------------------------------- backward phase 2, one key
template <int D>
void backward_key(const Problem& p, int64_t b, int m, const float* __restrict sp,
                  const float* __restrict sd, float* __restrict accbuf) {
  const int d = D > 0 ? D : p.dh;
  const int c = p.counts[m];
  const int32_t* nk = p.keys + static_cast<int64_t>(m) * p.K;
  const int32_t* rs = p.reverse_slot + static_cast<int64_t>(m) * p.K;
  const int64_t base = b * p.N;
  const int64_t bm = base + m;
  float ak_local[D > 0 ? D : 1];
  float av_local[D > 0 ? D : 1];
  float* __restrict ak = D > 0 ? ak_local : accbuf;
  float* __restrict av = D > 0 ? av_local : accbuf + p.dh;
  for (int h = 0; h < p.H; ++h) {
    const int64_t ho = static_cast<int64_t>(h) * d;
    for (int e = 0; e < d; ++e) ak[e] = 0.0f;
    for (int e = 0; e < d; ++e) av[e] = 0.0f;
    for (int i = 0; i < c; ++i) {
      const int n = nk[i];
      const int64_t slot = (static_cast<int64_t>(n) * p.H + h) * p.K + rs[i];
      axpy<D>(sd[slot], p.q + (base + n) * p.qs + ho, ak, d);
      axpy<D>(sp[slot], p.dout + (base + n) * p.os + ho, av, d);
    }
    float* ok = p.dk + bm * p.gs + ho;
    float* ov = p.dv + bm * p.gs + ho;
    for (int e = 0; e < d; ++e) ok[e] = ak[e];
    for (int e = 0; e < d; ++e) ov[e] = av[e];
  }
}

template <int D>
void backward_per_sample(const Problem& p, int64_t B) {
  const size_t per_sample = static_cast<size_t>(p.N) * p.H * p.K;
#pragma omp parallel
  {
    std::vector<float> sp(per_sample), sd(per_sample);
    std::vector<float> accbuf(D > 0 ? 0 : static_cast<size_t>(2 * p.dh));
#pragma omp for schedule(static)
    for (int64_t b = 0; b < B; ++b) {
      for (int n = 0; n < p.N; ++n) backward_query<D>(p, b, n, sp.data(), sd.data(), accbuf.data());
      for (int m = 0; m < p.N; ++m) backward_key<D>(p, b, m, sp.data(), sd.data(), accbuf.data());
    }
  }
}

template <int D>
void backward_flat(const Problem& p, int64_t B) {
  const size_t per_sample = static_cast<size_t>(p.N) * p.H * p.K;
  std::vector<float> sp(per_sample * static_cast<size_t>(B));
  std::vector<float> sd(per_sample * static_cast<size_t>(B));
  const int64_t total = B * p.N;
#pragma omp parallel
  {
    std::vector<float> accbuf(D > 0 ? 0 : static_cast<size_t>(2 * p.dh));
#pragma omp for schedule(static)
    for (int64_t bn = 0; bn < total; ++bn) {
      const int64_t b = bn / p.N;
      backward_query<D>(p, b, static_cast<int>(bn - b * p.N), sp.data() + b * per_sample,
                        sd.data() + b * per_sample, accbuf.data());
    }
    // implicit barrier: every p / dS of phase 1 is written before phase 2 reads it
#pragma omp for schedule(static)
    for (int64_t bm = 0; bm < total; ++bm) {
      const int64_t b = bm / p.N;
      backward_key<D>(p, b, static_cast<int>(bm - b * p.N), sp.data() + b * per_sample,
                      sd.data() + b * per_sample, accbuf.data());
    }
  }
}

int max_threads() {
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

template <int D>
void backward_dispatch(const Problem& p, int64_t B, BackwardSchedule schedule) {
  if (schedule == BackwardSchedule::automatic)
    schedule = B >= 4 * static_cast<int64_t>(max_threads()) ? BackwardSchedule::per_sample
                                                             : BackwardSchedule::flat;
  if (schedule == BackwardSchedule::per_sample)
    backward_per_sample<D>(p, B);
  else
    backward_flat<D>(p, B);
}

}  // namespace

GridNeighbourhood make_grid_neighbourhood(int X, int Y, int radius) {
  if (X < 1 || Y < 1 || radius < 0)
    throw std::invalid_argument("make_grid_neighbourhood: grid " + std::to_string(X) + " x " +
                                std::to_string(Y) + ", radius " + std::to_string(radius) +
                                ": expected X >= 1, Y >= 1, radius >= 0");
  const int64_t side = 2 * static_cast<int64_t>(radius) + 1;
  const int64_t table = side * side * static_cast<int64_t>(X) * Y;
  if (side * side > std::numeric_limits<int32_t>::max() || table > (int64_t{1} << 31))
    throw std::invalid_argument("make_grid_neighbourhood: radius " + std::to_string(radius) +
                                " on a " + std::to_string(X) + " x " + std::to_string(Y) +
                                " grid gives a key table too large to index");
  GridNeighbourhood g;
  g.X = X;
  g.Y = Y;
  g.radius = radius;
  g.max_keys = static_cast<int>(side * side);
  const int N = X * Y, K = g.max_keys;
  g.keys.assign(static_cast<size_t>(table), -1);
  g.reverse_slot.assign(static_cast<size_t>(table), -1);
  g.counts.assign(static_cast<size_t>(N), 0);
  for (int x = 0; x < X; ++x)
    for (int y = 0; y < Y; ++y) {
      const int n = x * Y + y;
      int c = 0;
      // x outer, y inner: keys come out in ascending row-major order
      for (int xx = std::max(0, x - radius); xx <= std::min(X - 1, x + radius); ++xx)
        for (int yy = std::max(0, y - radius); yy <= std::min(Y - 1, y + radius); ++yy)
          g.keys[static_cast<size_t>(n) * K + c++] = xx * Y + yy;
      g.counts[static_cast<size_t>(n)] = c;
    }
  for (int n = 0; n < N; ++n)
    for (int i = 0; i < g.counts[static_cast<size_t>(n)]; ++i) {
      const int m = g.keys[static_cast<size_t>(n) * K + i];
      const int32_t* km = g.keys.data() + static_cast<size_t>(m) * K;
      const int32_t* hit = std::lower_bound(km, km + g.counts[static_cast<size_t>(m)], n);
      g.reverse_slot[static_cast<size_t>(n) * K + i] = static_cast<int32_t>(hit - km);
    }
  return g;
}

void neighbourhood_attention_forward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                     const float* q, const float* k, const float* v,
                                     int64_t qkv_stride, float* out, int64_t out_stride,
                                     float* lse) {
  check_arguments(g, s, qkv_stride, out_stride, "neighbourhood_attention_forward");
  Problem p = make_problem(g, s, scale);
  p.q = q;
  p.k = k;
  p.v = v;
  p.qs = qkv_stride;
  p.fwd_out = out;
  p.os = out_stride;
  p.fwd_lse = lse;
  const int64_t total = static_cast<int64_t>(s.batch) * s.tokens;
  switch (s.head_dim) {
    case 16: forward_all<16>(p, total); break;
    case 32: forward_all<32>(p, total); break;
    case 64: forward_all<64>(p, total); break;
    default: forward_all<0>(p, total); break;
  }
}

void neighbourhood_attention_backward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                      const float* q, const float* k, const float* v,
                                      int64_t qkv_stride, const float* out, const float* dout,
                                      int64_t out_stride, const float* lse, float* dq, float* dk,
                                      float* dv, int64_t dqkv_stride, BackwardSchedule schedule) {
  check_arguments(g, s, qkv_stride, out_stride, "neighbourhood_attention_backward");
  if (dqkv_stride < static_cast<int64_t>(s.heads) * s.head_dim)
    throw std::invalid_argument("neighbourhood_attention_backward: dqkv_stride " +
                                std::to_string(dqkv_stride) + " must be >= heads * head_dim");
  Problem p = make_problem(g, s, scale);
  p.q = q;
  p.k = k;
  p.v = v;
  p.qs = qkv_stride;
  p.out = out;
  p.dout = dout;
  p.os = out_stride;
  p.lse = lse;
  p.dq = dq;
  p.dk = dk;
  p.dv = dv;
  p.gs = dqkv_stride;
  switch (s.head_dim) {
    case 16: backward_dispatch<16>(p, s.batch, schedule); break;
    case 32: backward_dispatch<32>(p, s.batch, schedule); break;
    case 64: backward_dispatch<64>(p, s.batch, schedule); break;
    default: backward_dispatch<0>(p, s.batch, schedule); break;
  }
}

// ---------------------------------------------------------------- dense masked reference
namespace {

using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstView = Eigen::Map<const RowMat, 0, Eigen::OuterStride<>>;
using View = Eigen::Map<RowMat, 0, Eigen::OuterStride<>>;

// 0 where m is in N(n), -inf elsewhere: the additive mask a dense implementation would use.
RowMat additive_mask(const GridNeighbourhood& g) {
  const int N = g.tokens();
  RowMat mask = RowMat::Constant(N, N, -std::numeric_limits<float>::infinity());
  for (int n = 0; n < N; ++n)
    for (int i = 0; i < g.counts[static_cast<size_t>(n)]; ++i)
      mask(n, g.keys[static_cast<size_t>(n) * g.max_keys + i]) = 0.0f;
  return mask;
}

ConstView head_view(const float* base, int64_t b, int h, const AttentionShape& s, int64_t stride) {
  return ConstView(base + b * s.tokens * stride + static_cast<int64_t>(h) * s.head_dim, s.tokens,
                   s.head_dim, Eigen::OuterStride<>(stride));
}

View head_view(float* base, int64_t b, int h, const AttentionShape& s, int64_t stride) {
  return View(base + b * s.tokens * stride + static_cast<int64_t>(h) * s.head_dim, s.tokens,
              s.head_dim, Eigen::OuterStride<>(stride));
}

// P = softmax(scale * Q K^T + mask) row-wise; returns the row log-sum-exps through lse_row.
void masked_softmax(const ConstView& Q, const ConstView& Kt, const RowMat& mask, float scale,
                    RowMat& P, float* lse_row, int64_t lse_step) {
  P.noalias() = Q * Kt.transpose();
  P = scale * P + mask;
  for (Eigen::Index n = 0; n < P.rows(); ++n) {
    const float mx = P.row(n).maxCoeff();
    P.row(n) = (P.row(n).array() - mx).exp().matrix();
    const float sum = P.row(n).sum();
    P.row(n) /= sum;
    if (lse_row) lse_row[n * lse_step] = mx + std::log(sum);
  }
}

}  // namespace

void dense_masked_attention_forward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                    const float* q, const float* k, const float* v,
                                    int64_t qkv_stride, float* out, int64_t out_stride,
                                    float* lse) {
  check_arguments(g, s, qkv_stride, out_stride, "dense_masked_attention_forward");
  const RowMat mask = additive_mask(g);
  const int64_t total = static_cast<int64_t>(s.batch) * s.heads;
#pragma omp parallel
  {
    RowMat P(s.tokens, s.tokens);
#pragma omp for schedule(static)
    for (int64_t bh = 0; bh < total; ++bh) {
      const int64_t b = bh / s.heads;
      const int h = static_cast<int>(bh - b * s.heads);
      masked_softmax(head_view(q, b, h, s, qkv_stride), head_view(k, b, h, s, qkv_stride), mask,
                     scale, P, lse + b * s.tokens * s.heads + h, s.heads);
      head_view(out, b, h, s, out_stride).noalias() = P * head_view(v, b, h, s, qkv_stride);
    }
  }
}

void dense_masked_attention_backward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                     const float* q, const float* k, const float* v,
                                     int64_t qkv_stride, const float* out, const float* dout,
                                     int64_t out_stride, const float* lse, float* dq, float* dk,
                                     float* dv, int64_t dqkv_stride) {
  check_arguments(g, s, qkv_stride, out_stride, "dense_masked_attention_backward");
  if (dqkv_stride < static_cast<int64_t>(s.heads) * s.head_dim)
    throw std::invalid_argument("dense_masked_attention_backward: dqkv_stride " +
                                std::to_string(dqkv_stride) + " must be >= heads * head_dim");
  const RowMat mask = additive_mask(g);
  const int64_t total = static_cast<int64_t>(s.batch) * s.heads;
  const int N = s.tokens;
#pragma omp parallel
  {
    RowMat P(N, N), dS(N, N);
    Eigen::VectorXf delta(N);
#pragma omp for schedule(static)
    for (int64_t bh = 0; bh < total; ++bh) {
      const int64_t b = bh / s.heads;
      const int h = static_cast<int>(bh - b * s.heads);
      const ConstView Q = head_view(q, b, h, s, qkv_stride);
      const ConstView K = head_view(k, b, h, s, qkv_stride);
      const ConstView V = head_view(v, b, h, s, qkv_stride);
      const ConstView O = head_view(out, b, h, s, out_stride);
      const ConstView dO = head_view(dout, b, h, s, out_stride);
      // p = exp(scale * q.k + mask - lse), with the lse saved by the forward
      P.noalias() = Q * K.transpose();
      P = scale * P + mask;
      for (int n = 0; n < N; ++n)
        P.row(n) = (P.row(n).array() - lse[(b * N + n) * s.heads + h]).exp().matrix();
      delta = (dO.array() * O.array()).rowwise().sum().matrix();
      dS.noalias() = dO * V.transpose();                                         // dP
      dS = (P.array() * (dS.array().colwise() - delta.array())).matrix() * scale;  // scale * dS
      head_view(dq, b, h, s, dqkv_stride).noalias() = dS * K;
      head_view(dk, b, h, s, dqkv_stride).noalias() = dS.transpose() * Q;
      head_view(dv, b, h, s, dqkv_stride).noalias() = P.transpose() * dO;
    }
  }
}

}  // namespace grevit::nn::kernels
