"""grevit: online 3D bin packing from Python (the C++ environment, heuristics and planners).

    import grevit
    env = grevit.PackingEnv(bin=(10, 10, 10), orientations=6, items="cut2", seed=0)
    obs, info = env.reset()
    hm = grevit.policy("hm-full")
    while True:
        obs, reward, terminated, truncated, info = env.step(hm.act(env))
        if terminated:
            break
    print(env.ratio)

Observation: {"heightmap": uint8 (X, Y), heights 0..Z; "block": int32 (3,), the block to place
as it arrived, (0, 0, 0) once the episode is over}. Action: Discrete(6*X*Y), index
o*X*Y + x*Y + y (orientation o of bpp/environment.h, min corner (x, y)); info["action_mask"] is a
uint8 (6*X*Y,) 0/1 array of the feasible ones. Reward: the block's volume / the bin's volume, so
an episode's return is its packing ratio. terminated: the sequence is exhausted or the next block
fits nowhere; truncated: never.

The arrays in obs and info are read-only views onto the environment's own storage (no copy):
they always show the current state, so copy them (np.array(x)) to keep one.

Threads: Policy.act, Model.q_values and VectorPackingEnv.step run without the GIL, so other
threads go on meanwhile. Each object is meant for one thread at a time: a call that would
conflict with one of those running in another thread (a second act of the same policy, a step or
reset of the environment a policy is reading, any call on a VectorPackingEnv while it steps)
raises RuntimeError ("used from two threads at once") instead of waiting. Several policies may
read one environment at once.
"""
from . import _grevit, spaces
from ._grevit import (  # noqa: F401
    Model,
    Policy,
    generate_sequence,
    generate_sequences,
    heuristic_names,
    load_model,
    millimetre_bin,
    millimetre_box,
    policy,
    policy_names,
    read_sequences,
    sequence_seed,
    write_sequences,
)
from ._grevit import PackingEnv as _PackingEnv
from ._grevit import __version__  # noqa: F401 (project(grevit VERSION ...) of CMakeLists.txt)
from ._grevit import VectorPackingEnv as _VectorPackingEnv

__all__ = [
    "PackingEnv", "VectorPackingEnv", "Model", "Policy", "policy", "heuristic", "greedy", "mcts_planner",
    "rollout_planner", "load_model", "heuristic_names", "policy_names", "generate_sequence",
    "generate_sequences", "read_sequences", "write_sequences", "sequence_seed", "spaces",
    "millimetre_bin", "millimetre_box", "pack_millimetres",
]


def _observation_space(bin):
    """The observation space of one environment of bin (X, Y, Z)."""
    X, Y, Z = bin
    return spaces.Dict({
        "heightmap": spaces.Box(0, Z, (X, Y), "uint8"),
        "block": spaces.Box(0, 32, (3,), "int32"),
    })


class PackingEnv(_PackingEnv):
    """One bin with the Gymnasium API: reset(seed=None, options=None) -> (obs, info) and
    step(action) -> (obs, reward, terminated, truncated, info).

    items: "random", "cut1" or "cut2" (episode k is the sequence `grevit gen --data NAME --seed
    SEED` writes as its sequence k: reset(seed=s) restarts at k = 0), a list of blocks
    [(a, b, c), ...] played by every episode, or a list of such sequences played in turn.
    reset(options={"sequence": [...]}) plays the given blocks for that episode. A block may carry
    its density, (a, b, c, density), which the pct stability rule weighs.

    stability: "zhao" (Zhao et al.'s support rule, the paper's), "pct" (PCT's stacking tree, blocks
    weighed by their densities) or "none" (PCT's setting 2: anything that fits).

    action_mask=False leaves info["action_mask"] out: a step then finds the episode's end at the
    first feasible placement instead of computing the whole mask (a replay, or a policy that reads
    only the heightmap, steps several times faster); env.action_mask still computes it on request.
    """

    metadata = {"render_modes": []}
    render_mode = None

    def __init__(self, bin=(10, 10, 10), orientations=6, items="random", seed=0, action_mask=True, stability="zhao"):
        """bin: (X, Y, Z) in cells; orientations: 1, 2 or 6; items, stability, action_mask: as the class says;
        seed: the seed of the episodes' sequences. ValueError, naming the argument, for a bad one."""
        super().__init__(tuple(bin), orientations, items, seed, action_mask, stability)
        self.observation_space = _observation_space(self.bin)
        self.action_space = spaces.Discrete(self.num_actions)

    def close(self):
        """Gymnasium's close(): nothing to release (the environment holds no outside resource)."""


_grevit._add_fast_methods(PackingEnv)


class VectorPackingEnv(_VectorPackingEnv):
    """num_envs environments stepped together in C++: reset(seed=None) -> (obs, info),
    step(actions) -> (obs, rewards, terminated, truncated, info), every array batched on axis 0
    (obs["heightmap"] (n, X, Y), obs["block"] (n, 3), info["action_mask"] (n, 6*X*Y)). An
    episode that ends is reset in the same step: obs shows the new episode and
    info["final_ratio"][i] the ratio of the one that ended (NaN where none ended). Environment i
    plays the episodes of seed sequence_seed(seed, i). stability: as PackingEnv's.
    """

    def __init__(self, num_envs, bin=(10, 10, 10), orientations=6, items="random", seed=0, stability="zhao"):
        """num_envs: 1..65536 environments, each of bin (X, Y, Z), orientations, items and stability as
        PackingEnv's; environment i plays the episodes of seed sequence_seed(seed, i)."""
        super().__init__(num_envs, tuple(bin), orientations, items, seed, stability)
        self.single_observation_space = _observation_space(self.bin)
        self.single_action_space = spaces.Discrete(self.num_actions)


