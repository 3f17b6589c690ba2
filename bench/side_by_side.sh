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
      "$dir/$program" --benchmark_filter="$filter" --benchmark_min_time="$min_time" \
        --benchmark_format=csv 2>/dev/null | grep '^"' >> "$out/$side.csv" || true
    done
  done
done
/usr/bin/python3 - "$out" <<'PY'
import csv, statistics, sys
d = sys.argv[1]
def read(side):
    times = {}
    for row in csv.reader(open(f"{d}/{side}.csv")):
        if row[0] == "name" or len(row) < 4: continue
        times.setdefault(row[0], []).append(float(row[2]) * {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[row[4]])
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
