#!/usr/bin/python3
"""PyTorch peer for BM_AgentUpdate/32 (bench/bench_agent.cpp): one discrete-TAC update of the GREViT agent.

What is compared: GREViTAgent::update (bpp/agent/agent.cpp) on the benchmark's 32 transitions (HM
episodes on random sequences of a 10x10x10 bin, bench/agent_fixtures.h), with the networks of
agent::AgentConfig{} as the library was built (every setting is read from the dump's metadata:
widths, heads, layers, radius, MLP width, patch side, sigmoid head, twin critics, entropy in the
target, q, alpha, gamma, tau, learning rates, clipping). One update is, in order:
  target  no grad: Q' of every feasible orientation of each bootstrapping s' from the target critic
          (the min of the two target critics with twin_critics), pi' = masked softmax of the actor's
          logits there, V(s') = sum_a pi'_a (Q'_a - alpha' ln_q pi'_a) (alpha' = alpha when
          entropy_in_target, else 0), y = r + gamma (1 - done) V(s')
  critic  Q on the taken orientation only, 0.5 mean (Q(s,a) - y)^2, backward (and critic2's),
          gradient-norm clipping, Adam
  actor   Q of every feasible orientation of s from the UPDATED critic (no grad), the actor's
          logits there, J = mean_b sum_a pi_a (alpha ln_q pi_a - Q_a), backward, clipping, Adam
          (every actor_update_every-th update, as the C++ counts its steps)
  target  Polyak update of the target critic(s) with tau.
The PyTorch networks are the same layers (nn.Linear, nn.LayerNorm eps 1e-5, erf GELU, pre-LN
blocks x + attn(LN1 x), x + MLP(LN2 x), final LayerNorm, Linear(d, 1) head) with the grid
neighbourhood given to attention as a dense additive [N, N] mask (0 where |dx|, |dy| <= radius
inside the grid, -inf elsewhere), since PyTorch 1.13 has no neighbourhood attention.

Identical inputs: build/bench/dump_update (bench/dump_update.cpp) writes a safetensors file with
the weights, the patch tensors the networks see, the masks, rewards, dones, actions, and what the
C++ update computed. The script runs it when the dump is missing or older than that binary.
Before timing anything it checks, and exits with status 1 when a check fails:
  1. with learning rates 0, tau 0 and no clipping: the losses and statistics (relative 1e-4) and
     the gradient of every critic / critic2 / actor parameter: max|a-b| / max(max|b|, floor) < 1e-3,
     floor = 1e-3 of that network's largest gradient entry (at least 1e-6), since some gradients
     are exactly 0 by symmetry (the actor's head bias: the softmax is shift-invariant) and hold
     only float32 rounding noise in the C++;
  2. one update with the real rates from the same weights: the clipped gradients, and (with the
     C++ clipped gradients fed to torch.optim.Adam) every network after Adam and Polyak, compared
     on the change of the parameters (beyond 4 float32 epsilons of the parameter: the C++ stores
     float32); the actor's gradients here come from the updated critic.
  Both run the PyTorch side in float64, a reference more exact than either float32 code.
Timing: the PyTorch update (everything above, inputs prepared once outside the timing; the C++
update builds its patches and masks from the heightmaps inside its time) as the median of
--repeats runs after --warmup runs, torch.set_num_threads(--threads); then, not concurrently,
the C++ benchmark with OMP_NUM_THREADS=--threads, BM_AgentUpdate/32 real_time (median of 3
repetitions).

Usage (from the repository root, after `cmake --build build --target dump_update bench_agent`):
  /usr/bin/python3 bench/peer_torch_update.py [--threads 2] [--repeats 20] [--warmup 3]
      [--bench build/bench/bench_agent] [--dump build/bench/update_dump.safetensors]
      [--min-time 2] [--skip-cpp] [--set KEY=VALUE ...]
--set passes config overrides to dump_update (testing other configurations; BM_AgentUpdate runs
the defaults, so the timing is then not like for like and says so).

PyTorch 1.13 from Debian links the reference BLAS by default; the script re-executes itself with
LD_LIBRARY_PATH pointing at OpenBLAS (libopenblas0-openmp), with OPENBLAS_CORETYPE and
OPENBLAS_L2_SIZE unset so OpenBLAS picks its kernels for this CPU, so the peer is fair. The load
average is printed before and after, so readers can tell whether the machine was idle.
"""
import argparse
import json
import math
import os
import statistics
import struct
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer_common import OPENBLAS_DIR, benchmark_medians, cpu_model, ensure_openblas, load_note  # noqa: E402

