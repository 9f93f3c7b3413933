"""The timed pieces of ``darl bench learner`` (:mod:`darl.bench.learner`): the compiled JAX
learner, the peak matmuls, the synthetic batches they run on and the per-item timing stats."""

from __future__ import annotations

import math
import os
import statistics
import time
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents.networks import F32_PRECISION


def cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def per_item_stats(times: list[float], per: int) -> dict[str, Any]:
    """Per-item seconds from per-call timings: best (headline), median, worst, spread."""
    t = sorted(x / per for x in times)
    return {
        "best_s": t[0],
        "median_s": statistics.median(t),
        "worst_s": t[-1],
        "median_over_best": statistics.median(t) / t[0],
        "repeats": len(t),
    }


def synthetic_batches(key, n: int, batch: int, obs_dim: int, act_dim: int) -> dict:
    """``n`` stacked random SAC batches (observations, actions, rewards, 1 % terminals)."""
    k = jax.random.split(key, 5)
    return {
        "obs": jax.random.normal(k[0], (n, batch, obs_dim), jnp.float32),
        "action": jax.random.uniform(k[1], (n, batch, act_dim), jnp.float32, -1.0, 1.0),
        "reward": jax.random.normal(k[2], (n, batch), jnp.float32),
        "next_obs": jax.random.normal(k[3], (n, batch, obs_dim), jnp.float32),
        "terminal": (jax.random.uniform(k[4], (n, batch)) < 0.01).astype(jnp.float32),
    }


def xla_flops(compiled) -> float | None:
    """XLA's ``cost_analysis()`` FLOP count of a compiled function (``None`` without one)."""
    try:
        ca = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - backend without cost analysis
        return None
    if isinstance(ca, list | tuple):
        ca = ca[0] if ca else None
    if not ca or "flops" not in ca:
        return None
    return float(ca["flops"])


class JaxLearner:
    """``n`` SAC updates per compiled call over ``n`` stacked batches, state donated."""

    def __init__(self, sac, batches: dict, n: int, seed: int = 0):
        self.n = n
        self.batches = batches

        def many(state, batches, key):
            def body(s, x):
                b, k = x
                s, m = sac.update(s, b, k)
                return s, m["critic_loss"]

            return jax.lax.scan(body, state, (batches, jax.random.split(key, n)))

        self.state = jax.jit(sac.init)(jax.random.key(seed))
        one = jax.tree_util.tree_map(lambda x: x[0], batches)
        self.xla_flops_per_update = xla_flops(
            jax.jit(sac.update).lower(self.state, one, jax.random.key(0)).compile()
        )
        t = time.perf_counter()
        self.fn = jax.jit(many, donate_argnums=0).lower(self.state, batches, jax.random.key(0))
        self.fn = self.fn.compile()
        self.compile_s = time.perf_counter() - t
        self.calls = 0
        self.last_loss = float("nan")

    def __call__(self) -> float:
        self.calls += 1
        t = time.perf_counter()
        self.state, losses = self.fn(self.state, self.batches, jax.random.key(self.calls))
        jax.block_until_ready((self.state, losses))
        dt = time.perf_counter() - t
        self.last_loss = float(losses[-1])
        return dt


class Matmul:
    """``reps`` products ``[m, k] @ [k, n]`` per call (distinct left operands), operands of
    ``dtype`` (float32 or bfloat16), accumulated in float32."""

    def __init__(self, m: int, k: int, n: int, reps: int, dtype: str = "float32"):
        self.flops = 2 * m * n * k * reps
        kx, kw = jax.random.split(jax.random.key(7))
        self.x = jax.random.normal(kx, (reps, m, k), jnp.float32).astype(dtype)
        self.w = (jax.random.normal(kw, (k, n), jnp.float32) / math.sqrt(k)).astype(dtype)

        # float32: the networks' precision (true float32, no TF32 on GPUs)
        precision = F32_PRECISION if jnp.dtype(dtype) == jnp.float32 else None

        def run(x, w):
            def body(acc, xi):
                y = jnp.matmul(xi, w, preferred_element_type=jnp.float32, precision=precision)
                return acc + y, None

            return jax.lax.scan(body, jnp.zeros((m, n), jnp.float32), x)[0]

        self.fn = jax.jit(run)
        jax.block_until_ready(self.fn(self.x, self.w))

    def __call__(self) -> float:
        t = time.perf_counter()
        jax.block_until_ready(self.fn(self.x, self.w))
        return time.perf_counter() - t
