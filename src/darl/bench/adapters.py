"""Throughput of the Gymnasium / PettingZoo / SB3 adapters beside the raw batched env.

Plain functions (used by ``darl bench envs``): random-action loops with resets. Compilation and
the first reset are done before the clock starts, so the numbers are steady-state rates of the
host loop. :func:`adapter_report` puts each adapter (the Gymnasium single env, the native vector
env, SB3 through :class:`darl.envs.sb3.DarlVecEnv`) beside the raw batched env at the same N:
the same compiled vector step (:func:`darl.envs.vector.vector_functions`) run inside one
``lax.scan`` over the same pre-drawn actions, with no host round trip.
"""

from __future__ import annotations

import functools
import time

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

IDS = {
    "ObstacleAvoidance": "darl/ObstacleAvoidance-v0",
    "CatMouseVsExperts": "darl/CatMouseVsExperts-v0",
}
#: the target (checked at N = 256)
TARGET = "native vector env at N = 256 >= 50% of the raw batched env"
TARGET_N, TARGET_RATIO = 256, 0.5
#: one autoreset mode for raw, vector and SB3 (which needs it): they share compiled programs
SAME = {"autoreset_mode": "SameStep"}
SB3_MISSING = "skipped: stable-baselines3 is not installed (pip install -e '.[clients]')"
METHOD = (
    "env steps/s, best of `repeats` timed passes after a warm-up step that compiles. Timed: the "
    "host loop of step calls (the adapter's action checks, the compiled step, the device-to-"
    "host copy of observations, rewards, flags and infos; for sb3 also its N info dicts) and, "
    "for the single env, its resets at episode ends (the vector envs reset themselves inside "
    "the step). Not timed: the uniform random actions, drawn beforehand (a pool of up to 64 "
    "steps, cycled; the single env samples its action_space, up to 1024 actions). raw: the "
    "same compiled vector step over the same actions inside one jitted lax.scan (observations "
    "and rewards consumed, no host copies). raw, vector (gymnasium.make_vec(..., "
    "vectorization_mode='vector_entry_point')) and sb3 (darl.envs.sb3.make_sb3_vec_env) all "
    "use same-step autoreset (SB3 needs it; the compiled programs are shared); the next-step "
    "default computes the same. gymnasium_1: gymnasium.make beside raw at N = 1. "
    "ratio = steps_per_s / raw_steps_per_s."
)


