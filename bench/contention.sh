#!/usr/bin/env bash
# How the speed holds when another process takes a core: the GRE block's forward+backward
# (bench_attention BM_Block_ForwardBackward/64), one TAC update (bench_agent BM_AgentUpdate/32) and
# one greedy decision (bench_agent BM_GreedyDecision), on 1 and 2 threads, as the benchmarks run by
# default (threads bound one per CPU when they are as many as the CPUs, tensor/thread_binding.h),
# with OMP_WAIT_POLICY=passive, and unbound (GREVIT_BIND_THREADS=off), quiet and then beside a busy
# loop pinned to the last CPU; and the PyTorch peers of the first two (bench/peer_torch_attention.py, peer_torch_update.py)
# on 1 and 2 threads in the same run. Prints one Markdown table: median real time in ms, quiet and
# busy, busy / quiet, and the 2-thread time over the 1-thread time of the same condition.
#
#   bench/contention.sh                 (from the repository root, after building build/bench)
#   REPS=5 MIN_TIME=1 bench/contention.sh   repetitions per figure (median) and seconds per repetition
#   NO_TORCH=1 bench/contention.sh      without the PyTorch peers
#
# Run it on an otherwise idle machine: the "quiet" column is only quiet if nothing else runs.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${BENCH_DIR:-build/bench}
REPS=${REPS:-3}
MIN_TIME=${MIN_TIME:-0.5}
CPUS=$(nproc)
BUSY_CPU=$((CPUS - 1))
for b in "$B/bench_attention" "$B/bench_agent"; do
  [[ -x $b ]] || { echo "contention.sh: $b not built (cmake --build build --target bench_attention bench_agent)" >&2; exit 1; }
done
if [[ -z ${NO_TORCH:-} ]] && ! /usr/bin/python3 -c 'import torch' 2>/dev/null; then
  echo "contention.sh: no PyTorch (apt-get install python3-torch libopenblas0-openmp); running without the peers" >&2
  NO_TORCH=1
fi
# Debian's PyTorch takes its BLAS from the libblas.so.3 alternative: with only the reference BLAS
# installed its GEMMs are several times slower, and the peer's figures mean nothing.
if [[ -z ${NO_TORCH:-} ]] && command -v update-alternatives >/dev/null &&
   ! update-alternatives --query libblas.so.3-x86_64-linux-gnu 2>/dev/null | grep -q '^Value:.*openblas'; then
  echo "contention.sh: libblas.so.3 is not OpenBLAS (apt-get install libopenblas0-openmp): the PyTorch figures would be the reference BLAS's" >&2
fi

busy_pid=
stop_busy() {
  if [[ -n $busy_pid ]]; then
    kill -KILL "$busy_pid" 2>/dev/null || true
    wait "$busy_pid" 2>/dev/null || true
  fi
  busy_pid=
}
trap stop_busy EXIT

# grevit_ms BINARY FILTER THREADS POLICY: the median real time (ms) of one benchmark.
grevit_ms() {
  local env=(OMP_NUM_THREADS="$3")
  [[ $4 == passive ]] && env+=(OMP_WAIT_POLICY=passive)
  [[ $4 == unbound ]] && env+=(GREVIT_BIND_THREADS=off)
  env "${env[@]}" "$1" --benchmark_filter="$2" --benchmark_min_time="$MIN_TIME" --benchmark_repetitions="$REPS" \
    --benchmark_report_aggregates_only=true --benchmark_format=csv 2>/dev/null |
    awk -F, 'function ms(t, u) { if (u == "ns") return t / 1e6; if (u == "us") return t / 1e3; if (u == "s") return t * 1e3; return t }
             NR > 1 && $1 ~ /_median"?$/ { median = ms($3, $5) }
             NR > 1 && $1 !~ /_(mean|median|stddev|cv)"?$/ && plain == "" { plain = ms($3, $5) }
             END { v = median != "" ? median : plain; if (v != "") printf "%.2f", v }'
}
torch_block_ms() {
  /usr/bin/python3 bench/peer_torch_attention.py --skip-cpp --cases block --threads "$1" --repeats "$((REPS * 2 + 1))" \
    --warmup 1 2>/dev/null | awk '$1 == "block" && $2 == "fwd+bwd" && $3 == 64 { printf "%.1f", $4; exit }'
}
torch_update_ms() {
  /usr/bin/python3 bench/peer_torch_update.py --skip-cpp --threads "$1" --repeats "$((REPS * 4 + 1))" --warmup 2 2>/dev/null |
    sed -n 's/.*pytorch \([0-9.]*\) ms.*/\1/p' | head -1
}

