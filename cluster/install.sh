#!/bin/sh
# Builds this package's wheel from a source tree and installs it, its ONNX extra included, with the versions
# constraints.txt pins, into the Python it is given: the image's install step (cluster/Dockerfile) and the wheel
# test's (tests/test_wheel.py), so that the image runs nothing the tests have not run.
#   sh cluster/install.sh SOURCE_TREE PYTHON
set -eu
src=$1
python=$2
dist=$(mktemp -d)
"$python" -m pip wheel --no-deps --wheel-dir "$dist" "$src"
set -- "$dist"/distributed_irl-*.whl
"$python" -m pip install --no-cache-dir --constraint "$src/constraints.txt" "$1[deploy]"
rm -rf "$dist"
