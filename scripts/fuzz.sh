#!/usr/bin/env bash
# Builds the libFuzzer harnesses of fuzz/ (clang++, ASan + UBSan, into build-asan/, shared with
# scripts/test-sanitizers.sh) and runs each on its seed corpus (fuzz/corpus/<name>/; new inputs
# go to build-asan/fuzz-corpus/<name>/, the tree is left as it is).
# usage: scripts/fuzz.sh [--runs N | --seconds S] [NAME...]     (NAME: sequences, safetensors, ...)
#   --runs N     inputs per fuzzer (default 1000000)
#   --seconds S  time per fuzzer instead
# A finding stops the run with the fuzzer's report and the crashing input under build-asan/.
set -euo pipefail
cd "$(dirname "$0")/.."
limit=(-runs=1000000)
names=()
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) limit=(-runs="$2"); shift 2 ;;
    --seconds) limit=(-max_total_time="$2"); shift 2 ;;
    -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
    -*) echo "fuzz.sh: unknown option $1" >&2; exit 2 ;;
    *) names+=("$1"); shift ;;
  esac
done
if [ ${#names[@]} -eq 0 ]; then
  for d in fuzz/corpus/*/; do names+=("$(basename "$d")"); done
fi
targets=()
for n in "${names[@]}"; do targets+=("fuzz_$n"); done
bash scripts/asan-build.sh "${targets[@]}"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export OMP_NUM_THREADS=1
for n in "${names[@]}"; do
  work="build-asan/fuzz-corpus/$n"
  mkdir -p "$work"
  echo "== fuzz_$n ${limit[*]}"
  # -close_fd_mask=1: the harnesses' stdout (e.g. --help text) is noise; reports go to stderr.
  log="build-asan/fuzz-$n.log"
  rc=0
  (cd build-asan && ./fuzz/fuzz_"$n" "${limit[@]}" -max_len=4096 -rss_limit_mb=2048 -timeout=10 -close_fd_mask=1 \
     -print_final_stats=1 "fuzz-corpus/$n" "../fuzz/corpus/$n") >"$log" 2>&1 || rc=$?
  grep -E "^(Done [0-9]+ runs|stat::number_of_executed_units|stat::peak_rss_mb)" "$log" || true
  if [ "$rc" -ne 0 ]; then
    tail -n 60 "$log"
    echo "fuzz_$n: FINDING (exit $rc; the full report is $log, the input under build-asan/)"
    exit 1
  fi
done
echo "fuzzers finished without a finding"