NUM_ORIENTATIONS = 6          # kNumOrientations: the action layout is [6, X*Y] per state
LAYER_NORM_EPS = 1e-5         # nn::LayerNorm's default
LOG_FORM_THRESHOLD = 1e-4     # rl::kLogFormThreshold
GRAD_TOL, LOSS_TOL = 1e-3, 1e-4
GRAD_FLOOR = 1e-3             # see grad_floor
NETWORK_KEYS = {"features", "heads", "layers", "radius", "mlp_hidden", "patch_side", "max_side",
                "sigmoid_output", "placement_features", "height_scale"}
AGENT_KEYS = {"num_orientations", "tsallis_q", "alpha", "gamma", "tau", "critic_lr", "actor_lr",
              "grad_clip", "entropy_in_target", "actor_update_every", "monte_carlo_targets",
              "twin_critics", "return_weight", "state_value_weight"}
REAL_INPUTS = {"input.reward"}
DUMP_KEYS = {"format", "batch", "perturbed", "overrides", "adam.beta1", "adam.beta2", "adam.eps"}



def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2, help="torch / OpenMP threads (default 2)")
    p.add_argument("--bench", default="build/bench/bench_agent",
                   help="the C++ benchmark binary (default build/bench/bench_agent)")
    p.add_argument("--dump", default="build/bench/update_dump.safetensors",
                   help="the dump file (written by dump_update when missing or stale)")
    p.add_argument("--dump-bin", default=None,
                   help="the dump_update binary (default: next to --bench)")
    p.add_argument("--repeats", type=int, default=20, help="timed PyTorch updates (median)")
    p.add_argument("--warmup", type=int, default=3, help="untimed PyTorch updates first")
    p.add_argument("--min-time", type=float, default=2.0,
                   help="--benchmark_min_time of each C++ repetition, seconds (default 2)")
    p.add_argument("--skip-cpp", action="store_true", help="time PyTorch only")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override passed to dump_update (testing)")
    p.add_argument("--verbose", action="store_true", help="print the error of every tensor")
    args = p.parse_args()
    if args.dump_bin is None:
        args.dump_bin = os.path.join(os.path.dirname(args.bench) or ".", "dump_update")
    return args




# ------------------------------------------------------------------------------------- the dump
def read_safetensors(path):
    import numpy as np
    import torch
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {}) or {}
    tensors = {}
    for name, info in header.items():
        if info["dtype"] != "F32":
            raise SystemExit(f"{path}: tensor {name} is {info['dtype']}, expected F32")
        a, b = info["data_offsets"]
        arr = np.frombuffer(data, dtype="<f4", count=(b - a) // 4, offset=8 + n + a)
        tensors[name] = torch.from_numpy(arr.reshape(info["shape"]).copy())
    return tensors, meta


def ensure_dump(args):
    overrides = " ".join(args.set)
    have_bin = os.path.isfile(args.dump_bin)
    stale = not os.path.isfile(args.dump)
    if not stale and have_bin and os.path.getmtime(args.dump) < os.path.getmtime(args.dump_bin):
        stale = True
    if not stale:
        _, meta = read_safetensors(args.dump)
        stale = meta.get("overrides", "") != overrides or meta.get("format") != "grevit-update-dump-1"
    if stale:
        if not have_bin:
            raise SystemExit(f"error: {args.dump} is missing or stale and {args.dump_bin} does not exist "
                             "(cmake --build build --target dump_update)")
        cmd = [args.dump_bin, args.dump] + [x for kv in args.set for x in ("--set", kv)]
        print("running: " + " ".join(cmd), file=sys.stderr)
        proc = subprocess.run(cmd, check=False)
        if proc.returncode != 0:
            raise SystemExit(f"error: {args.dump_bin} exited with {proc.returncode}")
    elif not have_bin:
        print(f"note: {args.dump_bin} not found; using the existing {args.dump}", file=sys.stderr)
    lib = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(args.bench))), "bpp", "agent",
                       "libgrevit_agent.a")
    for binary in (args.dump_bin, args.bench):
        if os.path.isfile(lib) and os.path.isfile(binary) and os.path.getmtime(binary) < os.path.getmtime(lib):
            print(f"warning: {binary} is older than {lib}: rebuild it, or its config may differ",
                  file=sys.stderr)
    return read_safetensors(args.dump)


