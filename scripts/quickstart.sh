#!/usr/bin/env bash
# The main job: installs what is missing, builds, and packs the shipped 500-sequence bin-10 test
# sets with the trained GREViT model and with the heuristics (the paper's five, HM and DBL as PCT's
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
fi
echo "== heuristics"
"$grevit" eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --data all --bin 10,10,10
