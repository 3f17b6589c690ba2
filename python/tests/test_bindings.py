"""pytest of the grevit Python module (run by ctest: PYTHONPATH=build/python)."""
import gc
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import grevit

SOURCE = os.environ.get("GREVIT_SOURCE_DIR", os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
BINARY = os.environ.get("GREVIT_BINARY_DIR", os.path.join(SOURCE, "build"))
GREVIT = os.path.join(BINARY, "examples", "grevit")
MODEL = os.path.join(SOURCE, "models", "grevit-bin10.safetensors")
CUT2 = os.path.join(SOURCE, "data", "cut2_10x10x10.csv")
# data/make_all.sh: the bin-10 CUT-2 set is `grevit gen --data cut2 --seed 1103`.
CUT2_SEED = 1103


@pytest.fixture(scope="module")
def cut2():
    return grevit.read_sequences(CUT2, (10, 10, 10))


def eval_placements(tmp_path, policy_flags, count, data=CUT2):
    out = tmp_path / "placements.csv"
    subprocess.run([GREVIT, "eval", *policy_flags, "--sequences", data, "--bin", "10,10,10", "--count", str(count),
                    "--placements", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out.read_text()


def played_placements(policy, sequences):
    """The placements of `policy` played through PackingEnv, in grevit eval's placements format."""
    env = grevit.PackingEnv(items=sequences)
    lines = ["sequence,step,x,y,z,dx,dy,dz"]
    env.reset(seed=0)
    for s in range(len(sequences)):
        if s:
            env.reset()
        while not env.done:
            a = policy.act(env)
            if a < 0:
                break
            env.step(a)
        for k, (x, y, z, dx, dy, dz, _, _) in enumerate(env.placements):
            lines.append("%d,%d,%d,%d,%d,%d,%d,%d" % (s, k, x, y, z, dx, dy, dz))
    return "\n".join(lines) + "\n"


def test_generated_items_are_grevit_gen_sequences(cut2):
    env = grevit.PackingEnv(items="cut2", seed=CUT2_SEED)
    env.reset()
    for k in range(5):
        if k:
            env.reset()
        assert env.sequence == cut2[k]
    env.reset(seed=CUT2_SEED)  # reseeding restarts at the set's first sequence
    assert env.sequence == cut2[0]
    assert grevit.generate_sequences("cut2", (10, 10, 10), 3, CUT2_SEED) == cut2[:3]
    assert grevit.generate_sequence("cut2", (10, 10, 10), grevit.sequence_seed(CUT2_SEED, 7)) == cut2[7]


def test_an_items_file_gives_grevit_gen_sequences_of_it():
    robot = os.path.join(SOURCE, "data", "items", "robot-8.json")
    shipped = grevit.read_sequences(os.path.join(SOURCE, "data", "robot_8x8x8.csv"))
    env = grevit.PackingEnv(bin=(8, 8, 8), orientations=2, items=robot, seed=2008)
    for k in range(4):
        env.reset()
        assert env.sequence == shipped[k]
    # The items file of a built-in dataset is that dataset.
    cut2 = grevit.PackingEnv(items=os.path.join(SOURCE, "data", "items", "cut2.json"), seed=CUT2_SEED)
    cut2.reset()
    named = grevit.PackingEnv(items="cut2", seed=CUT2_SEED)
    named.reset()
    assert cut2.sequence == named.sequence
    with pytest.raises(ValueError, match="no grid of exactly 8"):
        grevit.PackingEnv(bin=(12, 12, 12), orientations=2, items=robot)


def test_gymnasium_api_rewards_and_masks(cut2):
    env = grevit.PackingEnv(bin=(10, 10, 10), orientations=6, items=cut2[0], seed=0)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"heightmap", "block"} and {"action_mask", "ratio", "step"} <= set(info)
    assert obs["heightmap"].shape == (10, 10) and obs["heightmap"].dtype == np.uint8
    assert obs["block"].tolist() == list(cut2[0][0])
    assert info["action_mask"].shape == (600,) and env.action_space.n == 600
    assert env.observation_space.contains(obs)
    total, steps = 0.0, 0
    rng = np.random.default_rng(0)
    while True:
        mask = info["action_mask"]
        infeasible = np.flatnonzero(mask == 0)
        with pytest.raises(ValueError, match="not feasible"):
            env.step(int(infeasible[0]))
        obs, reward, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(mask))))
        total += reward
        steps += 1
        assert truncated is False and info["step"] == steps
        if terminated:
            break
    assert total == pytest.approx(env.ratio) and info["ratio"] == env.ratio
    assert obs["block"].tolist() == [0, 0, 0] and info["action_mask"].sum() == 0
    # The heightmap agrees with the placements.
    h = np.zeros((10, 10), dtype=np.uint8)
    for x, y, z, dx, dy, dz, _, _ in env.placements:
        assert h[x:x + dx, y:y + dy].max() == z
        h[x:x + dx, y:y + dy] = z + dz
    assert (obs["heightmap"] == h).all()
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(0)


