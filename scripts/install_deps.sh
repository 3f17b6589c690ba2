#!/usr/bin/env bash
# Installs the Debian packages grevit needs, only those that are missing (root or sudo).
set -euo pipefail
# nlohmann-json3-dev: the safetensors header parser; clang, libclang-rt-14-dev (libFuzzer), libomp-dev
# (OpenMP for clang): the fuzzers and the sanitizer build (scripts/test-sanitizers.sh, scripts/fuzz.sh).
packages=(g++ cmake make libeigen3-dev libgtest-dev libbenchmark-dev python3 python3-numpy nlohmann-json3-dev clang libclang-rt-14-dev libomp-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing: ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}"
fi
