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
//
// Compiled once per instruction set (tensor/cpu_isa.h): GREVIT_ISA_NS names this build's
// namespace, and nn/neighbourhood_attention_dispatch.cpp defines the public functions of the
// header on top. The AVX-512 paths below exist in the AVX-512 build only.
#ifndef GREVIT_ISA_NS
#error "nn/neighbourhood_attention_kernel.cpp is compiled once per instruction set (cmake/GrevitIsa.cmake)"
#endif
#include "nn/neighbourhood_attention_kernel.h"
#include "tensor/parallel.h"

// GCC 12 reports false (maybe-)uninitialized warnings inside its own AVX-512 intrinsic headers
// (the _mm512_undefined_ps() idiom) once inlined, from Eigen's packet code and ours; the
// suppression covers only those headers' own lines.
#pragma GCC diagnostic push
#if !defined(__clang__)  // clang has no such warning (and would warn about the unknown name)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"
// Eigen never threads a product itself: every product here runs inside a parallel region of
// ours (or a chunk of autograd::batch_parallel), which decides the threads. Left to itself,
// Eigen would open its own region wherever ours is inactive (a nested one, or one whose `if`
// clause is false) and switch to its parallel GEMM there.
#define EIGEN_DONT_PARALLELIZE
#include <Eigen/Core>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif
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

namespace grevit::nn::kernels::GREVIT_ISA_NS {
namespace {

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
  bool stream_grads = false;  // write dq / dk / dv with streaming (non-temporal) stores
};

// Gradients at least this large, 64-byte aligned with rows a multiple of 64 bytes, are written
// with streaming stores on the AVX-512 grouped path: they cannot stay in cache anyway, and
// skipping the read-for-ownership of every destination line saves about a quarter of the
// backward's memory traffic (measured ~10-15% faster at B = 384, N = 100, d = 64).
constexpr int64_t kStreamingStoreBytes = int64_t{16} << 20;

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

// ================================================================ portable kernels
// Plain loops on compile-time D (or the run-time head_dim when D == 0). Used for head_dim
// without an AVX-512 specialisation, and for every head_dim on CPUs without AVX-512.
template <int D>
class PortableKernel {
 public:
  // Units of work are query tokens; the backward scratch is [N][H][K] per sample.
  explicit PortableKernel(const Problem& p) : N_(p.N), H_(p.H), K_(p.K) {}
  static void finish_thread(const Problem&) {}
  int64_t units_per_sample() const { return N_; }
  size_t scratch_per_sample() const { return static_cast<size_t>(N_) * H_ * K_; }

  // Per-thread scratch, allocated once per call per thread (never inside the token loops).
  struct Scratch {
    std::vector<float> buf;
    float* s;
    float* acc;
    explicit Scratch(const Problem& p) : buf(static_cast<size_t>(p.K) + 2 * static_cast<size_t>(p.dh)) {
      s = buf.data();
      acc = s + p.K;
    }
  };

