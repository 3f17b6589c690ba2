#!/usr/bin/env bash
# The main job: installs what is missing, builds, and packs the shipped 500-sequence bin-10 test
# sets with the trained GREViT models (greedy; and with MCTS over 8 previewed blocks on the first
# 20 sequences of each set) and with the heuristics (the paper's five, HM and DBL as PCT's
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
  # The best no-preview planner beside greedy on the same sequences: grevit-plan (expectimax over
  # sampled next blocks) adds 0.029 / 0.026 / 0.015 on all 500 of each set at about 0.6 s a
  # sequence on two cores (docs/planning.md); here the first 100, about two and a half minutes.
  echo "== no preview: greedy and grevit-plan, first 100 sequences of each set, 2 threads"
  "$grevit" eval --policy grevit,grevit-plan --model "$model" --data all --bin 10,10,10 --threads 2 --count 100
  # With 8 blocks previewed: MCTS on the critic (grevit) and grevit-plan playing the preview from
  # its 8 best candidates; the latter packs more in less time (docs/planning.md).
  echo "== GREViT with 8 blocks previewed (MCTS, grevit-plan), first 20 sequences of each set, 2 threads"
  "$grevit" eval --policy grevit,grevit-plan --model "$model" --data all --bin 10,10,10 --threads 2 --lookahead 8 --count 20
fi
echo "== heuristics"
"$grevit" eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --data all --bin 10,10,10
