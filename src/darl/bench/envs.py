"""``darl bench envs``: vectorised environment throughput (JSON), not a timed test.

``adapters`` adds the host-loop rates of the adapters, each beside the raw batched env at the
same N (:func:`darl.bench.adapters.adapter_report`, its ``method`` text says what is timed):
per env id the Gymnasium single env (``gymnasium_1``, ``adapter_steps`` steps), the native
vector env and SB3 through :class:`darl.envs.sb3.DarlVecEnv` at each of ``vector_sizes``
(default N = 16 and 256; ``vector_<N>`` / ``sb3_<N>``, about ``max(adapter_steps, 20 N)`` env
steps each; SB3 skipped with a note when it is absent), the PettingZoo env's rate, and the
target "native vector env at N = 256 >= 50% of the raw batched env" (``target.met``).

Each measurement runs ``steps`` auto-resetting environment steps with uniform random actions
for a batch of environments inside one compiled ``lax.scan`` (full observations, histogram
included), after a warm-up call that compiles; the best of ``repeats`` timings is reported.
"""

from __future__ import annotations

import json
import os
import platform
import time
from datetime import date
from pathlib import Path

import jax
import jax.numpy as jnp

from darl.files import atomic_write_text
from darl.world import stage1, stage2
from darl.world.rollout import auto_reset


def _vector_runner(reset_fn, step_fn, observe_fn, params, batch, steps, action_fn):
    step_auto = auto_reset(reset_fn, step_fn, observe_fn)

    def run(key):
        k0, k1 = jax.random.split(key)
        states, obs = jax.vmap(lambda k: reset_fn(k, params))(jax.random.split(k0, batch))

        def body(carry, k):
            states, acc = carry
            ka, ks = jax.random.split(k)
            acts = action_fn(ka, batch)
            states, obs, r, term, trunc, info = jax.vmap(
                lambda kk, s, a: step_auto(kk, s, a, params)
            )(jax.random.split(ks, batch), states, acts)
            ev = obs["evader"] if isinstance(obs, dict) else obs
            # consume the observations so that nothing is dead-code eliminated
            return (states, acc + jnp.sum(ev[:, :8]) + jnp.sum(jax.tree.leaves(r)[0])), None

        (states, acc), _ = jax.lax.scan(body, (states, jnp.zeros(())), jax.random.split(k1, steps))
        return acc

    return jax.jit(run)


def _time(fn, repeats):
    jax.block_until_ready(fn(jax.random.key(0)))  # compile + warm
    best = float("inf")
    for i in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(jax.random.key(i + 1)))
        best = min(best, time.perf_counter() - t)
    return best


def machine_info() -> dict:
    return {
        "date": date.today().isoformat(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


def bench_envs(
    batch_sizes,
    steps,
    repeats,
    adapter_steps,
    out: Path | None = None,
    vector_sizes=(16, 256),
    adapter_envs=None,
) -> dict:
    """Stage I and Stage II steps/s per batch size, plus the adapters' loops; prints JSON."""
    for b in batch_sizes:
        if b < 1:
            raise ValueError(f"--batch-sizes entries must be >= 1, got {b}")
    p1 = stage1.ObstacleAvoidanceParams()
    p2 = stage2.CatMouseParams()
    uni = lambda shape: lambda k, b: jax.random.uniform(k, (b, *shape), minval=-1, maxval=1)

    def act2(k, b):
        a = uni((4, 3))(k, b)
        return {"evader": a[:, 0], "adversary": a[:, 1 : 1 + p2.num_adversaries]}

    result = {
        "machine": machine_info(),
        "steps_per_call": steps,
        "stage1": {},
        "stage2": {},
        "config": {
            "histogram_bins": p2.histogram_bins,
            "num_adversaries": p2.num_adversaries,
            "points_per_body": p2.points_per_body,
            "max_obstacles": p1.max_obstacles,
        },
    }
    for b in batch_sizes:
        f1 = _vector_runner(stage1.reset, stage1.step, stage1.observe, p1, b, steps, uni((3,)))
        result["stage1"][str(b)] = b * steps / _time(f1, repeats)
        f2 = _vector_runner(stage2.reset, stage2.step, stage2.observe, p2, b, steps, act2)
        result["stage2"][str(b)] = b * steps / _time(f2, repeats)
    for k in ("stage1", "stage2"):
        best = max(result[k], key=result[k].get)
        result[k + "_best"] = {"batch": int(best), "steps_per_s": result[k][best]}
    try:
        from darl.bench import adapters as adapter_bench
    except ImportError as e:  # adapters not installed
        result["adapters"] = {"error": str(e)}
    else:
        envs = tuple(adapter_bench.IDS) if adapter_envs is None else adapter_envs
        result["adapters"] = adapter_bench.adapter_report(
            adapter_steps, vector_sizes, repeats, envs=envs
        )
    text = json.dumps(result, indent=2)
    print(text)
    if out is not None:
        atomic_write_text(out, text)
    return result