  void forward_unit(const Problem& p, int64_t b, int64_t unit, Scratch& w) const {
    const int d = D > 0 ? D : p.dh;
    const int n = static_cast<int>(unit);
    const int64_t bn = b * p.N + n;
    const int c = p.counts[n];
    const int32_t* nk = p.keys + static_cast<int64_t>(n) * p.K;
    const int64_t base = b * p.N;
    const float* qn = p.q + bn * p.qs;
    float* __restrict sc = w.s;
    float acc_local[D > 0 ? D : 1];
    float* __restrict acc = D > 0 ? acc_local : w.acc;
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

  // Phase 1 for query n of sample b. sp / sd: the sample's scratch, [N, H, K] each, receiving
  // p and scale * dS of every (query, head, slot).
  void backward_query_unit(const Problem& p, int64_t b, int64_t unit, float* __restrict sp,
                           float* __restrict sd, Scratch& w) const {
    const int d = D > 0 ? D : p.dh;
    const int n = static_cast<int>(unit);
    const int c = p.counts[n];
    const int32_t* nk = p.keys + static_cast<int64_t>(n) * p.K;
    const int64_t base = b * p.N;
    const int64_t bn = base + n;
    const float* qn = p.q + bn * p.qs;
    const float* on = p.out + bn * p.os;
    const float* gn = p.dout + bn * p.os;
    float acc_local[D > 0 ? D : 1];
    float* __restrict acc = D > 0 ? acc_local : w.acc;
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

  // Phase 2 for key m of sample b: gathers over the queries n in N(m) through reverse_slot.
  void backward_key(const Problem& p, int64_t b, int m, const float* __restrict sp,
                    const float* __restrict sd, Scratch& w) const {
    const int d = D > 0 ? D : p.dh;
    const int c = p.counts[m];
    const int32_t* nk = p.keys + static_cast<int64_t>(m) * p.K;
    const int32_t* rs = p.reverse_slot + static_cast<int64_t>(m) * p.K;
    const int64_t base = b * p.N;
    const int64_t bm = base + m;
    float ak_local[D > 0 ? D : 1];
    float av_local[D > 0 ? D : 1];
    float* __restrict ak = D > 0 ? ak_local : w.acc;
    float* __restrict av = D > 0 ? av_local : w.acc + p.dh;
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

 private:
  int N_, H_, K_;
};

#if defined(__AVX512F__)
// ================================================================ AVX-512 kernels
#if defined(__GNUC__)
#define GREVIT_ALWAYS_INLINE inline __attribute__((always_inline))
#define GREVIT_ALWAYS_INLINE_LAMBDA __attribute__((always_inline))
#else
#define GREVIT_ALWAYS_INLINE inline
#define GREVIT_ALWAYS_INLINE_LAMBDA
#endif
// head_dim = 16 * CH: one (token, head) slice is CH zmm registers. The scores of one head
// against up to 16 keys are 16 lane-wise products reduced together by reduce16 (a transpose-
// and-add network, ~3 instructions per dot product instead of ~8 for separate horizontal sums),
// giving one register with key j in lane j, on which max / exp / sum run as vector ops.

// exp as fast_exp above, on 16 lanes; NaN propagates (vmaxps / vminps return the 2nd operand).
GREVIT_ALWAYS_INLINE __m512 exp_ps(__m512 x) {
  x = _mm512_min_ps(_mm512_set1_ps(88.0f), _mm512_max_ps(_mm512_set1_ps(-87.0f), x));
  const __m512 kn = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                         _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(kn, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(kn, _mm512_set1_ps(1.42860682030941723212e-6f), r);
  __m512 y = _mm512_set1_ps(1.0f / 5040.0f);
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 720.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 120.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 24.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f / 6.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(0.5f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f));
  y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(1.0f));
  return _mm512_scalef_ps(y, kn);
}

// log for positive normal floats (the softmax sums, which are >= 1): x = m 2^e with
// m in [sqrt(1/2), sqrt(2)), log m = 2 atanh((m-1)/(m+1)) by its odd series to t^9.
GREVIT_ALWAYS_INLINE __m512 log_ps(__m512 x) {
  __m512 e = _mm512_getexp_ps(x);
  __m512 m = _mm512_getmant_ps(x, _MM_MANT_NORM_1_2, _MM_MANT_SIGN_src);
  const __mmask16 big = _mm512_cmp_ps_mask(m, _mm512_set1_ps(1.41421356237f), _CMP_GT_OQ);
  m = _mm512_mask_mul_ps(m, big, m, _mm512_set1_ps(0.5f));
  e = _mm512_mask_add_ps(e, big, e, _mm512_set1_ps(1.0f));
  const __m512 one = _mm512_set1_ps(1.0f);
  const __m512 t = _mm512_div_ps(_mm512_sub_ps(m, one), _mm512_add_ps(m, one));
  const __m512 t2 = _mm512_mul_ps(t, t);
  __m512 y = _mm512_set1_ps(1.0f / 9.0f);
  y = _mm512_fmadd_ps(y, t2, _mm512_set1_ps(1.0f / 7.0f));
  y = _mm512_fmadd_ps(y, t2, _mm512_set1_ps(1.0f / 5.0f));
  y = _mm512_fmadd_ps(y, t2, _mm512_set1_ps(1.0f / 3.0f));
  y = _mm512_fmadd_ps(y, t2, one);
  y = _mm512_mul_ps(_mm512_add_ps(t, t), y);
  return _mm512_fmadd_ps(e, _mm512_set1_ps(0.693147180559945309f), y);
}

// Levels 2-4 of reduce16: s2[i] holds, per 128-bit lane, half sums of v[2i] and v[2i+1]
// interleaved; returns the register whose lane i is the full sum of v[i].
GREVIT_ALWAYS_INLINE __m512 reduce16_from_pairs(const __m512 (&s2)[8]) {
  __m512 s4[4];
  for (int i = 0; i < 4; ++i) {  // each 128-bit lane: quarter sums of v[4i .. 4i+3]
    const __m512d a = _mm512_castps_pd(s2[2 * i]), b = _mm512_castps_pd(s2[2 * i + 1]);
    s4[i] = _mm512_add_ps(_mm512_castpd_ps(_mm512_unpacklo_pd(a, b)),
                          _mm512_castpd_ps(_mm512_unpackhi_pd(a, b)));
  }
  __m512 s8[2];
  for (int i = 0; i < 2; ++i)
    s8[i] = _mm512_add_ps(_mm512_shuffle_f32x4(s4[2 * i], s4[2 * i + 1], _MM_SHUFFLE(2, 0, 2, 0)),
                          _mm512_shuffle_f32x4(s4[2 * i], s4[2 * i + 1], _MM_SHUFFLE(3, 1, 3, 1)));
  return _mm512_add_ps(_mm512_shuffle_f32x4(s8[0], s8[1], _MM_SHUFFLE(2, 0, 2, 0)),
                       _mm512_shuffle_f32x4(s8[0], s8[1], _MM_SHUFFLE(3, 1, 3, 1)));
}

// Lane i of the result = the sum of the 16 lanes of v[i], in a fixed order.
GREVIT_ALWAYS_INLINE __m512 reduce16(const __m512 (&v)[16]) {
  __m512 s2[8];
  for (int i = 0; i < 8; ++i)  // lanes of v[2i] and v[2i+1] interleaved, half summed
    s2[i] = _mm512_add_ps(_mm512_unpacklo_ps(v[2 * i], v[2 * i + 1]),
                          _mm512_unpackhi_ps(v[2 * i], v[2 * i + 1]));
  return reduce16_from_pairs(s2);
}

inline __mmask16 first_lanes(int r) {
  return r >= 16 ? static_cast<__mmask16>(0xFFFF)
                 : static_cast<__mmask16>((1u << static_cast<unsigned>(std::max(r, 0))) - 1u);
}

template <int CH>
GREVIT_ALWAYS_INLINE __m512 lane_products(const float* a, const float* b) {
  __m512 acc = _mm512_mul_ps(_mm512_loadu_ps(a), _mm512_loadu_ps(b));
  for (int c = 1; c < CH; ++c)
    acc = _mm512_fmadd_ps(_mm512_loadu_ps(a + 16 * c), _mm512_loadu_ps(b + 16 * c), acc);
  return acc;
}

// Lane l of the result = <a + aoff[l], b + boff[l]> over 16 * CH floats.
template <int CH>
GREVIT_ALWAYS_INLINE __m512 dots16(const float* a, const int64_t* aoff, const float* b, const int64_t* boff) {
  __m512 v[16];
  for (int l = 0; l < 16; ++l) v[l] = lane_products<CH>(a + aoff[l], b + boff[l]);
  return reduce16(v);
}

// The vector kernel works on "pairs" u = n * H + h of one sample (query token n, head h), 16
// pairs per chunk, one pair per lane: for key slot j, one reduce16 gives the 16 scores
// <q_u, k_{key_j(u)}> with no lane wasted on padding, and the softmax over j is then plain
// element-wise max / exp / add across the slot registers (no horizontal reductions). With
// H = 4 a chunk is 4 query tokens x 4 heads, and its 16 log-sum-exps are contiguous in lse.
// The row offsets of every (chunk, slot, lane) depend only on n, h and the strides, so they are
// tabulated once per call and shared by every sample.
template <int CH>
class Avx512Kernel {
 public:
  static constexpr int D = 16 * CH;

  explicit Avx512Kernel(const Problem& p) : K_(p.K) {
    const int pairs = p.N * p.H;
    chunks_ = (pairs + 15) / 16;
    const size_t lanes = static_cast<size_t>(chunks_) * 16;
    qoff_.assign(lanes, 0);
    ooff_.assign(lanes, 0);
    count_.assign(lanes, 0);
    koff_.assign(lanes * static_cast<size_t>(K_), 0);
    mask_.assign(static_cast<size_t>(chunks_) * static_cast<size_t>(K_), 0);
    slots_.assign(static_cast<size_t>(chunks_), 0);
    for (int u = 0; u < pairs; ++u) {
      const int n = u / p.H, h = u % p.H;
      qoff_[static_cast<size_t>(u)] = n * p.qs + static_cast<int64_t>(h) * D;
      ooff_[static_cast<size_t>(u)] = n * p.os + static_cast<int64_t>(h) * D;
      count_[static_cast<size_t>(u)] = p.counts[n];
    }
    for (int ci = 0; ci < chunks_; ++ci)
      for (int l = 0; l < 16; ++l) {
        const int u = ci * 16 + l;
        const bool valid = u < pairs;
        const int n = valid ? u / p.H : 0, h = valid ? u % p.H : 0;
        const int c = valid ? p.counts[n] : 0;
        int& slots = slots_[static_cast<size_t>(ci)];
        slots = std::max(slots, c);
        for (int j = 0; j < K_; ++j) {
          // Absent slots point at the pair's own row (valid memory) and are masked out.
          const int m = j < c ? p.keys[static_cast<int64_t>(n) * K_ + j] : n;
          koff_[(static_cast<size_t>(ci) * K_ + j) * 16 + l] =
              m * p.qs + static_cast<int64_t>(h) * D;
          if (j < c) mask_[static_cast<size_t>(ci) * K_ + j] |= static_cast<__mmask16>(1u << l);
        }
      }
  }

  int64_t units_per_sample() const { return chunks_; }
  static void finish_thread(const Problem&) {}
  // Backward scratch per sample: [chunk][slot][lane] for p and for scale * dS.
  size_t scratch_per_sample() const { return static_cast<size_t>(chunks_) * K_ * 16; }
  // Index of (pair u, slot r) in that scratch.
  int64_t scratch_index(int u, int r) const {
    return (static_cast<int64_t>(u >> 4) * K_ + r) * 16 + (u & 15);
  }

  struct Scratch {
    std::vector<float> s;  // [K][16] scores / probabilities of one chunk
    explicit Scratch(const Problem& p) : s(static_cast<size_t>(p.K) * 16) {}
  };

  void forward_unit(const Problem& p, int64_t b, int64_t ci, Scratch& w) const {
    const int64_t base = b * p.N;
    const float* q = p.q + base * p.qs;
    const float* k = p.k + base * p.qs;
    const float* v = p.v + base * p.qs;
    const int64_t* qo = qoff_.data() + ci * 16;
    const int slots = slots_[static_cast<size_t>(ci)];
    const __m512 scale = _mm512_set1_ps(p.scale);
    const __m512 ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
    float* s = w.s.data();
    __m512 mx = ninf;
    for (int j = 0; j < slots; ++j) {
      const int64_t* ko = koff_.data() + (ci * K_ + j) * 16;
      __m512 x = _mm512_mul_ps(dots16<CH>(q, qo, k, ko), scale);
      x = _mm512_mask_mov_ps(ninf, mask_[static_cast<size_t>(ci * K_ + j)], x);
      _mm512_storeu_ps(s + 16 * j, x);
      mx = _mm512_max_ps(mx, x);
    }
    __m512 sum = _mm512_setzero_ps();
    for (int j = 0; j < slots; ++j) {
      const __m512 e = _mm512_maskz_mov_ps(mask_[static_cast<size_t>(ci * K_ + j)],
                                           exp_ps(_mm512_sub_ps(_mm512_loadu_ps(s + 16 * j), mx)));
      _mm512_storeu_ps(s + 16 * j, e);
      sum = _mm512_add_ps(sum, e);
    }
    const int64_t u0 = ci * 16;
    const int pairs = p.N * p.H;
    const int lanes = static_cast<int>(std::min<int64_t>(16, pairs - u0));
    _mm512_mask_storeu_ps(p.fwd_lse + b * pairs + u0, first_lanes(lanes),
                          _mm512_add_ps(mx, log_ps(sum)));
    alignas(64) float inv[16];
    _mm512_store_ps(inv, _mm512_div_ps(_mm512_set1_ps(1.0f), sum));
    float* out = p.fwd_out + base * p.os;
    for (int l = 0; l < lanes; ++l) {
      const int c = count_[static_cast<size_t>(u0 + l)];
      const int64_t* ko = koff_.data() + ci * K_ * 16 + l;
      __m512 acc[CH];
      for (int ch = 0; ch < CH; ++ch) acc[ch] = _mm512_setzero_ps();
      for (int j = 0; j < c; ++j) {
        const __m512 pj = _mm512_set1_ps(s[16 * j + l]);
        const float* vr = v + ko[16 * j];
        for (int ch = 0; ch < CH; ++ch)
          acc[ch] = _mm512_fmadd_ps(pj, _mm512_loadu_ps(vr + 16 * ch), acc[ch]);
      }
      const __m512 il = _mm512_set1_ps(inv[l]);
      float* o = out + ooff_[static_cast<size_t>(u0 + l)];
      for (int ch = 0; ch < CH; ++ch) _mm512_storeu_ps(o + 16 * ch, _mm512_mul_ps(acc[ch], il));
    }
  }

  // Phase 1 for one chunk of pairs; sp / sd: the sample's scratch.
  void backward_query_unit(const Problem& p, int64_t b, int64_t ci, float* __restrict sp,
                           float* __restrict sd, Scratch&) const {
    const int64_t base = b * p.N;
    const float* q = p.q + base * p.qs;
    const float* k = p.k + base * p.qs;
    const float* v = p.v + base * p.qs;
    const float* out = p.out + base * p.os;
    const float* dout = p.dout + base * p.os;
    const int64_t* qo = qoff_.data() + ci * 16;
    const int64_t* oo = ooff_.data() + ci * 16;
    const int slots = slots_[static_cast<size_t>(ci)];
    const int64_t u0 = ci * 16;
    const int pairs = p.N * p.H;
    const int lanes = static_cast<int>(std::min<int64_t>(16, pairs - u0));
    const __m512 scale = _mm512_set1_ps(p.scale);
    const __m512 delta = dots16<CH>(dout, oo, out, oo);
    const __m512 lse = _mm512_maskz_loadu_ps(first_lanes(lanes), p.lse + b * pairs + u0);
    float* P = sp + ci * K_ * 16;
    float* S = sd + ci * K_ * 16;
    for (int j = 0; j < slots; ++j) {
      const int64_t* ko = koff_.data() + (ci * K_ + j) * 16;
      const __m512 x = _mm512_fmsub_ps(dots16<CH>(q, qo, k, ko), scale, lse);
      const __m512 dp = dots16<CH>(dout, oo, v, ko);
      const __m512 pv = _mm512_maskz_mov_ps(mask_[static_cast<size_t>(ci * K_ + j)], exp_ps(x));
      _mm512_storeu_ps(P + 16 * j, pv);
      _mm512_storeu_ps(S + 16 * j,
                       _mm512_mul_ps(scale, _mm512_mul_ps(pv, _mm512_sub_ps(dp, delta))));
    }
    float* dq = p.dq + base * p.gs;
    for (int l = 0; l < lanes; ++l) {
      const int u = static_cast<int>(u0) + l;
      const int c = count_[static_cast<size_t>(u)];
      const int64_t* ko = koff_.data() + ci * K_ * 16 + l;
      __m512 acc[CH];
      for (int ch = 0; ch < CH; ++ch) acc[ch] = _mm512_setzero_ps();
      for (int j = 0; j < c; ++j) {
        const __m512 dj = _mm512_set1_ps(S[16 * j + l]);
        const float* kr = k + ko[16 * j];
        for (int ch = 0; ch < CH; ++ch)
          acc[ch] = _mm512_fmadd_ps(dj, _mm512_loadu_ps(kr + 16 * ch), acc[ch]);
      }
      // dq has its own stride: row n = u / H, head h = u % H
      float* o = dq + static_cast<int64_t>(u / p.H) * p.gs + static_cast<int64_t>(u % p.H) * D;
      for (int ch = 0; ch < CH; ++ch) _mm512_storeu_ps(o + 16 * ch, acc[ch]);
    }
  }

  // Phase 2 for key m: dk / dv gathered over the pairs (n, h) with n in N(m).
  void backward_key(const Problem& p, int64_t b, int m, const float* __restrict sp,
                    const float* __restrict sd, Scratch&) const {
    const int c = p.counts[m];
    const int32_t* nk = p.keys + static_cast<int64_t>(m) * K_;
    const int32_t* rs = p.reverse_slot + static_cast<int64_t>(m) * K_;
    const int64_t base = b * p.N;
    const int64_t bm = base + m;
    for (int h = 0; h < p.H; ++h) {
      const int64_t ho = static_cast<int64_t>(h) * D;
      __m512 ak[CH], av[CH];
      for (int ch = 0; ch < CH; ++ch) ak[ch] = av[ch] = _mm512_setzero_ps();
      for (int i = 0; i < c; ++i) {
        const int n = nk[i];
        const int64_t slot = scratch_index(n * p.H + h, rs[i]);
        const __m512 ds = _mm512_set1_ps(sd[slot]);
        const __m512 pp = _mm512_set1_ps(sp[slot]);
        const float* qr = p.q + (base + n) * p.qs + ho;
        const float* gr = p.dout + (base + n) * p.os + ho;
        for (int ch = 0; ch < CH; ++ch) {
          ak[ch] = _mm512_fmadd_ps(ds, _mm512_loadu_ps(qr + 16 * ch), ak[ch]);
          av[ch] = _mm512_fmadd_ps(pp, _mm512_loadu_ps(gr + 16 * ch), av[ch]);
        }
      }
      float* ok = p.dk + bm * p.gs + ho;
      float* ov = p.dv + bm * p.gs + ho;
      for (int ch = 0; ch < CH; ++ch) {
        _mm512_storeu_ps(ok + 16 * ch, ak[ch]);
        _mm512_storeu_ps(ov + 16 * ch, av[ch]);
      }
    }
  }

 private:
  int K_;
  int chunks_ = 0;
  std::vector<int64_t> qoff_, ooff_;  // [chunk * 16 + lane]: q/k/v and out/dout row offsets
  std::vector<int64_t> koff_;         // [(chunk * K + slot) * 16 + lane]: key / value row offsets
  std::vector<int> count_;            // [pair]: keys of the pair's query
  std::vector<__mmask16> mask_;       // [chunk * K + slot]: lanes whose slot exists
  std::vector<int> slots_;            // [chunk]: largest key count in the chunk
};
// The same computation when H divides 16: a chunk is T = 16 / H whole consecutive query tokens
// (lane l = t * H + h), so every row address is a token row plus a compile-time head offset,
// the H heads of a token share one key-index load, and the backward gather reads the H heads
// of a (query, slot) as H consecutive scratch floats. This is the path of the GRE critic
// (H = 4, head_dim 16 or 32): a chunk is 4 tokens x 4 heads.
template <int CH, int H>
class Avx512GroupedKernel {
 public:
  static constexpr int D = 16 * CH;
  static constexpr int T = 16 / H;
  static_assert(H >= 1 && H <= 16 && 16 % H == 0, "H must divide 16");

  explicit Avx512GroupedKernel(const Problem& p) : N_(p.N), K_(p.K) {
    chunks_ = (N_ + T - 1) / T;
    kidx_.assign(static_cast<size_t>(chunks_) * K_ * T, 0);
    mask_.assign(static_cast<size_t>(chunks_) * K_, 0);
    slots_.assign(static_cast<size_t>(chunks_), 0);
    for (int ci = 0; ci < chunks_; ++ci)
      for (int t = 0; t < T; ++t) {
        const int n = ci * T + t;
        const int c = n < N_ ? p.counts[n] : 0;
        slots_[static_cast<size_t>(ci)] = std::max(slots_[static_cast<size_t>(ci)], c);
        for (int j = 0; j < K_; ++j) {
          // Absent slots (and tokens past N) read a valid row and are masked out.
          kidx_[(static_cast<size_t>(ci) * K_ + j) * T + t] =
              j < c ? p.keys[static_cast<int64_t>(n) * K_ + j] : (n < N_ ? n : 0);
          if (j < c)
            mask_[static_cast<size_t>(ci) * K_ + j] |=
                static_cast<__mmask16>(((1u << H) - 1u) << (t * H));
        }
      }
  }

  int64_t units_per_sample() const { return chunks_; }
  size_t scratch_per_sample() const { return static_cast<size_t>(chunks_) * K_ * 16; }
  // Streaming stores are weakly ordered: fence them before the thread reaches the barrier.
  static void finish_thread(const Problem& p) {
    if (p.stream_grads) _mm_sfence();
  }

  struct Scratch {
    std::vector<float> s;
    explicit Scratch(const Problem& p) : s(static_cast<size_t>(p.K) * 16) {}
  };

  void forward_unit(const Problem& p, int64_t b, int64_t ci, Scratch& w) const {
    const int64_t base = b * p.N;
    const int t0 = static_cast<int>(ci) * T;
    const int nt = std::min(T, N_ - t0);
    const float* q = p.q + base * p.qs;
    const float* k = p.k + base * p.qs;
    const float* v = p.v + base * p.qs;
    const float* qr[T];
    for (int t = 0; t < T; ++t) qr[t] = q + (t < nt ? t0 + t : 0) * p.qs;
    const int slots = slots_[static_cast<size_t>(ci)];
    const __m512 scale = _mm512_set1_ps(p.scale);
    const __m512 ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
    float* s = w.s.data();
    __m512 mx = ninf;
    [[maybe_unused]] Unpacked qu;
    if constexpr (CH == 1) unpack(qr, qu);
    for (int j = 0; j < slots; ++j) {
      const int32_t* kj = kidx_.data() + (ci * K_ + j) * T;
      __m512 x;
      if constexpr (CH == 1)
        x = _mm512_mul_ps(dots_unpacked(qu, k, kj, p.qs), scale);
      else
        x = _mm512_mul_ps(dots<0>(qr, k, kj, p.qs), scale);
      x = _mm512_mask_mov_ps(ninf, mask_[static_cast<size_t>(ci * K_ + j)], x);
      _mm512_storeu_ps(s + 16 * j, x);
      mx = _mm512_max_ps(mx, x);
    }
    __m512 sum = _mm512_setzero_ps();
    for (int j = 0; j < slots; ++j) {
      const __m512 e = _mm512_maskz_mov_ps(mask_[static_cast<size_t>(ci * K_ + j)],
                                           exp_ps(_mm512_sub_ps(_mm512_loadu_ps(s + 16 * j), mx)));
      _mm512_storeu_ps(s + 16 * j, e);
      sum = _mm512_add_ps(sum, e);
    }
    _mm512_mask_storeu_ps(p.fwd_lse + (base + t0) * H, first_lanes(nt * H),
                          _mm512_add_ps(mx, log_ps(sum)));
    alignas(64) float inv[16];
    _mm512_store_ps(inv, _mm512_div_ps(_mm512_set1_ps(1.0f), sum));
    weighted_rows(p, t0, nt, s, v, [&](int t, const __m512 (&acc)[H][CH]) {
      float* o = p.fwd_out + (base + t0 + t) * p.os;
      for (int h = 0; h < H; ++h) {
        const __m512 il = _mm512_set1_ps(inv[t * H + h]);
        for (int ch = 0; ch < CH; ++ch)
          _mm512_storeu_ps(o + h * D + 16 * ch, _mm512_mul_ps(acc[h][ch], il));
      }
    });
  }

  void backward_query_unit(const Problem& p, int64_t b, int64_t ci, float* __restrict sp,
                           float* __restrict sd, Scratch&) const {
    const int64_t base = b * p.N;
    const int t0 = static_cast<int>(ci) * T;
    const int nt = std::min(T, N_ - t0);
    const float* k = p.k + base * p.qs;
    const float* v = p.v + base * p.qs;
    const float* qr[T];
    const float* gr[T];
    const float* orow[T];
    for (int t = 0; t < T; ++t) {
      const int64_t n = t < nt ? t0 + t : 0;
      qr[t] = p.q + (base + n) * p.qs;
      gr[t] = p.dout + (base + n) * p.os;
      orow[t] = p.out + (base + n) * p.os;
    }
    const int slots = slots_[static_cast<size_t>(ci)];
    const __m512 scale = _mm512_set1_ps(p.scale);
    const __m512 delta = dots_rows(gr, orow);
    const __m512 lse = _mm512_maskz_loadu_ps(first_lanes(nt * H), p.lse + (base + t0) * H);
    float* P = sp + ci * K_ * 16;
    float* S = sd + ci * K_ * 16;
    [[maybe_unused]] Unpacked qu, gu;
    if constexpr (CH == 1) {
      unpack(qr, qu);
      unpack(gr, gu);
    }
    for (int j = 0; j < slots; ++j) {
      const int32_t* kj = kidx_.data() + (ci * K_ + j) * T;
      __m512 x, dp;
      if constexpr (CH == 1) {
        x = _mm512_fmsub_ps(dots_unpacked(qu, k, kj, p.qs), scale, lse);
        dp = dots_unpacked(gu, v, kj, p.qs);
      } else {
        x = _mm512_fmsub_ps(dots<0>(qr, k, kj, p.qs), scale, lse);
        dp = dots<0>(gr, v, kj, p.qs);
      }
      const __m512 pv = _mm512_maskz_mov_ps(mask_[static_cast<size_t>(ci * K_ + j)], exp_ps(x));
      _mm512_storeu_ps(P + 16 * j, pv);
      _mm512_storeu_ps(S + 16 * j,
                       _mm512_mul_ps(scale, _mm512_mul_ps(pv, _mm512_sub_ps(dp, delta))));
    }
    weighted_rows(p, t0, nt, S, k, [&](int t, const __m512 (&acc)[H][CH]) {
      float* o = p.dq + (base + t0 + t) * p.gs;
      for (int h = 0; h < H; ++h)
        for (int ch = 0; ch < CH; ++ch) store_grad(p, o + h * D + 16 * ch, acc[h][ch]);
    });
  }

  void backward_key(const Problem& p, int64_t b, int m, const float* __restrict sp,
                    const float* __restrict sd, Scratch&) const {
    const int c = p.counts[m];
    const int32_t* nk = p.keys + static_cast<int64_t>(m) * K_;
    const int32_t* rs = p.reverse_slot + static_cast<int64_t>(m) * K_;
    const int64_t base = b * p.N;
    __m512 ak[H][CH], av[H][CH];
    for (int h = 0; h < H; ++h)
      for (int ch = 0; ch < CH; ++ch) ak[h][ch] = av[h][ch] = _mm512_setzero_ps();
    for (int i = 0; i < c; ++i) {
      const int n = nk[i];
      // scratch index of (pair n * H + h, slot rs[i]): the H heads are consecutive
      const int64_t idx = (static_cast<int64_t>(n / T) * K_ + rs[i]) * 16 + (n % T) * H;
      const float* qr = p.q + (base + n) * p.qs;
      const float* gr = p.dout + (base + n) * p.os;
      for (int h = 0; h < H; ++h) {
        const __m512 ds = _mm512_set1_ps(sd[idx + h]);
        const __m512 pp = _mm512_set1_ps(sp[idx + h]);
        for (int ch = 0; ch < CH; ++ch) {
          ak[h][ch] = _mm512_fmadd_ps(ds, _mm512_loadu_ps(qr + h * D + 16 * ch), ak[h][ch]);
          av[h][ch] = _mm512_fmadd_ps(pp, _mm512_loadu_ps(gr + h * D + 16 * ch), av[h][ch]);
        }
      }
    }
    float* ok = p.dk + (base + m) * p.gs;
    float* ov = p.dv + (base + m) * p.gs;
    for (int h = 0; h < H; ++h)
      for (int ch = 0; ch < CH; ++ch) {
        store_grad(p, ok + h * D + 16 * ch, ak[h][ch]);
        store_grad(p, ov + h * D + 16 * ch, av[h][ch]);
      }
  }

 private:
  GREVIT_ALWAYS_INLINE static void store_grad(const Problem& p, float* dst, __m512 x) {
    if (p.stream_grads)
      _mm512_stream_ps(dst, x);
    else
      _mm512_storeu_ps(dst, x);
  }

  // For each token t of the chunk (t0 + t, t < nt), acc[h] = sum over its slots j, in slot
  // order, of w[16 j + t H + h] * rows[key_j * qs + h D]; then emit(t, acc). One token's H x CH
  // accumulators are too few chains to hide the FMA latency, so G tokens are summed side by
  // side (each accumulator still in slot order: the same bits as one token at a time), up to
  // their shortest key list, then each token's remaining slots alone.
  template <class Emit>
  GREVIT_ALWAYS_INLINE void weighted_rows(const Problem& p, int t0, int nt, const float* w,
                                          const float* rows, Emit&& emit) const {
    constexpr int G = std::max(1, std::min(T, 8 / (H * CH)));
    for (int tg = 0; tg < nt; tg += G) {
      const int ng = std::min(G, nt - tg);
      const int32_t* nk[G];
      int c[G];
      int cmin = std::numeric_limits<int>::max();
      for (int g = 0; g < G; ++g) {
        const int n = t0 + tg + (g < ng ? g : 0);
        nk[g] = p.keys + static_cast<int64_t>(n) * K_;
        c[g] = g < ng ? p.counts[n] : 0;
        if (g < ng) cmin = std::min(cmin, c[g]);
      }
      __m512 acc[G][H][CH];
      for (int g = 0; g < G; ++g)
        for (int h = 0; h < H; ++h)
          for (int ch = 0; ch < CH; ++ch) acc[g][h][ch] = _mm512_setzero_ps();
      const auto step = [&](int g, int j) GREVIT_ALWAYS_INLINE_LAMBDA {
        const float* r = rows + nk[g][j] * p.qs;
        const float* wj = w + 16 * j + (tg + g) * H;
        for (int h = 0; h < H; ++h) {
          const __m512 wh = _mm512_set1_ps(wj[h]);
          for (int ch = 0; ch < CH; ++ch)
            acc[g][h][ch] = _mm512_fmadd_ps(wh, _mm512_loadu_ps(r + h * D + 16 * ch), acc[g][h][ch]);
        }
      };
      if (ng == G) {
        for (int j = 0; j < cmin; ++j)
          for (int g = 0; g < G; ++g) step(g, j);
      } else {
        cmin = 0;
      }
      for (int g = 0; g < ng; ++g) {
        for (int j = cmin; j < c[g]; ++j) step(g, j);
        emit(tg + g, acc[g]);
      }
    }
  }

  // For head_dim 16 the fixed side of the 9 (or 25) slot dot products of a chunk is unpacked
  // once: the first reduction level then costs one mul + one fma per lane pair instead of two
  // muls + one add (the 512-bit FP port is this kernel's bottleneck).
  struct Unpacked {
    __m512 lo[8], hi[8];
  };
  GREVIT_ALWAYS_INLINE static void unpack(const float* const (&a)[T], Unpacked& u) {
    for (int i = 0; i < 8; ++i) {
      const int l0 = 2 * i, l1 = 2 * i + 1;
      const __m512 x0 = _mm512_loadu_ps(a[l0 / H] + (l0 % H) * D);
      const __m512 x1 = _mm512_loadu_ps(a[l1 / H] + (l1 % H) * D);
      u.lo[i] = _mm512_unpacklo_ps(x0, x1);
      u.hi[i] = _mm512_unpackhi_ps(x0, x1);
    }
  }
  // As dots() for CH == 1 with the a side unpacked.
  GREVIT_ALWAYS_INLINE static __m512 dots_unpacked(const Unpacked& u, const float* base,
                                                   const int32_t* idx, int64_t stride) {
    const float* r[T];
    for (int t = 0; t < T; ++t) r[t] = base + idx[t] * stride;
    __m512 s2[8];
    for (int i = 0; i < 8; ++i) {
      const int l0 = 2 * i, l1 = 2 * i + 1;
      const __m512 y0 = _mm512_loadu_ps(r[l0 / H] + (l0 % H) * D);
      const __m512 y1 = _mm512_loadu_ps(r[l1 / H] + (l1 % H) * D);
      s2[i] = _mm512_fmadd_ps(u.hi[i], _mm512_unpackhi_ps(y0, y1),
                              _mm512_mul_ps(u.lo[i], _mm512_unpacklo_ps(y0, y1)));
    }
    return reduce16_from_pairs(s2);
  }

  // Lane t * H + h: <a[t] + h D, base + idx[t] * stride + h D>.
  template <int Unused>
  GREVIT_ALWAYS_INLINE static __m512 dots(const float* const (&a)[T], const float* base,
                                          const int32_t* idx, int64_t stride) {
    __m512 x[16];
    for (int t = 0; t < T; ++t) {
      const float* r = base + idx[t] * stride;
      for (int h = 0; h < H; ++h) x[t * H + h] = lane_products<CH>(a[t] + h * D, r + h * D);
    }
    return reduce16(x);
  }
  // Lane t * H + h: <a[t] + h D, c[t] + h D>.
  GREVIT_ALWAYS_INLINE static __m512 dots_rows(const float* const (&a)[T],
                                               const float* const (&c)[T]) {
    __m512 x[16];
    for (int t = 0; t < T; ++t)
      for (int h = 0; h < H; ++h) x[t * H + h] = lane_products<CH>(a[t] + h * D, c[t] + h * D);
    return reduce16(x);
  }

  int N_, K_;
  int chunks_ = 0;
  std::vector<int32_t> kidx_;    // [(chunk * K + slot) * T + t]: key row (own row if absent)
  std::vector<__mmask16> mask_;  // [chunk * K + slot]: lanes whose slot exists
  std::vector<int> slots_;       // [chunk]: largest key count in the chunk
};
#endif  // __AVX512F__

// ================================================================ schedules
template <class Kernel>
void forward_all(const Problem& p, int64_t B) {
  const Kernel kern(p);
  const int64_t U = kern.units_per_sample();
  const int64_t total = B * U;
  const auto unit = [&](int64_t i, typename Kernel::Scratch& w) {
    const int64_t b = i / U;
    kern.forward_unit(p, b, i - b * U, w);
  };
  if (!tensor::open_parallel_region(total > 1)) {  // one thread, or a chunk of batch_parallel
    typename Kernel::Scratch w(p);
    for (int64_t i = 0; i < total; ++i) unit(i, w);
    return;
  }
#pragma omp parallel
  {
    typename Kernel::Scratch w(p);
#pragma omp for schedule(static)
    for (int64_t i = 0; i < total; ++i) unit(i, w);
  }
}

// Both phases of one sample per iteration: its scratch and rows stay in L1 / L2.
template <class Kernel>
void backward_per_sample(const Problem& p, int64_t B) {
  const Kernel kern(p);
  const int64_t U = kern.units_per_sample();
  const size_t per_sample = kern.scratch_per_sample();
  const auto sample = [&](int64_t b, std::vector<float>& sp, std::vector<float>& sd, typename Kernel::Scratch& w) {
    for (int64_t u = 0; u < U; ++u) kern.backward_query_unit(p, b, u, sp.data(), sd.data(), w);
    for (int m = 0; m < p.N; ++m) kern.backward_key(p, b, m, sp.data(), sd.data(), w);
  };
  if (!tensor::open_parallel_region(B > 1)) {
    std::vector<float> sp(per_sample), sd(per_sample);
    typename Kernel::Scratch w(p);
    for (int64_t b = 0; b < B; ++b) sample(b, sp, sd, w);
    Kernel::finish_thread(p);
    return;
  }
#pragma omp parallel
  {
    std::vector<float> sp(per_sample), sd(per_sample);
    typename Kernel::Scratch w(p);
#pragma omp for schedule(static)
    for (int64_t b = 0; b < B; ++b) sample(b, sp, sd, w);
    Kernel::finish_thread(p);
  }
}

// Phase 1 over every (b, unit), a barrier, phase 2 over every (b, m): all threads busy at B = 1.
template <class Kernel>
void backward_flat(const Problem& p, int64_t B) {
  const Kernel kern(p);
  const int64_t U = kern.units_per_sample();
  const size_t per_sample = kern.scratch_per_sample();
  std::vector<float> sp(per_sample * static_cast<size_t>(B));
  std::vector<float> sd(per_sample * static_cast<size_t>(B));
  const int64_t total1 = B * U, total2 = B * p.N;
  const auto query_unit = [&](int64_t i, typename Kernel::Scratch& w) {
    const int64_t b = i / U;
    kern.backward_query_unit(p, b, i - b * U, sp.data() + b * per_sample, sd.data() + b * per_sample, w);
  };
  const auto key = [&](int64_t i, typename Kernel::Scratch& w) {
    const int64_t b = i / p.N;
    kern.backward_key(p, b, static_cast<int>(i - b * p.N), sp.data() + b * per_sample, sd.data() + b * per_sample, w);
  };
  if (!tensor::open_parallel_region(true)) {
    typename Kernel::Scratch w(p);
    for (int64_t i = 0; i < total1; ++i) query_unit(i, w);
    for (int64_t i = 0; i < total2; ++i) key(i, w);
    Kernel::finish_thread(p);
    return;
  }
#pragma omp parallel
  {
    typename Kernel::Scratch w(p);
#pragma omp for schedule(static)
    for (int64_t i = 0; i < total1; ++i) query_unit(i, w);
    // implicit barrier: every p / dS of phase 1 is written before phase 2 reads it
#pragma omp for schedule(static)
    for (int64_t i = 0; i < total2; ++i) key(i, w);
    Kernel::finish_thread(p);
  }
}

int max_threads() {
#ifdef _OPENMP
  return omp_in_parallel() ? 1 : omp_get_max_threads();  // inside a region: this thread alone
#else
  return 1;
#endif
}

template <class Kernel>
void backward_run(const Problem& p, int64_t B, BackwardSchedule schedule) {
  if (schedule == BackwardSchedule::automatic)
    schedule = B >= 4 * static_cast<int64_t>(max_threads()) ? BackwardSchedule::per_sample
                                                             : BackwardSchedule::flat;
  if (schedule == BackwardSchedule::per_sample)
    backward_per_sample<Kernel>(p, B);
  else
    backward_flat<Kernel>(p, B);
}

// Calls f.template operator()<Kernel>() with the fastest kernel for the problem's shape.
#if defined(__AVX512F__)
template <int CH, class F>
void with_avx512_kernel(const Problem& p, F& f) {
  switch (p.H) {
    case 1: f.template operator()<Avx512GroupedKernel<CH, 1>>(); break;
    case 2: f.template operator()<Avx512GroupedKernel<CH, 2>>(); break;
    case 4: f.template operator()<Avx512GroupedKernel<CH, 4>>(); break;
    case 8: f.template operator()<Avx512GroupedKernel<CH, 8>>(); break;
    case 16: f.template operator()<Avx512GroupedKernel<CH, 16>>(); break;
    default: f.template operator()<Avx512Kernel<CH>>(); break;
  }
}
#endif

template <class F>
void with_kernel(const Problem& p, F&& f) {
  switch (p.dh) {
#if defined(__AVX512F__)
    case 16: with_avx512_kernel<1>(p, f); break;
    case 32: with_avx512_kernel<2>(p, f); break;
    case 64: with_avx512_kernel<4>(p, f); break;
#else
    case 16: f.template operator()<PortableKernel<16>>(); break;
    case 32: f.template operator()<PortableKernel<32>>(); break;
    case 64: f.template operator()<PortableKernel<64>>(); break;
#endif
    default: f.template operator()<PortableKernel<0>>(); break;
  }
}

}  // namespace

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
  with_kernel(p, [&]<class Kernel>() { forward_all<Kernel>(p, s.batch); });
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
  {
    auto aligned = [](const float* x) { return reinterpret_cast<uintptr_t>(x) % 64 == 0; };
    const int64_t grad_bytes = 3 * static_cast<int64_t>(s.batch) * s.tokens * s.heads * s.head_dim *
                               static_cast<int64_t>(sizeof(float));
    p.stream_grads = aligned(dq) && aligned(dk) && aligned(dv) && dqkv_stride % 16 == 0 &&
                     grad_bytes >= kStreamingStoreBytes;
  }
  with_kernel(p, [&]<class Kernel>() { backward_run<Kernel>(p, s.batch, schedule); });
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

}  // namespace grevit::nn::kernels::GREVIT_ISA_NS
