// Fused grid-neighbourhood multi-head attention on raw float buffers, forward and backward,
// plus the dense masked reference it is tested against.
//
// This file depends on the standard library only (the .cpp adds OpenMP and Eigen), so the
// autograd layer can wrap it as one fused op without the kernel knowing about tensors.
//
// Layout ("heads last", as in NATTEN): element (b, n, h, e) of q lives at
//   q[(b * tokens + n) * qkv_stride + h * head_dim + e]
// and likewise for k and v. A fused QKV projection output [B*N, 3*H*dh] is therefore passed as
// q = p, k = p + H*dh, v = p + 2*H*dh with qkv_stride = 3*H*dh: no split or permute copies.
// out / dout use out_stride; dq / dk / dv use dqkv_stride (so a fused dQKV buffer works too).
// lse is dense [B, N, H]: the log-sum-exp of the scaled scores of each query, saved for backward.
//
// Determinism: every output element is computed by one thread in a fixed order that does not
// depend on the partition, so results are bit-identical between runs and across thread counts.
//
// Speed paths (chosen per call, same results up to float rounding, each tested against the dense
// reference): with AVX-512 and head_dim 16, 32 or 64, a vector kernel handles 16 (query, head)
// pairs per step (whole tokens when heads divides 16, e.g. 4 tokens x 4 heads); any other
// head_dim, or a CPU without AVX-512, uses plain loops. OpenMP (static schedule) splits the
// forward over (sample, chunk of queries) and the backward over samples (or, for batches smaller
// than 4 x threads, over queries then keys). Large 64-byte aligned gradient buffers are written
// with streaming stores. Scratch is allocated once per call per thread, never per token.
#pragma once

#include <cstdint>
#include <vector>

namespace grevit::nn::kernels {

// Tokens of an X x Y grid, row-major n = x * Y + y. Token n attends to every token m with
// |x_n - x_m| <= radius and |y_n - y_m| <= radius inside the grid (itself included): corners see
// 4 tokens at radius 1, edges 6, the inside 9. The relation is symmetric, which is what lets the
// backward pass gather dK / dV over the same stencil instead of scattering with atomics.
// With a spacing s > 1 the stencil is spread out: the offsets along each axis are
// round(k * s) for k = -radius..radius (rounded half away from zero, so still symmetric), the
// (2r+1)^2 neighbours of a token on a grid drawn s times finer. A network that reads a bin at
// s cells per unit (bpp/agent/network.h, reference_side) sees the same neighbourhood, in units of
// the bin, on every bin. With a pitch p > 1 as well the offsets are p * round(k * s / p): the
// stencil of spacing s / p on a grid p times coarser, drawn on this one, so a token on the
// coarse lattice (both coordinates multiples of p) attends only to tokens on it, exactly as the
// coarse grid's token would (bpp/agent/patches.h, the lattice reading).
struct GridNeighbourhood {
  int X = 0, Y = 0, radius = 0, max_keys = 0;  // max_keys = (2r+1)^2
  float spacing = 1.0f;
  int pitch = 1;
  std::vector<int32_t> keys;                   // [N * max_keys], ascending, padded with -1
  std::vector<int32_t> counts;                 // [N]
  // reverse_slot[n * max_keys + i] = the slot of n in the key list of m = keys[n * max_keys + i]
  // (so keys[m * max_keys + reverse_slot[...]] == n); -1 in padding. Used by the backward gather.
  std::vector<int32_t> reverse_slot;
  int tokens() const { return X * Y; }
};

// Throws std::invalid_argument on X < 1, Y < 1, radius < 0, pitch < 1 or spacing < pitch (or not
// finite).
GridNeighbourhood make_grid_neighbourhood(int X, int Y, int radius, float spacing = 1.0f, int pitch = 1);
// The stencil's offset k (-radius..radius) at `spacing` and `pitch`: pitch * round(k * spacing /
// pitch), half away from zero.
int grid_offset(int k, float spacing, int pitch = 1);

struct AttentionShape {
  int batch = 0, tokens = 0, heads = 0, head_dim = 0;
};

// How the backward pass splits its two phases (per-query dq, then per-key dk / dv gather).
// automatic picks per_sample when the batch is large enough to keep every thread busy.
// Both schedules give bit-identical results; the choice only affects speed.
enum class BackwardSchedule {
  automatic,
  per_sample,  // one sample per iteration; its phase-1 scratch stays in L1/L2
  flat,        // phase 1 over all (b, n), barrier, phase 2 over all (b, m); for small batches
};

// out[b, n, h, :] = sum_m softmax_m(scale * <q[b,n,h,:], k[b,m,h,:]>) v[b,m,h,:] over m in N(n);
// lse[b, n, h] = log sum_m exp(scale * <q, k_m>).
// Throws std::invalid_argument if s.tokens != g.tokens(), a size is negative, or a stride is
// smaller than heads * head_dim.
void neighbourhood_attention_forward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                     const float* q, const float* k, const float* v,
                                     int64_t qkv_stride, float* out, int64_t out_stride,
                                     float* lse);

// Gradients of the forward given dout (same layout as out). Writes (overwrites) dq, dk, dv.
// FlashAttention style: delta = rowsum(dout * out) per (b, n, h); p = exp(s - lse);
// dS = p * (dP - delta) with dP = <dout_n, v_m>; dq_n = scale * sum_m dS k_m;
// dk_m = scale * sum_n dS q_n and dv_m = sum_n p dout_n, both gathers over the queries n that see
// m, which by symmetry are exactly N(m). dq / dk / dv must not alias q, k, v, out, dout or lse.
void neighbourhood_attention_backward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                      const float* q, const float* k, const float* v,
                                      int64_t qkv_stride, const float* out, const float* dout,
                                      int64_t out_stride, const float* lse, float* dq, float* dk,
                                      float* dv, int64_t dqkv_stride,
                                      BackwardSchedule schedule = BackwardSchedule::automatic);

// The dense reference: full N x N scores per (b, h) with an additive mask (0 inside the
// neighbourhood, -inf outside), softmax, times V; and its backward. Written plainly on Eigen
// matrices; same signatures and semantics as the fused kernel. O(N^2) per (b, h).
void dense_masked_attention_forward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                    const float* q, const float* k, const float* v,
                                    int64_t qkv_stride, float* out, int64_t out_stride,
                                    float* lse);

void dense_masked_attention_backward(const GridNeighbourhood& g, AttentionShape s, float scale,
                                     const float* q, const float* k, const float* v,
                                     int64_t qkv_stride, const float* out, const float* dout,
                                     int64_t out_stride, const float* lse, float* dq, float* dk,
                                     float* dv, int64_t dqkv_stride);

}  // namespace grevit::nn::kernels
