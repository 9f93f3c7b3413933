#!/usr/bin/env bash
# One-shot GPU check of darl (docs/scaling.md), for a machine with a CUDA GPU whose
# Python has JAX with CUDA, Flax, Optax, NumPy, SciPy, matplotlib, rich and pytest (and
# optionally PyTorch with CUDA for the learner's reference). Dependencies it lacks come from
# .whl/ (scripts/gpu_wheels.sh); darl itself runs from src/ (nothing is installed).
#
#   bash scripts/gpu_check.sh            # OUT=runs/gpu_check by default
#
# Steps, most important first, each under its own time limit (seconds, overridable); a failed
# or timed-out step does not stop the others. Everything goes to $OUT: one log and one JSON
# per step, and summary.txt (each step's exit status and seconds; 124 = timed out).
#   env            nvidia-smi, Python, JAX devices and package versions
#   learner_f32    darl bench learner (float32, PyTorch reference on CUDA when available)
#   train_f32      darl bench train, paper preset at NUM_ENVS envs (default 64), float32
#   train_bf16     the same in bfloat16 mixed precision
#   learner_bf16   darl bench learner --matmul-dtype bfloat16
#   tests          the networks, SAC and Stage II trainer tests on the GPU (determinism,
#                  resume, freeze schedule, routing)
# The default limits add up to 560 s (one device call of at most 600 s). SMALL=1 shrinks
# every size (a plumbing check on a CPU).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/gpu_check}
mkdir -p "$OUT"
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1
if ls .whl/*.whl >/dev/null 2>&1; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/darl_site .whl/*.whl || { echo "wheel install failed" >&2; exit 1; }
  export PYTHONPATH="/tmp/darl_site:$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
else
  export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
fi
DARL=("$PY" -m darl.cli)
NUM_ENVS=${NUM_ENVS:-64}
if [ "${SMALL:-0}" = 1 ]; then
  LEARNER=(--hidden 32,32 --obs-dim 20 --batch 16 --updates-per-call 2 --repeats 2
           --peak-size 64 --gap-s 0)
  TRAIN=(--preset smoke --num-envs 4 --iterations 8 --repeats 1 --capacity 4096)
  TESTS=(tests/test_networks.py)
else
  LEARNER=(--updates-per-call 100 --repeats 5 --peak-size 4096 --gap-s 0)
  TRAIN=(--num-envs "$NUM_ENVS" --iterations 200 --repeats 3)
  TESTS=(tests/test_networks.py tests/test_sac.py tests/test_train_stage2.py)
fi

: >"$OUT/summary.txt"
step() {  # step NAME LIMIT_S CMD...: run CMD under `timeout`, log to $OUT/NAME.log
  local name=$1 limit=$2
  shift 2
  local t0=$SECONDS
  echo "== $name (limit ${limit}s) =="
  timeout --kill-after=10 "$limit" "$@" >"$OUT/$name.log" 2>&1
  local rc=$?
  printf '%-14s rc=%-3s %4ss\n' "$name" "$rc" "$((SECONDS - t0))" | tee -a "$OUT/summary.txt"
  tail -n 3 "$OUT/$name.log"
}

step env "${ENV_S:-30}" bash -c '
  nvidia-smi -L 2>/dev/null || echo "nvidia-smi: not available"
  "$0" - <<EOF
import importlib.metadata as md, platform, jax
print("python", platform.python_version())
print("jax backend", jax.default_backend(), jax.devices())
for n in ("jax", "jaxlib", "flax", "optax", "numpy", "torch", "gymnasium", "pettingzoo"):
    try:
        print(n, md.version(n))
    except md.PackageNotFoundError:
        print(n, "not installed")
EOF' "$PY"
step learner_f32 "${LEARNER_S:-60}" "${DARL[@]}" bench learner "${LEARNER[@]}" \
  --out "$OUT/learner_f32.json"
step train_f32 "${TRAIN_S:-130}" "${DARL[@]}" bench train "${TRAIN[@]}" \
  --out "$OUT/train_f32.json"
step train_bf16 "${TRAIN_S:-130}" "${DARL[@]}" bench train "${TRAIN[@]}" \
  --matmul-dtype bfloat16 --out "$OUT/train_bf16.json"
step learner_bf16 "${LEARNER_S:-60}" "${DARL[@]}" bench learner "${LEARNER[@]}" \
  --matmul-dtype bfloat16 --out "$OUT/learner_bf16.json"
step tests "${TESTS_S:-150}" "$PY" -m pytest -q -p no:cacheprovider "${TESTS[@]}"
echo "== summary ($OUT/summary.txt) =="
cat "$OUT/summary.txt"
