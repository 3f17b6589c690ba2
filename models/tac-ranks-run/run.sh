#!/usr/bin/env bash
# The TAC recipe's first 30,000 steps (scripts/train-tac.sh stage 1, validation every 5,000) on one
# process of one thread and on mpirun -np 2 of one thread each; each run is stopped with SIGINT
# once its log passes step 30,000.
cd /work/main
recipe=(train --bin 10,10,10 --data mixed --seed 1 --validate-every 5000 --steps 1000000
  --targets td --alpha 0.002 --q 2 --lr 0.0003 --actor-lr 0.0003 --tau 0.005 --batch 32 --updates-per-step 0.25
  --warmup 2000 --warmup-policy hm-full --extraction 0.5 --replay 100000
  --validation-sequences 100 --checkpoint-every 10000 --log-every 2000 --threads 1)
stop_at_30k() {  # $1: out dir, $2: pid to interrupt
  while kill -0 "$2" 2>/dev/null; do
    last=$(tail -1 "$1/log.csv" 2>/dev/null | cut -d, -f1)
    if [ -n "$last" ] && [ "$last" != step ] && [ "$last" -ge 30000 ]; then kill -INT "$2"; break; fi
    sleep 5
  done
}
rm -rf runs/tac-np1 runs/tac-np2
OMP_NUM_THREADS=1 nice -n 5 runs/grevit-tac "${recipe[@]}" --out runs/tac-np1 > runs/tac-np1.out 2>&1 &
p1=$!
OMP_NUM_THREADS=1 nice -n 5 mpirun -np 2 --oversubscribe --allow-run-as-root --bind-to none runs/grevit-tac "${recipe[@]}" --out runs/tac-np2 > runs/tac-np2.out 2>&1 &
p2=$!
stop_at_30k runs/tac-np1 $p1 &
stop_at_30k runs/tac-np2 $p2 &
wait
