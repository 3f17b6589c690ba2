#!/usr/bin/env python3
"""Packs the shipped CUT-2 test set (data/cut2_10x10x10.csv) from Python with HM and with the
shipped GREViT model, through grevit.PackingEnv, and prints the mean packing ratios, which are
those `grevit eval` prints for the same policies:

    PYTHONPATH=build/python /usr/bin/python3 examples/python/pack_cut2.py [--count N]
    build/examples/grevit eval --policy hm,hm-full,grevit --model models/grevit-bin10.safetensors \
        --data cut2 --bin 10,10,10 [--count N]
"""
import argparse
import math
import os
import time

import grevit

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def pack(policy, sequences):
    """Plays every sequence with the policy; returns the packing ratio of each."""
    env = grevit.PackingEnv(bin=(10, 10, 10), orientations=6, items=sequences)
    obs, info = env.reset(seed=0)
    ratios = []
    for _ in sequences:
        total = 0.0
        while True:
            action = policy.act(env)
            if action < 0:  # the policy closes the bin (CP, EP, EMS can)
                break
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            if terminated or truncated:
                break
        ratios.append(total)
        env.reset()
    return ratios


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=0, help="only the first N sequences (default: all 500)")
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "grevit-bin10.safetensors"))
    args = ap.parse_args()
    sequences = grevit.read_sequences(os.path.join(ROOT, "data", "cut2_10x10x10.csv"), (10, 10, 10))
    if args.count > 0:
        sequences = sequences[: args.count]
    model = grevit.load_model(args.model)
    print("| policy | CUT-2 | sequences | time (s) |")
    print("|---|---|---|---|")
    for name, policy in (("hm", grevit.heuristic("hm")), ("hm-full", grevit.heuristic("hm-full")),
                         ("grevit", grevit.greedy(model))):
        t0 = time.perf_counter()
        ratios = pack(policy, sequences)
        mean = sum(ratios) / len(ratios)
        std = math.sqrt(sum((r - mean) ** 2 for r in ratios) / len(ratios))
        print("| %s | %.3f ± %.3f | %d | %.3f |" % (name, mean, std, len(ratios), time.perf_counter() - t0))


if __name__ == "__main__":
    main()
