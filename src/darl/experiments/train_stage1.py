"""Stage I trainer: SAC on the obstacle-avoidance environment with the obstacle curriculum.

Design (purejaxrl / brax style): :func:`make_stage1_trainer` builds pure functions once per
config; :meth:`Stage1Trainer.chunk` runs ``run.chunk_iterations`` iterations inside ONE jitted
``lax.scan``. One iteration:

1. act in every env: uniform random actions while fewer than ``sac.warmup_steps`` env steps
   have been taken, then a sample of the SAC actor (stochastic);
2. step the ``num_envs`` vectorised envs (``vmap`` of :func:`darl.world.rollout.auto_reset`);
3. insert the ``num_envs`` transitions into the replay buffer (one column per env; the next
   observation is the next row of the column, see :mod:`darl.agents.replay`);
4. gradient updates at the training intensity (RLlib meaning, SPEC §7): with the exact
   rational ``p / q = training_intensity / batch_size`` updates per inserted transition, an
   integer credit accumulates ``p`` per inserted transition and ``floor(credit / q)`` updates
   run (``credit <- credit mod q``). So over any run, updates = floor(inserted * p / q)
   exactly, deterministically, for fractional ratios too (e.g. 16 envs, intensity 3, batch
   256: 3 updates every 16 iterations). Updates start after the warm-up. The due updates run
   at the end of every ``run.update_every``-th iteration, all from one
   :func:`darl.agents.replay.sample_many` call (O(columns + batch) per group).

Python runs only between chunks: the curriculum obstacle count of the chunk
(:func:`darl.world.stage1.curriculum_obstacles` of the progress fraction at the chunk start,
passed as a traced argument, so it never recompiles), logs, NaN/inf checks, evaluation and
checkpoints. Evaluation plays ``run.eval_episodes`` episodes at ``o_max`` obstacles with the
deterministic actor on a fixed key derived from the seed (the same episodes every time), at
step 0 (the untrained policy), every ``run.eval_interval`` env steps and at the end.

Determinism and resume: everything derives from ``run.seed`` and the state carries its key;
chunk boundaries are fixed by the config, and checkpoints are taken at chunk boundaries (with
the replay buffer when ``run.checkpoint_buffers``), so a resumed run reproduces an
uninterrupted one exactly (tested at smoke size). Without buffers a resumed run refills an
empty buffer, which is valid but not identical.

Run length: ``ceil(total_steps / (num_envs * chunk_iterations))`` whole chunks.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import flax
import jax
import jax.numpy as jnp
import numpy as np

from darl.agents import replay
from darl.agents.sac import SAC, SACConfig, SACState, make_sac
from darl.experiments import checkpoint as ckpt
from darl.experiments.logger import RunLogger
from darl.experiments.train_config import TrainConfig
from darl.world import stage1
from darl.world.common import CAUSE_NAMES, GOAL
from darl.world.rollout import auto_reset, rollout_stage1

#: Stage I evader observation layout in the replay buffer: 6 floats + the histogram (uint8).
N_FLOAT_OBS = 6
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


# --------------------------------------------------------------------------------------
# Stage I
# --------------------------------------------------------------------------------------


@flax.struct.dataclass
class Stage1State:
    """Whole Stage I training state (a pytree; checkpointed at chunk boundaries).

    ``iteration``: iterations done (env steps = iteration * num_envs); ``credit``: update
    accumulator numerator in [0, q); ``num_updates``: gradient updates done;
    ``ep_return`` / ``ep_length``: running per-env episode return and length.
    """

    learner: SACState
    buffer: replay.ReplayBuffer | None
    env_state: stage1.Stage1State
    obs: jax.Array
    key: jax.Array
    iteration: jax.Array
    credit: jax.Array
    num_updates: jax.Array
    ep_return: jax.Array
    ep_length: jax.Array


class Stage1Trainer(NamedTuple):
    """Pure functions of a Stage I run (see :func:`make_stage1_trainer`)."""

    config: TrainConfig
    env_params: stage1.ObstacleAvoidanceParams
    sac: SAC
    ratio: tuple[int, int]
    max_updates: int
    init: Callable[[jax.Array], Stage1State]
    chunk: Callable[[Stage1State, jax.Array], tuple[Stage1State, dict]]
    evaluate: Callable[[Any, jax.Array], dict]
    eval_key: jax.Array


@functools.lru_cache(maxsize=8)
def make_stage1_trainer(config: TrainConfig) -> Stage1Trainer:
    """Build (and cache per config, so that repeated runs in one process share compiled
    code) the jitted ``init``, ``chunk`` and ``evaluate`` of a Stage I run.

    ``chunk(state, num_obstacles)`` advances ``run.chunk_iterations`` iterations and returns
    ``(state, stats)`` with per-chunk sums: ``updates``, ``metric_sums`` (of every SAC metric),
    ``episodes``, ``causes`` ``[5]`` (finished episodes by end cause), ``return_sum``,
    ``length_sum``. The state argument is donated (in-place buffer updates).
    ``evaluate(actor_params, key)`` returns outcome rates at ``o_max`` obstacles of the
    deterministic actor (and ``stochastic/*`` of the sampling one with
    ``run.eval_stochastic``).
    """
    env = config.stage1_env()
    scfg = config.sac
    n_envs = config.run.num_envs
    obs_dim, act_dim = env.evader_obs_dim, 3
    sac = make_sac(scfg, obs_dim, act_dim)
    p, q = update_ratio(scfg)
    every = config.run.update_every
    max_n = max_updates_per_iteration(n_envs * every, p, q)
    zeros = metric_template(sac, obs_dim, act_dim)
    n_hist = obs_dim - N_FLOAT_OBS
    iters = config.run.chunk_iterations
    o_max = config.stage1.o_max

    def init(key: jax.Array) -> Stage1State:
        k_learner, k_env, k_run = jax.random.split(key, 3)
        learner = sac.init(k_learner)
        buffer = replay.init_buffer(scfg.buffer_capacity, n_envs, N_FLOAT_OBS, n_hist, act_dim)
        env_state, obs = jax.vmap(lambda k: stage1.reset(k, env, config.stage1.o_min))(
            jax.random.split(k_env, n_envs)
        )
        return Stage1State(
            learner=learner,
            buffer=buffer,
            env_state=env_state,
            obs=obs,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            credit=jnp.zeros((), jnp.int32),
            num_updates=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((n_envs,), jnp.float32),
            ep_length=jnp.zeros((n_envs,), jnp.int32),
        )

    def chunk(state: Stage1State, num_obstacles: jax.Array):
        reset_fn = lambda k, prm: stage1.reset(k, prm, num_obstacles)
        step_auto = auto_reset(reset_fn, stage1.step, stage1.observe)
        vstep = jax.vmap(lambda k, s, a: step_auto(k, s, a, env))

        def body(carry, _):
            st, acc, acting = carry
            key, k_act, k_rand, k_env, k_upd = jax.random.split(st.key, 5)
            env_steps = st.iteration * n_envs
            warm = env_steps < scfg.warmup_steps
            a_pol = sac.act(acting_from(sac, acting, st.learner.actor_params), st.obs, k_act, False)
            a_rand = jax.random.uniform(k_rand, (n_envs, act_dim), minval=-1.0, maxval=1.0)
            action = jnp.where(warm, a_rand, a_pol)
            env_state, obs, reward, term, trunc, info = vstep(
                jax.random.split(k_env, n_envs), st.env_state, action
            )
            buffer = replay.insert(
                st.buffer, st.obs, action, reward, term, trunc, jnp.ones((n_envs,), bool)
            )
            # update scheduling: exact integer credit, after the warm-up
            learning = ~warm
            credit = st.credit + jnp.where(learning, n_envs * p, 0)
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

    def evaluate_mode(actor_params, key, deterministic):
        acting = sac.acting_params(actor_params)

        def act(k, obs, env_state, carry):
            return sac.act(acting, obs, k, deterministic), carry

        policy = _EvalPolicy(lambda k, s: (), act)
        res = rollout_stage1(key, env, policy, config.run.eval_episodes, o_max)
        out = {
            f"{name}_rate": jnp.mean(res["cause"] == i)
            for i, name in enumerate(CAUSE_NAMES)
            if i > 0
        }
        out["success_rate"] = jnp.mean(res["cause"] == GOAL)
        out["return_mean"] = jnp.mean(res["return"])
        out["length_mean"] = jnp.mean(res["length"])
        return out

    def evaluate(actor_params, key):
        out = evaluate_mode(actor_params, key, True)
        if config.run.eval_stochastic:
            sto = evaluate_mode(actor_params, key, False)
            out.update({f"stochastic/{k}": v for k, v in sto.items()})
        return out

    return Stage1Trainer(
        config=config,
        env_params=env,
        sac=sac,
        ratio=(p, q),
        max_updates=max_n,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        evaluate=jax.jit(evaluate),
        eval_key=jax.random.fold_in(jax.random.PRNGKey(config.run.seed), 0x5EED),
    )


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


def _strip_buffer(state: Stage1State, keep: bool) -> Stage1State:
    return state if keep else state.replace(buffer=None)


def train_stage1(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    stop_after_chunks: int | None = None,
    trainer: Stage1Trainer | None = None,
) -> dict[str, Any]:
    """Run (or resume) Stage I into the run directory ``out``.

    Writes ``config.json``, ``versions.json``, ``metrics.jsonl``, ``tb/``, ``checkpoint.*``
    (full state), ``evader.*`` (the final SAC learner, read by Stage II). Returns a summary
    dict (``env_steps``, ``updates``, the last evaluation, timings). ``stop_after_chunks``
    stops early (simulating a killed run; used by tests); ``trainer`` reuses
    compiled functions of :func:`make_stage1_trainer` for the same config. Raises :class:`TrainingDiverged`
    on NaN/inf losses, ``ValueError`` / ``FileNotFoundError`` for run-directory problems.
    """
    out = prepare_run_dir(out, resume)
    if trainer is None:
        trainer = make_stage1_trainer(config)
    elif trainer.config != config:
        raise ValueError("trainer was built for another config")
    run = config.run
    n_envs = run.num_envs
    chunk_steps = n_envs * run.chunk_iterations
    n_chunks = -(-config.stage1.total_steps // chunk_steps)
    total_env_steps = n_chunks * chunk_steps
    cfg_dict = config.to_dict()

    logger = RunLogger(out)
    logger.write_config(config.to_json())
    state = trainer.init(jax.random.PRNGKey(run.seed))
    if resume:
        template = _strip_buffer(state, run.checkpoint_buffers)
        loaded, meta = ckpt.load_checkpoint(out, template, kind="stage1")
        if not run.checkpoint_buffers:
            loaded = loaded.replace(buffer=state.buffer)
        state = loaded
        logger.truncate(int(meta["step"]))
    start_chunk = int(state.iteration) // run.chunk_iterations

    progress = Progress(run.progress, total_env_steps, "stage I")
    last_eval: dict[str, float] = {}
    t0 = time.perf_counter()
    steps_done0 = int(state.iteration) * n_envs
    try:
        if start_chunk == 0:  # the starting point of the validation curve
            ev = jax.device_get(trainer.evaluate(state.learner.actor_params, trainer.eval_key))
            last_eval = {eval_tag(k): float(v) for k, v in ev.items()}
            logger.log(0, last_eval)
        for c in range(start_chunk, n_chunks):
            env_steps = c * chunk_steps
            frac = min(env_steps / config.stage1.total_steps, 1.0)
            n_obs = stage1.curriculum_obstacles(
                frac,
                config.stage1.o_max,
                config.stage1.o_min,
                config.stage1.curriculum_start,
                config.stage1.curriculum_end,
            )
            tc = time.perf_counter()
            upd_before = int(state.num_updates)
            state, acc = trainer.chunk(state, jnp.int32(n_obs))
            scalars = chunk_summary(acc)
            dt = time.perf_counter() - tc
            check_finite(scalars, {f"train/{k}" for k in LOSS_KEYS})
            env_steps = (c + 1) * chunk_steps
            n_updates = int(state.num_updates)
            scalars.update(
                {
                    "curriculum/num_obstacles": n_obs,
                    "perf/env_steps_per_s": chunk_steps / dt,
                    "perf/updates_per_s": (n_updates - upd_before) / dt,
                    "train/updates": n_updates,
                }
            )
            final = c == n_chunks - 1
            if (
                final
                or env_steps // run.eval_interval > (env_steps - chunk_steps) // run.eval_interval
            ):
                ev = jax.device_get(trainer.evaluate(state.learner.actor_params, trainer.eval_key))
                last_eval = {eval_tag(k): float(v) for k, v in ev.items()}
                scalars.update(last_eval)
            logger.log(env_steps, scalars)
            if (
                final
                or env_steps // run.checkpoint_interval
                > (env_steps - chunk_steps) // run.checkpoint_interval
                or (stop_after_chunks is not None and c + 1 - start_chunk >= stop_after_chunks)
            ):
                ckpt.save_checkpoint(
                    out,
                    _strip_buffer(state, run.checkpoint_buffers),
                    kind="stage1",
                    step=env_steps,
                    config=cfg_dict,
                    extra={"updates": n_updates},
                )
            succ = last_eval.get("eval/success_rate", float("nan"))
            progress.update(
                env_steps,
                f"{scalars['perf/env_steps_per_s']:.0f} env/s "
                f"{scalars['perf/updates_per_s']:.1f} upd/s obst {n_obs} eval success {succ:.2f}",
            )
            if stop_after_chunks is not None and c + 1 - start_chunk >= stop_after_chunks:
                break
        else:
            ckpt.save_checkpoint(
                out,
                state.learner,
                kind="stage1_evader",
                step=total_env_steps,
                config=cfg_dict,
                name="evader",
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


def load_stage1_evader(directory: str | Path, sac: SAC) -> tuple[SACState, dict]:
    """The final Stage I learner of a run directory (``evader.*``), checked against ``sac``'s
    shapes (network widths, histogram size). Raises ``FileNotFoundError`` / ``ValueError``."""
    template = jax.eval_shape(sac.init, jax.random.PRNGKey(0))
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
    d = Path(directory)
    if not ckpt.exists(d, "evader") and not ckpt.exists(d, "evader.prev"):
        raise FileNotFoundError(
            f"no finished Stage I evader in {d} (expected {d / 'evader.msgpack'}; "
            "run `darl train stage1` to the end first)"
        )
    return ckpt.load_checkpoint(d, template, kind="stage1_evader", name="evader")
