#!/usr/bin/env bash
# Configures build-asan/ (clang++, ASan + UBSan, libFuzzer coverage: -DGREVIT_BUILD_FUZZERS=ON)
# and builds the given targets. Shared by scripts/test-sanitizers.sh and scripts/fuzz.sh, so that
# both use one build. -O1 with line tables only: reports name file and line, at a fraction of the
# compile time of full debug information.
# usage: scripts/asan-build.sh TARGET...
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_deps.sh
cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ \
  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -gline-tables-only" -DGREVIT_BUILD_FUZZERS=ON -DGREVIT_BUILD_BENCH=OFF \
  -DGREVIT_BUILD_EXAMPLES=OFF >/dev/null
cmake --build build-asan -j"$(nproc)" --target "$@"