def test_without_the_mask_in_info_the_episode_is_the_same(cut2):
    # action_mask=False: no mask in info, the episode's end found by the first feasible placement;
    # env.action_mask still gives the mask on request. Stepped beside a default env, nothing differs.
    rng = np.random.default_rng(5)
    for seq in cut2[:20]:
        full = grevit.PackingEnv(items=seq)
        lean = grevit.PackingEnv(items=seq, action_mask=False)
        _, info_full = full.reset(seed=0)
        _, info_lean = lean.reset(seed=0)
        assert "action_mask" not in info_lean and not lean.mask_in_info and full.mask_in_info
        while True:
            mask = info_full["action_mask"]
            if rng.random() < 0.5:  # read the lean env's mask at some steps only
                assert (lean.action_mask == mask).all()
            infeasible = np.flatnonzero(mask == 0)
            with pytest.raises(ValueError, match="not feasible"):
                lean.step(int(infeasible[0]))
            a = int(rng.choice(np.flatnonzero(mask)))
            o1, r1, t1, _, info_full = full.step(a)
            o2, r2, t2, _, info_lean = lean.step(a)
            assert (r1, t1, info_full["ratio"]) == (r2, t2, info_lean["ratio"])
            assert (o1["heightmap"] == o2["heightmap"]).all() and (o1["block"] == o2["block"]).all()
            if t1:
                break
        assert lean.placements == full.placements and lean.action_mask.sum() == 0


def test_heightmap_is_a_live_read_only_view_that_keeps_its_storage_alive(cut2):
    env = grevit.PackingEnv(items=cut2)
    obs, info = env.reset(seed=0)
    hm = obs["heightmap"]
    assert not hm.flags.writeable and not hm.flags.owndata
    with pytest.raises(ValueError):
        hm[0, 0] = 1
    assert np.shares_memory(hm, env.heightmap)
    before = hm.copy()
    obs2, *_ = env.step(int(np.flatnonzero(info["action_mask"])[0]))
    assert obs2["heightmap"] is hm  # no copy: the same view, showing the new state
    assert (hm != before).any() and hm.sum() > 0
    kept, mask = hm, info["action_mask"]
    snapshot = kept.copy()
    del env, obs, obs2, info, hm
    gc.collect()
    assert (kept == snapshot).all() and mask.shape == (600,)  # the views hold the storage


def test_heuristics_place_as_grevit_eval(tmp_path, cut2):
    for name in ("hm-full", "ep", "cp"):
        assert played_placements(grevit.heuristic(name), cut2[:50]) == eval_placements(tmp_path, ["--policy", name], 50)


def test_planners_place_as_grevit_eval(tmp_path, cut2):
    model = grevit.load_model(MODEL)
    assert model.max_side == 10
    assert played_placements(grevit.greedy(model), cut2[:5]) == eval_placements(
        tmp_path, ["--policy", "grevit", "--model", MODEL], 5)
    assert played_placements(grevit.mcts_planner(model, lookahead=3, search="eager", expansions=8), cut2[:2]) == eval_placements(
        tmp_path, ["--policy", "grevit", "--model", MODEL, "--lookahead", "3", "--expansions", "8"], 2)
    assert played_placements(grevit.mcts_planner(model, lookahead=3), cut2[:2]) == eval_placements(
        tmp_path, ["--policy", "grevit", "--model", MODEL, "--lookahead", "3"], 2)
    assert played_placements(grevit.mcts_planner(model, lookahead=3, expansions=8), cut2[:2]) == eval_placements(
        tmp_path, ["--policy", "grevit", "--model", MODEL, "--lookahead", "3", "--expansions", "8"], 2)
    with pytest.raises(ValueError, match="--lazy-nodes sets the lazy search"):
        grevit.mcts_planner(model, lookahead=3, search="eager", nodes=10)
    assert played_placements(grevit.rollout_planner(MODEL, futures=4, lookahead=3, top_actions=8), cut2[:2]) == \
        eval_placements(tmp_path, ["--policy", "grevit", "--model", MODEL, "--futures", "4", "--lookahead", "3",
                                   "--top-actions", "8"], 2)
    env = grevit.PackingEnv(items=cut2)
    env.reset(seed=0)
    q = model.q_values(env)
    assert q.shape == (600,) and np.isfinite(q[env.action_mask == 1]).all()
    assert grevit.greedy(model).act(env) == int(np.argmax(np.where(env.action_mask == 1, q, -np.inf)))


