#!/usr/bin/python3
"""PyTorch peer for bench/bench_attention.cpp: the same shapes timed in one run, side by side.

Shapes (the GRE critic at training time): batch 384 (64 states x 6 orientations), a 10 x 10 bin
(100 tokens), model width d = 64 and 128, 4 heads, MLP 2d, radius-1 (3 x 3) neighbourhood given to
PyTorch as an additive mask (0 inside the grid neighbourhood, -inf outside; out-of-grid neighbours
dropped, exactly like grevit's kernel).

PyTorch cases:
  core    softmax(Q K^T * scale + mask) V on q, k, v already split per head [B, H, N, dh]
  module  nn.MultiheadAttention(d, 4, batch_first=True) with attn_mask = mask
  block   nn.TransformerEncoderLayer(d, 4, 2d, dropout=0, gelu, batch_first, norm_first) with
          src_mask = mask
"Forward" is timed under torch.no_grad() (modules in train mode, so no inference fast path);
"forward+backward" runs the forward with autograd and backpropagates a fixed random gradient.
Each figure is the median of --repeats timed runs after warm-up runs.

grevit cases come from the C++ Google Benchmark binary (run after PyTorch, not concurrently):
  core    BM_Core_Fused_* (the fused neighbourhood kernel) and BM_Core_Dense_* (the dense masked
          reference), both compared with the PyTorch core
  module  BM_Module_*  vs nn.MultiheadAttention
  block   BM_Block_*   vs nn.TransformerEncoderLayer
Missing C++ entries print as "-".

Usage (from the repository root, after building build/bench/bench_attention):
  /usr/bin/python3 bench/peer_torch_attention.py [--threads 2] [--repeats 10]
      [--bench build/bench/bench_attention] [--skip-cpp] [--cases core,module,block]

PyTorch 1.13 from Debian links the reference BLAS by default; per REFERENCE.md section 8 the
script re-executes itself with LD_LIBRARY_PATH pointing at OpenBLAS (libopenblas0-openmp) so the
peer is fair. The machine's load average is printed before and after, so readers can tell whether
the numbers were taken on an idle machine.
"""
import argparse
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer_common import OPENBLAS_DIR, benchmark_medians, ensure_openblas, load_note  # noqa: E402

BATCH, GRID, RADIUS, HEADS = 384, 10, 1, 4
DIMS = (64, 128)



def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2, help="torch / OpenMP threads (default 2)")
    p.add_argument("--bench", default="build/bench/bench_attention",
                   help="path of the C++ benchmark binary (default build/bench/bench_attention)")
    p.add_argument("--repeats", type=int, default=10, help="timed repetitions per case (median)")
    p.add_argument("--warmup", type=int, default=3, help="untimed warm-up repetitions per case")
    p.add_argument("--skip-cpp", action="store_true", help="time PyTorch only")
    p.add_argument("--cases", default="core,module,block",
                   help="comma-separated subset of core,module,block (default all)")
    args = p.parse_args()
    args.cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(args.cases) - {"core", "module", "block"}
    if unknown:
        p.error(f"unknown --cases {sorted(unknown)}; expected core, module, block")
    return args



def grid_mask(torch, grid, radius):
    """Additive [N, N] mask: 0 where |dx| <= r and |dy| <= r inside the grid, -inf elsewhere."""
    idx = torch.arange(grid * grid)
    x, y = idx // grid, idx % grid
    near = ((x[:, None] - x[None, :]).abs() <= radius) & ((y[:, None] - y[None, :]).abs() <= radius)
    mask = torch.full((grid * grid, grid * grid), float("-inf"))
    mask[near] = 0.0
    return mask


