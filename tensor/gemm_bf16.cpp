#include "tensor/gemm_bf16.h"

#include "tensor/cpu_isa.h"

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>

#if (defined(__x86_64__) || defined(_M_X64)) && (defined(__GNUC__) || defined(__clang__))
#define GREVIT_BF16_KERNELS 1
#include <immintrin.h>
#endif

namespace grevit::tensor {

namespace {

// The micro-kernel's tile: 12 rows of C by 32 columns (two 16-float vectors), 24 accumulators
// in registers; per reduction pair it loads two B vectors, broadcasts 12 A words and issues 24
// dot products.
constexpr int kTileRows = 12;
constexpr int64_t kTileCols = 32;

int64_t round_up(int64_t n, int64_t m) { return (n + m - 1) / m * m; }

std::atomic<int> g_precision{-1};  // -1: not yet read from the environment

LinearPrecision precision_from_environment() {
  const char* name = std::getenv("GREVIT_LINEAR_PRECISION");
  if (name == nullptr || *name == '\0') return LinearPrecision::fp32;
  LinearPrecision p;
  try {
    p = parse_linear_precision(name);
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(std::string("GREVIT_LINEAR_PRECISION: ") + e.what());
  }
  if (p == LinearPrecision::bf16 && !cpu_has_bf16_dot())
    throw std::runtime_error("GREVIT_LINEAR_PRECISION=bf16: this CPU (or this build) has no AVX512-BF16 dot products");
  return p;
}

#if defined(GREVIT_BF16_KERNELS)
#define GREVIT_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512vl,avx512bf16")))

// Two packed reduction rows of 16 columns each (lo: entry 2p, hi: 2p + 1) into 16 pair words.
GREVIT_BF16_TARGET inline __m512i pair_words(__m512 lo, __m512 hi) {
  // cvtne2ps: lanes 0-15 hold lo's bf16, 16-31 hi's; the permutation interleaves them.
  const __m512i v = reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(hi, lo));
  const __m512i interleave = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22,
                                              6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  return _mm512_permutexvar_epi16(interleave, v);
}

GREVIT_BF16_TARGET inline __mmask16 first_lanes(int64_t n) {
  return n >= 16 ? static_cast<__mmask16>(0xFFFF) : static_cast<__mmask16>((1u << std::max<int64_t>(n, 0)) - 1u);
}

// 32 contiguous floats (n of them real, the rest zero) into the 16 pair words of one row.
GREVIT_BF16_TARGET inline __m512i row_words(const float* src, int64_t n) {
  const __m512 lo = _mm512_maskz_loadu_ps(first_lanes(n), src);
  const __m512 hi = _mm512_maskz_loadu_ps(first_lanes(n - 16), src + 16);
  return reinterpret_cast<__m512i>(_mm512_cvtne2ps_pbh(hi, lo));
}

GREVIT_BF16_TARGET void pack_pairs_avx512(const float* src, int64_t reduction, int64_t cols, int64_t k_stride,
                                          int64_t j_stride, Bf16Pairs& out) {
  uint32_t* w = out.words.data();
  if (j_stride == 1) {  // each reduction row contiguous: two rows at a time, 16 columns per step
    for (int64_t p = 0; p < out.pairs; ++p) {
      const float* r0 = src + 2 * p * k_stride;
      const bool has_odd = 2 * p + 1 < reduction;
      for (int64_t j = 0; j < cols; j += 16) {
        const __mmask16 m = first_lanes(cols - j);
        const __m512 lo = _mm512_maskz_loadu_ps(m, r0 + j);
        const __m512 hi = has_odd ? _mm512_maskz_loadu_ps(m, r0 + k_stride + j) : _mm512_setzero_ps();
        _mm512_storeu_si512(w + p * out.stride + j, pair_words(lo, hi));
      }
    }
    return;
  }
  // k_stride == 1: each column contiguous along the reduction: 32 entries make 16 pair words,
  // scattered down the column.
  const __m512i down = _mm512_mullo_epi32(_mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
                                          _mm512_set1_epi32(static_cast<int>(out.stride)));
  for (int64_t j = 0; j < cols; ++j) {
    const float* col = src + j * j_stride;
    for (int64_t p = 0; p < out.pairs; p += 16) {
      const __m512i words = row_words(col + 2 * p, reduction - 2 * p);
      _mm512_mask_i32scatter_epi32(w + p * out.stride + j, first_lanes(out.pairs - p), down, words, 4);
    }
  }
}

// What a tile's result is added to: C itself (accumulate), a residual matrix, a bias row (each
// optional), offset to the tile's first row and column.
struct TileAddends {
  bool accumulate = false;
  const float* residual = nullptr;
  int64_t ld_residual = 0;
  const float* bias = nullptr;
};

// C tile (rows x cols of it real) = addends + sum over pairs of A words x B words.
// A's word for tile row r and pair p is a[r * a_row + p * a_pair]; B's pair p row is b + p * b_stride.
GREVIT_BF16_TARGET void tile_kernel(int64_t pairs, const uint32_t* a, int64_t a_row, int64_t a_pair,
                                    const uint32_t* b, int64_t b_stride, float* c, int64_t ldc, int rows,
                                    int64_t cols, const TileAddends& add) {
  __m512 acc[kTileRows][2];
#pragma GCC unroll 12
  for (int r = 0; r < kTileRows; ++r) acc[r][0] = acc[r][1] = _mm512_setzero_ps();
  for (int64_t p = 0; p < pairs; ++p) {
    const __m512bh b0 = reinterpret_cast<__m512bh>(_mm512_loadu_si512(b + p * b_stride));
    const __m512bh b1 = reinterpret_cast<__m512bh>(_mm512_loadu_si512(b + p * b_stride + 16));
    const uint32_t* ap = a + p * a_pair;
#pragma GCC unroll 12
    for (int r = 0; r < kTileRows; ++r) {
      const __m512bh av = reinterpret_cast<__m512bh>(_mm512_set1_epi32(static_cast<int>(ap[r * a_row])));
      acc[r][0] = _mm512_dpbf16_ps(acc[r][0], av, b0);
      acc[r][1] = _mm512_dpbf16_ps(acc[r][1], av, b1);
    }
  }
  const __mmask16 m0 = first_lanes(cols), m1 = first_lanes(cols - 16);
  const __m512 bias0 = add.bias ? _mm512_maskz_loadu_ps(m0, add.bias) : _mm512_setzero_ps();
  const __m512 bias1 = add.bias ? _mm512_maskz_loadu_ps(m1, add.bias + 16) : _mm512_setzero_ps();
  for (int r = 0; r < rows; ++r) {
    float* cr = c + r * ldc;
    __m512 v0 = acc[r][0], v1 = acc[r][1];
    if (add.accumulate) {
      v0 = _mm512_add_ps(_mm512_maskz_loadu_ps(m0, cr), v0);
      v1 = _mm512_add_ps(_mm512_maskz_loadu_ps(m1, cr + 16), v1);
    }
    if (add.residual) {  // (product + residual) + bias: the order is fixed, whatever the tile
      const float* rr = add.residual + r * add.ld_residual;
      v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, rr));
      v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, rr + 16));
    }
    if (add.bias) {
      v0 = _mm512_add_ps(v0, bias0);
      v1 = _mm512_add_ps(v1, bias1);
    }
    _mm512_mask_storeu_ps(cr, m0, v0);
    _mm512_mask_storeu_ps(cr + 16, m1, v1);
  }
}

