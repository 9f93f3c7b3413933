"""Throughput of the Gymnasium / PettingZoo adapters: random-action loops with resets.

Plain functions (used by ``darl bench envs``). Compilation and the first reset are done before
the clock starts, so the numbers are steady-state host-loop rates (one env, one step per call).
"""

from __future__ import annotations

import time

import gymnasium
import numpy as np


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


def vector_steps_per_second(
    env_id: str, num_envs: int = 16, n_steps: int = 100, seed: int = 0, **make_kwargs
) -> float:
    """Env steps/s (``num_envs`` x vector steps / s) of the native vector env
    (``gymnasium.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")``) with
    uniformly random actions; it resets itself (next-step autoreset)."""
    import darl  # noqa: F401  (registers the darl ids)

    if n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    venv = gymnasium.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **make_kwargs
    )
    try:
        rng = np.random.default_rng(seed)
        pool = rng.uniform(-1.0, 1.0, (min(n_steps, 64), num_envs, 3)).astype(np.float32)
        venv.reset(seed=seed)
        venv.step(pool[0])  # compile outside the clock
        start = time.perf_counter()
        for i in range(n_steps):
            venv.step(pool[i % len(pool)])
        return num_envs * n_steps / (time.perf_counter() - start)
    finally:
        venv.close()
