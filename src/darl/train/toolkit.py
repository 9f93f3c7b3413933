"""The trainers' toolkit: the helpers every SAC trainer shares (docs/spec.md §7).

Update scheduling at the exact training intensity (:func:`update_ratio`,
:func:`max_updates_per_iteration`, :func:`run_updates`), the metric template of an update,
the bfloat16 acting caches, finished-episode counts, and the host-side pieces of a run:
run-directory checks, the NaN/inf stop (:class:`TrainingDiverged`), evaluation tags,
per-chunk summaries and the progress bar. Used by the single-agent chunk
(:mod:`darl.train.single`), Stage II (:mod:`darl.train.stage2`) and the outer loop
(:mod:`darl.train.driver`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC, SACConfig, SACState
from darl.agents.seed_axis import SEED_AXIS, any_seed  # noqa: F401  (re-exported)
from darl.errors import TrainingDiverged
from darl.runfmt import checkpoint as ckpt
from darl.world.common import CAUSE_NAMES

LOSS_KEYS = ("critic_loss", "actor_loss", "alpha_loss")


def loop_seeds(n: jax.Array, body: Callable, init, axis: str | None):
    """``fori_loop(0, n, body, init)`` with a per-seed count ``n``: inside a ``vmap`` over
    seeds named ``axis`` the loop runs unmasked when every seed has the same ``n`` (the
    usual case: the update schedule is the same for every seed) and masked otherwise."""
    if axis is None:
        return jax.lax.fori_loop(0, n, body, init)
    hi, lo = jax.lax.pmax(n, axis), jax.lax.pmin(n, axis)
    return jax.lax.cond(
        hi == lo,
        lambda c: jax.lax.fori_loop(0, hi, body, c),
        lambda c: jax.lax.fori_loop(0, n, body, c),
        init,
    )


def update_ratio(config: SACConfig) -> tuple[int, int]:
    """``(p, q)`` with ``p / q = training_intensity / batch_size`` updates per inserted
    transition (intensity as a rational with denominator <= 10^4)."""
    fr = Fraction(config.training_intensity).limit_denominator(10_000) / config.batch_size
    return fr.numerator, fr.denominator


def count_finished(category: jax.Array, n: int, done: jax.Array) -> jax.Array:
    """``[n]`` int32 counts of the finished envs (``done`` ``[E]``) per ``category`` ``[E]``
    value in ``[0, n)`` (end cause, outcome, policy drawn...)."""
    return jnp.sum(jax.nn.one_hot(category, n, dtype=jnp.int32) * done[:, None], axis=0)


def max_updates_per_iteration(inserted_max: int, p: int, q: int) -> int:
    """Upper bound of ``floor((credit + inserted * p) / q)`` with ``credit <= q - 1``
    (``inserted_max``: transitions inserted per update group)."""
    return max(1, (q - 1 + inserted_max * p) // q)


def metric_template(sac: SAC, obs_dim: int, act_dim: int, with_others: int = 0) -> dict:
    """Zero scalars for every metric key of ``sac.update`` (via ``jax.eval_shape``)."""
    state = jax.eval_shape(sac.init, jax.random.PRNGKey(0))
    b = sac.config.batch_size
    batch = {
        "obs": jax.ShapeDtypeStruct((b, obs_dim), jnp.float32),
        "action": jax.ShapeDtypeStruct((b, act_dim), jnp.float32),
        "reward": jax.ShapeDtypeStruct((b,), jnp.float32),
        "next_obs": jax.ShapeDtypeStruct((b, obs_dim), jnp.float32),
        "terminal": jax.ShapeDtypeStruct((b,), jnp.float32),
    }
    others = None
    if with_others:
        others = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((with_others, *x.shape), x.dtype), state.actor_params
        )
    _, m = jax.eval_shape(sac.update, state, batch, jax.random.PRNGKey(0), jnp.float32(0.0), others)
    return {k: jnp.zeros((), jnp.float32) for k in m}


def acting_cache(sac: SAC, actor_params):
    """The acting-parameter cache a chunk carries: with ``matmul_dtype="bfloat16"`` the
    kernels cast once (:meth:`SAC.acting_params`); float32: nothing (``()``), the chunk acts
    with the learner's parameters (no extra loop-carried copy)."""
    if sac.config.matmul_dtype == "float32":
        return ()
    return sac.acting_params(actor_params)


def acting_from(sac: SAC, cache, actor_params):
    """The parameters to act with: the cache (bfloat16) or ``actor_params`` (float32)."""
    return actor_params if sac.config.matmul_dtype == "float32" else cache


def refresh_acting(sac: SAC, changed: jax.Array, actor_params, cache, axis: str | None = None):
    """The cache after a training iteration: ``sac.acting_params(actor_params)`` when the
    learner ``changed`` (an update ran), else ``cache`` (so bfloat16 kernels are cast once
    per update round, not at every step); float32: ``()``. Over a seed ``axis``: recast for
    every seed when any changed (the same values for an unchanged learner)."""
    if sac.config.matmul_dtype == "float32":
        return ()
    return jax.lax.cond(any_seed(changed, axis), sac.acting_params, lambda _: cache, actor_params)


