#!/usr/bin/env bash
# Stage 2 of grevit-tac-bin10 (models/README.md): the same discrete TAC as scripts/train-tac.sh,
# still on the 10x10x10 bin only, continued from stage 1's checkpoint (networks, target network,
# optimiser moments) on sequences of every side range a smaller bin's sets use: Random with sides
# 2..5, 2..4 and 2..3 (the ranges of bins 10-11, 8-9 and 6-7) and CUT-1 / CUT-2, a fifth each
# (data/items/bin10-all-side-ranges.json). The learning rates fall linearly to a fifth.
#
#   bash scripts/train-tac-stage2.sh --out DIR [--init FILE] [--steps N] [--resume] [--threads T] [flags]
#
# --init defaults to models/tac-run/checkpoint.safetensors (stage 1 at step 312,512). Writes what
# scripts/train-tac.sh writes; Ctrl-C writes a checkpoint, the same command with --resume goes on.
set -euo pipefail
cd "$(dirname "$0")/.."

out=""
init=models/tac-run/checkpoint.safetensors
steps=300000
threads=2
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="${2:?--out needs a folder}"; shift 2 ;;
    --init) init="${2:?--init needs a checkpoint}"; shift 2 ;;
    --steps) steps="${2:?--steps needs a number}"; shift 2 ;;
    --threads) threads="${2:?--threads needs a number}"; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) extra+=("$1"); shift ;;
  esac
done
if [ -z "$out" ]; then
  echo "train-tac-stage2.sh: --out DIR is required (the run's folder)" >&2
  exit 2
fi
[ -x build/examples/grevit ] || bash scripts/build.sh

exec build/examples/grevit train --bin 10,10,10 --items data/items/bin10-all-side-ranges.json --init-from "$init" \
  --steps "$steps" --out "$out" --seed 2 \
  --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003 --lr-final 0.2 --tau 0.005 --batch 32 \
  --updates-per-step 0.25 --warmup 2000 --warmup-policy hm-full --extraction 0.5 --replay 100000 \
  --validate-every 10000 --validation-sequences 100 --checkpoint-every 10000 --log-every 2000 --threads "$threads" \
  ${extra[@]+"${extra[@]}"}
