#!/usr/bin/env bash
# Installs the Debian packages grevit needs, only those that are missing (root or sudo).
set -euo pipefail
# nlohmann-json3-dev: item distribution files; libstb-dev: PNG writing and the bitmap font of
# grevit render; libjs-three: the three.js that grevit view inlines; chromium: the viewer's
# headless-browser test; python3-matplotlib: scripts/plot_log.py.
packages=(g++ cmake make libeigen3-dev libgtest-dev libbenchmark-dev nlohmann-json3-dev python3 python3-numpy
          libstb-dev libjs-three chromium python3-matplotlib)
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