// Rows [i0, i0 + rows) of a row-major A (rows contiguous along the reduction) as a tile's words,
// row r at panel + r * row_words_n; rows past `rows` zero.
GREVIT_BF16_TARGET void convert_rows(const float* a, int64_t lda, int64_t K, int rows, int64_t row_words_n,
                                     uint32_t* panel) {
  for (int r = 0; r < kTileRows; ++r) {
    uint32_t* dst = panel + r * row_words_n;
    if (r >= rows) {
      std::memset(dst, 0, static_cast<size_t>(row_words_n) * sizeof(uint32_t));
      continue;
    }
    const float* src = a + r * lda;
    for (int64_t k = 0; k < row_words_n * 2; k += 32)
      _mm512_storeu_si512(dst + k / 2, row_words(src + k, K - k));
  }
}
#endif

}  // namespace

bool cpu_has_bf16_dot() {
#if defined(GREVIT_BF16_KERNELS)
  static const bool has = [] {
    __builtin_cpu_init();
    // GREVIT_CPU_ISA=avx2 or baseline (tensor/cpu_isa.h) rules the AVX-512 kernels out here too.
    return active_cpu_isa() == CpuIsa::avx512 && __builtin_cpu_supports("avx512f") &&
           __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl") &&
           __builtin_cpu_supports("avx512bf16");
  }();
  return has;
#else
  return false;
#endif
}

