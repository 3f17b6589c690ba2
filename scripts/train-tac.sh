#!/usr/bin/env bash
# The shipped discrete-TAC recipe (docs/training.md, grevit-tac-bin10): the paper's algorithm on
# a 10x10x10 bin, the GRE critic that covers the bin, V(s') with its entropy term, Q in (0, 1),
# one critic and its target network, rotation and extraction augmentation, the paper's patch
# inputs only, no rollouts. Two stages of the same algorithm on the same bin:
#   --stage 1 (default): mixed Random / CUT-1 / CUT-2 sequences, seed 1, 1,000,000 steps.
#   --stage 2: continued from stage 1's checkpoint (--init, default models/tac-run/checkpoint.safetensors:
#     networks, target network, optimiser moments) on sequences of every side range a smaller
#     bin's sets use (data/items/bin10-all-side-ranges.json: Random with sides 2..5, 2..4 and
#     2..3, CUT-1, CUT-2, a fifth each), seed 2, 300,000 steps, learning rates falling to a fifth.
#
#   bash scripts/train-tac.sh --out DIR [--stage 1|2] [--init FILE] [--steps N] [--resume] [--threads T] [flags]
#
# Writes DIR/log.csv (one row per 2,000 steps: step, updates, losses, mean Q and target, ratios,
# elapsed_s, validation_q0), DIR/checkpoint.safetensors every 10,000 steps, DIR/model.safetensors
# and DIR/best_model.safetensors at every validation. Ctrl-C (or SIGTERM) writes a checkpoint and
# stops; the same command with --resume continues from it. Run it in the background with
#   nohup bash scripts/train-tac.sh --out runs/tac > runs/tac.out 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."

out=""
stage=1
init=models/tac-run/checkpoint.safetensors
steps=""
threads=2
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="${2:?--out needs a folder}"; shift 2 ;;
    --stage) stage="${2:?--stage needs 1 or 2}"; shift 2 ;;
    --init) init="${2:?--init needs a checkpoint}"; shift 2 ;;
    --steps) steps="${2:?--steps needs a number}"; shift 2 ;;
    --threads) threads="${2:?--threads needs a number}"; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) extra+=("$1"); shift ;;
  esac
done
if [ -z "$out" ]; then
  echo "train-tac.sh: --out DIR is required (the run's folder)" >&2
  exit 2
fi
case "$stage" in
  1) stage_flags=(--data mixed --seed 1 --validate-every 20000); steps="${steps:-1000000}" ;;
  2) stage_flags=(--items data/items/bin10-all-side-ranges.json --init-from "$init" --seed 2 --lr-final 0.2
                  --validate-every 10000); steps="${steps:-300000}" ;;
  *) echo "train-tac.sh: --stage must be 1 or 2, got '$stage'" >&2; exit 2 ;;
esac
[ -x build/examples/grevit ] || bash scripts/build.sh

exec build/examples/grevit train --bin 10,10,10 "${stage_flags[@]}" --steps "$steps" --out "$out" \
  --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003 --tau 0.005 --batch 32 --updates-per-step 0.25 \
  --warmup 2000 --warmup-policy hm-full --extraction 0.5 --replay 100000 \
  --validation-sequences 100 --checkpoint-every 10000 --log-every 2000 --threads "$threads" \
  ${extra[@]+"${extra[@]}"}
