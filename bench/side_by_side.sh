#!/usr/bin/env bash
# Runs the same Google Benchmark programs from two builds side by side, alternating them, and
# prints each benchmark's median real time in both and the ratio new / old.
#   bench/side_by_side.sh OLD_DIR NEW_DIR PROGRAM:FILTER [PROGRAM:FILTER ...]
# OLD_DIR / NEW_DIR hold the programs (e.g. a copy of an earlier build/bench and build/bench);
# FILTER is a --benchmark_filter regex. ROUNDS (default 3) alternations of MIN_TIME (default 0.5 s)
# each. Say in the report whether the machine was idle: a busy core changes both columns.
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 OLD_DIR NEW_DIR PROGRAM:FILTER..." >&2; exit 2; }
old=$1 new=$2
shift 2
rounds=${ROUNDS:-3} min_time=${MIN_TIME:-0.5}
out=$(mktemp -d)
for spec in "$@"; do
  program=${spec%%:*} filter=${spec#*:}
  for side in old new; do
    dir=$old; [ "$side" = new ] && dir=$new
    [ -x "$dir/$program" ] || { echo "$0: no program $dir/$program" >&2; exit 2; }
  done
  for round in $(seq "$rounds"); do
    for side in old new; do
      dir=$old; [ "$side" = new ] && dir=$new
      # JSON, not CSV: the CSV reporter aborts when benchmarks have different counters.
      n=$(ls "$out" | wc -l)
      "$dir/$program" --benchmark_filter="$filter" --benchmark_min_time="$min_time" \
        --benchmark_out="$out/$side.$n.json" --benchmark_out_format=json > /dev/null 2>&1
    done
  done
done
/usr/bin/python3 - "$out" <<'PY'
import glob, json, statistics, sys
d = sys.argv[1]
def read(side):
    times = {}
    for path in sorted(glob.glob(f"{d}/{side}.*.json")):
        for b in json.load(open(path))["benchmarks"]:
            if b.get("run_type", "iteration") != "iteration": continue
            scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[b["time_unit"]]
            times.setdefault(b["name"], []).append(b["real_time"] * scale)
    return times
old, new = read("old"), read("new")
print("| benchmark | old (ms) | new (ms) | new / old |")
print("|---|---:|---:|---:|")
for name in old:
    if name not in new: continue
    o, n = statistics.median(old[name]), statistics.median(new[name])
    print(f"| {name} | {o:.3f} | {n:.3f} | {n / o:.2f} |")
PY
rm -rf "$out"
