#!/usr/bin/env bash
# Configures and builds grevit (Release, -O3; the programs for this CPU, the library layers for any
# x86-64 with run-time dispatched kernels) into build/, then installs the Python
# package.
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build -j"$(nproc)"
# The python component goes into the site directory the system interpreter searches for the install
# prefix (/usr/local/lib/python3.11/dist-packages for Debian's python3 and the default /usr/local),
# so that after quickstart.sh or test.sh `/usr/bin/python3 -c "import grevit"` works from anywhere
# with no PYTHONPATH. The README's commands run as root, which may write there; anyone else who
# cannot is told so and keeps PYTHONPATH=build/python (docs/python.md). Nothing is installed when
# the module is not built (no pybind11).
if [ "$(id -u)" -eq 0 ]; then
  cmake --install build --component python
elif ! cmake --install build --component python 2>/dev/null; then
  echo "note: the Python package was not installed (no write access to the install prefix);" \
       "use PYTHONPATH=build/python, or: sudo cmake --install build --component python" >&2
fi
