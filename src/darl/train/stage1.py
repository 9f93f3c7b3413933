"""Stage I trainer: SAC on the obstacle-avoidance environment with the obstacle curriculum.

Design (purejaxrl / brax style): :func:`make_stage1_trainer` builds pure functions once per
config; :meth:`Stage1Trainer.chunk` runs ``run.chunk_iterations`` iterations inside ONE jitted
``lax.scan``. One iteration:

1. act in every env: uniform random actions while fewer than ``sac.warmup_steps`` env steps
   have been taken, then a sample of the SAC actor (stochastic);
2. step the ``num_envs`` vectorised envs (``vmap`` of :func:`darl.world.rollout.auto_reset`);
3. insert the ``num_envs`` transitions into the replay buffer (one column per env; the next
   observation is the next row of the column, see :mod:`darl.agents.replay`);
4. gradient updates at the training intensity (RLlib meaning, docs/spec.md §7): with the exact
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
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.sac import SAC, SACState, make_sac
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import TrainConfig, config_from_json
from darl.train.driver import FinalSave, RunView, drive
from darl.train.single import (  # noqa: F401  (re-exported: the Stage I names of the run state)
    AgentRunState,
    Trainer,
    jit_trainer,
    make_chunk,
    make_init,
)
from darl.train.toolkit import (  # noqa: F401  (the toolkit, re-exported for older imports)
    LOSS_KEYS,
    EvalPolicy,
    Progress,
    TrainingDiverged,
    acting_cache,
    acting_from,
    check_finite,
    chunk_summary,
    count_finished,
    eval_tag,
    max_updates_per_iteration,
    metric_template,
    prepare_run_dir,
    refresh_acting,
    reseed,
    run_updates,
    update_ratio,
)
from darl.world import stage1
from darl.world.common import CAUSE_NAMES, GOAL
from darl.world.rollout import rollout_stage1

#: Stage I evader observation layout in the replay buffer: 6 floats + the histogram (uint8).
N_FLOAT_OBS = 6
#: The Stage I training state (the single-agent run state of :mod:`darl.train.single`).
Stage1State = AgentRunState
Stage1Trainer = Trainer


def make_stage1_trainer(config: TrainConfig) -> Trainer:
    """Build (and cache per config but the seed, so that repeated runs in one process share
    compiled code) the jitted ``init``, ``chunk`` and ``evaluate`` of a Stage I run.

    ``chunk(state, num_obstacles)`` advances ``run.chunk_iterations`` iterations and returns
    ``(state, stats)`` (:func:`darl.train.single.make_chunk`). The state argument is
    donated (in-place buffer updates). ``evaluate(actor_params, key)`` returns outcome rates
    at ``o_max`` obstacles of the deterministic actor (and ``stochastic/*`` of the sampling
    one with ``run.eval_stochastic``).
    """
    return reseed(_stage1_trainer(config.for_compile()), config)


@functools.lru_cache(maxsize=8)
def _stage1_trainer(config: TrainConfig) -> Trainer:
    env = config.stage1_env()
    scfg = config.sac
    n_envs = config.run.num_envs
    obs_dim, act_dim = env.evader_obs_dim, 3
    sac = make_sac(scfg, obs_dim, act_dim)
    p, q = update_ratio(scfg)
    every = config.run.update_every
    max_n = max_updates_per_iteration(n_envs * every, p, q)
    zeros = metric_template(sac, obs_dim, act_dim)
    o_max = config.stage1.o_max
    init = make_init(
        sac,
        n_envs,
        scfg.buffer_capacity,
        N_FLOAT_OBS,
        obs_dim - N_FLOAT_OBS,
        lambda k: stage1.reset(k, env, config.stage1.o_min),
    )
    chunk = make_chunk(
        sac,
        env,
        n_envs,
        config.run.chunk_iterations,
        every,
        (p, q),
        max_n,
        zeros,
        stage1.reset,
        stage1.step,
        stage1.observe,
    )

    def evaluate_mode(actor_params, key, deterministic):
        acting = sac.acting_params(actor_params)

        def act(k, obs, env_state, carry):
            return sac.act(acting, obs, k, deterministic), carry

        policy = EvalPolicy(lambda k, s: (), act)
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

    return jit_trainer(config, env, sac, (p, q), max_n, init, chunk, evaluate, 0x5EED)


def train_stage1(
    config: TrainConfig,
    out: str | Path,
    resume: bool = False,
    stop_after_chunks: int | None = None,
    trainer: Trainer | None = None,
    seed_dirs: list[str | Path] | None = None,
) -> dict[str, Any]:
    """Run (or resume) Stage I into the run directory ``out`` (with ``run.seeds``: every seed
    into ``out/seed<s>``, trained together, :mod:`darl.train.seeds`; the result then holds
    ``runs``, one summary per seed; ``seed_dirs``: the seeds' run directories instead).

    Writes ``config.json``, ``versions.json``, ``metrics.jsonl``, ``tb/``, ``checkpoint.*``
    (full state), ``evader.*`` (the final SAC learner, read by Stage II). Returns a summary
    dict (``env_steps``, ``updates``, the last evaluation, timings). ``stop_after_chunks``
    stops early (simulating a killed run; used by tests); ``trainer`` reuses
    compiled functions of :func:`make_stage1_trainer` for the same config. Raises
    :class:`TrainingDiverged` on NaN/inf losses, ``ValueError`` / ``FileNotFoundError`` for
    run-directory problems.
    """
    if trainer is None:
        trainer = make_stage1_trainer(config)
    elif trainer.config != config:
        raise ValueError("trainer was built for another config")
    s1 = config.stage1

    def chunk_arg(frac: float):
        n_obs = stage1.curriculum_obstacles(
            frac, s1.o_max, s1.o_min, s1.curriculum_start, s1.curriculum_end
        )
        return n_obs, {"curriculum/num_obstacles": n_obs}, f"obst {n_obs} "

    kw = dict(
        kind="stage1",
        total_steps=s1.total_steps,
        label="stage I",
        chunk_arg=chunk_arg,
        final=FinalSave("evader", "stage1_evader", lambda st: st.learner),
        loss_tags=[f"train/{k}" for k in LOSS_KEYS],
        stop_after_chunks=stop_after_chunks,
    )
    view = RunView(snapshot=_be_snapshot)
    if config.run.seeds is not None:
        from darl.train import seeds

        def init(members):
            return trainer.init_seeds(seeds.seed_keys([m.run.seed for m in members]))

        size = seeds.tree_bytes(jax.eval_shape(trainer.init, jax.random.PRNGKey(0)))
        return seeds.train_seeds(
            config, out, resume, trainer, init, size, lambda tr: view, "Stage I", seed_dirs, **kw
        )
    return drive(trainer, config.run, config.to_json(), out, resume, view=view, **kw)


def _be_snapshot(state, env_steps: int) -> dict:
    """Stage I snapshots its evader's actor throughout (``run.snapshot_interval``)."""
    return {"stage": "stage1", "method": "BE"}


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
    try:
        return ckpt.load_checkpoint(d, template, kind="stage1_evader", name="evader")
    except ValueError as e:
        raise ValueError(f"{e}{_world_hint(d, sac.obs_dim)}") from None


def _world_hint(d: Path, obs_dim: int) -> str:
    """Why a Stage I evader does not fit: its run's observation size, when its config says."""
    try:
        world = config_from_json((d / "config.json").read_text()).stage1_env()
    except (OSError, ValueError, TypeError):
        return ""
    if world.evader_obs_dim == obs_dim:
        return ""
    return (
        f" (the Stage I run saw {world.evader_obs_dim} observation values: histogram_bins="
        f"{world.histogram_bins}; this run's world implies {obs_dim}: give Stage II the same "
        f"env settings, e.g. --set env.histogram_bins={world.histogram_bins})"
    )