def test_a_policy_catches_up_with_placements_it_did_not_choose(cut2):
    # EP keeps a list of extreme points updated by every placement: acting after three placements
    # chosen elsewhere must equal acting after observing them one by one.
    seq = cut2[4]
    first = grevit.PackingEnv(items=seq)
    first.reset()
    follower = grevit.heuristic("ep")
    other = grevit.heuristic("hm-full")
    for _ in range(3):
        a = other.act(first)
        follower.act(first)  # observes each placement as it happens
        first.step(a)
    late = grevit.heuristic("ep")
    assert late.act(first) == follower.act(first)


def test_vector_env_steps_like_single_envs():
    n, seed = 6, 42
    venv = grevit.VectorPackingEnv(n, items="random", seed=seed)
    obs, info = venv.reset()
    singles = [grevit.PackingEnv(items="random", seed=grevit.sequence_seed(seed, i)) for i in range(n)]
    for e in singles:
        e.reset()
    ended = 0
    for _ in range(60):
        actions = np.array([int(np.flatnonzero(m)[-1]) for m in info["action_mask"]])
        obs, rewards, terminated, truncated, info = venv.step(actions)
        for i, e in enumerate(singles):
            _, r, term, _, _ = e.step(int(actions[i]))
            assert rewards[i] == r and terminated[i] == term
            if term:
                assert info["final_ratio"][i] == e.ratio
                e.reset()
                ended += 1
            else:
                assert np.isnan(info["final_ratio"][i])
            assert (obs["heightmap"][i] == e.heightmap).all()
            assert (info["action_mask"][i] == e.action_mask).all()
    assert ended > 0 and obs["heightmap"].shape == (n, 10, 10)
    with pytest.raises(ValueError, match="expected 6 actions"):
        venv.step(np.zeros(5, dtype=np.int64))


def test_bad_input_is_refused_with_a_message():
    with pytest.raises(ValueError, match="bin"):
        grevit.PackingEnv(bin=(0, 10, 10))
    with pytest.raises(ValueError, match="orientations"):
        grevit.PackingEnv(orientations=3)
    with pytest.raises(ValueError, match="items 'boxes'"):
        grevit.PackingEnv(items="boxes")
    with pytest.raises(ValueError, match=r"items\[1\]: block \(11, 1, 1\) fits"):
        grevit.PackingEnv(items=[(2, 2, 2), (11, 1, 1)])
    with pytest.raises(ValueError, match="three integers"):
        grevit.PackingEnv(items=[(2, 2, 2), "box"])
    with pytest.raises(RuntimeError, match="reset"):
        grevit.PackingEnv().step(0)
    with pytest.raises(ValueError, match="unknown policy"):
        grevit.policy("best")
    with pytest.raises(ValueError, match="--model"):
        grevit.policy("grevit")
    with pytest.raises(ValueError, match="--futures"):
        grevit.rollout_planner(MODEL, futures=-1)
    with pytest.raises(ValueError, match="unknown flag --speed"):
        grevit.policy("grevit", model=MODEL, speed=3)
    with pytest.raises(ValueError, match="/no/such"):
        grevit.load_model("/no/such.safetensors")
    with pytest.raises(ValueError):
        grevit.read_sequences("/no/such.csv")


