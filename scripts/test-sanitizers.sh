#!/usr/bin/env bash
# The test suite under AddressSanitizer + UndefinedBehaviorSanitizer (and LeakSanitizer), built
# with clang++ into build-asan/ together with the libFuzzer harnesses (scripts/fuzz.sh runs them).
# Any sanitizer report fails the run (-fno-sanitize-recover, halt_on_error).
#
# What runs: every test of test_tensor, test_autograd, test_nn, test_rl and test_bpp, and
# test_agent but its training runs (Training.*, ShortRun.*, Resume.*: minutes each under the
# sanitizers; the release suite runs them). The CLI end-to-end tests (Cli.*) skip here: the
# grevit program is not part of this build.
# usage: scripts/test-sanitizers.sh [-jN]
set -euo pipefail
cd "$(dirname "$0")/.."
jobs="${1:--j$(nproc)}"
bash scripts/install_deps.sh
cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ \
  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g" -DGREVIT_BUILD_FUZZERS=ON -DGREVIT_BUILD_BENCH=OFF \
  -DGREVIT_BUILD_EXAMPLES=OFF >/dev/null
programs=(test_tensor test_autograd test_nn test_rl test_bpp test_agent)
fuzzers=(fuzz_sequences fuzz_safetensors fuzz_flags fuzz_model_metadata)
cmake --build build-asan "$jobs" --target "${programs[@]}" "${fuzzers[@]}"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:strict_string_checks=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export OMP_NUM_THREADS=1
for p in "${programs[@]}"; do
  filter="*"
  [ "$p" = test_agent ] && filter="-Training.*:ShortRun.*:Resume.*"
  echo "== $p (ASan + UBSan) --gtest_filter=$filter"
  build-asan/tests/"$p" --gtest_brief=1 --gtest_filter="$filter"
done
echo "sanitizer tests passed"