def network_config(meta, prefix):
    c = {k[len(prefix):]: int(v) for k, v in meta.items() if k.startswith(prefix)}
    for key in ("features", "heads", "layers", "radius", "mlp_hidden", "patch_side", "max_side"):
        if key not in c:
            raise SystemExit(f"dump metadata lacks {prefix}{key}")
    c.setdefault("sigmoid_output", 0)
    c.setdefault("placement_features", 0)
    return c


def agent_config(meta):
    """The config from the dump's metadata; refuses what this peer does not mirror."""
    unknown = sorted(k for k in meta if k.split(".", 1)[0] not in ("critic", "actor", "stats", "step_stats")
                     and k not in AGENT_KEYS | DUMP_KEYS)
    unknown += sorted(k for k in meta if k.split(".", 1)[0] in ("critic", "actor")
                      and k.split(".", 1)[1] not in NETWORK_KEYS)
    if unknown:
        print(f"warning: the dump has settings this peer does not know: {', '.join(unknown)} "
              "(the gradient check decides whether they matter)", file=sys.stderr)
    cfg = {"critic": network_config(meta, "critic."), "actor": network_config(meta, "actor.")}
    for k in ("tsallis_q", "alpha", "gamma", "tau", "critic_lr", "actor_lr", "grad_clip", "return_weight"):
        cfg[k] = float(meta[k])
    for k in ("num_orientations", "actor_update_every"):
        cfg[k] = int(float(meta[k]))
    for k in ("entropy_in_target", "monte_carlo_targets", "twin_critics"):
        cfg[k] = float(meta[k]) != 0.0
    cfg["adam"] = (float(meta["adam.beta1"]), float(meta["adam.beta2"]), float(meta["adam.eps"]))
    if cfg["monte_carlo_targets"] or cfg["return_weight"] != 0.0:
        raise SystemExit("refusing: monte_carlo_targets / return_weight are set, but the benchmark batch has "
                         "no returns (every return_to_go is NaN) and this peer does not mirror them")
    return cfg


# ------------------------------------------------------------------------------------- networks
def build_networks(torch, cfg, tensors, dtype):
    nn, F = torch.nn, torch.nn.functional

    class MLP(nn.Module):
        def __init__(self, d, hidden):
            super().__init__()
            self.add_module("0", nn.Linear(d, hidden))
            self.add_module("1", nn.Linear(hidden, d))

        def forward(self, x):
            return self._modules["1"](F.gelu(self._modules["0"](x)))  # erf GELU

    class Attention(nn.Module):
        def __init__(self, d, heads):
            super().__init__()
            self.heads, self.dh = heads, d // heads
            self.scale = 1.0 / math.sqrt(self.dh)
            self.qkv = nn.Linear(d, 3 * d)   # fused [q | k | v], each heads-last
            self.out = nn.Linear(d, d)

        def forward(self, x, mask):
            P, N, d = x.shape
            H, dh = self.heads, self.dh
            qkv = self.qkv(x).view(P, N, 3, H, dh).permute(2, 0, 3, 1, 4).reshape(3, P * H, N, dh)
            s = torch.bmm(qkv[0] * self.scale, qkv[1].transpose(1, 2)) + mask  # scale q k^T + mask
            o = torch.bmm(torch.softmax(s, dim=-1), qkv[2])
            return self.out(o.view(P, H, N, dh).transpose(1, 2).reshape(P, N, d))

    class Block(nn.Module):
        def __init__(self, c):
            super().__init__()
            d = c["features"]
            self.norm1 = nn.LayerNorm(d, eps=LAYER_NORM_EPS)
            self.attention = Attention(d, c["heads"])
            self.norm2 = nn.LayerNorm(d, eps=LAYER_NORM_EPS)
            self.mlp = MLP(d, c["mlp_hidden"])

        def forward(self, x, mask):
            x = x + self.attention(self.norm1(x), mask)
            return x + self.mlp(self.norm2(x))

    class GREViT(nn.Module):
        def __init__(self, c):
            super().__init__()
            self.c = c
            d, p2 = c["features"], c["patch_side"] ** 2
            self.state_embed = nn.Linear(p2, d)
            self.block_embed = nn.Linear(p2, d, bias=False)
            self.pos_x = nn.Parameter(torch.zeros(c["max_side"], d))
            self.pos_y = nn.Parameter(torch.zeros(c["max_side"], d))
            self.blocks = []
            for i in range(c["layers"]):
                self.blocks.append(Block(c))
                self.add_module(f"block{i}", self.blocks[-1])
            self.final_norm = nn.LayerNorm(d, eps=LAYER_NORM_EPS)
            self.head = nn.Linear(d, 1)
            if c["placement_features"]:
                self.feature_embed = nn.Linear(6, d, bias=False)

        def forward(self, x):
            """x: the pass's inputs (NetInput). Returns [pairs, N]."""
            d = self.c["features"]
            es = self.state_embed(x.state)                       # [S, N, d]
            eb = self.block_embed(x.block)                       # [S, 6, d]
            pos = (self.pos_x[:x.X, None, :] + self.pos_y[None, :x.Y, :]).reshape(x.X * x.Y, d)
            h = es[x.ps] + eb[x.ps, x.po].unsqueeze(1) + pos     # [P, N, d]
            if self.c["placement_features"]:
                h = h + self.feature_embed(x.features).view(h.shape)
            for blk in self.blocks:
                h = blk(h, x.mask)
            q = self.head(self.final_norm(h)).squeeze(-1)
            return torch.sigmoid(q) if self.c["sigmoid_output"] else q

    names = ["critic", "critic_target", "actor"] + (["critic2", "critic2_target"] if cfg["twin_critics"] else [])
    nets = {}
    for name in names:
        net = GREViT(cfg["actor" if name == "actor" else "critic"])
        state = {k[len(name) + 1:]: v for k, v in tensors.items() if k.startswith(name + ".")}
        mine = set(net.state_dict())
        if set(state) != mine:
            raise SystemExit(f"{name}: the dump's parameters {sorted(set(state) ^ mine)} do not match the peer's")
        net.load_state_dict(state, strict=True)
        nets[name] = net.to(dtype)
    return nets


