#!/usr/bin/env bash
# Regenerates the README's pictures (assets/) and the TAC run's learning curve (models/) from the
# shipped data and models. Needs a built grevit (bash scripts/build.sh), chromium for the viewer's
# screenshot, and python3-matplotlib (bash scripts/install_deps.sh installs both). About a minute.
set -euo pipefail
cd "$(dirname "$0")/.."
grevit=build/examples/grevit
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# HM and the rollout planner (the shipped critic, 32 futures, no preview) on the first sequence of
# each bin-10 test set, side by side.
for data in random cut1 cut2; do
  seqs=data/${data}_10x10x10.csv
  $grevit eval --policy hm --sequences "$seqs" --bin 10,10,10 --count 1 --placements "$work/$data-hm.csv"
  $grevit eval --policy grevit --model models/grevit-bin10.safetensors --futures 32 --sequences "$seqs" \
    --bin 10,10,10 --count 1 --threads 2 --placements "$work/$data-planner.csv"
  $grevit render --sequences "$seqs" --compare "$work/$data-hm.csv,$work/$data-planner.csv" \
    --labels "hm,rollout planner (--futures 32)" --bin 10,10,10 --sequence-ids 0 --out "assets/$data-hm-vs-planner.png"
done

# One bin part-way: the planner on CUT-2 after 12 placements, the 13th outlined in red.
$grevit render --sequences data/cut2_10x10x10.csv --placements "$work/cut2-planner.csv" \
  --labels "rollout planner (--futures 32)" --bin 10,10,10 --step 12 --out assets/cut2-planner-step12.png

# The 3D viewer page for the same runs, and a screenshot of it in headless chromium at step 12.
$grevit view --sequences data/cut2_10x10x10.csv --compare "$work/cut2-hm.csv,$work/cut2-planner.csv" \
  --labels "hm,rollout planner" --bin 10,10,10 --title "CUT-2, sequence 0" --out "$work/viewer.html"
chromium --headless --no-sandbox --no-first-run --disable-extensions --user-data-dir="$work/profile" \
  --enable-unsafe-swiftshader --use-angle=swiftshader --window-size=1000,620 \
  --screenshot="$PWD/assets/viewer-cut2.png" "file://$work/viewer.html#seq=0&run=1&step=12" 2>/dev/null

# The TAC run's learning curve (the dotted line: hm-full on the same 100 validation sequences).
/usr/bin/python3 scripts/plot_log.py models/grevit-tac-bin10-log.csv models/grevit-tac-bin10-curve.png --reference 0.624
