#!/usr/bin/env bash
# Download into .whl/ the pure-Python dependencies of darl that a GPU image with JAX (CUDA),
# Flax, Optax, NumPy, SciPy, matplotlib and rich may lack, for scripts/gpu_check.sh on a
# machine without a package registry. Run it where pip can reach a registry; .whl/ is
# git-ignored (about 11 MB). PYTHON_VERSION: the GPU machine's Python (default 3.12).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
mkdir -p .whl
"$PY" -m pip download -q --no-deps --only-binary=:all: \
  --python-version "${PYTHON_VERSION:-3.12}" --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d .whl \
  "gymnasium>=1.0" "pettingzoo>=1.24" "tensorboardX>=2.6" "plotly>=5" farama-notifications
ls -1 .whl
