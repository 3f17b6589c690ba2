#!/bin/sh
# Regenerates the shipped evaluation sets: 500 sequences per dataset and bin.
# usage: data/make_all.sh [path/to/grevit]   (run from the repository root)
set -e
GREVIT=${1:-build/examples/grevit}
cd "$(dirname "$0")"
case "$GREVIT" in /*) ;; *) GREVIT="../$GREVIT" ;; esac
for S in 10 9 8 7; do
  "$GREVIT" gen --data random --bin $S,$S,$S --count 500 --seed $((1000 + S * 10 + 1)) --out random_${S}x${S}x${S}.csv
  "$GREVIT" gen --data cut1   --bin $S,$S,$S --count 500 --seed $((1000 + S * 10 + 2)) --out cut1_${S}x${S}x${S}.csv
  "$GREVIT" gen --data cut2   --bin $S,$S,$S --count 500 --seed $((1000 + S * 10 + 3)) --out cut2_${S}x${S}x${S}.csv
done
# Item-distribution sets (data/items/*.json): the paper's robot setting and a warehouse catalogue.
"$GREVIT" gen --items items/robot-8.json --bin 8,8,8 --count 200 --seed 2008 --out robot_8x8x8.csv
"$GREVIT" gen --items items/warehouse-12.json --bin 12,12,12 --count 200 --seed 3012 --out warehouse_12x12x12.csv
# PCT's settings (docs/stability.md): 2,000 sequences of 150 items with
# sides 1..5 (uniform over the 125 triples); setting 3's items carry densities uniform in (0, 1].
"$GREVIT" gen --items items/pct.json --bin 10,10,10 --count 2000 --seed 4101 --out pct_s1_10x10x10.csv
"$GREVIT" gen --items items/pct.json --bin 10,10,10 --count 2000 --seed 4102 --out pct_s2_10x10x10.csv
"$GREVIT" gen --items items/pct-density.json --bin 10,10,10 --count 2000 --seed 4103 --out pct_s3_10x10x10.csv
# Any-bin sets (items/anybin.json: sides 10%..50% of the bin side): 200 sequences per cube bin.
for S in 10 20 30 50 100; do
  "$GREVIT" gen --items items/anybin.json --bin $S,$S,$S --count 200 --seed $((5000 + S)) --out anybin_${S}x${S}x${S}.csv
done
# The same items scaled whole (items/anybin-scaled.json: sides multiples of a tenth of the bin
# side, so bin S holds bin 10's blocks times S / 10): 200 sequences per cube bin.
for S in 10 20 30 50 100; do
  "$GREVIT" gen --items items/anybin-scaled.json --bin $S,$S,$S --count 200 --seed $((6000 + S)) --out anybin-scaled_${S}x${S}x${S}.csv
done