class NetInput:
    """One network pass: patches [S, N, Lp^2] / [S, 6, Lp^2], pairs, the attention mask."""

    def __init__(self, state, block, pairs, X, Y, mask, features=None):
        self.state, self.block, self.X, self.Y, self.mask, self.features = state, block, X, Y, mask, features
        self.ps, self.po = pairs[:, 0], pairs[:, 1]
        self.index = self.ps * NUM_ORIENTATIONS + self.po  # row of the [S * 6, N] action layout
        self.samples = state.shape[0]


def grid_mask(torch, X, Y, radius, dtype):
    """Additive [N, N] mask: 0 where |dx| <= r and |dy| <= r inside the grid, -inf elsewhere."""
    idx = torch.arange(X * Y)
    x, y = idx // Y, idx % Y
    near = ((x[:, None] - x[None, :]).abs() <= radius) & ((y[:, None] - y[None, :]).abs() <= radius)
    return torch.zeros(X * Y, X * Y, dtype=dtype).masked_fill(~near, float("-inf"))


def make_inputs(torch, cfg, dump, dtype):
    """The update's inputs from the dump, per network kind (their patch sides may differ), with the
    real-valued ones in dtype."""
    t = {k: (v.to(dtype) if k in REAL_INPUTS or k.endswith("_patches") or ".features." in k else v)
         for k, v in dump.items() if k.startswith("input.")}
    X, Y, _ = (int(v) for v in t["input.bin"].tolist())
    B = t["input.reward"].shape[0]
    inp = {"X": X, "Y": Y, "B": B, "N": X * Y}
    inp["reward"], inp["done"] = t["input.reward"], t["input.done"] != 0
    inp["cell"] = t["input.cell"].long()
    inp["mask"] = t["input.mask"] != 0
    pairs = t["input.pairs"].long()
    taken = torch.stack([torch.arange(B), t["input.orientation"].long()], 1)
    has_next = "input.bootstrap" in t
    inp["bootstrap"] = t["input.bootstrap"].long() if has_next else torch.zeros(0, dtype=torch.long)
    next_pairs = t["input.next_pairs"].long() if "input.next_pairs" in t else None
    if has_next:
        inp["next_mask"] = t["input.next_mask"] != 0
    # The pairs must be what add_feasible_orientations gives: orientations with a feasible action.
    for m, p, what in ((inp["mask"], pairs, "pairs"), (inp.get("next_mask"), next_pairs, "next_pairs")):
        if m is None:
            continue
        expect = m.view(m.shape[0], NUM_ORIENTATIONS, -1).any(-1).nonzero()
        if p is None or not torch.equal(expect, p):
            raise SystemExit(f"dump: input.{what} are not the feasible orientations of the masks")
    masks = {}
    for kind in ("critic", "actor"):
        c, pre = cfg[kind], f"input.{kind}."
        r = c["radius"]
        if r not in masks:
            masks[r] = grid_mask(torch, X, Y, r, dtype)
        feats = (lambda k: t[pre + "features." + k]) if c["placement_features"] else (lambda k: None)
        inp[kind] = {
            "taken": NetInput(t[pre + "state_patches"], t[pre + "block_patches"], taken, X, Y, masks[r], feats("taken")),
            "current": NetInput(t[pre + "state_patches"], t[pre + "block_patches"], pairs, X, Y, masks[r],
                                feats("current")),
            "next": (NetInput(t[pre + "next_state_patches"], t[pre + "next_block_patches"], next_pairs, X, Y,
                              masks[r], feats("next")) if next_pairs is not None else None),
        }
    return inp


