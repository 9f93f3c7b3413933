"""The one outer training loop, shared by every trainer (SPEC §7-8).

:func:`drive` runs (or resumes) a compiled trainer into a run directory: resume from the
checkpoint, whole chunks, logs (TensorBoard + JSONL), the evaluation and checkpoint
intervals, the progress bar, the NaN/inf stop and the final save. Stage I
(:mod:`darl.train.stage1`), the controller task (:mod:`darl.train.controller`) and Stage II
(:mod:`darl.train.stage2`) differ only in what they plug in: the chunk's argument, the fresh
state, and a :class:`RunView` of their state (what to evaluate, which buffers a checkpoint
may drop, which counters to log and report).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from darl.train import checkpoint as ckpt
from darl.train.logger import RunLogger
from darl.train.toolkit import Progress, check_finite, chunk_summary, eval_tag, prepare_run_dir


class FinalSave(NamedTuple):
    """What a finished run saves: ``fn(state)`` as checkpoint ``name`` of ``kind``, with
    ``extra(wall_s, env_steps)`` (JSON-able) in its sidecar."""

    name: str
    kind: str
    fn: Callable[[Any], Any]
    extra: Callable[[float, int], dict] = lambda wall, steps: {}


def _actor(state):
    return state.learner.actor_params


def _num_updates(state) -> int:
    return int(state.num_updates)


def _updates_logged(state, env_steps: int) -> dict:
    return {"train/updates": _num_updates(state)}


def _updates_counted(state) -> dict:
    return {"updates": _num_updates(state)}


def _unchanged(state, scalars: dict, env_steps: int):
    return state


class RunView(NamedTuple):
    """How :func:`drive` reads a trainer's state; the defaults fit the single-agent
    :class:`~darl.train.single.AgentRunState`.

    ``buffers``: the state fields a checkpoint leaves out unless ``run.checkpoint_buffers``
    (a resumed run then starts them empty, from the fresh state); ``actor(state)``: the
    parameters ``trainer.evaluate`` gets; ``updates(state)``: gradient updates done (for
    ``perf/updates_per_s``); ``summary(acc)``: the scalars of a chunk's sums;
    ``scalars(state, env_steps)``: more scalars logged after ``perf/*``;
    ``checkpoint_extra(state)``: the checkpoint sidecar's ``extra``; ``counters(state)``: the
    counters of the returned summary (after ``env_steps``); ``steps_per_s``: whether the
    summary has ``env_steps_per_s``; ``advance(state, scalars, env_steps)``: the state the
    next chunk starts from, given this chunk's scalars (Stage II's adaptive handover sets its
    switch step there; default: unchanged).
    """

    buffers: tuple[str, ...] = ("buffer",)
    actor: Callable[[Any], Any] = _actor
    updates: Callable[[Any], int] = _num_updates
    summary: Callable[[dict], dict[str, float]] = chunk_summary
    scalars: Callable[[Any, int], dict] = _updates_logged
    checkpoint_extra: Callable[[Any], dict | None] = _updates_counted
    counters: Callable[[Any], dict] = _updates_counted
    steps_per_s: bool = True
    advance: Callable[[Any, dict, int], Any] = _unchanged


def _no_arg(fraction: float) -> tuple[None, dict, str]:
    return None, {}, ""


def drive(
    trainer,
    run,
    config_json: str,
    out: str | Path,
    resume: bool,
    *,
    kind: str,
    total_steps: int,
    label: str,
    final: FinalSave,
    loss_tags: Collection[str],
    chunk_arg: Callable[[float], tuple[int | None, dict, str]] = _no_arg,
    init: Callable[[], Any] | None = None,
    method: str | None = None,
    view: RunView = RunView(),
    stop_after_chunks: int | None = None,
    on_eval: Callable[[Any, dict, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a training of ``trainer`` (``init``, ``chunk``, ``evaluate``,
    ``eval_key``) into ``out`` (``run``: a :class:`~darl.train.config.RunConfig`).

    The run is ``ceil(total_steps / (num_envs * chunk_iterations))`` whole chunks.
    ``init()`` gives the fresh state (default ``trainer.init(PRNGKey(run.seed))``; called
    after the run-directory check); on ``resume`` the checkpoint of ``kind`` / ``method``
    replaces it. ``chunk_arg(fraction)`` gives the chunk's traced argument (``None``: the
    chunk takes none), extra scalars to log and a progress status text. Checkpoints
    (``checkpoint.*``, of ``kind`` / ``method``) are taken every ``run.checkpoint_interval``
    env steps, on ``stop_after_chunks`` (a simulated kill, for tests) and at the end; then
    ``final`` is saved. A non-finite value of a ``loss_tags`` scalar raises
    :class:`~darl.train.toolkit.TrainingDiverged` before the chunk is logged or saved.
    ``on_eval(state, evaluation, env_steps)`` is called after every evaluation. Returns the
    summary dict (``env_steps``, the view's counters, ``wall_s``, ``final_state``, the last
    evaluation).
    """
    out = prepare_run_dir(out, resume)
    n_envs = run.num_envs
    chunk_steps = n_envs * run.chunk_iterations
    n_chunks = -(-total_steps // chunk_steps)
    total_env_steps = n_chunks * chunk_steps
    cfg_dict = json.loads(config_json)

    state = init() if init is not None else trainer.init(jax.random.PRNGKey(run.seed))
    logger = RunLogger(out)
    logger.write_config(config_json)

    def strip(st):
        return st if run.checkpoint_buffers else st.replace(**dict.fromkeys(view.buffers))

    if resume:
        loaded, meta = ckpt.load_checkpoint(out, strip(state), kind=kind, method=method)
        if not run.checkpoint_buffers:
            loaded = loaded.replace(**{f: getattr(state, f) for f in view.buffers})
        state = loaded
        logger.truncate(int(meta["step"]))
    start_chunk = int(state.iteration) // run.chunk_iterations

    def evaluate(step: int) -> dict[str, float]:
        ev = jax.device_get(trainer.evaluate(view.actor(state), trainer.eval_key))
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
            upd_before = view.updates(state)
            if arg is None:
                state, acc = trainer.chunk(state)
            else:
                state, acc = trainer.chunk(state, jnp.int32(arg))
            scalars = view.summary(acc)
            dt = time.perf_counter() - tc
            check_finite(scalars, set(loss_tags))
            env_steps = (c + 1) * chunk_steps
            state = view.advance(state, scalars, env_steps)
            scalars.update(extra)
            scalars.update(
                {
                    "perf/env_steps_per_s": chunk_steps / dt,
                    "perf/updates_per_s": (view.updates(state) - upd_before) / dt,
                    **view.scalars(state, env_steps),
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
                    strip(state),
                    kind=kind,
                    method=method,
                    step=env_steps,
                    config=cfg_dict,
                    extra=view.checkpoint_extra(state),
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
            ckpt.save_checkpoint(
                out,
                final.fn(state),
                kind=final.kind,
                method=method,
                step=total_env_steps,
                config=cfg_dict,
                name=final.name,
                extra=final.extra(time.perf_counter() - t0, total_env_steps),
            )
    finally:
        progress.close()
        logger.close()
    wall = time.perf_counter() - t0
    done_steps = int(state.iteration) * n_envs
    summary: dict[str, Any] = {"env_steps": done_steps, **view.counters(state), "wall_s": wall}
    if view.steps_per_s:
        summary["env_steps_per_s"] = (done_steps - steps_done0) / max(wall, 1e-9)
    return {**summary, "final_state": state, **last_eval}