LinearPrecision linear_precision() {
  int p = g_precision.load(std::memory_order_relaxed);
  if (p < 0) {
    static const LinearPrecision from_env = precision_from_environment();
    int expected = -1;
    g_precision.compare_exchange_strong(expected, static_cast<int>(from_env));
    p = g_precision.load(std::memory_order_relaxed);
  }
  return static_cast<LinearPrecision>(p);
}

void set_linear_precision(LinearPrecision precision) {
  if (precision == LinearPrecision::bf16 && !cpu_has_bf16_dot())
    throw std::runtime_error("linear precision bf16: this CPU (or this build) has no AVX512-BF16 dot products; use fp32");
  g_precision.store(static_cast<int>(precision), std::memory_order_relaxed);
}

const char* linear_precision_name(LinearPrecision precision) {
  return precision == LinearPrecision::bf16 ? "bf16" : "fp32";
}

LinearPrecision parse_linear_precision(const char* name) {
  const std::string s = name == nullptr ? "" : name;
  if (s == "fp32") return LinearPrecision::fp32;
  if (s == "bf16") return LinearPrecision::bf16;
  throw std::invalid_argument("unknown precision '" + s + "' (expected fp32 or bf16)");
}

uint16_t to_bf16(float x) {
  uint32_t u;
  std::memcpy(&u, &x, sizeof u);
  const uint32_t magnitude = u & 0x7FFFFFFFu;
  if ((magnitude >> 23) == 0) return static_cast<uint16_t>((u >> 16) & 0x8000u);         // zero, denormal
  if (magnitude > 0x7F800000u) return static_cast<uint16_t>((u >> 16) | 0x0040u);       // NaN, quieted
  if (magnitude == 0x7F800000u) return static_cast<uint16_t>(u >> 16);                   // infinity
  return static_cast<uint16_t>((u + 0x7FFFu + ((u >> 16) & 1u)) >> 16);                 // nearest even
}

float from_bf16(uint16_t bits) {
  const uint32_t u = static_cast<uint32_t>(bits) << 16;
  float x;
  std::memcpy(&x, &u, sizeof x);
  return x;
}

Bf16Pairs pack_bf16_pairs(const float* src, int64_t reduction, int64_t cols, int64_t k_stride, int64_t j_stride) {
  if (reduction < 0 || cols < 0) throw std::invalid_argument("pack_bf16_pairs: negative size");
  Bf16Pairs out;
  out.reduction = reduction;
  out.pairs = (reduction + 1) / 2;
  out.cols = cols;
  out.stride = round_up(std::max<int64_t>(cols, 1), kTileCols);
  out.words.assign(static_cast<size_t>(out.pairs * out.stride), 0u);
#if defined(GREVIT_BF16_KERNELS)
  if (cpu_has_bf16_dot() && (j_stride == 1 || k_stride == 1)) {
    pack_pairs_avx512(src, reduction, cols, k_stride, j_stride, out);
    return out;
  }
#endif
  for (int64_t p = 0; p < out.pairs; ++p)
    for (int64_t j = 0; j < cols; ++j) {
      const uint32_t lo = to_bf16(src[2 * p * k_stride + j * j_stride]);
      const uint32_t hi = 2 * p + 1 < reduction ? to_bf16(src[(2 * p + 1) * k_stride + j * j_stride]) : 0u;
      out.words[static_cast<size_t>(p * out.stride + j)] = lo | (hi << 16);
    }
  return out;
}

