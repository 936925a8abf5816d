#!/usr/bin/env bash
# Creates .venv with ROS 2 Jazzy (ros-jazzy-* wheels), the numerical stack, the
# test tools and the benchmark baselines (CasADi, numba: their own tests are part of
# `make test`), all pinned by requirements/constraints.txt, and installs the package
# in editable mode. The Dockerfile runs this same script.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required, got " + sys.version.split()[0]'

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
pip=(.venv/bin/python -m pip --disable-pip-version-check -q)
reqs=(-r requirements/runtime.txt -r requirements/dev.txt -r requirements/bench.txt)
"${pip[@]}" install -c requirements/constraints.txt "${reqs[@]}" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
"${pip[@]}" install --no-deps --no-build-isolation -e ellipsoid_ros
"${pip[@]}" check
