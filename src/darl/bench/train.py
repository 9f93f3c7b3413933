"""``darl bench train``: end-to-end Stage II training throughput (JSON), not a timed test.

What is timed: the compiled Stage II ``chunk`` of :func:`make_stage2_trainer` (acting of the
evader and of every adversary policy, env steps, replay insertion, replay sampling and SAC
updates, for ``chunk_iterations`` iterations of ``num_envs`` envs), at the ``paper`` preset's
learner and world (512 x 512, batch 256, training intensity 3, 30 x 30 histogram) by default,
with a small replay capacity (``--capacity``, 2e5) so that it fits and warms quickly.

All measurements use ONE compiled chunk: the phase and the warm-up are traced tests on the
state's ``iteration`` counter (env steps ``t = iteration * num_envs``), so the bench moves that
counter between measurements. The adversaries' random-action warm-up is set to
``W = 2^28`` env steps, ``stage2.t_update`` to ``2^29`` (``total_steps`` ``2^30``) and the
KL decay window is shifted by ``W`` (``[W, W + paper window]``), so that:

* no updates (``t < W``, the state from ``init``): the adversaries act at random (their
  policies' actions are still computed) and no learner is due an update (the evader learns
  only from ``t_update``, the adversaries only after their warm-up), so the chunk runs the
  acting, env steps, replay insertion and bookkeeping but no replay sampling or gradient
  update; it also fills the replay buffers;
* adversary phase (``W <= t < t_update``): the adversaries learn (divergent loss on, at the
  start of its decay window), as in the paper before ``t_update``;
* evader phase (``t >= t_update``): the evader learns, the adversaries are frozen.

Each measurement: one warm-up chunk (the first one compiles), then the best of ``repeats``
chunks. ``share_outside_updates = best time without updates / best time with updates`` of a
phase: the share of the chunk's wall time spent outside replay sampling + gradient updates.

The adversary phase's update load is proportional to the adversary transitions stored, i.e. to
how long adversaries stay in the game. The bench's players are untrained and most of its
adversaries soon leave through the 30 m leash (about a quarter of the slots active), while
trained adversaries stay: in a ``quick`` DARL run 96-98 % of the slots were active once the
adversaries had learned (``adversary_i/updates_in_chunk`` in its ``metrics.jsonl``). So the
adversary phase is measured twice: ``adversary`` in the preset's world, and
``adversary_all_in_game`` in the same world with ``env2.leash_distance = none`` (no adversary
leaves; every computation of the chunk is the same, only more transitions are stored and so
more updates are due), with its own no-update time.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.bench.envs import machine_info
from darl.files import atomic_write_text
from darl.runfmt.config import TrainConfig, load_config
from darl.train.stage1 import N_FLOAT_OBS, update_ratio
from darl.train.stage2 import make_stage2_trainer

#: RLlib 2.61 SAC, 16 vectorised envs, 2-core machine (env steps/s).
RLLIB_ENV_STEPS_PER_S = 265.0
TARGET_SPEEDUP = 10.0
TARGET_SHARE_OUTSIDE = 0.15
DEFAULT_CAPACITY = 200_000
T_UPDATE = 2**29
WARMUP = 2**28

METHOD = (
    "one compiled Stage II chunk (acting, env steps, replay insertion, replay sampling, SAC "
    "updates), timed at three values of the state's iteration counter: t < W (adversary "
    "random-action warm-up W=2^28 env steps, no learner due an update: time_no_updates), "
    "W <= t < t_update (adversary phase) and t >= t_update (evader phase); one warm-up chunk "
    "(compile) then best of repeats each; updates/s counts every learner's gradient updates "
    "(the adversary policies' updates summed); share_outside_updates = "
    "time_no_updates / time_with_updates of the phase (best times), i.e. sampling counts as "
    "update time; time_in_updates_s = time_with_updates - time_no_updates and "
    "env_steps_per_s_updates_only = env steps per chunk / time_in_updates_s (the phase's "
    "bound with nothing outside the updates); adversary_slot_activity = adversary "
    "transitions stored / (env steps x K) in the best chunk; adversary_all_in_game: the adversary phase (and its no-update time) "
    "measured again with env2.leash_distance=none, so that no adversary leaves the game (the "
    "load of trained adversaries)"
)


def bench_config(
    preset: str,
    num_envs: int,
    iterations: int,
    capacity: int | None = None,
    update_every: int | None = None,
    method: str | None = None,
    all_in_game: bool = False,
    matmul_dtype: str | None = None,
) -> TrainConfig:
    """The benchmarked config: ``preset`` with the bench's overrides (module docstring);
    ``all_in_game`` also turns the adversaries' leash off; ``matmul_dtype`` (default: the
    preset's) sets ``sac.matmul_dtype`` and ``adversary_sac.matmul_dtype``."""
    base = load_config(preset)
    window = base.stage2.kl_t_stop - base.stage2.kl_t_start
    ov = [
        f"run.num_envs={num_envs}",
        f"run.chunk_iterations={iterations}",
        "run.progress=false",
        f"stage2.total_steps={2 * T_UPDATE}",
        f"stage2.t_update={T_UPDATE}",
        f"stage2.kl_t_start={float(WARMUP)}",
        f"stage2.kl_t_stop={float(WARMUP + window)}",
        f"adversary_sac.warmup_steps={WARMUP}",
    ]
    if update_every is not None:
        ov.append(f"run.update_every={update_every}")
    if method is not None:
        ov.append(f"stage2.method={method}")
    if all_in_game:
        ov.append('env2.leash_distance="none"')
    if matmul_dtype is not None:
        ov += [f'sac.matmul_dtype="{matmul_dtype}"', f'adversary_sac.matmul_dtype="{matmul_dtype}"']
    for sec in ("sac", "adversary_sac"):
        c = (
            capacity
            if capacity is not None
            else min(DEFAULT_CAPACITY, getattr(base, sec).buffer_capacity)
        )
        ov.append(f"{sec}.buffer_capacity={c}")
    return load_config(preset, ov)