def test_step_and_placement_action_take_integers_by_position_or_name(cut2):
    env = grevit.PackingEnv(items=cut2, action_mask=False)
    env.reset(seed=0)
    first = env.sequence[0]
    assert env.placement_action(0, 0, *first) == env.placement_action(x=0, y=0, dx=first[0], dy=first[1], dz=first[2])
    assert env.placement_action(0, 0, np.int64(first[0]), first[1], first[2]) == env.placement_action(0, 0, *first)
    assert env.placement_action(-1, 0, *first) == -1 and env.placement_action(0, 0, 99, 1, 1) == -1
    action = env.placement_action(0, 0, *first)
    obs, reward, terminated, truncated, info = env.step(action=np.int32(action))
    assert reward > 0 and not terminated and truncated is False and info["step"] == 1
    assert obs["heightmap"][0, 0] == first[2]
    with pytest.raises(TypeError, match="must be an integer, not float"):
        env.step(1.0)
    with pytest.raises(TypeError, match="must be an integer, not bool"):
        env.step(True)
    with pytest.raises(TypeError, match="missing argument 'action'"):
        env.step()
    with pytest.raises(TypeError, match="takes 1 arguments, 2 given"):
        env.step(1, 2)
    with pytest.raises(TypeError, match="unexpected keyword argument 'act'"):
        env.step(act=1)
    with pytest.raises(TypeError, match="multiple values for argument 'action'"):
        env.step(1, action=1)
    with pytest.raises(ValueError, match="outside 0..599"):
        env.step(600)
    with pytest.raises(ValueError, match="outside 0..599"):
        env.step(-1)
    with pytest.raises(ValueError, match="'action' is out of range"):
        env.step(1 << 70)
    with pytest.raises(TypeError, match="missing argument 'dz'"):
        env.placement_action(0, 0, 1, 1)
    # A refused step changes nothing: the episode goes on from where it was.
    assert env.observation["heightmap"][0, 0] == first[2] and env.placements[0][7] == action

    class Sub(grevit.PackingEnv):
        def __init__(self):
            pass  # never calls super().__init__: pybind11 refuses the object, so step never sees it

    with pytest.raises(TypeError, match="must be called when overriding __init__"):
        Sub().step(0)

    # grevit.PackingEnv has descriptors of its own (CPython specialises a method-descriptor call
    # only for exactly the descriptor's class); a subclass of it steps through them as well.
    assert "step" in vars(grevit.PackingEnv) and "placement_action" in vars(grevit.PackingEnv)
    with pytest.raises(ValueError, match="expected a subclass of PackingEnv"):
        grevit._grevit._add_fast_methods(dict)

    class Counted(grevit.PackingEnv):
        pass

    sub, plain = Counted(items=cut2, action_mask=False), grevit.PackingEnv(items=cut2, action_mask=False)
    sub.reset(seed=0)
    plain.reset(seed=0)
    hm = grevit.policy("hm-full")
    while not plain.done:
        a = hm.act(plain)
        sub.step(a)
        plain.step(a)
    assert sub.placements == plain.placements and sub.ratio == plain.ratio
    # Actions past CPython's small ints (kept by the environment) are plain ints of the right value.
    sub.reset(seed=0)
    a, b, c = sub.sequence[0]
    orientations = [(a, b, c), (b, a, c), (a, c, b), (c, a, b), (b, c, a), (c, b, a)]  # o0 .. o5
    for _ in range(2):  # made, then kept
        actions = [sub.placement_action(9, 9, *d) for d in orientations]
        assert max(actions) > 256 and all(type(x) is int for x in actions)
        for d, action in zip(orientations, actions):
            o, cell = divmod(action, 100)
            assert cell == 99 and orientations[o] == d  # the first orientation with these extents


def test_the_example_prints_grevit_evals_ratios():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([sys.executable, os.path.join(SOURCE, "examples", "python", "pack_cut2.py"), "--count", "40"],
                         check=True, capture_output=True, text=True, env=env).stdout
    ref = subprocess.run([GREVIT, "eval", "--policy", "hm,hm-full,grevit", "--model", MODEL, "--sequences", CUT2,
                          "--bin", "10,10,10", "--count", "40"], check=True, capture_output=True, text=True).stdout
    ratios = lambda text: re.findall(r"^\| (\S+) \| ([0-9.]+ ± [0-9.]+) \| 40 \|", text, re.M)
    assert ratios(out) == ratios(ref) and len(ratios(ref)) == 3


def test_replaying_placements_through_step_reproduces_them(tmp_path, cut2):
    sys.path.insert(0, os.path.join(SOURCE, "bench"))
    import python_replay

    pl = tmp_path / "hm.csv"
    subprocess.run([GREVIT, "eval", "--policy", "hm-full", "--sequences", CUT2, "--bin", "10,10,10", "--placements",
                    str(pl)], check=True, stdout=subprocess.DEVNULL)
    ratios = python_replay.replay(cut2, python_replay.read_placements(str(pl)))
    env = grevit.PackingEnv(items=cut2)
    hm = grevit.heuristic("hm-full")
    env.reset(seed=0)
    for s in range(3):
        if s:
            env.reset()
        while not env.done:
            env.step(hm.act(env))
        assert env.ratio == ratios[s]


class Clears:
    """An integer whose __index__ empties a list: a conversion that runs it changes what it reads."""

    def __init__(self, victim, value=1):
        self.victim, self.value = victim, value

    def __index__(self):
        self.victim.clear()
        return self.value


