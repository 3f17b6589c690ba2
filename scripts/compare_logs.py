#!/usr/bin/python3
"""Plots several `grevit train` logs on one figure against environment steps: the training ratio
(the mean over the last 100 episodes of the acting policy) and the validation ratio (the greedy
critic on the validation sequences), e.g. one process against mpirun -np 2 of the same recipe.

    /usr/bin/python3 scripts/compare_logs.py OUT.png LOG.csv:LABEL [LOG.csv:LABEL ...]
        [--until STEPS] [--title TEXT]

Needs matplotlib (Debian python3-matplotlib). A log without the columns `step`, `train_ratio`
and `validation_ratio` is refused, naming the missing one.
"""
import argparse
import csv
import math
import sys


def read(path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        sys.exit(f"compare_logs.py: cannot read {path}: {e.strerror}")
    for column in ("step", "train_ratio", "validation_ratio"):
        if not rows or column not in rows[0]:
            sys.exit(f"compare_logs.py: {path}: no column '{column}' (is it a grevit train log.csv?)")
    out = []
    for line, row in enumerate(rows, start=2):
        try:
            out.append({k: float(row[k]) if row[k] not in ("", None) else math.nan
                        for k in ("step", "train_ratio", "validation_ratio")})
        except ValueError:
            sys.exit(f"compare_logs.py: {path}, line {line}: a value is not a number")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("logs", nargs="+", help="LOG.csv:LABEL")
    ap.add_argument("--until", type=float, default=math.inf, help="last step to plot")
    ap.add_argument("--title", default=None)
    a = ap.parse_args()
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        sys.exit("compare_logs.py: needs matplotlib (apt-get install python3-matplotlib)")
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 4.5))
    for spec in a.logs:
        path, _, label = spec.partition(":")
        rows = [r for r in read(path) if r["step"] <= a.until]
        left.plot([r["step"] for r in rows], [r["train_ratio"] for r in rows], label=label or path)
        val = [r for r in rows if not math.isnan(r["validation_ratio"])]
        firsts = [r for i, r in enumerate(val) if i == 0 or r["validation_ratio"] != val[i - 1]["validation_ratio"]]
        right.plot([r["step"] for r in firsts], [r["validation_ratio"] for r in firsts], "o-", label=label or path)
    for ax, what in ((left, "training ratio (last 100 episodes)"), (right, "validation ratio (greedy critic)")):
        ax.set_xlabel("environment steps")
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(a.title or "")
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
