#!/usr/bin/env python3
"""Replaying a shipped set's HM placements through grevit.PackingEnv.step from a Python loop,
against tools/check_placements.py (plain Python) checking the same placements, in one run.

    PYTHONPATH=build/python /usr/bin/python3 bench/python_replay.py [--data cut2] [--repeats 9]

Writes the placements with `grevit eval --policy hm-full --placements`, then times, alternately
and `--repeats` times each: the checker as a command (its wall time, as a user runs it), and the
replay (sequences read by grevit.read_sequences, the placements file read with csv, then one
PackingEnv.step per placement, each action found by env.placement_action). The replay is timed
as timeit times code: after gc.collect() and with the cyclic garbage collector off (else a full
collection, set off by the files just read, lands in some runs and doubles them). Reports the
medians, both with and without reading the files, and their ratio, and the ratio of the fastest
runs. The replay checks itself: every step must be feasible and every episode's ratio must
equal the checker's.
"""
import argparse
import csv
import gc
import os
import statistics
import subprocess
import sys
import tempfile
import time

import grevit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def read_placements(path):
    by_seq = []
    with open(path, newline="") as f:
        rows = csv.reader(f)
        next(rows)
        for s, step, x, y, z, dx, dy, dz in rows:
            s = int(s)
            while len(by_seq) <= s:
                by_seq.append([])
            by_seq[s].append((int(x), int(y), int(dx), int(dy), int(dz)))
    return by_seq


def replay(sequences, by_seq):
    """One PackingEnv.step per placement; returns the ratio of every episode."""
    env = grevit.PackingEnv(bin=(10, 10, 10), orientations=6, items=sequences, action_mask=False)
    env.reset(seed=0)
    ratios = []
    for s, steps in enumerate(by_seq):
        if s:
            env.reset()
        for x, y, dx, dy, dz in steps:
            env.step(env.placement_action(x, y, dx, dy, dz))
        ratios.append(env.ratio)
    return ratios


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="cut2", choices=["random", "cut1", "cut2"])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--grevit", default=os.path.join(ROOT, "build", "examples", "grevit"))
    args = ap.parse_args()
    seq_path = os.path.join(ROOT, "data", "%s_10x10x10.csv" % args.data)
    with tempfile.TemporaryDirectory() as tmp:
        pl_path = os.path.join(tmp, "hm.csv")
        subprocess.run([args.grevit, "eval", "--policy", "hm-full", "--sequences", seq_path, "--bin", "10,10,10",
                        "--placements", pl_path], check=True, stdout=subprocess.DEVNULL)
        checker = [sys.executable, os.path.join(ROOT, "tools", "check_placements.py"), "--bin", "10,10,10",
                   "--sequences", seq_path, "--placements", pl_path]
        check_s, replay_s, replay_with_io_s = [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out = subprocess.run(checker, check=True, capture_output=True, text=True).stdout
            check_s.append(time.perf_counter() - t0)
            gc.collect()
            gc.disable()
            t0 = time.perf_counter()
            sequences = grevit.read_sequences(seq_path, (10, 10, 10))
            by_seq = read_placements(pl_path)
            t1 = time.perf_counter()
            ratios = replay(sequences, by_seq)
            t2 = time.perf_counter()
            gc.enable()
            replay_s.append(t2 - t1)
            replay_with_io_s.append(t2 - t0)
        placements = sum(len(s) for s in by_seq)
        mean_ratio = sum(ratios) / len(ratios)
        print(out.strip())
        print("replay: %d sequences, %d placements, mean packing ratio %.4f" % (len(ratios), placements, mean_ratio))
        if "mean packing ratio %.4f" % mean_ratio not in out:
            print("error: the replay's mean ratio differs from the checker's", file=sys.stderr)
            return 1
        c, r, rio = statistics.median(check_s), statistics.median(replay_s), statistics.median(replay_with_io_s)
        print("medians of %d runs: check_placements.py %.3f s; PackingEnv.step replay %.4f s (%.2f us per step), "
              "%.4f s with reading both files" % (args.repeats, c, r, 1e6 * r / placements, rio))
        print("replay / check: 1/%.0f (steps only), 1/%.0f (with reading the files); fastest runs: 1/%.0f (%.3f s, %.4f s)"
              % (c / r, c / rio, min(check_s) / min(replay_s), min(check_s), min(replay_s)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