def median_ms(fn, warmup, repeats):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def time_torch(args):
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n = GRID * GRID
    mask = grid_mask(torch, GRID, RADIUS)
    results = {}
    for d in DIMS:
        dh = d // HEADS
        scale = 1.0 / math.sqrt(dh)

        # (a) the dense masked core on pre-split heads
        q, k, v = (torch.randn(BATCH, HEADS, n, dh, requires_grad=True) for _ in range(3))
        grad_core = torch.randn(BATCH, HEADS, n, dh)

        def core(q=q, k=k, v=v):
            s = torch.matmul(q, k.transpose(-2, -1)) * scale + mask
            return torch.matmul(torch.softmax(s, dim=-1), v)

        def core_fwd():
            with torch.no_grad():
                core()

        def core_fwd_bwd():
            for t in (q, k, v):
                t.grad = None
            core().backward(grad_core)

        if "core" in args.cases:
            results[("core", "fwd", d)] = median_ms(core_fwd, args.warmup, args.repeats)
            results[("core", "fwdbwd", d)] = median_ms(core_fwd_bwd, args.warmup, args.repeats)

        x = torch.randn(BATCH, n, d, requires_grad=True)
        grad_x = torch.randn(BATCH, n, d)

        # (c) the attention module alone
        mha = torch.nn.MultiheadAttention(d, HEADS, dropout=0.0, batch_first=True)
        mha.train()

        def mha_fwd():
            with torch.no_grad():
                mha(x, x, x, attn_mask=mask, need_weights=False)

        def mha_fwd_bwd():
            mha.zero_grad(set_to_none=True)
            x.grad = None
            out, _ = mha(x, x, x, attn_mask=mask, need_weights=False)
            out.backward(grad_x)

        if "module" in args.cases:
            results[("module", "fwd", d)] = median_ms(mha_fwd, args.warmup, args.repeats)
            results[("module", "fwdbwd", d)] = median_ms(mha_fwd_bwd, args.warmup, args.repeats)

        # (b) the pre-LN encoder block
        layer = torch.nn.TransformerEncoderLayer(d, HEADS, dim_feedforward=2 * d, dropout=0.0,
                                                 activation="gelu", batch_first=True,
                                                 norm_first=True)
        layer.train()

        def block_fwd():
            with torch.no_grad():
                layer(x, src_mask=mask)

        def block_fwd_bwd():
            layer.zero_grad(set_to_none=True)
            x.grad = None
            layer(x, src_mask=mask).backward(grad_x)

        if "block" in args.cases:
            results[("block", "fwd", d)] = median_ms(block_fwd, args.warmup, args.repeats)
            results[("block", "fwdbwd", d)] = median_ms(block_fwd_bwd, args.warmup, args.repeats)
        print(f"  torch d={d} done", file=sys.stderr)
    blas = "OpenBLAS" if OPENBLAS_DIR in os.environ.get("LD_LIBRARY_PATH", "") else "default BLAS"
    return results, f"PyTorch {torch.__version__}, {torch.get_num_threads()} threads, {blas}"


def time_cpp(args):
    """Runs the Google Benchmark binary once; returns {name without /real_time: ms}."""
    groups = "|".join(c.capitalize() for c in args.cases)
    return benchmark_medians(args.bench, args.threads,
                             [f"--benchmark_filter=^BM_({groups})_",
                              f"--benchmark_repetitions={max(1, min(args.repeats, 5))}"]) or {}


def main():
    ensure_openblas()
    args = parse_args()
    print(load_note("before"))
    torch_ms, torch_info = time_torch(args)
    cpp_ms = {}
    if not args.skip_cpp:
        time.sleep(1.0)  # let torch's OpenMP workers go idle before the C++ run
        cpp_ms = time_cpp(args)
    print(load_note("after"))
    print(f"{torch_info}; grevit: {args.bench} with OMP_NUM_THREADS={args.threads}")
    print(f"B={BATCH}, N={GRID * GRID} ({GRID}x{GRID} grid, radius {RADIUS}), {HEADS} heads, "
          f"MLP 2d; PyTorch median of {args.repeats}")
    rows = [
        ("core fused fwd", "core", "fwd", "BM_Core_Fused_Forward"),
        ("core fused fwd+bwd", "core", "fwdbwd", "BM_Core_Fused_ForwardBackward"),
        ("core dense fwd", "core", "fwd", "BM_Core_Dense_Forward"),
        ("core dense fwd+bwd", "core", "fwdbwd", "BM_Core_Dense_ForwardBackward"),
        ("module fwd", "module", "fwd", "BM_Module_Forward"),
        ("module fwd+bwd", "module", "fwdbwd", "BM_Module_ForwardBackward"),
        ("block fwd", "block", "fwd", "BM_Block_Forward"),
        ("block fwd+bwd", "block", "fwdbwd", "BM_Block_ForwardBackward"),
    ]
    torch_name = {"core": "dense masked core", "module": "nn.MultiheadAttention",
                  "block": "nn.TransformerEncoderLayer"}
    header = f"{'case':<20} {'d':>4} {'PyTorch ms':>11} {'grevit ms':>10} {'speed-up':>9}  PyTorch peer"
    print(header)
    print("-" * len(header))
    for d in DIMS:
        for label, kind, mode, cpp in rows:
            if kind not in args.cases:
                continue
            t = torch_ms[(kind, mode, d)]
            g = cpp_ms.get(f"{cpp}/{d}")
            gs = f"{g:10.2f}" if g is not None else f"{'-':>10}"
            sp = f"{t / g:8.1f}x" if g else f"{'-':>9}"
            print(f"{label:<20} {d:>4} {t:11.2f} {gs} {sp}  {torch_name[kind]}")


if __name__ == "__main__":
    main()