def test_a_list_changed_while_it_is_read_is_refused_or_read_as_passed():
    # A sequence whose second block clears it (tuples made here, freed with the list's storage):
    # `items` itself is read from a copy, a sequence inside it or options['sequence'] is refused.
    seq = [(2, 2, 2)] + [(1, 1, k % 3 + 1) for k in range(300)]
    seq.insert(1, [1, Clears(seq), 1])
    expected = [(2, 2, 2), (1, 1, 1)] + [(1, 1, k % 3 + 1) for k in range(300)]
    env = grevit.PackingEnv(items=seq)
    env.reset()
    assert seq == [] and env.sequence == expected
    inner = [(1, 1, 1)] + [(1, 1, k % 3 + 1) for k in range(300)]
    inner.insert(1, [1, Clears(inner), 1])
    with pytest.raises(ValueError, match=r"^items\[1\]: changed while it was read \(302 blocks, then 0\)"):
        grevit.PackingEnv(items=[[(2, 2, 2)], inner])
    env = grevit.PackingEnv()
    seq = [(2, 2, 2), [1, Clears(None), 1]] + [(1, 1, k % 3 + 1) for k in range(300)]
    seq[1][1].victim = seq
    with pytest.raises(ValueError, match=r"^options\['sequence'\]: changed while it was read"):
        env.reset(options={"sequence": seq})
    # The list of sequences is read as it was passed, whatever a block does to it.
    outer = [[(2, 2, 2)], [(3, 3, 3), [1, Clears(None), 1]], [(4, 4, 4)]]
    outer[1][1][1].victim = outer
    env = grevit.PackingEnv(items=outer)
    played = []
    for k in range(3):
        env.reset(seed=0) if k == 0 else env.reset()
        played.append(env.sequence)
    assert outer == [] and played == [[(2, 2, 2)], [(3, 3, 3), (1, 1, 1)], [(4, 4, 4)]]
    # VectorPackingEnv.step reads a copy of its actions; write_sequences refuses a changed list.
    venv = grevit.VectorPackingEnv(2)
    _, info = venv.reset()
    actions = [int(np.flatnonzero(m)[0]) for m in info["action_mask"]]
    actions[1] = Clears(actions, actions[1])
    venv.step(actions)
    assert actions == []
    rows = [[(1, 1, 1)] * 50]
    rows[0].insert(1, (1, Clears(rows[0]), 1))
    with pytest.raises((ValueError, TypeError, IndexError, RuntimeError)):
        grevit.write_sequences("/dev/null", rows)


def test_a_class_with_both_environments_as_bases_steps_the_right_one():
    class Both(grevit._grevit.VectorPackingEnv, grevit._grevit.PackingEnv):
        def __init__(self):
            grevit._grevit.VectorPackingEnv.__init__(self, 2, (10, 10, 10), 6, "random", 0)
            grevit._grevit.PackingEnv.__init__(self, (10, 10, 10), 6, [(2, 2, 2), (3, 3, 3)], 0, True)

    both = Both()
    grevit._grevit.PackingEnv.reset(both)
    first = grevit._grevit.PackingEnv.placement_action(both, 0, 0, 2, 2, 2)
    _, reward, terminated, _, _ = grevit._grevit.PackingEnv.step(both, first)
    assert reward == pytest.approx(0.008) and not terminated
    assert grevit._grevit.PackingEnv.placements.fget(both)[0][:6] == [0, 0, 0, 2, 2, 2]
    obs, _ = grevit._grevit.VectorPackingEnv.reset(both)
    assert obs["heightmap"].shape == (2, 10, 10) and both.num_envs == 2


def test_an_instance_made_by_new_alone_is_refused_by_every_method():
    message = "the object was not initialised"
    env = grevit._grevit.PackingEnv.__new__(grevit._grevit.PackingEnv)
    for name in ("heightmap", "action_mask", "mask_in_info", "observation", "bin", "orientations", "num_actions",
                 "done", "ratio", "items", "sequence", "placements"):
        with pytest.raises(TypeError, match="PackingEnv: " + message):
            getattr(env, name)
    for call in (env.reset, lambda: env.step(0), lambda: env.placement_action(0, 0, 1, 1, 1),
                 lambda: grevit.heuristic("hm").act(env), lambda: grevit.load_model(MODEL).q_values(env)):
        with pytest.raises(TypeError, match="PackingEnv: " + message):
            call()
    venv = grevit._grevit.VectorPackingEnv.__new__(grevit._grevit.VectorPackingEnv)
    for call in (venv.reset, lambda: venv.step([0]), lambda: venv.num_envs, lambda: venv.bin, lambda: venv.orientations,
                 lambda: venv.num_actions, lambda: venv.ratios):
        with pytest.raises(TypeError, match="VectorPackingEnv: " + message):
            call()
    policy = grevit.Policy.__new__(grevit.Policy)
    real = grevit.PackingEnv()
    real.reset()
    for call in (lambda: policy.act(real), lambda: policy.name, lambda: policy.lookahead):
        with pytest.raises(TypeError, match="Policy: " + message):
            call()
    model = grevit.Model.__new__(grevit.Model)
    for call in (lambda: model.max_side, lambda: model.q_values(real), lambda: grevit.greedy(model)):
        with pytest.raises(TypeError, match="Model: " + message):
            call()
    with pytest.raises(TypeError, match="Policy.act: env: expected a PackingEnv, got VectorPackingEnv"):
        grevit.heuristic("hm").act(grevit.VectorPackingEnv(1))
    with pytest.raises(TypeError, match="expected a PackingEnv, got int"):
        grevit._grevit.PackingEnv.reset(5)


