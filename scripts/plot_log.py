#!/usr/bin/python3
"""Plots a `grevit train` log.csv: the validation ratio (and the critic's own forecast of it,
validation_q0, where logged) with a reference level (e.g. hm-full on the validation sequences)
drawn, and the losses (critic, and actor where the log has one that is not all zero), each
against environment steps (left) and against wall time (right).

    /usr/bin/python3 scripts/plot_log.py LOG.csv OUT.png [--reference 0.624] [--label hm-full]
        [--title TEXT]

Needs matplotlib (Debian python3-matplotlib). Rows without a validation yet are skipped in the
validation panels; a log that does not have the columns `step`, `elapsed_s`,
`validation_ratio` and `critic_loss` is refused with a message naming the missing one.
"""
import argparse
import csv
import math
import sys


def read_log(path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        sys.exit(f"plot_log.py: cannot read {path}: {e.strerror}")
    if not rows:
        sys.exit(f"plot_log.py: {path}: no rows after the header")
    for column in ("step", "elapsed_s", "validation_ratio", "critic_loss"):
        if column not in rows[0]:
            sys.exit(f"plot_log.py: {path}: no column '{column}' (is it a grevit train log.csv?)")

    def number(row, key, line):
        text = row.get(key, "")
        try:
            return float(text) if text not in ("", None) else math.nan
        except ValueError:
            sys.exit(f"plot_log.py: {path}, line {line}: {key} = '{text}' is not a number")

    out = []
    for i, row in enumerate(rows, start=2):
        out.append({k: number(row, k, i) for k in ("step", "elapsed_s", "validation_ratio", "critic_loss",
                                                    "actor_loss", "validation_q0")})
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log")
    ap.add_argument("out")
    ap.add_argument("--reference", type=float, help="a ratio level to draw (e.g. hm-full on the validation set)")
    ap.add_argument("--label", default="hm-full", help="the reference level's name")
    ap.add_argument("--title", default=None)
    a = ap.parse_args()
    rows = read_log(a.log)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        sys.exit("plot_log.py: needs matplotlib (apt-get install python3-matplotlib)")

    val = [r for r in rows if not math.isnan(r["validation_ratio"])]
    # A validation shows in every row until the next one: keep the first row of each value.
    firsts = [r for i, r in enumerate(val) if i == 0 or r["validation_ratio"] != val[i - 1]["validation_ratio"]]
    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    axes_x = (("step", "environment steps", 1.0), ("elapsed_s", "wall time (hours)", 1 / 3600.0))
    for ax, (key, xlabel, scale) in zip(axes[0], axes_x):
        ax.plot([r[key] * scale for r in firsts], [r["validation_ratio"] for r in firsts], "o-",
                label="validation ratio (greedy critic)")
        q0 = [r for r in firsts if not math.isnan(r["validation_q0"])]
        if q0:
            ax.plot([r[key] * scale for r in q0], [r["validation_q0"] for r in q0], "s--", alpha=0.6,
                    label="critic's forecast (validation_q0)")
        if a.reference is not None:
            ax.axhline(a.reference, color="gray", linestyle=":", label=a.label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("packing ratio")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    critic = [r for r in rows if not math.isnan(r["critic_loss"]) and r["critic_loss"] > 0]
    actor = [r for r in rows if not math.isnan(r["actor_loss"])]
    has_actor = any(r["actor_loss"] != 0 for r in actor)
    for ax, (key, xlabel, scale) in zip(axes[1], axes_x):
        ax.plot([r[key] * scale for r in critic], [r["critic_loss"] for r in critic], color="C0", label="critic loss")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("critic loss (log scale)")
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        if has_actor:
            # The actor's loss is signed (it includes the entropy term): its own linear axis.
            twin = ax.twinx()
            twin.plot([r[key] * scale for r in actor], [r["actor_loss"] for r in actor], color="C3", alpha=0.7,
                      label="actor loss")
            twin.set_ylabel("actor loss")
            h2, l2 = twin.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
        ax.legend(handles, labels, loc="best", fontsize=8)
    fig.suptitle(a.title or a.log)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}: {len(rows)} log rows, {len(firsts)} validations")


if __name__ == "__main__":
    main()