def heuristic(name):
    """A heuristic by its grevit eval name: cp, ep, ems, hm, dbl, hm-full, dbl-full."""
    if name not in heuristic_names():
        raise ValueError("unknown heuristic %r; valid: %s" % (name, ", ".join(heuristic_names())))
    return policy(name)


def greedy(model):
    """The paper's greedy GREViT policy: the feasible action of highest Q (model: Model or path)."""
    return policy("grevit", model=model)


def mcts_planner(model, lookahead=8, search=None, nodes=None, expansions=None, top_actions=8, q_weight=1.0,
                 exploration=None, leaves_per_call=None):
    """The MCTS lookahead planner (bpp/agent/planner.h) over `lookahead` blocks, the current one included.

    Read as grevit eval's flags of the same names: search "lazy" (the default) adds `nodes` new
    nodes a decision (default 160), each child evaluated when the search first reaches it;
    "eager" (also what `expansions` alone asks for) makes `expansions` node expansions (default
    32), all M children each. exploration and leaves_per_call default to the search's own (0.04
    and 8 lazy, 0.02 and 1 eager). Settings of the other search are refused (ValueError).
    """
    settings = dict(lookahead=lookahead, top_actions=top_actions, q_weight=q_weight)
    given = dict(search=search, lazy_nodes=nodes, expansions=expansions, exploration=exploration,
                 leaves_per_call=leaves_per_call)
    settings.update({k: v for k, v in given.items() if v is not None})
    return policy("grevit", model=model, **settings)


def rollout_planner(model, futures=32, lookahead=1, top_actions=32, rollout_policy="hm-full"):
    """The rollout planner (bpp/agent/rollout_planner.h): the critic's top actions scored by heuristic rollouts."""
    return policy("grevit", model=model, futures=futures, lookahead=lookahead, top_actions=top_actions,
                  rollout_policy=rollout_policy)


def pack_millimetres(bin_mm, boxes_mm, resolution_mm, policy="hm-full", orientations=6, stability="zhao"):
    """Packs boxes measured in millimetres, in arrival order, into a bin measured in millimetres,
    on a grid of resolution_mm millimetres per cell (docs/millimetres.md; as grevit serve's
    "resolution_mm" and the CLI's --resolution-mm): the bin is floor(side / resolution_mm) cells
    per side (millimetre_bin), each box ceil(side / resolution_mm) cells (millimetre_box: never
    rounded down, so every placement in cells is one in millimetres). A box is (a, b, c) or
    (a, b, c, density). policy: a grevit eval policy name or a Policy.

    Returns {"bin_cells": (X, Y, Z), "placements": [...], "ratio": the grid's packing ratio,
    "ratio_mm": the boxes' own volume over the real bin's}, each placement {"box": the box as
    given, "x", "y", "z": its min corner in millimetres (cell index * resolution_mm), "extents":
    the cells it was given, in millimetres, "orientation", "cells": the same in cells}. Packing
    stops at the first box that fits nowhere (as an episode does); the boxes after it are not
    placed. ValueError, naming the field, for a size that is not a positive number, a grid beyond
    the limits, or a box larger than the bin.
    """
    cells = millimetre_bin(bin_mm, resolution_mm)
    blocks = []
    for i, box in enumerate(boxes_mm):
        box = tuple(box)
        if len(box) not in (3, 4):
            raise ValueError("'boxes_mm[%d]': expected (a, b, c) or (a, b, c, density) in millimetres, got %r" % (i, box))
        sides = millimetre_box(box[:3], resolution_mm, cells, orientations, "boxes_mm[%d]" % i)
        blocks.append(tuple(sides) + tuple(box[3:]))
    chooser = _grevit.policy(policy) if isinstance(policy, str) else policy
    placements = []
    volume_mm = 0.0
    if blocks:
        env = PackingEnv(bin=cells, orientations=orientations, items=[blocks], stability=stability)
        env.reset(seed=0)
        while not env.done:
            env.step(chooser.act(env))
        r = float(resolution_mm)
        for k, (x, y, z, dx, dy, dz, o, _action) in enumerate(env.placements):
            box = tuple(boxes_mm[k])
            volume_mm += float(box[0]) * float(box[1]) * float(box[2])
            placements.append({
                "box": box, "x": x * r, "y": y * r, "z": z * r, "extents": (dx * r, dy * r, dz * r),
                "orientation": o, "cells": {"x": x, "y": y, "z": z, "extents": (dx, dy, dz)},
            })
        ratio = env.ratio
    else:
        ratio = 0.0
    return {"bin_cells": tuple(cells), "placements": placements, "ratio": ratio,
            "ratio_mm": volume_mm / (float(bin_mm[0]) * float(bin_mm[1]) * float(bin_mm[2]))}
