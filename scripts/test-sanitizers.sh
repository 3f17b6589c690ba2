#!/usr/bin/env bash
# The test suite under AddressSanitizer + UndefinedBehaviorSanitizer (and LeakSanitizer), built
# with clang++ into build-asan/ together with the libFuzzer harnesses (scripts/fuzz.sh runs them).
# Any sanitizer report fails the run (-fno-sanitize-recover, halt_on_error).
#
# What runs (the CI budget allows this subset): every test of test_tensor, test_nn, test_rl and
# test_bpp, the programs that read files (tensors and safetensors, replay buffers, sequence
# files). The CLI end-to-end tests (Cli.*) skip here (the grevit program is not part of this
# build). --agent adds test_autograd and test_agent (about 15 more minutes of building and
# running on two loaded cores; test_agent's training runs, Training.*, ShortRun.* and Resume.*,
# and its slowest tests are left out even then). The model-metadata path of bpp/agent
# is covered under the sanitizers by fuzz_model_metadata.
# usage: scripts/test-sanitizers.sh [--agent]
set -euo pipefail
cd "$(dirname "$0")/.."
with_agent=0
[ "${1:-}" = "--agent" ] && with_agent=1
programs=(test_tensor test_nn test_rl test_bpp)
[ "$with_agent" = 1 ] && programs+=(test_autograd test_agent)
bash scripts/asan-build.sh "${programs[@]}" fuzz_sequences fuzz_safetensors fuzz_flags fuzz_model_metadata fuzz_items
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:strict_string_checks=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export OMP_NUM_THREADS=1
# test_agent (--agent): all but the training runs and the tests that take over 0.3 s in release.
agent_filter="-Training.*:ShortRun.*:Resume.*:Planner.ReusingTheChosenSubtree*:Planner.FullSearch*"
agent_filter+=":Network.TheDefaultCritic*:Network.AShallowCritic*:Augmentation.SymmetriesAgree*"
agent_filter+=":Augmentation.AugmentIsDeterministic*:FitActionValues.Regresses*:RolloutPlanner.ADecisionDepends*"
agent_filter+=":Planner.EpisodesAreFeasible*"
for p in "${programs[@]}"; do
  filter="*"
  [ "$p" = test_agent ] && filter="$agent_filter"
  echo "== $p (ASan + UBSan) --gtest_filter=$filter"
  build-asan/tests/"$p" --gtest_brief=1 --gtest_filter="$filter"
done
echo "sanitizer tests passed"