# ------------------------------------------------------------------------------------- TAC
def pairs_to_actions(torch, out, x, fill):
    """[P, N] -> [S, 6*N], entries of orientations not evaluated read `fill`."""
    full = out.new_full((x.samples * NUM_ORIENTATIONS, out.shape[1]), fill)
    return full.index_copy(0, x.index, out).view(x.samples, -1)


def ln_q_from_log(torch, L, q):
    """ln_q(pi) from L = ln pi, as rl/tsallis.cpp: expm1((q-1) L)/(q-1), the log form near q = 1."""
    e = q - 1.0
    if abs(e) < LOG_FORM_THRESHOLD:
        return L * (1.0 + e * L * (0.5 + e * L / 6.0))
    return torch.expm1(e * L) / e


def state_value(torch, pi, Q, mask, alpha, q):
    """V = sum_a pi_a (Q_a - alpha ln_q pi_a) over feasible a with pi_a > 0 (rl::tsallis_state_value)."""
    live = mask & (pi > 0)
    v = pi * Q
    if alpha != 0.0:
        lnq = ln_q_from_log(torch, torch.log(torch.where(live, pi, torch.ones_like(pi))), q)
        v = v - alpha * pi * lnq
    return torch.where(live, v, torch.zeros_like(v)).sum(-1)


def actor_loss(torch, logits, Q, mask, alpha, q):
    """J = mean_b sum_a pi_a (alpha ln_q pi_a - Q_a), pi = masked softmax (rl::tsallis_actor_loss_full).
    Returns (J, mean entropy S_q)."""
    L = torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
    pi = L.exp()
    if q == 1.0:
        lnq = L
    elif q == 2.0:
        lnq = pi - 1.0
    else:
        lnq = ln_q_from_log(torch, L, q)
    zero = torch.zeros_like(pi)
    lnq = torch.where(mask, lnq, zero)
    row = torch.where(mask, pi * (alpha * lnq - Q), zero).sum(-1)
    entropy = -torch.where(mask, pi * lnq, zero).sum(-1)
    return row.mean(), entropy.mean().item()


def clip_grad_norm(torch, params, max_norm):
    """nn::clip_grad_norm: scale every gradient by max_norm / norm when the joint norm exceeds it."""
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.stack([g.pow(2).sum() for g in grads]).sum().sqrt().item()
    if norm > max_norm and norm > 0.0:
        for g in grads:
            g.mul_(max_norm / norm)
    return norm


