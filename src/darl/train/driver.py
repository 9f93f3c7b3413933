"""The single-agent SAC trainers' shared parts: one compiled chunk and one outer loop.

Stage I (:mod:`darl.train.stage1`) and the controller task
(:mod:`darl.train.controller`) differ only in their environment, their
evaluation and what they save at the end. Both use:

* :func:`make_chunk`: ``chunk(state, arg)`` runs ``iters`` iterations in one ``lax.scan``
  (act, step the vectorised auto-reset envs, insert into the replay buffer, the due gradient
  updates at the exact training intensity; see the Stage I module docstring). ``arg`` is a
  traced per-chunk argument of the env's reset (the Stage I obstacle count), so it never
  recompiles;
* :func:`drive`: resume, chunks, logs (TensorBoard + JSONL), the evaluation and checkpoint
  intervals, the progress bar, the NaN stop and the final save.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import flax
import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC, SACConfig, SACState
from darl.train import checkpoint as ckpt
from darl.train.logger import RunLogger
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import auto_reset

LOSS_KEYS = ("critic_loss", "actor_loss", "alpha_loss")


class TrainingDiverged(RuntimeError):
    """A loss became NaN/inf; the message names it. The last good checkpoint is kept."""


# --------------------------------------------------------------------------------------
# Shared helpers (also used by the Stage II trainer)
# --------------------------------------------------------------------------------------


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


def refresh_acting(sac: SAC, changed: jax.Array, actor_params, cache):
    """The cache after a training iteration: ``sac.acting_params(actor_params)`` when the
    learner ``changed`` (an update ran), else ``cache`` (so bfloat16 kernels are cast once
    per update round, not at every step); float32: ``()``."""
    if sac.config.matmul_dtype == "float32":
        return ()
    return jax.lax.cond(changed, sac.acting_params, lambda _: cache, actor_params)


def run_updates(
    update_fn: Callable,
    learner: SACState,
    buffer: replay.ReplayBuffer,
    key: jax.Array,
    n: jax.Array,
    max_n: int,
    batch_size: int,
    zeros: dict,
):
    """``n`` (traced, <= ``max_n``) sequential ``update_fn(learner, batch, key)`` steps on
    batches from one :func:`replay.sample_many` pass; skipped entirely when ``n == 0`` or the
    buffer has no sampleable transition. Returns ``(learner, metric_sums, n_done)``."""

    def do(operand):
        learner, key = operand
        k_s, k_u = jax.random.split(key)
        batches = replay.sample_many(buffer, k_s, max_n, batch_size)
        nonempty = batches.pop("nonempty")
        n_eff = jnp.where(nonempty, n, 0).astype(jnp.int32)

        def body(i, carry):
            learner, sums = carry
            batch = jax.tree.map(lambda x: x[i], batches)
            learner, m = update_fn(learner, batch, jax.random.fold_in(k_u, i))
            return learner, {k: sums[k] + m[k] for k in sums}

        learner, sums = jax.lax.fori_loop(0, n_eff, body, (learner, zeros))
        return learner, sums, n_eff

    def skip(operand):
        return operand[0], zeros, jnp.zeros((), jnp.int32)

    return jax.lax.cond(n > 0, do, skip, (learner, key))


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


def eval_tag(k: str) -> str:
    """``success_rate`` -> ``eval/success_rate``; ``stochastic/x`` -> ``eval_stochastic/x``."""
    return f"eval_{k}" if k.startswith("stochastic/") else f"eval/{k}"


class _EvalPolicy(NamedTuple):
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


@flax.struct.dataclass
class AgentRunState:
    """Whole training state of a single-agent run (a pytree; checkpointed at chunk boundaries).

    ``iteration``: iterations done (env steps = iteration * num_envs); ``credit``: update
    accumulator numerator in [0, q); ``num_updates``: gradient updates done;
    ``ep_return`` / ``ep_length``: running per-env episode return and length.
    """

    learner: SACState
    buffer: replay.ReplayBuffer | None
    env_state: Any
    obs: jax.Array
    key: jax.Array
    iteration: jax.Array
    credit: jax.Array
    num_updates: jax.Array
    ep_return: jax.Array
    ep_length: jax.Array


class Trainer(NamedTuple):
    """Pure (jitted) functions of one single-agent run."""

    config: Any
    env_params: Any
    sac: SAC
    ratio: tuple[int, int]
    max_updates: int
    init: Callable[[jax.Array], AgentRunState]
    chunk: Callable[[AgentRunState, jax.Array], tuple[AgentRunState, dict]]
    evaluate: Callable[[Any, jax.Array], dict]
    eval_key: jax.Array


def jit_trainer(config, env, sac: SAC, ratio, max_n: int, init, chunk, evaluate, eval_tag_: int):
    """The :class:`Trainer` of the pure ``init`` / ``chunk`` / ``evaluate`` (jitted; the chunk
    donates its state); its evaluation key is ``fold_in(PRNGKey(run.seed), eval_tag_)``."""
    return Trainer(
        config=config,
        env_params=env,
        sac=sac,
        ratio=ratio,
        max_updates=max_n,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        evaluate=jax.jit(evaluate),
        eval_key=jax.random.fold_in(jax.random.PRNGKey(config.run.seed), eval_tag_),
    )


def make_init(sac: SAC, n_envs: int, capacity: int, n_float: int, n_hist: int, reset0):
    """``init(key)`` of a run: a fresh learner, an empty buffer, ``n_envs`` envs from
    ``reset0(key) -> (env_state, obs)``."""

    def init(key: jax.Array) -> AgentRunState:
        k_learner, k_env, k_run = jax.random.split(key, 3)
        env_state, obs = jax.vmap(reset0)(jax.random.split(k_env, n_envs))
        return AgentRunState(
            learner=sac.init(k_learner),
            buffer=replay.init_buffer(capacity, n_envs, n_float, n_hist, sac.act_dim),
            env_state=env_state,
            obs=obs,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            credit=jnp.zeros((), jnp.int32),
            num_updates=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((n_envs,), jnp.float32),
            ep_length=jnp.zeros((n_envs,), jnp.int32),
        )

    return init


def make_chunk(
    sac: SAC,
    env,
    n_envs: int,
    iters: int,
    every: int,
    ratio,
    max_n: int,
    zeros,
    reset,
    step,
    observe,
):
    """``chunk(state, arg)``: ``iters`` iterations of ``n_envs`` envs (``reset(key, env, arg)``,
    ``step(key, state, action, env)``, ``observe(state, env)``) and their SAC updates. Returns
    ``(state, stats)`` with per-chunk sums: ``updates``, ``metric_sums``, ``episodes``,
    ``causes`` (finished episodes per end cause), ``return_sum``, ``length_sum``."""
    scfg = sac.config
    p, q = ratio

    def chunk(state: AgentRunState, arg: jax.Array):
        step_auto = auto_reset(lambda k, prm: reset(k, prm, arg), step, observe)
        vstep = jax.vmap(lambda k, s, a: step_auto(k, s, a, env))

        def body(carry, _):
            st, acc, acting = carry
            key, k_act, k_rand, k_env, k_upd = jax.random.split(st.key, 5)
            warm = st.iteration * n_envs < scfg.warmup_steps
            a_pol = sac.act(acting_from(sac, acting, st.learner.actor_params), st.obs, k_act, False)
            a_rand = jax.random.uniform(k_rand, (n_envs, sac.act_dim), minval=-1.0, maxval=1.0)
            action = jnp.where(warm, a_rand, a_pol)
            env_state, obs, reward, term, trunc, info = vstep(
                jax.random.split(k_env, n_envs), st.env_state, action
            )
            buffer = replay.insert(
                st.buffer, st.obs, action, reward, term, trunc, jnp.ones((n_envs,), bool)
            )
            # update scheduling: exact integer credit, after the warm-up
            credit = st.credit + jnp.where(~warm, n_envs * p, 0)
            group_end = (st.iteration + 1) % every == 0
            n_upd = jnp.where(group_end, credit // q, 0).astype(jnp.int32)
            credit = jnp.where(group_end, credit % q, credit)
            learner, sums, n_done = run_updates(
                sac.update, st.learner, buffer, k_upd, n_upd, max_n, scfg.batch_size, zeros
            )
            acting = refresh_acting(sac, n_done > 0, learner.actor_params, acting)
            done = term | trunc
            ep_return = st.ep_return + reward
            ep_length = st.ep_length + 1
            causes = count_finished(info["cause"], len(CAUSE_NAMES), done)
            acc = dict(
                updates=acc["updates"] + n_done,
                metric_sums={k: acc["metric_sums"][k] + sums[k] for k in sums},
                episodes=acc["episodes"] + jnp.sum(done, dtype=jnp.int32),
                causes=acc["causes"] + causes,
                return_sum=acc["return_sum"] + jnp.sum(jnp.where(done, ep_return, 0.0)),
                length_sum=acc["length_sum"] + jnp.sum(jnp.where(done, ep_length, 0)),
            )
            new = st.replace(
                learner=learner,
                buffer=buffer,
                env_state=env_state,
                obs=obs,
                key=key,
                iteration=st.iteration + 1,
                credit=credit.astype(jnp.int32),
                num_updates=st.num_updates + n_done,
                ep_return=jnp.where(done, 0.0, ep_return),
                ep_length=jnp.where(done, 0, ep_length),
            )
            return (new, acc, acting), None

        acc0 = dict(
            updates=jnp.zeros((), jnp.int32),
            metric_sums=zeros,
            episodes=jnp.zeros((), jnp.int32),
            causes=jnp.zeros((len(CAUSE_NAMES),), jnp.int32),
            return_sum=jnp.zeros((), jnp.float32),
            length_sum=jnp.zeros((), jnp.int32),
        )
        acting0 = acting_cache(sac, state.learner.actor_params)
        (state, acc, _), _ = jax.lax.scan(body, (state, acc0, acting0), None, length=iters)
        return state, acc

    return chunk


class FinalSave(NamedTuple):
    """What a finished run saves: ``fn(state)`` as checkpoint ``name`` of ``kind``, with
    ``extra(wall_s, env_steps)`` (JSON-able) in its sidecar."""

    name: str
    kind: str
    fn: Callable[[AgentRunState], Any]
    extra: Callable[[float, int], dict] = lambda wall, steps: {}


def drive(
    trainer: Trainer,
    run,
    config_json: str,
    out: str | Path,
    resume: bool,
    *,
    kind: str,
    total_steps: int,
    label: str,
    chunk_arg: Callable[[float], tuple[int, dict, str]],
    final: FinalSave,
    loss_keys: tuple[str, ...],
    stop_after_chunks: int | None = None,
    on_eval: Callable[[AgentRunState, dict, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a single-agent training into ``out`` (``run``: a
    :class:`~darl.train.config.RunConfig`). ``chunk_arg(fraction)`` gives the
    chunk's traced argument, extra scalars to log and a progress status text. Returns the
    summary dict of the trainers (``env_steps``, ``updates``, ``wall_s``, the last evaluation).
    ``on_eval(state, evaluation, env_steps)`` is called after every evaluation."""
    out = prepare_run_dir(out, resume)
    n_envs = run.num_envs
    chunk_steps = n_envs * run.chunk_iterations
    n_chunks = -(-total_steps // chunk_steps)
    total_env_steps = n_chunks * chunk_steps
    cfg_dict = json.loads(config_json)

    logger = RunLogger(out)
    logger.write_config(config_json)
    state = trainer.init(jax.random.PRNGKey(run.seed))
    if resume:
        template = state if run.checkpoint_buffers else state.replace(buffer=None)
        loaded, meta = ckpt.load_checkpoint(out, template, kind=kind)
        if not run.checkpoint_buffers:
            loaded = loaded.replace(buffer=state.buffer)
        state = loaded
        logger.truncate(int(meta["step"]))
    start_chunk = int(state.iteration) // run.chunk_iterations

    def evaluate(step: int) -> dict[str, float]:
        ev = jax.device_get(trainer.evaluate(state.learner.actor_params, trainer.eval_key))
        ev = {eval_tag(k): float(v) for k, v in ev.items()}
        if on_eval is not None:
            on_eval(state, ev, step)
        return ev

    def crossed(step: int, interval: int) -> bool:
        return step // interval > (step - chunk_steps) // interval

    progress = Progress(run.progress, total_env_steps, label)
    last_eval: dict[str, float] = {}
    t0 = time.perf_counter()
    steps_done0 = int(state.iteration) * n_envs
    try:
        if start_chunk == 0:  # the starting point of the validation curve
            last_eval = evaluate(0)
            logger.log(0, last_eval)
        for c in range(start_chunk, n_chunks):
            arg, extra, status = chunk_arg(min(c * chunk_steps / total_steps, 1.0))
            tc = time.perf_counter()
            upd_before = int(state.num_updates)
            state, acc = trainer.chunk(state, jnp.int32(arg))
            scalars = chunk_summary(acc)
            dt = time.perf_counter() - tc
            check_finite(scalars, {f"train/{k}" for k in loss_keys})
            env_steps = (c + 1) * chunk_steps
            n_updates = int(state.num_updates)
            scalars.update(extra)
            scalars.update(
                {
                    "perf/env_steps_per_s": chunk_steps / dt,
                    "perf/updates_per_s": (n_updates - upd_before) / dt,
                    "train/updates": n_updates,
                }
            )
            final_chunk = c == n_chunks - 1
            if final_chunk or crossed(env_steps, run.eval_interval):
                last_eval = evaluate(env_steps)
                scalars.update(last_eval)
            logger.log(env_steps, scalars)
            stop = stop_after_chunks is not None and c + 1 - start_chunk >= stop_after_chunks
            if final_chunk or stop or crossed(env_steps, run.checkpoint_interval):
                ckpt.save_checkpoint(
                    out,
                    state if run.checkpoint_buffers else state.replace(buffer=None),
                    kind=kind,
                    step=env_steps,
                    config=cfg_dict,
                    extra={"updates": n_updates},
                )
            succ = last_eval.get("eval/success_rate", float("nan"))
            progress.update(
                env_steps,
                f"{scalars['perf/env_steps_per_s']:.0f} env/s "
                f"{scalars['perf/updates_per_s']:.1f} upd/s {status}eval success {succ:.2f}",
            )
            if stop:
                break
        else:
            extra = final.extra(time.perf_counter() - t0, total_env_steps)
            ckpt.save_checkpoint(
                out,
                final.fn(state),
                kind=final.kind,
                step=total_env_steps,
                config=cfg_dict,
                name=final.name,
                extra=extra,
            )
    finally:
        progress.close()
        logger.close()
    wall = time.perf_counter() - t0
    done_steps = int(state.iteration) * n_envs
    return {
        "env_steps": done_steps,
        "updates": int(state.num_updates),
        "wall_s": wall,
        "env_steps_per_s": (done_steps - steps_done0) / max(wall, 1e-9),
        "final_state": state,
        **last_eval,
    }