def gym_steps_per_second(env_id_or_env, n_steps: int = 1000, seed: int = 0, **make_kwargs) -> float:
    """Steps/s of ``n_steps`` uniformly random actions (resetting at episode ends).

    ``env_id_or_env``: a registered id (made with ``gymnasium.make(id, **make_kwargs)`` and
    closed afterwards) or an env instance (left open)."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if isinstance(env_id_or_env, str):
        import darl  # noqa: F401  (registers the darl ids)

        env = gymnasium.make(env_id_or_env, **make_kwargs)
        owned = True
    else:
        if make_kwargs:
            raise ValueError("make_kwargs only apply to an env id, not to an env instance")
        env, owned = env_id_or_env, False
    try:
        env.action_space.seed(seed)
        actions = [env.action_space.sample() for _ in range(min(n_steps, 1024))]
        env.reset(seed=seed)
        _, _, terminated, truncated, _ = env.step(actions[0])  # compile outside the clock
        env.reset(seed=seed)
        start = time.perf_counter()
        for i in range(n_steps):
            _, _, terminated, truncated, _ = env.step(actions[i % len(actions)])
            if terminated or truncated:
                env.reset()
        return n_steps / (time.perf_counter() - start)
    finally:
        if owned:
            env.close()


def pettingzoo_steps_per_second(n_steps: int = 1000, seed: int = 0, **overrides) -> float:
    """Steps/s (parallel steps, every live agent acting) of the ``catmouse_v0`` ParallelEnv
    with uniformly random actions, resetting when no agent is left."""
    from darl.envs import catmouse_v0

    if n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    env = catmouse_v0.parallel_env(**overrides)
    rng = np.random.default_rng(seed)
    n = len(env.possible_agents)
    pool = rng.uniform(-1.0, 1.0, (min(n_steps, 1024), n, 3)).astype(np.float32)
    env.reset(seed=seed)
    env.step({})  # compile outside the clock
    env.reset(seed=seed)
    start = time.perf_counter()
    for i in range(n_steps):
        acts = pool[i % len(pool)]
        env.step({a: acts[j] for j, a in enumerate(env.possible_agents) if a in env.agents})
        if not env.agents:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return n_steps / elapsed


def _action_pool(seed: int, n_steps: int, num_envs: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (min(n_steps, 64), num_envs, 3)).astype(np.float32)


def _check(num_envs: int, n_steps: int, repeats: int) -> None:
    for name, v in (("num_envs", num_envs), ("n_steps", n_steps), ("repeats", repeats)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


def _best_rate(run, env_steps: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return env_steps / best


def _make_vec(env_id, num_envs, **make_kwargs):
    import darl  # noqa: F401  (registers the darl ids)

    return gymnasium.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **make_kwargs
    )


def vector_steps_per_second(
    env_id: str,
    num_envs: int = 16,
    n_steps: int = 100,
    seed: int = 0,
    repeats: int = 1,
    **make_kwargs,
) -> float:
    """Env steps/s (``num_envs`` x vector steps / s) of the native vector env
    (``gymnasium.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")``) with
    uniformly random actions; it resets itself (next-step autoreset unless ``make_kwargs``
    say ``autoreset_mode``)."""
    _check(num_envs, n_steps, repeats)
    venv = _make_vec(env_id, num_envs, **make_kwargs)
    try:
        venv.reset(seed=seed)
        return _stepping_rate(venv.step, seed, n_steps, num_envs, repeats)
    finally:
        venv.close()


def _stepping_rate(step, seed: int, n_steps: int, num_envs: int, repeats: int) -> float:
    """Env steps/s of ``n_steps`` calls of a reset vector env's ``step`` on the pre-drawn
    random actions (one call first, outside the clock: it compiles)."""
    pool = _action_pool(seed, n_steps, num_envs)
    step(pool[0])

    def run():
        for i in range(n_steps):
            step(pool[i % len(pool)])

    return _best_rate(run, num_envs * n_steps, repeats)


@functools.lru_cache(maxsize=8)
def _raw_functions(params, same_step: bool):
    """The vector env's jitted reset and ``run(keys, carry, actions) -> checksum``: its step
    scanned over ``actions`` (T, N, 3), consuming observations and rewards."""
    from darl.envs.vector import vector_functions

    reset_all, step_all = vector_functions(params, same_step)

    @jax.jit
    def run(keys, carry, actions):
        def body(c, a):
            keys, carry, needs_reset, acc = c
            keys, carry, obs, rew, term, trunc, _, _ = step_all(keys, carry, a, needs_reset)
            return (keys, carry, term | trunc, acc + jnp.sum(obs) + jnp.sum(rew)), None

        init = (keys, carry, jnp.zeros(actions.shape[1], bool), jnp.zeros((), jnp.float32))
        return jax.lax.scan(body, init, actions)[0][3]

    return reset_all, run


def raw_vector_steps_per_second(
    env_id: str,
    num_envs: int = 16,
    n_steps: int = 100,
    seed: int = 0,
    repeats: int = 1,
    **make_kwargs,
) -> float:
    """Env steps/s of the native vector env's own compiled step (its autoreset mode from
    ``make_kwargs``, default next-step) run ``n_steps`` times inside one jitted ``lax.scan``
    over the same pre-drawn random actions as :func:`vector_steps_per_second` (observations
    and rewards consumed; no host copies). The reset is the vector env's compiled one, so a
    vector env of the same mode and N shares its compilation."""
    _check(num_envs, n_steps, repeats)
    venv = _make_vec(env_id, num_envs, **make_kwargs)
    params = venv.params
    same_step = venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    venv.close()
    reset_all, run = _raw_functions(params, same_step)
    pool = _action_pool(seed, n_steps, num_envs)
    actions = jnp.asarray(pool[np.arange(n_steps) % len(pool)])
    keys = jax.random.split(jax.random.key(seed), num_envs)
    keys, carry, _, _ = reset_all(keys)
    jax.block_until_ready(run(keys, carry, actions))  # compile outside the clock
    return _best_rate(
        lambda: jax.block_until_ready(run(keys, carry, actions)), num_envs * n_steps, repeats
    )


def sb3_steps_per_second(
    env_id: str,
    num_envs: int = 16,
    n_steps: int = 100,
    seed: int = 0,
    repeats: int = 1,
    **env_kwargs,
) -> float:
    """Env steps/s of SB3's ``VecEnv.step`` through :class:`darl.envs.sb3.DarlVecEnv` (same
    random actions as :func:`vector_steps_per_second`). Raises ImportError without SB3."""
    from darl.envs.sb3 import make_sb3_vec_env

    _check(num_envs, n_steps, repeats)
    venv = make_sb3_vec_env(env_id, num_envs, seed=seed, **env_kwargs)
    try:
        venv.reset()
        return _stepping_rate(venv.step, seed, n_steps, num_envs, repeats)
    finally:
        venv.close()


def _beside(rate: float, raw: float) -> dict:
    return {"steps_per_s": rate, "raw_steps_per_s": raw, "ratio": rate / raw}


def adapter_report(
    adapter_steps: int = 2000,
    vector_sizes=(16, 256),
    repeats: int = 3,
    seed: int = 0,
    envs=tuple(IDS),
) -> dict:
    """The ``adapters`` section of ``darl bench envs`` (see the module docstring and
    :data:`METHOD`): per env, ``gymnasium_1`` (``adapter_steps`` single-env steps) and, per N in
    ``vector_sizes``, ``vector_<N>`` and ``sb3_<N>`` (``max(20, adapter_steps // N)`` vector
    steps), each with the raw batched env at the same N and the ratio; ``target``: the
    native vector env at N = 256 against :data:`TARGET_RATIO` (None when 256 is not
    measured). ``envs``: names of :data:`IDS` to measure (default both)."""
    sizes = list(vector_sizes)
    names = list(envs)
    unknown = [e for e in names if e not in IDS]
    if unknown or not names:
        raise ValueError(f"envs must be names among {list(IDS)}, got {names!r}")
    for n in sizes:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"vector_sizes entries must be integers >= 1, got {n!r}")
    try:
        import stable_baselines3  # noqa: F401

        have_sb3 = True
    except ImportError:
        have_sb3 = False
    report: dict = {"method": METHOD, "vector_sizes": sizes}
    for name in names:
        env_id = IDS[name]
        raw1 = raw_vector_steps_per_second(env_id, 1, adapter_steps, seed, repeats, **SAME)
        rows = {"gymnasium_1": _beside(gym_steps_per_second(env_id, adapter_steps, seed), raw1)}
        for n in sizes:
            steps = max(20, adapter_steps // n)
            raw = raw_vector_steps_per_second(env_id, n, steps, seed, repeats, **SAME)
            vec = vector_steps_per_second(env_id, n, steps, seed, repeats, **SAME)
            rows[f"vector_{n}"] = _beside(vec, raw)
            if have_sb3:
                rows[f"sb3_{n}"] = _beside(
                    sb3_steps_per_second(env_id, n, steps, seed, repeats), raw
                )
            else:
                rows[f"sb3_{n}"] = {"skipped": SB3_MISSING}
        report[name] = rows
    report["pettingzoo_catmouse_v0"] = pettingzoo_steps_per_second(adapter_steps, seed)
    target: dict = {"description": TARGET, "num_envs": TARGET_N}
    if TARGET_N in sizes:
        target["ratios"] = {name: report[name][f"vector_{TARGET_N}"]["ratio"] for name in names}
        target["met"] = bool(min(target["ratios"].values()) >= TARGET_RATIO)
    else:
        target["met"] = None
        target["note"] = f"not measured: N = {TARGET_N} is not among the vector sizes {sizes}"
    report["target"] = target
    return report