class Agent:
    def __init__(self, torch, cfg, tensors, dtype, lr=None, tau=None, grad_clip=None):
        self.torch, self.cfg = torch, cfg
        self.nets = build_networks(torch, cfg, tensors, dtype)
        self.tau = cfg["tau"] if tau is None else tau
        self.grad_clip = cfg["grad_clip"] if grad_clip is None else grad_clip
        b1, b2, eps = cfg["adam"]
        self.opts = {}
        for name in ("critic", "critic2", "actor"):
            if name in self.nets:
                rate = cfg["actor_lr" if name == "actor" else "critic_lr"] if lr is None else lr
                self.opts[name] = torch.optim.Adam(self.nets[name].parameters(), lr=rate, betas=(b1, b2), eps=eps)
        self.steps = 0
        for name, net in self.nets.items():
            net.requires_grad_(name in self.opts)

    def update(self, inp, after_clip=None):
        """GREViTAgent::update on one bin group; after_clip(name, module) runs before each Adam step."""
        torch, cfg, nets = self.torch, self.cfg, self.nets
        B, total = inp["B"], float(inp["B"])
        twin = "critic2" in nets
        stats = {}
        update_actor = self.steps % max(1, cfg["actor_update_every"]) == 0

        # ---- Critic target.
        for name in ("critic", "critic2"):
            if name in nets:
                nets[name].zero_grad(set_to_none=True)
        with torch.no_grad():
            next_v = torch.zeros_like(inp["reward"])
            nxt = inp["critic"]["next"]
            if nxt is not None:
                nq = pairs_to_actions(torch, nets["critic_target"](nxt), nxt, 0.0)
                if twin:
                    nq = torch.minimum(nq, pairs_to_actions(torch, nets["critic2_target"](nxt), nxt, 0.0))
                anxt = inp["actor"]["next"]
                nlogits = pairs_to_actions(torch, nets["actor"](anxt), anxt, 0.0)
                nmask = inp["next_mask"]
                npi = torch.softmax(nlogits.masked_fill(~nmask, float("-inf")), dim=-1)
                alpha = cfg["alpha"] if cfg["entropy_in_target"] else 0.0
                next_v[inp["bootstrap"]] = state_value(torch, npi, nq, nmask, alpha, cfg["tsallis_q"])
            y = torch.where(inp["done"], inp["reward"], inp["reward"] + cfg["gamma"] * next_v)

        # ---- Critic(s) on the taken orientation.
        rows = torch.arange(B)
        x = inp["critic"]["taken"]
        q = nets["critic"](x)[rows, inp["cell"]]
        loss = 0.5 * (q - y).pow(2).mean() * (B / total)
        loss.backward()
        if twin:
            q2 = nets["critic2"](x)[rows, inp["cell"]]
            (0.5 * (q2 - y).pow(2).mean() * (B / total)).backward()
        stats["critic_loss"] = loss.item()
        stats["mean_q"] = q.detach().sum().item() / total
        stats["mean_target"] = y.sum().item() / total
        for name in ("critic", "critic2"):
            if name in nets:
                clip_grad_norm(torch, nets[name].parameters(), self.grad_clip)
                if after_clip:
                    after_clip(name, nets[name])
                self.opts[name].step()

        # ---- Actor against the updated critic.
        nets["actor"].zero_grad(set_to_none=True)
        stats["actor_loss"] = stats["entropy"] = 0.0
        if update_actor:
            cur = inp["critic"]["current"]
            with torch.no_grad():
                q_all = pairs_to_actions(torch, nets["critic"](cur), cur, 0.0)
            acur = inp["actor"]["current"]
            logits = pairs_to_actions(torch, nets["actor"](acur), acur, 0.0)
            j, entropy = actor_loss(torch, logits, q_all, inp["mask"], cfg["alpha"], cfg["tsallis_q"])
            j = j * (B / total)
            j.backward()
            stats["actor_loss"], stats["entropy"] = j.item(), entropy * B / total
            clip_grad_norm(torch, nets["actor"].parameters(), self.grad_clip)
            if after_clip:
                after_clip("actor", nets["actor"])
            self.opts["actor"].step()

        # ---- Polyak.
        with torch.no_grad():
            for target, source in (("critic_target", "critic"), ("critic2_target", "critic2")):
                if target in nets:
                    for pt, ps in zip(nets[target].parameters(), nets[source].parameters()):
                        pt.mul_(1.0 - self.tau).add_(ps, alpha=self.tau)
        self.steps += 1
        return stats


# ------------------------------------------------------------------------------------- the check
def rel_err(a, b, floor=1e-6):
    """max|a - b| / max(max|b|, floor), in float64 (b: the C++ value)."""
    a, b = a.double(), b.double()
    return (a - b).abs().max().item() / max(b.abs().max().item(), floor) if b.numel() else 0.0


def grad_floor(refs):
    """The denominator's floor for one network's gradients: 1e-3 of its largest gradient entry (at
    least 1e-6). Some gradients are exactly 0 by symmetry (the actor's head.bias and final_norm.bias:
    the softmax is shift-invariant), and the C++ float32 then holds rounding noise only (~1e-9)."""
    return max(1e-6, GRAD_FLOOR * max(r.abs().max().item() for r in refs))


def change_err(torch, a, after, before):
    """Error of the change a - before against the C++ change after - before, beyond 4 float32
    epsilons of the parameter (the C++ rounds every parameter it stores to float32; a change far
    below the parameter's size, e.g. Adam's step on a gradient near eps, is otherwise lost in it)."""
    a, after, before = a.double(), after.double(), before.double()
    slack = 4 * torch.finfo(torch.float32).eps * after.abs()
    excess = ((a - after).abs() - slack).clamp(min=0.0)
    return excess.max().item() / max((after - before).abs().max().item(), 1e-6)


