"""Stable-Baselines3 ``VecEnv`` over darl's native vector env (needs stable-baselines3).

SB3's own ``make_vec_env("darl/...", n_envs=N)`` builds a ``DummyVecEnv``: N single-env adapters
stepped one after another from Python, one compiled call each. :class:`DarlVecEnv` instead
wraps :class:`darl.envs.vector.DarlVectorEnv` in its same-step autoreset mode, so all N envs
advance in ONE compiled call per ``step``::

    from stable_baselines3 import SAC
    from darl.envs.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("darl/ObstacleAvoidance-v0", n_envs=16, seed=0, num_obstacles=3)
    SAC("MlpPolicy", venv).learn(10_000)

This module imports stable-baselines3; ``darl`` itself never does (the ``[clients]`` extra
installs it). The contract is SB3's ``VecEnv`` (as ``DummyVecEnv`` implements it):

* ``seed(s)`` makes the next ``reset()`` start env i with the single env's ``reset(seed=s + i)``
  (seeds are used once); ``reset()`` returns float32 observations (N, D) and fills
  ``reset_infos`` (N dicts). Reset options are not supported (``set_options`` with a non-empty
  dict raises ``ValueError``).
* ``step_async(actions)`` / ``step_wait()`` (or ``step``) return ``(obs, rewards, dones,
  infos)``: float32 (N, D), float32 (N,), bool (N,) (terminated or truncated), and N info dicts
  with the single env's keys and value types. An env that is done is reset in the same call:
  ``obs[i]`` is the next episode's first observation, ``infos[i]`` the last step's info with
  ``"terminal_observation"`` (the last observation) added, and ``reset_infos[i]`` the new
  episode's reset info. Every info has ``"TimeLimit.truncated"`` = truncated and not terminated.
* Episodes after an auto-reset are seeded from each env's own JAX key (see
  :mod:`darl.envs.vector`), so they differ from those of ``DummyVecEnv``, whose single envs
  draw the next seed from their ``np_random``; up to every env's first end the two are equal
  (up to float rounding of the batched computation).
* The N envs are one batched object: ``get_attr(name)`` returns the attribute of that object
  for each index (``observation_space`` / ``action_space``: the single env's spaces);
  ``set_attr`` / ``env_method`` act on it once and accept only all the indices
  (``indices=None``); ``env_is_wrapped`` is False (no Gymnasium wrappers are possible).
* ``render()``: the native vector env has no render mode, so it returns None (with a warning
  naming the alternative: ``make_vec_env(..., env_kwargs={"render_mode": "rgb_array"})``).
* In a process forked from one that had initialised JAX, ``reset`` / ``step`` raise
  :class:`darl.envs.forksafe.ForkedJaxError`; this VecEnv never forks.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

import darl  # noqa: F401  (registers the darl ids)
from darl.envs.vector import DarlVectorEnv

RENDER_MODES = (None, "rgb_array", "human")
_NOT_PER_ENV = ("final_obs", "final_info")
_NO_FRAMES = (
    "the darl native vector env has no render mode, so DarlVecEnv.render() returns None; for "
    "frames use stable_baselines3 make_vec_env(env_id, n_envs, env_kwargs={'render_mode': "
    "'rgb_array'}) or gymnasium.make(env_id, render_mode='rgb_array')"
)


def _darl_ids() -> list[str]:
    return sorted(k for k in gymnasium.registry if k.startswith("darl/"))


def split_infos(info: dict, rows: Sequence[int] | None = None) -> list[dict]:
    """The native vector env's ``infos`` (a dict of (N, ...) arrays with ``"_key"`` masks) as
    one dict per env (of ``rows``, default all): 1-d columns as Python scalars, others as
    NumPy rows, as the single-env adapters return them."""
    keys = [k for k in info if k not in _NOT_PER_ENV and not (k.startswith("_") and k[1:] in info)]
    n = info_rows(info) if rows is None else len(rows)
    out = [{} for _ in range(n)]
    for k in keys:
        v = np.asarray(info[k])
        if rows is not None:
            v = v[list(rows)]
        for d, x in zip(out, v.tolist() if v.ndim == 1 else list(v), strict=True):
            d[k] = x
    return out


def info_rows(info: dict) -> int:
    """The number of envs of a vector ``infos`` dict (0 when it is empty)."""
    return next((len(v) for v in info.values() if np.ndim(v) >= 1), 0)


class DarlVecEnv(VecEnv):
    """SB3 ``VecEnv`` over a :class:`~darl.envs.vector.DarlVectorEnv` made with
    ``autoreset_mode="SameStep"`` (see the module docstring; :func:`make_sb3_vec_env` makes
    one from an env id)."""

    def __init__(self, venv: DarlVectorEnv):
        if not isinstance(venv, DarlVectorEnv):
            raise TypeError(
                "venv must be a darl.envs.vector.DarlVectorEnv (gymnasium.make_vec(env_id, "
                f"num_envs=N, vectorization_mode='vector_entry_point', autoreset_mode='SameStep')), "
                f"got {type(venv).__name__}"
            )
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                "venv must use autoreset_mode='SameStep' (SB3 resets a done env in the same "
                f"step and reports its last observation), got {getattr(mode, 'value', mode)!r}"
            )
        self.venv = venv
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.metadata = {"render_modes": [], "autoreset_mode": mode}

    # ------------------------------------------------------------------ reset / step

    def reset(self) -> VecEnvObs:
        seeds = list(self._seeds)
        if all(s is None for s in seeds):
            seed = None
        elif all(isinstance(s, int | np.integer) for s in seeds) and seeds == [
            int(seeds[0]) + i for i in range(self.num_envs)
        ]:
            seed = int(seeds[0])  # also seeds the vector env's np_random, as an int seed does
        else:
            seed = [None if s is None else int(s) for s in seeds]
        obs, info = self.venv.reset(seed=seed)
        self.reset_infos = split_infos(info)
        self._reset_seeds()
        self._reset_options()
        self._actions = None
        return obs

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Reset options: the native vector env takes none, so only empty ones are accepted."""
        given = options if isinstance(options, list | tuple) else [options]
        bad = sorted({k for o in given if o for k in o})
        if bad:
            raise ValueError(f"unknown reset option(s) {bad}; the darl vector env takes none")
        super().set_options(options)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, np.float32)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async(actions); call step_async")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        dones = terminated | truncated
        infos = split_infos(info)
        if dones.any():
            rows = np.flatnonzero(dones).tolist()
            finals = split_infos(info["final_info"], rows)
            for i, final in zip(rows, finals, strict=True):
                self.reset_infos[i] = infos[i]
                final["terminal_observation"] = info["final_obs"][i]
                infos[i] = final
        timeouts = (truncated & ~terminated).tolist()
        for i, d in enumerate(infos):
            d["TimeLimit.truncated"] = timeouts[i]
        return obs, rewards.astype(np.float32, copy=False), dones, infos

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ attributes

    def _all_indices(self, indices: VecEnvIndices, what: str) -> list[int]:
        idx = list(self._get_indices(indices))
        for i in idx:
            if isinstance(i, bool) or not isinstance(i, int | np.integer):
                raise ValueError(f"indices must be env indices in [0, {self.num_envs}), got {i!r}")
            if not 0 <= i < self.num_envs:
                raise ValueError(f"indices must be in [0, {self.num_envs}), got {i}")
        if what and sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(
                f"{what} acts on all {self.num_envs} envs at once (they are one batched env): "
                f"pass indices=None, got {indices!r}"
            )
        return idx

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute once per index (spaces: the single env's)."""
        idx = self._all_indices(indices, "")
        if attr_name == "observation_space":
            value = self.venv.single_observation_space
        elif attr_name == "action_space":
            value = self.venv.single_action_space
        else:
            value = getattr(self.venv, attr_name)  # AttributeError when absent (has_attr)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Sets the attribute on the batched env (all indices only)."""
        self._all_indices(indices, "set_attr")
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Calls the batched env's method once (all indices only); its result for each env."""
        idx = self._all_indices(indices, "env_method")
        method = getattr(self.venv, method_name)
        result = method(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(
        self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """False for every index: the native vector env takes no Gymnasium wrappers."""
        return [False for _ in self._all_indices(indices, "")]

    # ------------------------------------------------------------------ rendering

    def get_images(self) -> Sequence[np.ndarray | None]:
        warnings.warn(_NO_FRAMES, stacklevel=2)
        return [None for _ in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """None (the native vector env renders nothing); ``mode`` in (None, "rgb_array",
        "human")."""
        if mode not in RENDER_MODES:
            raise ValueError(f"mode must be one of {list(RENDER_MODES)}, got {mode!r}")
        warnings.warn(_NO_FRAMES, stacklevel=2)
        return None


def make_sb3_vec_env(env_id: str, n_envs: int, seed: int | None = None, **env_kwargs) -> DarlVecEnv:
    """A :class:`DarlVecEnv` of ``n_envs`` envs of the darl id ``env_id`` (``**env_kwargs``:
    the single env's parameter overrides, e.g. ``num_obstacles=3``); with ``seed``, the first
    ``reset()`` starts env i as the single env's ``reset(seed=seed + i)`` (as SB3's
    ``make_vec_env(..., seed=seed)``). ``env_id`` may also be written in Gymnasium's module form
    (``"darl:darl/ObstacleAvoidance-v0"``, the form for worker processes)."""
    ids = _darl_ids()
    name = env_id.removeprefix("darl:") if isinstance(env_id, str) else env_id
    if name not in ids:
        raise ValueError(f"env_id must be one of {ids} (or 'darl:' + one), got {env_id!r}")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise ValueError(f"seed must be None or an integer, got {seed!r}")
    for fixed in ("autoreset_mode", "num_envs", "vectorization_mode"):
        if fixed in env_kwargs:
            raise ValueError(
                f"{fixed} is set by make_sb3_vec_env (SameStep autoreset, n_envs envs, the "
                "native vector env); remove it from the keyword arguments"
            )
    venv = gymnasium.make_vec(
        name,
        num_envs=int(n_envs),
        vectorization_mode="vector_entry_point",
        autoreset_mode="SameStep",
        **env_kwargs,
    )
    env = DarlVecEnv(venv)
    if seed is not None:
        env.seed(int(seed))
    return env


__all__ = ["DarlVecEnv", "make_sb3_vec_env", "split_infos"]