declare -A T
measure() {  # measure CONDITION
  local cond=$1 th pol
  for th in 1 2; do
    for pol in default passive unbound; do
      [[ $th == 1 && $pol == unbound ]] && continue  # one thread is never bound
      T[$cond,block,$th,$pol]=$(grevit_ms "$B/bench_attention" 'BM_Block_ForwardBackward/64/' "$th" "$pol")
      T[$cond,update,$th,$pol]=$(grevit_ms "$B/bench_agent" 'BM_AgentUpdate/32/' "$th" "$pol")
      T[$cond,decision,$th,$pol]=$(grevit_ms "$B/bench_agent" 'BM_GreedyDecision/' "$th" "$pol")
      echo "  $cond, $th thread(s), $pol: block ${T[$cond,block,$th,$pol]} update ${T[$cond,update,$th,$pol]} decision ${T[$cond,decision,$th,$pol]} ms" >&2
    done
    if [[ -z ${NO_TORCH:-} ]]; then
      T[$cond,block,$th,torch]=$(torch_block_ms "$th")
      T[$cond,update,$th,torch]=$(torch_update_ms "$th")
      echo "  $cond, $th thread(s), PyTorch: block ${T[$cond,block,$th,torch]} update ${T[$cond,update,$th,torch]} ms" >&2
    fi
  done
}

echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg); $CPUS CPUs; $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-)" >&2
echo "quiet..." >&2
measure quiet
echo "beside a busy loop on CPU $BUSY_CPU..." >&2
taskset -c "$BUSY_CPU" bash -c 'while :; do :; done' &
busy_pid=$!
measure busy
stop_busy
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)" >&2

ratio() { awk -v a="$1" -v b="$2" 'BEGIN { if (a == "" || b == "" || b == 0) print "-"; else printf "%.2f", a / b }'; }
echo "| case | threads | setting | quiet ms | busy ms | busy / quiet | 2 threads / 1, quiet | 2 threads / 1, busy |"
echo "|---|---|---|---:|---:|---:|---:|---:|"
for c in block update decision; do
  for pol in default passive unbound torch; do
    [[ $pol == torch && ( -n ${NO_TORCH:-} || $c == decision ) ]] && continue
    for th in 1 2; do
      [[ $th == 1 && $pol == unbound ]] && continue
      q=${T[quiet,$c,$th,$pol]:-} b=${T[busy,$c,$th,$pol]:-}
      if [[ $th == 2 ]]; then
        one=$pol; [[ $pol == unbound ]] && one=default
        tq=$(ratio "$q" "${T[quiet,$c,1,$one]:-}") tb=$(ratio "$b" "${T[busy,$c,1,$one]:-}")
      else
        tq=- tb=-
      fi
      name=$c; [[ $pol == torch ]] && name="$c (PyTorch)"
      case $pol in
        default) setting="default"; [[ $th == 2 ]] && setting="default: bound" ;;
        passive) setting="OMP_WAIT_POLICY=passive"; [[ $th == 2 ]] && setting="passive, bound" ;;
        unbound) setting="GREVIT_BIND_THREADS=off" ;;
        *) setting="-" ;;
      esac
      echo "| $name | $th | $setting | ${q:--} | ${b:--} | $(ratio "$b" "$q") | $tq | $tb |"
    done
  done
done