def report_group(title, errs, tol, verbose):
    """errs: {name: rel}. Prints the worst; returns True when every error is below tol."""
    name, worst = max(errs.items(), key=lambda kv: kv[1])
    ok = worst < tol
    print(f"  {title:<34} worst {worst:9.2e} ({name}, {len(errs)} tensors) {'ok' if ok else 'FAIL'}")
    if verbose:
        for n, e in errs.items():
            print(f"      {n:<40} {e:9.2e}")
    return ok


def check(torch, cfg, tensors, meta, verbose):
    """Both checks run the PyTorch update in float64 (a reference more exact than either float32
    implementation: where a gradient is exactly 0 by symmetry, e.g. the actor's head bias under the
    shift-invariant softmax, float32 leaves only rounding noise on both sides)."""
    dtype = torch.float64
    inp = make_inputs(torch, cfg, tensors, dtype)
    ok = True
    # 1. Learning rates 0, tau 0, no clipping: the gradients of the losses.
    print(f"check 1: losses and gradients, rates 0 (gradients: max|torch - C++| / max(max|C++|, {GRAD_FLOOR:g} x "
          f"the network's largest, 1e-6) < {GRAD_TOL:g}; losses: relative < {LOSS_TOL:g})")
    agent = Agent(torch, cfg, tensors, dtype, lr=0.0, tau=0.0, grad_clip=1e30)
    grads = {}

    def record(name, module):
        grads[name] = {n: p.grad.clone() for n, p in module.named_parameters()}

    stats = agent.update(inp, record)
    for key in ("critic_loss", "actor_loss", "entropy", "mean_q", "mean_target"):
        ref = float(meta["stats." + key])
        err = abs(stats[key] - ref) / max(abs(ref), 1e-6)
        ok = ok and err < LOSS_TOL
        print(f"  {key:<12} torch {stats[key]: .8f}  C++ {ref: .8f}  rel {err:8.1e} "
              f"{'ok' if err < LOSS_TOL else 'FAIL'}")
    for net in ("critic", "critic2", "actor"):
        if net in grads:
            refs = {n: tensors[f"grad.{net}.{n}"] for n in grads[net]}
            floor = grad_floor(refs.values())
            errs = {n: rel_err(g, refs[n], floor) for n, g in grads[net].items()}
            ok = report_group(f"grad {net}", errs, GRAD_TOL, verbose) and ok
    for name, net in agent.nets.items():  # rate 0: nothing moved
        moved = max((p - tensors[f"{name}.{n}"].to(dtype)).abs().max().item() for n, p in net.named_parameters())
        if moved != 0.0:
            print(f"  FAIL: {name} changed by {moved:g} in an update with rates 0")
            ok = False

    # 2. The real rates: clipping, Adam (fed the C++ clipped gradients), Polyak, the actor on the
    # updated critic.
    print(f"check 2: one update with the config's rates (critic_lr {cfg['critic_lr']:g}, actor_lr "
          f"{cfg['actor_lr']:g}, tau {cfg['tau']:g}, grad_clip {cfg['grad_clip']:g}); parameters compared on "
          "their change")
    agent = Agent(torch, cfg, tensors, dtype)
    clipped = {}

    def compare_and_inject(name, module):
        clipped[name] = {}
        floor = grad_floor(tensors[f"step.grad.{name}.{n}"] for n, _ in module.named_parameters())
        for n, p in module.named_parameters():
            ref = tensors[f"step.grad.{name}.{n}"]
            clipped[name][n] = rel_err(p.grad, ref, floor)
            p.grad.copy_(ref)

    stats = agent.update(inp, compare_and_inject)
    for key in ("critic_loss", "actor_loss", "entropy", "mean_q", "mean_target"):
        ref = float(meta["step_stats." + key])
        err = abs(stats[key] - ref) / max(abs(ref), 1e-6)
        if err >= LOSS_TOL:
            print(f"  step {key}: torch {stats[key]:.8f} C++ {ref:.8f} rel {err:.1e} FAIL")
            ok = False
    for net in ("critic", "critic2", "actor"):
        if net in clipped:
            ok = report_group(f"clipped grad {net}", clipped[net], GRAD_TOL, verbose) and ok
    for name, net in agent.nets.items():
        errs = {}
        for n, p in net.named_parameters():
            before, after = tensors[f"{name}.{n}"], tensors[f"step.after.{name}.{n}"]
            errs[n] = change_err(torch, p.detach(), after, before)
        ok = report_group(f"change of {name}", errs, GRAD_TOL, verbose) and ok
    return ok


