#!/usr/bin/env bash
# bf16 against fp32 linear layers (grevit train --precision), on an otherwise quiet machine, one
# run after the other: the TAC recipe's first 30,000 steps (scripts/train-tac.sh stage 1,
# validation every 5,000, as models/tac-ranks-run/run.sh) in fp32 and in bf16 on one process of
# two threads, and in bf16 on mpirun -np 2 of one thread each; then the rollout recipe's stage 2
# (docs/training.md, grevit-bin10) for 30,000 steps in fp32 and in bf16 on two threads. Each run is
# stopped with SIGINT once its log passes step 30,000; the logs are copied here.
#   bash models/bf16-run/run.sh [GREVIT]      (default build/examples/grevit)
set -uo pipefail
cd "$(dirname "$0")/../.."
grevit=$(realpath "${1:-build/examples/grevit}")
here=models/bf16-run
tac=(train --bin 10,10,10 --data mixed --seed 1 --validate-every 5000 --steps 1000000
  --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003 --tau 0.005 --batch 32 --updates-per-step 0.25
  --warmup 2000 --warmup-policy hm-full --extraction 0.5 --replay 100000
  --validation-sequences 100 --checkpoint-every 10000 --log-every 2000)
rollout=(train --bin 10,10,10 --data mixed --steps 200000 --seed 3
  --targets rollout --rollout-futures 16 --warmup 2000 --warmup-policy hm-full --updates-per-step 0.125
  --validate-every 10000 --validation-sequences 100 --checkpoint-every 10000 --log-every 2000
  --lr 0.001 --lr-final 0.1 --state-value-weight 0.1 --placement-features
  --rollout-top-actions 16 --rollout-random-actions 8
  --init-from models/rollout-gre-run/model-step10000.safetensors)
until_30k() {  # DIR PID: interrupt PID once DIR/log.csv passes step 30,000, then wait for it
  while kill -0 "$2" 2>/dev/null; do
    last=$(tail -1 "$1/log.csv" 2>/dev/null | cut -d, -f1)
    if [ -n "$last" ] && [ "$last" != step ] && [ "$last" -ge 30000 ]; then kill -INT "$2"; break; fi
    sleep 5
  done
  wait "$2"
}
run() {  # NAME COMMAND...: a run in runs/bf16-NAME, its log copied to $here/NAME-log.csv
  local name=$1; shift
  rm -rf "runs/bf16-$name"
  echo "$name: start $(date -u +%T), load $(cut -d' ' -f1-3 /proc/loadavg)"
  "$@" --out "runs/bf16-$name" > "runs/bf16-$name.out" 2>&1 &
  until_30k "runs/bf16-$name" $!
  cp "runs/bf16-$name/log.csv" "$here/$name-log.csv"
  echo "$name: end $(date -u +%T), load $(cut -d' ' -f1-3 /proc/loadavg)"
}
mkdir -p runs
run tac-fp32 "$grevit" "${tac[@]}" --threads 2 --precision fp32
run tac-bf16 "$grevit" "${tac[@]}" --threads 2 --precision bf16
run tac-bf16-np2 env OMP_NUM_THREADS=1 mpirun -np 2 --oversubscribe --allow-run-as-root --bind-to none \
  "$grevit" "${tac[@]}" --threads 1 --precision bf16
run rollout-fp32 "$grevit" "${rollout[@]}" --threads 2 --precision fp32
run rollout-bf16 "$grevit" "${rollout[@]}" --threads 2 --precision bf16