def _updates(state) -> int:
    return int(jnp.sum(state.evader_updates)) + int(jnp.sum(state.adversary_updates))


def _adversary_rows(state) -> int:
    """Adversary transitions stored so far (all policies; exact while no buffer has wrapped)."""
    return int(jnp.sum(state.adversary_buffers.count))


def _timed(trainer, state, repeats: int, chunk=None):
    """One warm-up chunk, then ``repeats`` timed chunks (of ``chunk``, default
    ``trainer.chunk``). Returns ``(state, times, updates_per_chunk,
    adversary_transitions_per_chunk, warmup_s)``."""
    chunk = trainer.chunk if chunk is None else chunk
    t0 = time.perf_counter()
    state, acc = chunk(state)
    jax.block_until_ready((state, acc))
    warm_s = time.perf_counter() - t0
    times, upds, rows = [], [], []
    for _ in range(repeats):
        u0, r0 = _updates(state), _adversary_rows(state)
        t = time.perf_counter()
        state, acc = chunk(state)
        jax.block_until_ready((state, acc))
        times.append(time.perf_counter() - t)
        upds.append(_updates(state) - u0)
        rows.append(_adversary_rows(state) - r0)
    return state, times, upds, rows, warm_s


def _at(state, env_steps: int, n_envs: int):
    """``state`` with its iteration counter moved to the first iteration at ``env_steps``."""
    return state.replace(iteration=jnp.full_like(state.iteration, -(-env_steps // n_envs)))


def _measure(
    config: TrainConfig, repeats: int, seed: int, evader_phase: bool = True, seeds: int = 0
) -> dict[str, Any]:
    """No-update, adversary-phase and (``evader_phase``) evader-phase timings of one config;
    ``seeds`` K >= 1: of the batched chunk of K seeds (``trainer.chunk_seeds``), 0: of the
    one-seed chunk."""
    tr = make_stage2_trainer(config)
    n_envs = config.run.num_envs
    if (repeats + 1) * n_envs * config.run.chunk_iterations >= WARMUP:
        raise ValueError("bench train: (repeats + 1) * num_envs * iterations must be < 2^28")
    key = jax.random.PRNGKey(seed)
    chunk = None
    if seeds:
        keys = jnp.stack([jax.random.fold_in(key, 100 + i) for i in range(seeds)])
        evaders = jax.jit(jax.vmap(tr.evader_sac.init))(keys)
        state, chunk = tr.init_seeds(keys, evaders), tr.chunk_seeds
    else:
        state = tr.init(key, jax.jit(tr.evader_sac.init)(jax.random.fold_in(key, 1)))
    out: dict[str, Any] = {}
    plan = [("no_updates", None), ("adversary", WARMUP)]
    if evader_phase:
        plan.append(("evader", config.stage2.t_update))
    for name, start in plan:
        if start is not None:
            state = _at(state, start, n_envs)
        state, times, upds, rows, warm_s = _timed(tr, state, repeats, chunk)
        out[name] = {"times_s": times, "updates": upds, "rows": rows, "warmup_s": warm_s}
    if min(out["no_updates"]["updates"]) != 0:  # pragma: no cover - a trainer change
        raise RuntimeError("bench train: updates ran during the adversary warm-up")
    return out


def _emit(result: dict[str, Any], out: Path | None) -> dict[str, Any]:
    """Print the result as JSON and (atomically) write it to ``out``."""
    text = json.dumps(result, indent=2)
    print(text)
    if out is not None:
        atomic_write_text(out, text)
    return result


def bench_train(
    preset: str = "paper",
    num_envs: int = 16,
    iterations: int = 200,
    repeats: int = 3,
    capacity: int | None = None,
    update_every: int | None = None,
    method: str | None = None,
    seed: int = 0,
    out: Path | None = None,
    matmul_dtype: str | None = None,
) -> dict[str, Any]:
    """Run the benchmark, print the JSON and (atomically) write it to ``out``."""
    load_before = list(os.getloadavg())
    t_start = time.perf_counter()
    args = (preset, num_envs, iterations, capacity, update_every, method)
    cfg = bench_config(*args, matmul_dtype=matmul_dtype)
    m = _measure(cfg, repeats, seed)
    cfg_in = bench_config(*args, all_in_game=True, matmul_dtype=matmul_dtype)
    m_in = _measure(cfg_in, repeats, seed, evader_phase=False)
    chunk_steps = num_envs * iterations
    env2 = cfg.stage2_env()
    phases = _phases(m, m_in, chunk_steps, env2.num_adversaries)
    config = _train_config(cfg, env2, preset, num_envs, iterations, repeats)
    result = {
        "machine": machine_info(),
        "load_avg_before": load_before,
        "load_avg_after": list(os.getloadavg()),
        "method": METHOD,
        "config": config,
        "reference": {
            "rllib_2.61_sac_env_steps_per_s": RLLIB_ENV_STEPS_PER_S,
            "note": "RLlib 2.61 SAC, 2-core machine, 16 vectorised envs",
        },
        "phases": phases,
        "targets_met": {
            p: phases[p]["targets"]["env_steps_per_s_met"]
            and phases[p]["targets"]["share_outside_updates_met"]
            for p in ("adversary", "adversary_all_in_game", "evader")
        },
        "total_wall_s": time.perf_counter() - t_start,
    }
    return _emit(result, out)


def _phases(m: dict, m_in: dict, chunk_steps: int, k_adv: int) -> dict[str, Any]:
    """The ``phases`` section: the adversary phase in the preset's world and all in the game,
    the evader phase and the no-update chunk, from the timings of :func:`_measure`."""
    best_n = min(m["no_updates"]["times_s"])

    def phase(w: dict, best_n: float, note: str) -> dict[str, Any]:
        """:func:`_phase` of this chunk size and adversary count."""
        return _phase(w, best_n, note, chunk_steps, k_adv)

    return {
        "adversary": phase(
            m["adversary"], best_n, "adversaries learn; the preset's world (untrained players)"
        ),
        "adversary_all_in_game": phase(
            m_in["adversary"],
            min(m_in["no_updates"]["times_s"]),
            "adversaries learn; env2.leash_distance=none: no adversary leaves the game "
            "(the load of trained adversaries)",
        ),
        "evader": phase(m["evader"], best_n, "the evader learns, the adversaries are frozen"),
        "no_updates": {
            "env_steps_per_s": chunk_steps / best_n,
            "chunk_s": m["no_updates"]["times_s"],
            "warmup_chunk_s_compile": m["no_updates"]["warmup_s"],
        },
    }


def _phase(w: dict, best_n: float, note: str, chunk_steps: int, k_adv: int) -> dict[str, Any]:
    """One learning phase's rates, update share and targets, from its timings ``w`` and the
    best no-update chunk time ``best_n``."""
    target = RLLIB_ENV_STEPS_PER_S * TARGET_SPEEDUP
    best_w = min(w["times_s"])
    i_best = w["times_s"].index(best_w)
    eps = chunk_steps / best_w
    share = best_n / best_w
    return {
        "note": note,
        "env_steps_per_s": eps,
        "updates_per_s": w["updates"][i_best] / best_w,
        "updates_per_chunk": w["updates"],
        "chunk_s": w["times_s"],
        "warmup_chunk_s": w["warmup_s"],
        "time_no_updates_s": best_n,
        # the chunk's time in replay sampling + updates, and the env steps/s that the
        # updates alone would allow (nothing outside them): the phase's update bound
        "time_in_updates_s": max(best_w - best_n, 0.0),
        "env_steps_per_s_updates_only": (
            chunk_steps / (best_w - best_n) if best_w > best_n else None
        ),
        "share_outside_updates": share,
        "adversary_slot_activity": w["rows"][i_best] / (chunk_steps * k_adv),
        "targets": {
            "env_steps_per_s": target,
            "env_steps_per_s_met": eps >= target,
            "speedup_vs_rllib": eps / RLLIB_ENV_STEPS_PER_S,
            "share_outside_updates_max": TARGET_SHARE_OUTSIDE,
            "share_outside_updates_met": share <= TARGET_SHARE_OUTSIDE,
        },
    }


def _train_config(cfg: TrainConfig, env2, preset, num_envs, iterations, repeats) -> dict:
    """The ``config`` section of :func:`bench_train`: the sizes, learners and schedule timed."""
    eb = jax.eval_shape(
        lambda: replay.init_buffer(
            cfg.sac.buffer_capacity, num_envs, N_FLOAT_OBS, env2.evader_obs_dim - N_FLOAT_OBS, 3
        )
    )
    pe, qe = update_ratio(cfg.sac)
    pa, qa = update_ratio(cfg.adversary_sac_resolved())
    return {
        "preset": preset,
        "num_envs": num_envs,
        "chunk_iterations": iterations,
        "env_steps_per_chunk": num_envs * iterations,
        "repeats": repeats,
        "update_every": cfg.run.update_every,
        "stage2_method": cfg.stage2.method,
        "n_policies": cfg.stage2.num_policies,
        "num_adversaries": env2.num_adversaries,
        "histogram_bins": env2.histogram_bins,
        "evader_hidden": list(cfg.sac.hidden),
        "adversary_hidden": list(cfg.adversary_sac.hidden),
        "matmul_dtype": cfg.sac.matmul_dtype,
        "adversary_matmul_dtype": cfg.adversary_sac.matmul_dtype,
        "batch_size": cfg.sac.batch_size,
        "training_intensity": cfg.sac.training_intensity,
        "adversary_training_intensity": cfg.adversary_sac.training_intensity,
        "evader_updates_per_transition": pe / qe,
        "adversary_updates_per_transition": pa / qa,
        "evader_buffer_capacity": cfg.sac.buffer_capacity,
        "adversary_buffer_capacity": cfg.adversary_sac.buffer_capacity,
        "t_update": cfg.stage2.t_update,
        "adversary_warmup_steps": WARMUP,
        "kl_window": [cfg.stage2.kl_t_start, cfg.stage2.kl_t_stop],
        "evader_bytes_per_transition": replay.bytes_per_transition(eb),
    }


TARGET_SEEDS_WALL_RATIO = 1.6
"""The target: 3 seeds batched in <= 1.6 x the wall time of one seed (quick widths)."""

SEEDS_METHOD = (
    "the compiled Stage II chunk of K seeds at once (trainer.chunk_seeds: the one-seed chunk "
    "under vmap, every seed with its own envs, buffers and learners) at the same three points "
    "as the main bench (no updates, adversary phase, evader phase); K = 1 is the one-seed "
    "chunk of a separate run (the baseline); one warm-up chunk then best of repeats; "
    "env_steps_per_s_summed = K x env steps per chunk / best chunk time; "
    "wall_ratio_vs_one_seed = best chunk time of K seeds / that of one seed (the target: "
    "<= 1.6 at K = 3)"
)


def bench_train_seeds(
    ks: tuple[int, ...],
    preset: str = "quick",
    num_envs: int = 16,
    iterations: int = 200,
    repeats: int = 3,
    capacity: int | None = None,
    update_every: int | None = None,
    method: str | None = None,
    seed: int = 0,
    out: Path | None = None,
    matmul_dtype: str | None = None,
) -> dict[str, Any]:
    """``darl bench train --seeds K1,K2,...``: env steps/s summed over K seeds trained
    together, per phase, against one seed (printed as JSON and written to ``out``)."""
    from darl.train import seeds as seeds_mod

    if not ks or any(k < 1 for k in ks):
        raise ValueError(f"--seeds must list counts >= 1, got {list(ks)}")
    load_before = list(os.getloadavg())
    t_start = time.perf_counter()
    cfg = bench_config(
        preset, num_envs, iterations, capacity, update_every, method, False, matmul_dtype
    )
    tr = make_stage2_trainer(cfg)
    ev0 = jax.eval_shape(tr.evader_sac.init, jax.random.PRNGKey(0))
    per_seed = seeds_mod.tree_bytes(jax.eval_shape(tr.init, jax.random.PRNGKey(0), ev0))
    seeds_mod.check_memory(per_seed, max(ks), False, "bench train --seeds")
    chunk_steps = num_envs * iterations
    measured = {k: _measure(cfg, repeats, seed, seeds=0 if k == 1 else k) for k in sorted(set(ks))}
    base = measured.get(1) or _measure(cfg, repeats, seed)
    rows: dict[str, Any] = {}
    for k, m in measured.items():
        row = {}
        for name in ("no_updates", "adversary", "evader"):
            best = min(m[name]["times_s"])
            i = m[name]["times_s"].index(best)
            row[name] = {
                "chunk_s": m[name]["times_s"],
                "warmup_chunk_s": m[name]["warmup_s"],
                "env_steps_per_s_summed": k * chunk_steps / best,
                "updates_per_s_summed": m[name]["updates"][i] / best,
                "wall_ratio_vs_one_seed": best / min(base[name]["times_s"]),
            }
        rows[str(k)] = row
    target: dict[str, Any] = {"wall_ratio_3_seeds_max": TARGET_SEEDS_WALL_RATIO}
    if "3" in rows:
        for name in ("adversary", "evader"):
            r = rows["3"][name]["wall_ratio_vs_one_seed"]
            target[name] = {"wall_ratio": r, "met": r <= TARGET_SEEDS_WALL_RATIO}
    else:
        target["note"] = "K = 3 not measured (add 3 to --seeds)"
    result = {
        "machine": machine_info(),
        "load_avg_before": load_before,
        "load_avg_after": list(os.getloadavg()),
        "method": SEEDS_METHOD,
        "config": {
            "preset": preset,
            "num_envs": num_envs,
            "chunk_iterations": iterations,
            "env_steps_per_chunk": chunk_steps,
            "repeats": repeats,
            "seeds": sorted(set(ks)),
            "stage2_method": cfg.stage2.method,
            "evader_hidden": list(cfg.sac.hidden),
            "adversary_hidden": list(cfg.adversary_sac.hidden),
            "histogram_bins": cfg.stage2_env().histogram_bins,
            "batch_size": cfg.sac.batch_size,
            "training_intensity": cfg.sac.training_intensity,
            "update_every": cfg.run.update_every,
            "buffer_capacity": [cfg.sac.buffer_capacity, cfg.adversary_sac.buffer_capacity],
            "state_bytes_per_seed": per_seed,
        },
        "seeds": rows,
        "target": target,
        "total_wall_s": time.perf_counter() - t_start,
    }
    return _emit(result, out)
