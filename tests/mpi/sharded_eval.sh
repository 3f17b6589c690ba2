#!/usr/bin/env bash
# usage: sharded_eval.sh GREVIT SOURCE_DIR WORK_DIR MPIEXEC ARGS...  (ARGS: -np 2 and the launcher's flags)
# Each case runs grevit eval once plainly and once as an MPI job; the placements files must be the
# same bytes and the tables the same text but for the time column.
set -euo pipefail
grevit=$1 src=$2 work=$3
shift 3
launcher=("$@")
model=$src/models/grevit-bin10.safetensors
rm -rf "$work" && mkdir -p "$work" && cd "$work"
failed=0
check() {
  local name=$1
  shift
  "$grevit" eval "$@" --placements "$name-plain.csv" > "$name-plain.txt"
  "${launcher[@]}" "$grevit" eval "$@" --placements "$name-mpi.csv" > "$name-mpi.txt"
  # The time column and the file name differ; nothing else may.
  strip() { sed -e 's/| [0-9.]* |$/|/' -e "s/$name-\(plain\|mpi\)\.csv/FILE/" "$1"; }
  if ! cmp -s "$name-plain.csv" "$name-mpi.csv"; then
    echo "FAIL $name: placements differ"; failed=1
  elif ! diff <(strip "$name-plain.txt") <(strip "$name-mpi.txt"); then
    echo "FAIL $name: tables differ"; failed=1
  elif [ "$(wc -l < "$name-plain.csv")" -lt 10 ]; then
    echo "FAIL $name: only $(wc -l < "$name-plain.csv") placement lines"; failed=1
  else
    echo "ok   $name: $(($(wc -l < "$name-plain.csv") - 1)) placements, table:"; grep '^| [a-z]' "$name-mpi.txt"
  fi
}
check heuristic --policy hm-full --data random --bin 10,10,10 --count 11 --threads 2
check greedy --policy grevit --model "$model" --data random --bin 10,10,10 --count 21
check mcts --policy grevit --model "$model" --data cut2 --bin 10,10,10 --count 3 --lookahead 2 --expansions 10
check rollout --policy grevit --model "$model" --data random --bin 10,10,10 --count 3 --futures 2
exit $failed
