"""Native Gymnasium vector envs: all N envs stepped in one compiled (``vmap``-ed) call.

``gymnasium.make_vec("darl/ObstacleAvoidance-v0", num_envs=N)`` (or ``"darl/CatMouseVsExperts-v0"``;
``vectorization_mode="vector_entry_point"`` is then the default) returns a
:class:`DarlVectorEnv`: one process, no pickling, no pipes, no fork (so it is also the way to
run many envs without :mod:`darl.envs.forksafe`'s restriction). ``**overrides`` are the single
env's parameter fields; ``autoreset_mode`` is ``"NextStep"`` (Gymnasium's default) or
``"SameStep"``.

Semantics (Gymnasium 1.x):

* ``reset(seed=s)``: env i starts the episode the single env would start with ``reset(seed=s +
  i)`` (a list of N seeds gives one seed per env); unseeded resets draw from ``np_random``.
  There are no reset options (any raises ``ValueError``).
* ``step(actions)``: ``actions`` of shape (N, 3), same value rules as the single env
  (NaN -> 0, +-inf -> +-1, clip). Returns float32 (N, D) observations, float32 (N,) rewards,
  bool (N,) ``terminations`` / ``truncations`` and ``infos``: a dict of (N, ...) arrays (the
  single env's keys, ``outcome`` / ``cause_name`` / ``result_name`` as string arrays), each
  with its ``"_key"`` mask (all True).
* ``"NextStep"`` autoreset: the step after an env's episode ended resets that env (its action is
  ignored; reward 0, both flags False, the reset's obs and info). ``"SameStep"``: an env that
  ends is reset in the same step; its last observation and info are in ``infos["final_obs"]``
  (N, D) and ``infos["final_info"]`` (a dict as ``infos``), masked by ``infos["_final_obs"]``
  / ``infos["_final_info"]``.
* Episodes after the first auto-reset are seeded from each env's own JAX key, so they are not
  those of the single env's next unseeded resets. ``render_mode`` must be None.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from darl.envs.common import OUTCOMES, action_space, episode_key, evader_observation_space
from darl.envs.forksafe import check_not_forked
from darl.envs.gym_envs import stage1_functions, vs_experts_functions
from darl.world.common import CAUSE_NAMES, GOAL, RUNNING
from darl.world.stage1 import ObstacleAvoidanceParams
from darl.world.stage2 import FAILURE, RESULT_NAMES, SUCCESS, TEST_PROTOCOL

MODES = {m.value: m for m in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)}


def _select(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(-1, *[1] * (x.ndim - 1)), x, y), a, b)


@functools.lru_cache(maxsize=16)
def vector_functions(params, same_step: bool):
    """Jitted batched ``reset(keys) -> (keys, carry, obs, info)`` and
    ``step(keys, carry, actions, needs_reset) -> (keys, carry, obs, reward, term, trunc, info,
    (final_obs, final_info))`` for Stage I (ObstacleAvoidanceParams) or Stage II vs the experts."""
    if isinstance(params, ObstacleAvoidanceParams):
        reset1, step1 = stage1_functions(params)
        n_obs = np.int32(params.num_obstacles)

        def reset_one(key):
            return reset1(key, n_obs)
    else:
        reset_one, step1 = vs_experts_functions(params)

    def reset_all(keys):
        keys, carry, obs, info = jax.vmap(reset_one)(keys)
        if "adversary_pos" in info:
            info = dict(info, adversary_action=jnp.zeros_like(info["adversary_pos"]))
        info["result"] = info.get("result", jnp.zeros_like(info["cause"]))
        return keys, carry, obs, info

    def step_all(keys, carry, actions, needs_reset):
        keys2, carry2, obs, rew, term, trunc, info = jax.vmap(step1)(keys, carry, actions)
        if "result" not in info:  # Stage I: result from the cause
            info["result"] = jnp.where(info["cause"] == GOAL, SUCCESS, FAILURE).astype(jnp.int32)
        final = (obs, info)
        mask = (term | trunc) if same_step else needs_reset

        def with_resets(stepped):  # runs only on steps where some env needs a reset
            fresh = reset_all(keys2 if same_step else keys)
            return _select(mask, fresh, stepped)

        keys2, carry2, obs, info = jax.lax.cond(
            jnp.any(mask), with_resets, lambda stepped: stepped, (keys2, carry2, obs, info)
        )
        if not same_step:
            rew = jnp.where(mask, 0.0, rew)
            term, trunc = term & ~mask, trunc & ~mask
        return keys2, carry2, obs, rew, term, trunc, info, final

    return jax.jit(reset_all), jax.jit(step_all)


_RESULTS = np.array(RESULT_NAMES, dtype=object)
_CAUSES = np.array(CAUSE_NAMES, dtype=object)


class DarlVectorEnv(VectorEnv):
    """N darl envs stepped in one compiled call (see the module docstring)."""

    def __init__(self, params, num_envs: int, autoreset_mode="NextStep", render_mode=None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        mode = getattr(autoreset_mode, "value", autoreset_mode)
        if mode not in MODES:
            raise ValueError(f"autoreset_mode must be one of {sorted(MODES)}, got {mode!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for the vector env, got {render_mode!r}")
        self.params = params
        self.num_envs = int(num_envs)
        self.render_mode = None
        self.metadata = {"autoreset_mode": MODES[mode], "render_modes": []}
        self.single_observation_space = evader_observation_space(params)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._same_step = MODES[mode] == AutoresetMode.SAME_STEP
        self._reset_fn, self._step_fn = vector_functions(params, self._same_step)
        self._keys = self._carry = None
        self._needs_reset = np.zeros(self.num_envs, bool)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; the vector env takes none"
            )
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
            super().reset(seed=int(seed))
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} ints, got {len(seeds)}")
        check_not_forked()
        keys = jnp.stack(
            [episode_key(self.np_random if s is None else seeding.np_random(s)[0]) for s in seeds]
        )
        self._keys, self._carry, obs, info = self._reset_fn(keys)
        self._needs_reset = np.zeros(n, bool)
        obs, info = jax.device_get((obs, info))
        return np.array(obs), self._infos(info)

    def step(self, actions):
        check_not_forked()
        if self._carry is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        a = np.asarray(actions, np.float32)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        self._keys, self._carry, *out = self._step_fn(self._keys, self._carry, a, self._needs_reset)
        obs, rew, term, trunc, info, (final_obs, final_info) = jax.device_get(out)
        term, trunc = np.array(term), np.array(trunc)
        infos = self._infos(info)
        if self._same_step:
            done = term | trunc
            if done.any():
                infos["final_obs"], infos["_final_obs"] = np.array(final_obs), done
                infos["final_info"], infos["_final_info"] = self._infos(final_info), done
        else:
            self._needs_reset = term | trunc
        return np.array(obs), np.array(rew, np.float32), term, trunc, infos

    def _infos(self, info) -> dict:
        out = {k: np.array(v) for k, v in info.items()}
        out["cause_name"] = _CAUSES[out["cause"]]
        out["result_name"] = _RESULTS[out["result"]]
        out["outcome"] = np.where(out["cause"] == RUNNING, OUTCOMES[0], out["result_name"])
        ones = np.ones(self.num_envs, bool)
        out.update({"_" + k: ones for k in list(out)})
        return out


def obstacle_avoidance_vec(
    num_envs: int = 1, autoreset_mode="NextStep", render_mode=None, **overrides
):
    """Vector entry point of ``darl/ObstacleAvoidance-v0`` (``**overrides``: params fields)."""
    return DarlVectorEnv(
        ObstacleAvoidanceParams().replace(**overrides), num_envs, autoreset_mode, render_mode
    )


def catmouse_vs_experts_vec(
    num_envs: int = 1, autoreset_mode="NextStep", render_mode=None, **overrides
):
    """Vector entry point of ``darl/CatMouseVsExperts-v0`` (overrides on the test protocol)."""
    return DarlVectorEnv(TEST_PROTOCOL.replace(**overrides), num_envs, autoreset_mode, render_mode)


__all__ = ["DarlVectorEnv", "obstacle_avoidance_vec", "catmouse_vs_experts_vec"]