def test_a_policy_knows_a_new_environment_where_a_freed_one_was(cut2):
    # EP keeps its extreme points from one placement to the next: after acting in one environment,
    # acting in a new one must start afresh, even where the new environment's C++ core has the
    # address of the freed one (same episode count, same size: the allocator reuses it).
    for k in range(40):
        ep = grevit.heuristic("ep")
        old = grevit.PackingEnv(items=cut2[k], action_mask=False)
        old.reset()
        for _ in range(4):
            old.step(ep.act(old))
        del old
        gc.collect()
        new = grevit.PackingEnv(items=cut2[100 + k], action_mask=False)
        new.reset()
        assert ep.act(new) == grevit.heuristic("ep").act(new), k


def test_vector_env_step_refuses_actions_that_are_not_integers():
    venv = grevit.VectorPackingEnv(4, seed=1)
    _, info = venv.reset()
    good = np.array([int(np.flatnonzero(m)[0]) for m in info["action_mask"]])
    with pytest.raises(TypeError, match=r"actions\[0\] must be an integer, not float64"):
        venv.step(good.astype(np.float64))
    with pytest.raises(TypeError, match=r"actions\[0\] must be an integer, not bool"):
        venv.step(np.ones(4, dtype=bool))
    for i, bad, kind in ((2, float("nan"), "float"), (1, float(good[1]), "float"), (3, True, "bool"), (0, "1", "str"),
                         (2, np.float32(good[2]), "numpy.float32")):
        actions = [int(a) for a in good]
        actions[i] = bad
        with pytest.raises(TypeError, match=r"actions\[%d\] must be an integer, not %s$" % (i, kind)):
            venv.step(actions)
    with pytest.raises(ValueError, match=r"actions\[1\] is out of range"):
        venv.step([0, 1 << 70, 0, 0])
    with pytest.raises(ValueError, match="expected 4 actions, got 3"):
        venv.step([0, 0, 0])
    with pytest.raises(ValueError, match=r"expected 4 actions, got shape \[2, 2\]"):
        venv.step(good.reshape(2, 2))
    with pytest.raises(TypeError, match="expected an array or a sequence of 4 integer actions, got int"):
        venv.step(3)
    # Nothing refused changed anything; integers of any width, numpy's or Python's, step.
    assert venv.ratios == [0.0] * 4
    venv.step(good.astype(np.uint16))
    _, _, _, _, info = venv.step([np.int64(np.flatnonzero(m)[0]) for m in info["action_mask"]])
    assert all(r > 0 for r in venv.ratios)


def run_in_threads(*loops, seconds=20):
    """Runs each loop(stop) in a thread of its own until all return or `seconds` pass; re-raises
    the first exception a thread raised."""
    import threading

    stop = threading.Event()
    errors = []

    def run(loop):
        try:
            loop(stop)
        except BaseException as e:  # noqa: B902 - any failure of a thread fails the test
            errors.append(e)
            stop.set()

    threads = [threading.Thread(target=run, args=(loop,)) for loop in loops]
    for t in threads:
        t.start()
    for t in threads:
        t.join(seconds)
    stop.set()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


TWO_THREADS = "used from two threads at once"


def test_two_threads_stepping_one_vector_env_are_refused_not_corrupting_it():
    venv = grevit.VectorPackingEnv(256, seed=3)
    _, info = venv.reset()
    refused = [0, 0]

    def stepper(k):
        def loop(stop):
            for _ in range(2000):
                if stop.is_set() or min(refused) > 0:
                    return
                actions = np.argmax(info["action_mask"], axis=1)  # may be read mid-step: then refused as infeasible
                try:
                    venv.step(actions)
                except RuntimeError as e:
                    assert TWO_THREADS in str(e) and "VectorPackingEnv.step is running" in str(e)
                    refused[k] += 1
                except ValueError as e:
                    assert "not feasible" in str(e)
        return loop

    run_in_threads(stepper(0), stepper(1))
    assert min(refused) > 0
    _, info = venv.reset(seed=3)
    single = grevit.PackingEnv(items="random", seed=grevit.sequence_seed(3, 0))
    single.reset()
    assert (info["action_mask"][0] == single.action_mask).all()


