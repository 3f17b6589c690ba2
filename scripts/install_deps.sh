#!/usr/bin/env bash
# Installs the Debian packages grevit needs, only those that are missing (root or sudo).
set -euo pipefail
packages=(g++ cmake make pkg-config libeigen3-dev libgtest-dev libbenchmark-dev python3 python3-numpy
          libcpp-httplib-dev nlohmann-json3-dev zlib1g-dev python3-dev python3-pybind11 python3-pytest)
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