void gemm_bf16_rows(int64_t M, const float* a, int64_t lda, const Bf16Pairs& b, float* c, int64_t ldc,
                    bool accumulate, const float* bias, const float* residual, int64_t ld_residual) {
#if defined(GREVIT_BF16_KERNELS)
  if (!cpu_has_bf16_dot()) throw std::runtime_error("gemm_bf16_rows: this CPU has no AVX512-BF16 dot products");
  const int64_t K = b.reduction;
  const int64_t row_words_n = round_up(std::max<int64_t>(b.pairs, 1), 16);
  std::vector<uint32_t> panel(static_cast<size_t>(kTileRows * row_words_n));
  for (int64_t i0 = 0; i0 < M; i0 += kTileRows) {
    const int rows = static_cast<int>(std::min<int64_t>(kTileRows, M - i0));
    convert_rows(a + i0 * lda, lda, K, rows, row_words_n, panel.data());
    for (int64_t j0 = 0; j0 < b.cols; j0 += kTileCols) {
      const TileAddends add{accumulate, residual ? residual + i0 * ld_residual + j0 : nullptr, ld_residual,
                            bias ? bias + j0 : nullptr};
      tile_kernel(b.pairs, panel.data(), row_words_n, 1, b.words.data() + j0, b.stride, c + i0 * ldc + j0, ldc, rows,
                  std::min(kTileCols, b.cols - j0), add);
    }
  }
#else
  (void)M, (void)a, (void)lda, (void)b, (void)c, (void)ldc, (void)accumulate, (void)bias, (void)residual,
      (void)ld_residual;
  throw std::runtime_error("gemm_bf16_rows: this build has no bf16 kernels");
#endif
}

void gemm_bf16_packed(const Bf16Pairs& at, const Bf16Pairs& b, float* c, int64_t ldc, bool accumulate) {
#if defined(GREVIT_BF16_KERNELS)
  if (!cpu_has_bf16_dot()) throw std::runtime_error("gemm_bf16_packed: this CPU has no AVX512-BF16 dot products");
  if (at.reduction != b.reduction) throw std::invalid_argument("gemm_bf16_packed: the operands' reductions differ");
  std::vector<uint32_t> tail;
  for (int64_t i0 = 0; i0 < at.cols; i0 += kTileRows) {
    const int rows = static_cast<int>(std::min<int64_t>(kTileRows, at.cols - i0));
    const uint32_t* a = at.words.data() + i0;
    int64_t a_row = 1, a_pair = at.stride;
    if (i0 + kTileRows > at.stride) {  // the tile would read past the packed columns: copy it, zero-padded
      tail.assign(static_cast<size_t>(at.pairs * kTileRows), 0u);
      for (int64_t p = 0; p < at.pairs; ++p)
        for (int r = 0; r < rows; ++r)
          tail[static_cast<size_t>(p * kTileRows + r)] = at.words[static_cast<size_t>(p * at.stride + i0 + r)];
      a = tail.data();
      a_pair = kTileRows;
    }
    for (int64_t j0 = 0; j0 < b.cols; j0 += kTileCols)
      tile_kernel(b.pairs, a, a_row, a_pair, b.words.data() + j0, b.stride, c + i0 * ldc + j0, ldc, rows,
                  std::min(kTileCols, b.cols - j0), TileAddends{accumulate});
  }
#else
  (void)at, (void)b, (void)c, (void)ldc, (void)accumulate;
  throw std::runtime_error("gemm_bf16_packed: this build has no bf16 kernels");
#endif
}

}  // namespace grevit::tensor