def run_updates(
    update_fn: Callable,
    learner: SACState,
    buffer: replay.ReplayBuffer,
    key: jax.Array,
    n: jax.Array,
    max_n: int,
    batch_size: int,
    zeros: dict,
    axis: str | None = None,
    n_step: int = 1,
    gamma: float | None = None,
):
    """``n`` (traced, <= ``max_n``) sequential ``update_fn(learner, batch, key)`` steps on
    batches from one :func:`replay.sample_many` pass; skipped entirely when ``n == 0`` or the
    buffer has no sampleable transition. Returns ``(learner, metric_sums, n_done)``.
    ``axis``: the seed axis when run inside a ``vmap`` over seeds (:func:`any_seed`);
    ``n_step`` / ``gamma``: multi-step returns (``sac.n_step``, :func:`replay.sample_many`)."""

    def do(operand):
        learner, key = operand
        k_s, k_u = jax.random.split(key)
        batches = replay.sample_many(buffer, k_s, max_n, batch_size, axis, n_step, gamma)
        nonempty = batches.pop("nonempty")
        n_eff = jnp.where(nonempty, n, 0).astype(jnp.int32)

        def body(i, carry):
            learner, sums = carry
            batch = jax.tree.map(lambda x: x[i], batches)
            learner, m = update_fn(learner, batch, jax.random.fold_in(k_u, i))
            return learner, {k: sums[k] + m[k] for k in sums}

        learner, sums = loop_seeds(n_eff, body, (learner, zeros), axis)
        return learner, sums, n_eff

    def skip(operand):
        return operand[0], zeros, jnp.zeros((), jnp.int32)

    return jax.lax.cond(any_seed(n > 0, axis), do, skip, (learner, key))


def check_finite(metrics: dict[str, float], keys=None) -> None:
    """Raise :class:`TrainingDiverged` naming the non-finite losses/metrics."""
    bad = [k for k, v in metrics.items() if (keys is None or k in keys) and not math.isfinite(v)]
    if bad:
        raise TrainingDiverged(
            f"non-finite training metric(s) {sorted(bad)}: training stopped, the last good "
            "checkpoint is kept"
        )


def prepare_run_dir(out: str | Path, resume: bool) -> Path:
    """Create ``out``; refuse to overwrite a run unless resuming, and require one to resume."""
    out = Path(out)
    has = ckpt.exists(out) or ckpt.exists(out, "checkpoint.prev")
    if resume and not has:
        raise FileNotFoundError(f"--resume: no checkpoint in {out}")
    if not resume and has:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or pick --out")
    out.mkdir(parents=True, exist_ok=True)
    return out


class Progress:
    """A rich progress bar (env steps/s, updates/s, a status text, ETA) or a no-op."""

    def __init__(self, enabled: bool, total: int, description: str):
        self._p = None
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._p = RichProgress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[status]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
            )
            self._p.start()
            self._task = self._p.add_task(description, total=total, status="compiling")

    def update(self, completed: int, status: str) -> None:
        if self._p is not None:
            self._p.update(self._task, completed=completed, status=status)

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()


def eval_key(seed: int, tag: int) -> jax.Array:
    """The fixed evaluation key of a run of ``seed``: ``fold_in(PRNGKey(seed), tag)``
    (``tag``: the trainer's; the same episodes at every evaluation of the run)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), tag)


def reseed(trainer, config):
    """``trainer`` (built for ``config`` at another ``run.seed``; its compiled functions do not
    depend on the seed) as the trainer of ``config``: its config and evaluation key."""
    return trainer._replace(config=config, eval_key=eval_key(config.run.seed, trainer.eval_tag))


def eval_tag(k: str) -> str:
    """``success_rate`` -> ``eval/success_rate``; ``stochastic/x`` -> ``eval_stochastic/x``."""
    return f"eval_{k}" if k.startswith("stochastic/") else f"eval/{k}"


class EvalPolicy(NamedTuple):
    """A learned actor as a :class:`darl.agents.policy.Policy` for the evaluation rollouts."""

    init: Callable
    act: Callable
    name: str = "sac"


def chunk_summary(acc: dict, prefix: str = "train") -> dict[str, float]:
    """Per-chunk means for logging from the accumulators returned by ``chunk``."""
    acc = jax.device_get(acc)
    out: dict[str, float] = {}
    n_upd = int(acc["updates"])
    out[f"{prefix}/updates_in_chunk"] = n_upd
    if n_upd > 0:
        for k, v in acc["metric_sums"].items():
            out[f"{prefix}/{k}"] = float(v) / n_upd
    eps = int(acc["episodes"])
    out[f"{prefix}/episodes"] = eps
    if eps > 0:
        out[f"{prefix}/return_mean"] = float(acc["return_sum"]) / eps
        out[f"{prefix}/length_mean"] = float(acc["length_sum"]) / eps
        for i, name in enumerate(CAUSE_NAMES):
            if i > 0:
                out[f"{prefix}/{name}_rate"] = float(acc["causes"][i]) / eps
    return out
