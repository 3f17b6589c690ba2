#!/usr/bin/env bash
# Data-parallel scaling of grevit train (docs/cluster.md): the same rollout-target run on N = 1 and
# N = 2 ranks of one thread each, on this machine, and for each its environment steps per second,
# update time, all-reduce time and bytes per update (the "parallel:" line grevit train prints when
# an MPI launcher started it; rank 0's view).
#
#   bash bench/mpi_scaling.sh [GREVIT] [STEPS]      (defaults: build/examples/grevit, 1500)
#
# The recipe is the rollout-topk stage's (docs/training.md): default network with placement
# features, hm-full rollouts on 16 sampled futures of the critic's 16 best and 8 random actions,
# 16 environments and batches of 32 over the whole job (8 and 16 per rank on two ranks); a short
# warm-up (100 steps), so that the run is mostly in its steady state of acting and updating.
# Wall-clock figures: run on a quiet machine (the load average is printed before and after).
# Environment: MPIRUN (default mpirun), MPIRUN_FLAGS (default --oversubscribe --allow-run-as-root
# --bind-to none for Open MPI), RANKS (default "1 2"), RECIPE (rollout, the default, or tac: the
# TAC recipe of scripts/train-tac.sh, TD targets, with a 500-step warm-up).
set -euo pipefail
grevit=$(realpath "${1:-build/examples/grevit}")
steps=${2:-1500}
mpirun=${MPIRUN:-mpirun}
read -r -a mpiflags <<< "${MPIRUN_FLAGS:---oversubscribe --allow-run-as-root --bind-to none}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
case "${RECIPE:-rollout}" in
  rollout)
    recipe=(train --bin 10,10,10 --targets rollout --rollout-policy hm-full --rollout-futures 16 --rollout-top-actions 16
            --rollout-random-actions 8 --placement-features --envs 16 --batch 32 --steps "$steps" --warmup 100
            --log-every 500 --validate-every 1000000 --checkpoint-every 1000000 --validation-sequences 4 --threads 1) ;;
  tac)  # scripts/train-tac.sh's stage 1 (the paper's TAC, TD targets), with a short warm-up
    recipe=(train --bin 10,10,10 --data mixed --seed 1 --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003
            --tau 0.005 --batch 32 --updates-per-step 0.25 --warmup 500 --warmup-policy hm-full --extraction 0.5
            --replay 100000 --steps "$steps" --log-every 1000 --validate-every 1000000 --checkpoint-every 1000000
            --validation-sequences 4 --threads 1) ;;
  *) echo "mpi_scaling.sh: RECIPE must be rollout or tac, got '$RECIPE'" >&2; exit 2 ;;
esac
echo "load average before: $(cat /proc/loadavg)"
echo "| ranks | threads/rank | env steps/s | acting (ms/step/rank) | update (ms) | all-reduce (ms/update) | bytes sent/update/rank | speed-up |"
echo "|---|---|---|---|---|---|---|---|"
base=""
for n in ${RANKS:-1 2}; do
  out="$work/np$n"
  OMP_NUM_THREADS=1 "$mpirun" -np "$n" "${mpiflags[@]}" "$grevit" "${recipe[@]}" --out "$out" > "$out.txt" 2>&1 ||
    { echo "grevit train on $n rank(s) failed:"; tail -5 "$out.txt"; exit 1; }
  line=$(grep '^parallel:' "$out.txt")
  # parallel: N rank(s); S environment steps/s; acting A s in all; U updates, T ms each; all-reduce R ms and B bytes ...
  rate=$(sed -E 's/.*; ([0-9.]+) environment steps\/s.*/\1/' <<< "$line")
  update=$(sed -E 's/.* updates, ([0-9.]+) ms each.*/\1/' <<< "$line")
  reduce=$(sed -E 's/.*all-reduce ([0-9.]+) ms.*/\1/' <<< "$line")
  bytes=$(sed -E 's/.* ms and ([0-9]+) bytes.*/\1/' <<< "$line")
  acting=$(sed -E 's/.*acting ([0-9.]+) s in all.*/\1/' <<< "$line")
  # acting time per environment step this rank took (its share: steps / N of them)
  acting=$(awk -v a="$acting" -v s="$steps" -v n="$n" 'BEGIN { printf "%.1f", 1000 * a / (s / n) }')
  [ -z "$base" ] && base=$rate
  speedup=$(awk -v r="$rate" -v b="$base" 'BEGIN { printf "%.2f", r / b }')
  echo "| $n | 1 | $rate | $acting | $update | $reduce | $bytes | ${speedup}x |"
done
echo "load average after: $(cat /proc/loadavg)"
