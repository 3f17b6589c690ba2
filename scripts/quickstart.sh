#!/usr/bin/env bash
# The main job: installs what is missing, builds, and packs the shipped 500-sequence bin-10 test
# sets with the trained GREViT model (greedy, and with the rollout planner on the first 100
# sequences of each set) and with the heuristics (the paper's five, HM and DBL as PCT's
# released code reads them, and the all-positions readings hm-full / dbl-full).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_deps.sh
bash scripts/build.sh
grevit=build/examples/grevit
model=models/grevit-bin10.safetensors
if [ -f "$model" ]; then
  echo "== GREViT ($model), greedy on the highest Q, 2 threads"
  "$grevit" eval --policy grevit --model "$model" --data all --bin 10,10,10 --threads 2
  tac=models/grevit-tac-bin10.safetensors
  if [ -f "$tac" ]; then
    echo "== GREViT trained by the paper's discrete TAC ($tac), greedy, 2 threads"
    "$grevit" eval --policy grevit --model "$tac" --data all --bin 10,10,10 --threads 2
  fi
  echo "== GREViT with the rollout planner (the critic's top 32 actions, 32 HM rollouts each, no preview),"
  echo "   first 100 sequences of each set, 2 threads (all 500 and 8 previewed blocks: README, Results)"
  "$grevit" eval --policy grevit --model "$model" --data all --bin 10,10,10 --threads 2 --futures 32 --count 100
fi
echo "== heuristics"
"$grevit" eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --data all --bin 10,10,10
