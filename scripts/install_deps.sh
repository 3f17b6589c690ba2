#!/usr/bin/env bash
# Installs the Debian packages grevit needs, only those that are missing (root or sudo).
set -euo pipefail
# nlohmann-json3-dev: item distribution files, safetensors headers and the service; libstb-dev: PNG
# writing and the bitmap font of grevit render; libjs-three: the three.js that grevit view inlines;
# chromium: the viewer's headless-browser test; python3-matplotlib: scripts/plot_log.py;
# libcpp-httplib-dev, zlib1g-dev: grevit serve; python3-dev, python3-pybind11, python3-pytest: the
# Python module and its tests; clang, libclang-rt-14-dev (libFuzzer), libomp-dev (OpenMP for
# clang): the fuzzers and the sanitizer build (scripts/test-sanitizers.sh, scripts/fuzz.sh);
# libopenmpi-dev, openmpi-bin: mpirun -np N grevit train / eval (docs/cluster.md); qemu-user: the
# package test runs the installed library on emulated CPUs without AVX-512 and without AVX;
# python3-setuptools, python3-wheel, python3-build, python3-pip, python3-venv: the offline wheel of
# the Python package (pyproject.toml: python3 -m build --no-isolation --wheel, pip install into a
# venv; docs/python.md); libcli11-dev: the grevit program's flag parser (examples/grevit/flags.cpp;
# header-only).
packages=(g++ cmake make pkg-config libeigen3-dev libgtest-dev libbenchmark-dev nlohmann-json3-dev python3 python3-numpy
          libstb-dev libjs-three chromium python3-matplotlib
          libcpp-httplib-dev zlib1g-dev python3-dev python3-pybind11 python3-pytest
          clang libclang-rt-14-dev libomp-dev libopenmpi-dev openmpi-bin qemu-user
          python3-setuptools python3-wheel python3-build python3-pip python3-venv libcli11-dev)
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