# ------------------------------------------------------------------------------------- timing
def time_torch(torch, cfg, tensors, inp, args):
    agent = Agent(torch, cfg, tensors, torch.float32)
    k = max(1, cfg["actor_update_every"])  # one timed sample = k updates (one full actor cycle) / k

    def sample():
        t0 = time.perf_counter()
        for _ in range(k):
            agent.update(inp)
        return (time.perf_counter() - t0) * 1e3 / k

    for _ in range(args.warmup):
        sample()
    times = [sample() for _ in range(args.repeats)]
    return statistics.median(times), min(times), max(times)


def time_cpp(args):
    """BM_AgentUpdate/32 real_time in ms (median of 3 repetitions), or None."""
    times = benchmark_medians(args.bench, args.threads,
                              ["--benchmark_filter=BM_AgentUpdate/32/", f"--benchmark_min_time={args.min_time:g}",
                               "--benchmark_repetitions=3"])
    if not times:
        if times is not None:
            print("note: no BM_AgentUpdate/32 entry in the benchmark output", file=sys.stderr)
        return None
    return next(iter(times.values()))


def describe(cfg, meta, inp):
    def net(c):
        return (f"d {c['features']}, {c['heads']} heads, {c['layers']} layers, radius {c['radius']}, MLP "
                f"{c['mlp_hidden']}, Lp {c['patch_side']}, sigmoid {c['sigmoid_output']}, placement features "
                f"{c['placement_features']}")
    lines = [f"batch {inp['B']} on a {inp['X']}x{inp['Y']} bin ({len(inp['bootstrap'])} bootstrap, "
             f"{int(inp['done'].sum())} done); pairs: taken {inp['B']}, current "
             f"{inp['critic']['current'].index.numel()}, next "
             f"{inp['critic']['next'].index.numel() if inp['critic']['next'] is not None else 0}",
             "critic: " + net(cfg["critic"]), "actor:  " + net(cfg["actor"]),
             f"q {cfg['tsallis_q']:g}, alpha {cfg['alpha']:g}, gamma {cfg['gamma']:g}, tau {cfg['tau']:g}, "
             f"lr {cfg['critic_lr']:g}/{cfg['actor_lr']:g}, grad_clip {cfg['grad_clip']:g}, twin_critics "
             f"{int(cfg['twin_critics'])}, entropy_in_target {int(cfg['entropy_in_target'])}, actor_update_every "
             f"{cfg['actor_update_every']}; dump weights {'perturbed' if meta.get('perturbed') == '1' else 'as built'}"
             + (f"; overrides: {meta['overrides']}" if meta.get("overrides") else "")]
    return lines


def main():
    ensure_openblas()
    args = parse_args()
    tensors, meta = ensure_dump(args)
    import torch

    torch.set_num_threads(args.threads)
    cfg = agent_config(meta)
    inp = make_inputs(torch, cfg, tensors, torch.float32)
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs")
    print(load_note("before"))
    for line in describe(cfg, meta, inp):
        print(line)
    if not check(torch, cfg, tensors, meta, args.verbose):
        print("the PyTorch update does not match the C++ update: no timing")
        sys.exit(1)
    print("check passed")
    torch_ms, lo, hi = time_torch(torch, cfg, tensors, inp, args)
    cpp_ms = None
    if not args.skip_cpp:
        time.sleep(1.0)  # let torch's OpenMP workers go idle before the C++ run
        cpp_ms = time_cpp(args)
    print(load_note("after"))
    blas = "OpenBLAS" if OPENBLAS_DIR in os.environ.get("LD_LIBRARY_PATH", "") else "default BLAS"
    print(f"PyTorch {torch.__version__}, {torch.get_num_threads()} threads, {blas}: median of {args.repeats} "
          f"(after {args.warmup} warm-up) {torch_ms:.2f} ms, range {lo:.2f}-{hi:.2f} ms")
    if cpp_ms is not None:
        print(f"grevit: {args.bench} BM_AgentUpdate/32 with OMP_NUM_THREADS={args.threads}, "
              f"min_time {args.min_time:g} s, median of 3: {cpp_ms:.2f} ms")
    if meta.get("overrides"):
        print(f"warning: the dump was made with --set {meta['overrides']}, BM_AgentUpdate runs the defaults: "
              "the two times are of different configurations")
    if cpp_ms is None:
        print(f"update: grevit - ms, pytorch {torch_ms:.1f} ms, speed-up -x")
        sys.exit(0 if args.skip_cpp else 3)
    print(f"update: grevit {cpp_ms:.1f} ms, pytorch {torch_ms:.1f} ms, speed-up {torch_ms / cpp_ms:.2f}x")


if __name__ == "__main__":
    main()
