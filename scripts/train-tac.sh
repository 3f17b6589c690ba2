#!/usr/bin/env bash
# The shipped discrete-TAC recipe (models/README.md, grevit-tac-bin10): the paper's algorithm on
# a 10x10x10 bin, mixed Random / CUT-1 / CUT-2 sequences, the GRE critic that covers the bin,
# V(s') with its entropy term, Q in (0, 1), one critic and its target network, rotation and
# extraction augmentation, the paper's patch inputs only, no rollouts.
#
#   bash scripts/train-tac.sh --out DIR [--steps N] [--resume] [--threads T] [other grevit train flags]
#
# Writes DIR/log.csv (one row per 2,000 steps: step, updates, losses, mean Q and target, ratios,
# elapsed_s, validation_q0), DIR/checkpoint.safetensors every 10,000 steps, DIR/model.safetensors
# and DIR/best_model.safetensors at every validation. Ctrl-C (or SIGTERM) writes a checkpoint and
# stops; the same command with --resume continues from it. Run it in the background with
#   nohup bash scripts/train-tac.sh --out runs/tac > runs/tac.out 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."

out=""
steps=1000000
threads=2
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="${2:?--out needs a folder}"; shift 2 ;;
    --steps) steps="${2:?--steps needs a number}"; shift 2 ;;
    --threads) threads="${2:?--threads needs a number}"; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) extra+=("$1"); shift ;;
  esac
done
if [ -z "$out" ]; then
  echo "train-tac.sh: --out DIR is required (the run's folder)" >&2
  exit 2
fi
[ -x build/examples/grevit ] || bash scripts/build.sh

exec build/examples/grevit train --bin 10,10,10 --data mixed --steps "$steps" --out "$out" --seed 1 \
  --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003 --tau 0.005 --batch 32 --updates-per-step 0.25 \
  --warmup 2000 --warmup-policy hm-full --extraction 0.5 --replay 100000 \
  --validate-every 20000 --validation-sequences 100 --checkpoint-every 10000 --log-every 2000 --threads "$threads" \
  ${extra[@]+"${extra[@]}"}