def test_one_planner_shared_by_two_threads_is_refused_to_the_second():
    planner = grevit.rollout_planner(MODEL, futures=4, lookahead=2, top_actions=8)
    refused = [0, 0]

    def actor(k):
        def loop(stop):
            env = grevit.PackingEnv(items="cut2", seed=k, action_mask=False)
            env.reset()
            while not stop.is_set() and sum(refused) == 0:
                try:
                    a = planner.act(env)
                except RuntimeError as e:
                    assert TWO_THREADS in str(e) and "this policy is deciding" in str(e)
                    refused[k] += 1
                    continue
                if a < 0:
                    env.reset()
                else:
                    env.step(a)
                    if env.done:
                        env.reset()
        return loop

    run_in_threads(actor(0), actor(1))
    assert sum(refused) > 0


def test_stepping_an_env_a_policy_reads_in_another_thread_is_refused(cut2):
    planner = grevit.rollout_planner(MODEL, futures=4, lookahead=2, top_actions=8)
    env = grevit.PackingEnv(items=cut2, action_mask=False)
    env.reset(seed=0)
    hm = grevit.heuristic("hm-full")
    refused = [0]

    def reader(stop):
        while not stop.is_set() and refused[0] == 0:
            try:
                planner.act(env)
            except RuntimeError as e:  # the stepper ended the episode (or has not started the next)
                assert "episode is over" in str(e) or TWO_THREADS in str(e)

    def stepper(stop):
        for _ in range(100000):
            if stop.is_set() or refused[0]:
                return
            try:
                if env.done:
                    env.reset()
                else:
                    env.step(hm.act(env))  # hm reads the env too: readers may share it
            except RuntimeError as e:
                assert TWO_THREADS in str(e) and "reading this environment" in str(e)
                refused[0] += 1

    run_in_threads(reader, stepper)
    assert refused[0] > 0
    h = np.zeros((10, 10), dtype=np.uint8)  # the env is whole: its heightmap agrees with its placements
    for x, y, z, dx, dy, dz, _, _ in env.placements:
        assert h[x:x + dx, y:y + dy].max() == z
        h[x:x + dx, y:y + dy] = z + dz
    assert (env.heightmap == h).all()


def test_stability_rules_and_densities_reach_python(tmp_path):
    # A lid on four corner posts: PCT's rule lets it stand, Zhao's does not (tests/bpp has the
    # rule itself; here the choice must reach the environment and its mask).
    posts = [(1, 1, 2)] * 4 + [(5, 5, 1)]
    actions = []
    for rule in ("pct", "zhao", "none"):
        env = grevit.PackingEnv(bin=(10, 10, 10), orientations=2, items=posts, stability=rule)
        assert env.stability == rule
        env.reset()
        for x, y in ((0, 0), (4, 0), (0, 4), (4, 4)):
            env.step(env.placement_action(x, y, 1, 1, 2))
        lid = env.placement_action(0, 0, 5, 5, 1)
        actions.append(bool(env.action_mask[lid]))
    assert actions == [True, False, True]
    with pytest.raises(ValueError, match="stability rule 'tipsy'"):
        grevit.PackingEnv(stability="tipsy")
    venv = grevit.VectorPackingEnv(2, bin=(6, 6, 6), items=[(1, 1, 1)], stability="none")
    assert venv.stability == "none"
    # Densities travel as a fourth value, through a file and back.
    seqs = [[(1, 2, 3, 0.25), (2, 2, 2)], [(1, 1, 1, 0.5)]]
    path = str(tmp_path / "d.csv")
    grevit.write_sequences(path, seqs)
    assert open(path).readline().strip() == "sequence,x,y,z,density"
    assert grevit.read_sequences(path) == [[(1, 2, 3, 0.25), (2, 2, 2)], [(1, 1, 1, 0.5)]]
    with pytest.raises(ValueError, match="density"):
        grevit.PackingEnv(items=[(1, 1, 1, -2.0)])
    heavy = grevit.PackingEnv(bin=(6, 2, 10), orientations=2, stability="pct",
                              items=[(2, 2, 1), (3, 2, 1), (1, 2, 3, 1.0)])
    heavy.reset()
    heavy.step(heavy.placement_action(0, 0, 2, 2, 1))
    heavy.step(heavy.placement_action(0, 0, 3, 2, 1))
    assert not heavy.action_mask[heavy.placement_action(2, 0, 1, 2, 3)]  # it would tip the plank under it
    light = grevit.PackingEnv(bin=(6, 2, 10), orientations=2, stability="pct",
                              items=[(2, 2, 1), (3, 2, 1), (1, 2, 3, 0.5)])
    light.reset()
    light.step(light.placement_action(0, 0, 2, 2, 1))
    light.step(light.placement_action(0, 0, 3, 2, 1))
    assert light.action_mask[light.placement_action(2, 0, 1, 2, 3)]


