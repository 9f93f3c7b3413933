"""The one outer training loop, shared by every trainer (docs/spec.md §7-8).

:func:`drive` runs (or resumes) a compiled trainer into a run directory: resume from the
checkpoint, whole chunks, logs (TensorBoard + JSONL), the evaluation and checkpoint
intervals, the progress bar, the NaN/inf stop and the final save. Stage I
(:mod:`darl.train.stage1`), the controller task (:mod:`darl.controller.train`) and Stage II
(:mod:`darl.train.stage2`) differ only in what they plug in: the chunk's argument, the fresh
state, and a :class:`RunView` of their state (what to evaluate, which buffers a checkpoint
may drop, which counters to log and report).

:func:`drive_seeds` is the same loop over several seeds trained together (:mod:`darl.train.
seeds`): one state with a leading seed axis, one compiled chunk (``trainer.chunk_seeds``) for
all, and per seed (a :class:`Member`) everything a separate run has: its run directory,
logs, evaluations (the unbatched ``evaluate`` on that seed's actor and evaluation key),
checkpoints, snapshots and final save (written by :mod:`darl.train.saving`). :func:`drive`
is its one-member case without the seed axis.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from darl.runfmt import checkpoint as ckpt
from darl.train.logger import RunLogger
from darl.train.saving import final_save, save_seed, snapshot
from darl.train.toolkit import (
    Progress,
    TrainingDiverged,
    check_finite,
    chunk_summary,
    eval_tag,
    prepare_run_dir,
)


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


def _no_snapshot(state, env_steps: int) -> dict | None:
    return None


class RunView(NamedTuple):
    """How :func:`drive` reads a trainer's state; the defaults fit the single-agent
    :class:`~darl.train.single.AgentRunState`.

    ``buffers``: the replay buffer fields of the state, which a checkpoint saves compressed
    in its buffer file when ``run.checkpoint_buffers`` and leaves out otherwise (a resumed
    run then starts them empty, from the fresh state); ``actor(state)``: the
    parameters ``trainer.evaluate`` gets; ``updates(state)``: gradient updates done (for
    ``perf/updates_per_s``); ``summary(acc)``: the scalars of a chunk's sums;
    ``scalars(state, env_steps)``: more scalars logged after ``perf/*``;
    ``checkpoint_extra(state)``: the checkpoint sidecar's ``extra``; ``counters(state)``: the
    counters of the returned summary (after ``env_steps``); ``steps_per_s``: whether the
    summary has ``env_steps_per_s``; ``snapshot(state, env_steps)``: the ``stage`` and
    ``method`` of an actor snapshot due at ``env_steps`` (``run.snapshot_interval``), or
    ``None`` when this trainer's actor is not snapshotted there (the default: never).
    """

    buffers: tuple[str, ...] = ("buffer",)
    actor: Callable[[Any], Any] = _actor
    updates: Callable[[Any], int] = _num_updates
    summary: Callable[[dict], dict[str, float]] = chunk_summary
    scalars: Callable[[Any, int], dict] = _updates_logged
    checkpoint_extra: Callable[[Any], dict | None] = _updates_counted
    counters: Callable[[Any], dict] = _updates_counted
    steps_per_s: bool = True
    snapshot: Callable[[Any, int], dict | None] = _no_snapshot


class Member(NamedTuple):
    """One seed of :func:`drive_seeds`: its trainer (config and evaluation key of that seed;
    the compiled functions are shared), ``run`` config, resolved config JSON (written to its
    ``config.json`` and checkpoints), run directory and :class:`RunView`."""

    trainer: Any
    run: Any
    config_json: str
    out: str | Path
    view: RunView = RunView()


def _no_arg(fraction: float) -> tuple[None, dict, str]:
    return None, {}, ""


def drive(
    trainer,
    run,
    config_json: str,
    out: str | Path,
    resume: bool,
    *,
    init: Callable[[], Any] | None = None,
    view: RunView = RunView(),
    **kw,
) -> dict[str, Any]:
    """Run (or resume) a training of ``trainer`` (``init``, ``chunk``, ``evaluate``,
    ``eval_key``) into ``out`` (``run``: a :class:`~darl.runfmt.config.RunConfig`): the one
    run of :func:`drive_seeds` (its keyword arguments), without a seed axis. ``init()`` gives
    the fresh state (default ``trainer.init(PRNGKey(run.seed))``). Returns its summary."""
    if init is None:

        def init():
            return trainer.init(jax.random.PRNGKey(run.seed))

    return drive_seeds([Member(trainer, run, config_json, out, view)], resume, init, **kw)[0]


def drive_seeds(
    members: list[Member],
    resume: bool,
    init: Callable[[], Any],
    *,
    kind: str,
    total_steps: int,
    label: str,
    final: FinalSave,
    loss_tags: Collection[str],
    chunk_arg: Callable[[float], tuple[int | None, dict, str]] = _no_arg,
    method: str | None = None,
    stop_after_chunks: int | None = None,
    on_eval: Callable[[Any, dict, int], None] | None = None,
    batched: bool = False,
) -> list[dict[str, Any]]:
    """Run (or resume) the trainings of ``members`` together, each into its own directory.

    ``batched``: the state ``init()`` gives has a leading axis of ``len(members)`` seeds and
    the chunk is ``trainer.chunk_seeds`` (of the first member's trainer); otherwise there is
    one member and the state is its own. The run is ``ceil(total_steps / (num_envs *
    chunk_iterations))`` whole chunks. On ``resume`` each member's checkpoint of ``kind`` /
    ``method`` replaces its part of the fresh state (all must be at the same step).
    ``chunk_arg(fraction)`` gives the chunk's traced argument (``None``: the chunk takes
    none), extra scalars to log and a progress status text. Checkpoints (``checkpoint.*``)
    are taken every ``run.checkpoint_interval`` env steps, on ``stop_after_chunks`` (a
    simulated kill, for tests) and at the end (without the buffers: a finished run needs
    none); then ``final`` is saved and the buffer files are deleted. A non-finite value of
    a ``loss_tags`` scalar of any seed raises :class:`~darl.train.toolkit.TrainingDiverged`
    (naming the seed when batched) before the chunk is logged or saved. ``on_eval(state,
    evaluation, env_steps)`` is called after every evaluation of a member. Returns one
    summary dict per member (``env_steps``, the view's counters, ``wall_s``,
    ``final_state``: its state, without the buffers when batched; the last evaluation).
    """
    if not batched and len(members) != 1:
        raise ValueError("several members need batched=True")
    d, state = _open(members, init, resume, total_steps, kind, method, batched)
    if resume:
        state = _resume(d, state)
    start_chunk = int(np.max(np.asarray(state.iteration))) // d.run.chunk_iterations
    chunk_steps = d.chunk_steps
    k = len(members)
    progress = Progress(
        d.run.progress, d.total_env_steps, label if k == 1 else f"{label} x{k} seeds"
    )
    last_eval: list[dict[str, float]] = [{} for _ in members]
    t0 = time.perf_counter()
    steps_done0 = start_chunk * chunk_steps
    try:
        ps = d.parts(state)
        if start_chunk == 0:  # the starting point of the validation curve
            last_eval = _evaluate(members, on_eval, 0, ps)
            for lg, ev in zip(d.loggers, last_eval, strict=True):
                lg.log(0, ev)
        for c in range(start_chunk, d.n_chunks):
            arg, extra, status = chunk_arg(min(c * chunk_steps / total_steps, 1.0))
            tc = time.perf_counter()
            upd_before = [m.view.updates(p) for m, p in zip(members, ps, strict=True)]
            if arg is None:
                state, acc = d.chunk_fn(state)
            else:
                state, acc = d.chunk_fn(state, jnp.int32(arg))
            acc = jax.device_get(acc)
            dt = time.perf_counter() - tc
            per_seed = _chunk_scalars(members, acc, batched, loss_tags)
            env_steps = (c + 1) * chunk_steps
            ps = d.parts(state)
            final_chunk = c == d.n_chunks - 1
            due_eval = final_chunk or _crossed(env_steps, d.run.eval_interval, chunk_steps)
            if due_eval:
                last_eval = _evaluate(members, on_eval, env_steps, ps)
            stop = stop_after_chunks is not None and c + 1 - start_chunk >= stop_after_chunks
            save = (
                final_chunk or stop or _crossed(env_steps, d.run.checkpoint_interval, chunk_steps)
            )
            for i in range(k):
                per_seed[i].update(extra)
                per_seed[i].update(_perf_scalars(d, i, ps, upd_before, dt, env_steps))
                if due_eval:
                    per_seed[i].update(last_eval[i])
                d.loggers[i].log(env_steps, per_seed[i])
                if save:  # a finished run needs no buffers to resume
                    save_seed(d, i, state, ps, env_steps, final_chunk)
                if d.run.snapshot_interval and _crossed(
                    env_steps, d.run.snapshot_interval, chunk_steps
                ):
                    snapshot(d, i, ps[i], env_steps)
            succ = np.mean([ev.get("eval/success_rate", float("nan")) for ev in last_eval])
            sc = per_seed[0]
            progress.update(
                env_steps,
                f"{k * sc['perf/env_steps_per_s']:.0f} env/s "
                f"{sc['perf/updates_per_s']:.1f} upd/s {status}eval success {succ:.2f}",
            )
            if stop:
                break
        else:
            final_save(d, final, state, ps, time.perf_counter() - t0)
    finally:
        progress.close()
        for lg in d.loggers:
            lg.close()
    wall = time.perf_counter() - t0
    return _summaries(d, d.parts(state), wall, steps_done0, last_eval)


# --------------------------------------------------------------------------------------
# The pieces of drive_seeds
# --------------------------------------------------------------------------------------


class _Driven(NamedTuple):
    """What :func:`drive_seeds` fixes before its first chunk: the members with their run
    directories, loggers and config dicts, the first member's ``run`` config, the
    checkpoint ``kind`` / ``method``, the replay buffer fields (of the first member's view),
    the chunk geometry, whether the state has a leading seed axis (``batched``) and the
    compiled chunk (``trainer.chunk_seeds`` when batched, else ``trainer.chunk``)."""

    members: list[Member]
    outs: list[Path]
    loggers: list[RunLogger]
    cfg_dicts: list[dict]
    run: Any
    kind: str
    method: str | None
    buffers: tuple[str, ...]
    chunk_steps: int
    n_chunks: int
    total_env_steps: int
    batched: bool
    chunk_fn: Callable

    def no_buffers(self, st):
        """``st`` with its replay buffer fields ``None``."""
        return st.replace(**dict.fromkeys(self.buffers))

    def parts(self, st) -> list:
        """Each member's state (host copies without the buffers when batched)."""
        if not self.batched:
            return [st]
        host = jax.device_get(self.no_buffers(st))
        return [jax.tree.map(lambda x, i=i: x[i], host) for i in range(len(self.members))]

    def seed_state(self, st, i: int, buffers: bool):
        """Member ``i``'s state (with its replay buffers or without: ``None``)."""
        st = st if buffers else self.no_buffers(st)
        return st if not self.batched else jax.tree.map(lambda x: x[i], st)

    def stack(self, trees):
        """The members' states ``trees`` as one state (stacked on a seed axis when batched)."""
        return jax.tree.map(lambda *xs: jnp.stack(xs), *trees) if self.batched else trees[0]


def _open(members, init, resume, total_steps, kind, method, batched) -> tuple[_Driven, Any]:
    """Prepare the members' run directories, build the fresh state ``init()`` and open the
    loggers (each writing its member's config): the :class:`_Driven` run and that state."""
    outs = [prepare_run_dir(m.out, resume) for m in members]
    run = members[0].run
    chunk_steps = run.num_envs * run.chunk_iterations
    n_chunks = -(-total_steps // chunk_steps)
    cfg_dicts = [json.loads(m.config_json) for m in members]
    trainer = members[0].trainer
    chunk_fn = trainer.chunk_seeds if batched else trainer.chunk
    state = init()
    loggers = []
    for m, o in zip(members, outs, strict=True):
        loggers.append(RunLogger(o))
        loggers[-1].write_config(m.config_json)
    d = _Driven(
        members=members,
        outs=outs,
        loggers=loggers,
        cfg_dicts=cfg_dicts,
        run=run,
        kind=kind,
        method=method,
        buffers=members[0].view.buffers,
        chunk_steps=chunk_steps,
        n_chunks=n_chunks,
        total_env_steps=n_chunks * chunk_steps,
        batched=batched,
        chunk_fn=chunk_fn,
    )
    return d, state


def _resume(d: _Driven, state):
    """The fresh ``state`` with each member's part replaced by its checkpoint (its buffers
    too where every checkpoint holds them; all must be at one step), the loggers truncated
    to that step. Warns (for :func:`drive_seeds`' caller) when the buffers refill."""
    loaded, restored = [], []
    for i, o in enumerate(d.outs):
        like = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape[1:] if d.batched else x.shape, x.dtype),
            {f: getattr(state, f) for f in d.buffers},
        )
        template = d.seed_state(state, i, False).replace(**like)
        got, meta = ckpt.load_checkpoint(
            o, template, kind=d.kind, method=d.method, buffers=d.buffers
        )
        loaded.append((got, int(meta["step"])))
        restored.append(meta["buffers_restored"])
    steps = {s for _, s in loaded}
    if len(steps) != 1:
        raise ValueError(
            f"the seeds' checkpoints are at different steps {sorted(steps)}; resume them "
            "as separate runs"
        )
    if all(restored):
        bufs = {f: d.stack([getattr(g, f) for g, _ in loaded]) for f in d.buffers}
    else:  # saved without buffers: refill them from empty (not the uninterrupted run)
        bufs = {f: getattr(state, f) for f in d.buffers}
        if d.run.checkpoint_buffers and loaded[0][1] < d.total_env_steps:
            warnings.warn(
                f"the checkpoint in {d.outs[restored.index(False)]} holds no replay buffers "
                "(saved without them): the resumed run refills them, so it will not "
                "reproduce the uninterrupted run exactly",
                stacklevel=3,
            )
    state = d.stack([d.no_buffers(g) for g, _ in loaded]).replace(**bufs)
    del loaded
    for lg in d.loggers:
        lg.truncate(min(steps))
    return state


def _crossed(step: int, interval: int, chunk_steps: int) -> bool:
    """Whether the chunk ending at env step ``step`` crossed a multiple of ``interval``."""
    return step // interval > (step - chunk_steps) // interval


def _evaluate(members: list[Member], on_eval, step: int, ps: list) -> list[dict[str, float]]:
    """Each member's evaluation (``trainer.evaluate`` of its view's actor of its state in
    ``ps`` with its evaluation key) as ``eval/*`` floats, after calling ``on_eval``."""
    out = []
    for m, p in zip(members, ps, strict=True):
        ev = jax.device_get(m.trainer.evaluate(m.view.actor(p), m.trainer.eval_key))
        ev = {eval_tag(k): float(v) for k, v in ev.items()}
        if on_eval is not None:
            on_eval(p, ev, step)
        out.append(ev)
    return out


def _chunk_scalars(members: list[Member], acc, batched: bool, loss_tags) -> list[dict]:
    """Each member's scalars of the chunk's (host) sums ``acc`` (its view's summary); raises
    :class:`~darl.train.toolkit.TrainingDiverged` on a non-finite ``loss_tags`` scalar."""
    per_seed = []
    for i, m in enumerate(members):
        a_i = acc if not batched else jax.tree.map(lambda x, i=i: x[i], acc)
        scalars = m.view.summary(a_i)
        try:
            check_finite(scalars, set(loss_tags))
        except TrainingDiverged as e:
            if not batched:
                raise
            raise TrainingDiverged(f"seed {m.run.seed}: {e}") from None
        per_seed.append(scalars)
    return per_seed


def _perf_scalars(d: _Driven, i: int, ps: list, upd_before: list, dt: float, env_steps: int):
    """Member ``i``'s ``perf/*`` rates of a chunk of ``dt`` seconds and its view's scalars."""
    m = d.members[i]
    return {
        "perf/env_steps_per_s": d.chunk_steps / dt,
        "perf/updates_per_s": (m.view.updates(ps[i]) - upd_before[i]) / dt,
        **m.view.scalars(ps[i], env_steps),
    }


def _summaries(d: _Driven, ps: list, wall: float, steps_done0: int, last_eval: list) -> list:
    """Each member's summary (see :func:`drive_seeds`) of its final state in ``ps``."""
    summaries = []
    for i, m in enumerate(d.members):
        done_steps = int(ps[i].iteration) * d.run.num_envs
        summary: dict[str, Any] = {
            "env_steps": done_steps,
            **m.view.counters(ps[i]),
            "wall_s": wall,
        }
        if m.view.steps_per_s:
            summary["env_steps_per_s"] = (done_steps - steps_done0) / max(wall, 1e-9)
        summaries.append({**summary, "final_state": ps[i], **last_eval[i]})
    return summaries