def test_millimetre_bins_and_boxes_round_the_bin_down_and_the_boxes_up():
    assert grevit.millimetre_bin((1200, 800, 1500), 25) == (48, 32, 60)
    assert grevit.millimetre_bin((1224.9, 800, 1500), 25) == (48, 32, 60)  # inside the real bin
    assert grevit.millimetre_bin((0.3, 0.3, 0.3), 0.1) == (3, 3, 3)  # 0.3 / 0.1 is 2.9999999999999996
    assert grevit.millimetre_box((25, 25.01, 49.9), 25) == (1, 2, 2)  # never rounded down
    for bin_mm, resolution, said in [
        ((2600, 800, 1500), 25, ["'bin_mm[0]' 2600 mm", "104 cells", "kMaxBinSide", "at least 26 mm per cell"]),
        ((1200, 800, 6400), 25, ["'bin_mm[2]'", "kMaxBinHeight"]),
        ((1200, -1, 1500), 25, ["'bin_mm[1]' -1", "positive number of millimetres"]),
        ((1200, 800, 1500), 0, ["'resolution_mm' 0"]),
        ((1200, 800, 1500), float("nan"), ["'resolution_mm' nan"]),
        ((10, 800, 1500), 25, ["'bin_mm[0]' 10 mm holds no whole cell"]),
    ]:
        with pytest.raises(ValueError) as e:
            grevit.millimetre_bin(bin_mm, resolution)
        for s in said:
            assert s in str(e.value), (bin_mm, resolution, str(e.value))
    with pytest.raises(ValueError, match=r"'box_mm\[2\]' 0"):
        grevit.millimetre_box((10, 10, 0), 25)
    with pytest.raises(ValueError, match=r"fits the empty 48x32x60 cell bin in none of its 2 orientations"):
        grevit.millimetre_box((1300, 100, 100), 25, bin=(48, 32, 60), orientations=2)
    assert grevit.millimetre_box((1300, 100, 100), 25, bin=(48, 32, 60), orientations=6) == (52, 4, 4)


def test_pack_millimetres_plays_the_cells_and_answers_in_millimetres(cut2):
    # Each CUT-2 side as millimetres a little short of whole 25 mm cells: rounded up, the same
    # blocks; the bin 260 x 250 x 251 mm is 10 x 10 x 10 cells. The placements are hm-full's on the
    # cells, times 25.
    for seq in cut2[:5]:
        boxes = [(b[0] * 25 - 3.5, b[1] * 25 - 3.5, b[2] * 25 - 3.5) for b in seq]
        packed = grevit.pack_millimetres((260, 250, 251), boxes, 25, policy="hm-full")
        env = grevit.PackingEnv(items=[seq])
        env.reset(seed=0)
        hm = grevit.policy("hm-full")
        while not env.done:
            env.step(hm.act(env))
        assert packed["bin_cells"] == (10, 10, 10)
        assert packed["ratio"] == env.ratio
        assert len(packed["placements"]) == len(env.placements)
        volume = 0.0
        for p, (x, y, z, dx, dy, dz, o, _a) in zip(packed["placements"], env.placements):
            assert (p["x"], p["y"], p["z"]) == (x * 25.0, y * 25.0, z * 25.0)
            assert p["extents"] == (dx * 25.0, dy * 25.0, dz * 25.0)
            assert p["cells"] == {"x": x, "y": y, "z": z, "extents": (dx, dy, dz)}
            assert p["orientation"] == o
            volume += p["box"][0] * p["box"][1] * p["box"][2]
            # The box lies inside the cells it was given, and they inside the real bin.
            assert all(s <= e for s, e in zip(sorted(p["box"]), sorted(p["extents"])))
            assert p["x"] + p["extents"][0] <= 260 and p["y"] + p["extents"][1] <= 250 and p["z"] + p["extents"][2] <= 251
        assert packed["ratio_mm"] == pytest.approx(volume / (260 * 250 * 251))
    with pytest.raises(ValueError, match=r"'boxes_mm\[1\]\[0\]' -3"):
        grevit.pack_millimetres((260, 250, 251), [(25, 25, 25), (-3, 25, 25)], 25)
    with pytest.raises(ValueError, match=r"'boxes_mm\[0\]'.*fits the empty 10x10x10 cell bin in none"):
        grevit.pack_millimetres((260, 250, 251), [(300, 25, 25)], 25)
    assert grevit.pack_millimetres((260, 250, 251), [], 25)["placements"] == []
