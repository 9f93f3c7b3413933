"""Gymnasium adapters of the pure JAX environments (NumPy in, NumPy out).

* :class:`ObstacleAvoidanceEnv` (``darl/ObstacleAvoidance-v0``): Stage I, the evader among
  static obstacles (:mod:`darl.world.stage1`).
* :class:`CatMouseVsExpertsEnv` (``darl/CatMouseVsExperts-v0``): Stage II, the evader alone
  against the expert adversaries (blocker + collider) under the test protocol
  (:mod:`darl.world.stage2`, :data:`darl.world.stage2.TEST_PROTOCOL`).

Both take ``**overrides``: field names of the stage's parameter dataclass (unknown names raise a
``ValueError`` listing the allowed fields), e.g.
``gymnasium.make("darl/ObstacleAvoidance-v0", num_obstacles=3)``.

Conventions shared by both adapters:

* Reset and step are ``jax.jit``-compiled once per parameter set and shared by every instance
  with equal parameters (:func:`functools.lru_cache` keyed by the frozen params).
* Seeding: ``reset(seed=s)`` seeds ``self.np_random`` (Gymnasium's generator); every reset then
  draws a uint32 from it and starts the episode from ``jax.random.key(that)``. Same seed, same
  episode; unseeded resets continue the generator's stream.
* Actions: anything convertible to a float array of shape ``(3,)``; another shape raises a
  ``ValueError``. Values follow the world's rule: NaN -> 0, +-inf -> +-1, then clipped to
  [-1, 1] (so no action can produce a NaN).
* Observations are fresh, writable float32 NumPy arrays; rewards Python floats; ``terminated``
  / ``truncated`` Python bools (truncation at ``max_steps`` is done by the env itself, no
  TimeLimit wrapper is needed).
* Stepping after the episode ended (or before the first reset) raises
  :class:`gymnasium.error.ResetNeeded`; call ``reset()``. (Gymnasium leaves this undefined; the
  vector envs' autoreset never does it.)
* ``info`` (at reset and at every step): NumPy arrays and Python scalars, see the classes.
"""

from __future__ import annotations

import functools

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from darl.agents.policy import expert_adversaries
from darl.world import sensing, stage1, stage2
from darl.world.common import CAUSE_NAMES, RUNNING, WorldParams
from darl.world.stage1 import ObstacleAvoidanceParams
from darl.world.stage2 import RESULT_NAMES, TEST_PROTOCOL, CatMouseParams

ACTION_SHAPE = (3,)


# ----------------------------------------------------------------------------- shared helpers


def evader_observation_space(params: WorldParams) -> spaces.Box:
    """Box of the evader observation: 6 unbounded values (goal offset, velocity), then the
    m² proximity histogram in [0, 1]."""
    n = params.evader_obs_dim
    low = np.zeros(n, np.float32)
    high = np.ones(n, np.float32)
    low[:6], high[:6] = -np.inf, np.inf
    return spaces.Box(low=low, high=high, shape=(n,), dtype=np.float32)


def action_space() -> spaces.Box:
    """Normalised thrust per axis, Box(-1, 1, (3,), float32)."""
    return spaces.Box(low=-1.0, high=1.0, shape=ACTION_SHAPE, dtype=np.float32)


def as_action(action, name: str = "action") -> np.ndarray:
    """``action`` as a float32 (3,) array; ValueError naming ``name`` when it is not one.

    Non-finite values are left for the world's sanitiser (NaN -> 0, +-inf -> +-1, clip)."""
    try:
        a = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"{name} must be a float array of shape {ACTION_SHAPE}, got {action!r}"
        ) from e
    if a.shape != ACTION_SHAPE:
        raise ValueError(f"{name} must have shape {ACTION_SHAPE}, got {a.shape}")
    return a


def to_python(tree: dict) -> dict:
    """Host copies of a dict of (device) arrays: 0-d -> Python scalars, others -> writable
    NumPy arrays."""
    out = {}
    for k, v in tree.items():
        v = np.asarray(v)
        out[k] = v.item() if v.ndim == 0 else np.array(v)
    return out


def episode_key(np_random: np.random.Generator) -> jax.Array:
    """A fresh JAX key from a uint32 drawn from ``np_random``."""
    return jax.random.key(int(np_random.integers(0, 2**32, dtype=np.uint64)))


def _check_render_mode(render_mode, metadata) -> None:
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ValueError(
            f"render_mode must be one of {metadata['render_modes']} or None, got {render_mode!r}"
        )


# ----------------------------------------------------------------------------- Stage I


def _stage1_info(state: stage1.Stage1State, params: ObstacleAvoidanceParams) -> dict:
    """The step-info keys computed from a state (used at reset, cause "running")."""
    pts = sensing.body_points(state.obstacles, params.body_radius, params.points_per_body)
    return {
        "evader_pos": state.pos,
        "evader_vel": state.vel,
        "obstacle_pos": state.obstacles,
        "obstacle_vel": jnp.zeros_like(state.obstacles),
        "obstacle_active": state.active,
        "goal": state.goal,
        "distance": jnp.linalg.norm(state.goal - state.pos),
        "min_obstacle_distance": sensing.min_distance(state.pos, pts, state.active),
        "cause": jnp.asarray(RUNNING, jnp.int32),
        "num_obstacles": jnp.sum(state.active).astype(jnp.int32),
        "t": state.t,
    }


@functools.lru_cache(maxsize=32)
def stage1_functions(params: ObstacleAvoidanceParams):
    """Jitted ``reset(key, num_obstacles) -> (key, state, obs, info)`` and
    ``step(key, state, action) -> (key, state, obs, reward, terminated, truncated, info)``."""

    def reset_fn(key, num_obstacles):
        key, sub = jax.random.split(key)
        state, obs = stage1.reset(sub, params, num_obstacles)
        return key, state, obs, _stage1_info(state, params)

    def step_fn(key, state, action):
        key, sub = jax.random.split(key)
        state, obs, reward, terminated, truncated, info = stage1.step(sub, state, action, params)
        return key, state, obs, reward, terminated, truncated, info

    return jax.jit(reset_fn), jax.jit(step_fn)


class ObstacleAvoidanceEnv(gymnasium.Env):
    """Stage I obstacle avoidance as a Gymnasium env (see the module docstring).

    ``**overrides``: :class:`~darl.world.stage1.ObstacleAvoidanceParams` fields, e.g.
    ``num_obstacles=3`` or ``max_speed=None``. ``reset(options={"num_obstacles": n})`` sets the
    obstacle count of that episode (0 <= n <= max_obstacles) without recompiling.

    ``info`` keys: ``evader_pos``, ``evader_vel`` (3,), ``obstacle_pos``, ``obstacle_vel``
    (O, 3), ``obstacle_active`` (O,), ``goal`` (3,), ``distance``, ``min_obstacle_distance``
    (m), ``cause`` (int), ``outcome`` = ``cause_name`` (its name: running / goal / collision / out_of_bounds /
    timeout), ``num_obstacles`` (active count) and ``t`` (steps taken).
    """

    metadata = {"render_modes": [], "render_fps": 1}

    def __init__(self, render_mode: str | None = None, **overrides):
        _check_render_mode(render_mode, self.metadata)
        self.render_mode = render_mode
        self.params: ObstacleAvoidanceParams = ObstacleAvoidanceParams().replace(**overrides)
        self.observation_space = evader_observation_space(self.params)
        self.action_space = action_space()
        self._reset_fn, self._step_fn = stage1_functions(self.params)
        self._key = None
        self._state = None
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        n = options.pop("num_obstacles", self.params.num_obstacles)
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; allowed: ['num_obstacles']"
            )
        if isinstance(n, np.integer):
            n = int(n)
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= self.params.max_obstacles:
            raise ValueError(
                f"num_obstacles must be an integer in [0, {self.params.max_obstacles}], got {n!r}"
            )
        key, self._state, obs, info = self._reset_fn(
            episode_key(self.np_random), np.asarray(n, np.int32)
        )
        self._key = key
        self._done = False
        obs, info = jax.device_get((obs, info))
        return np.array(obs), self._info(info)

    def step(self, action):
        if self._done:
            raise gymnasium.error.ResetNeeded(
                "step() called on a finished (or never started) episode; call reset() first"
            )
        a = as_action(action)
        self._key, self._state, *out = self._step_fn(self._key, self._state, a)
        obs, reward, terminated, truncated, info = jax.device_get(out)
        terminated, truncated = bool(terminated), bool(truncated)
        self._done = terminated or truncated
        return np.array(obs), float(reward), terminated, truncated, self._info(info)

    @staticmethod
    def _info(info) -> dict:
        info = to_python(info)
        info["outcome"] = info["cause_name"] = CAUSE_NAMES[info["cause"]]
        return info

    def render(self):
        return None


# ----------------------------------------------------------------------------- Stage II vs experts


def stage2_info(state: stage2.Stage2State, params: CatMouseParams) -> dict:
    """The step-info keys computed from a state (used at reset: cause running, result 0)."""
    pts = sensing.body_points(state.adv_pos, params.body_radius, params.points_per_body)
    return {
        "evader_pos": state.evader_pos,
        "evader_vel": state.evader_vel,
        "adversary_pos": state.adv_pos,
        "adversary_vel": state.adv_vel,
        "adversary_active": state.adv_active,
        "adversary_distance": jnp.linalg.norm(state.adv_pos - state.evader_pos, axis=-1),
        "goal": state.goal,
        "goal_index": state.goal_index,
        "distance": jnp.linalg.norm(state.goal - state.evader_pos),
        "min_adversary_distance": sensing.min_distance(state.evader_pos, pts, state.adv_active),
        "cause": jnp.asarray(RUNNING, jnp.int32),
        "result": jnp.minimum(state.goal_index, 2).astype(jnp.int32),
        "t": state.t,
    }


def stage2_names(info: dict) -> dict:
    """Adds ``outcome`` (success / partial / failure, the result so far) and ``cause_name``."""
    info["outcome"] = RESULT_NAMES[info["result"]]
    info["cause_name"] = CAUSE_NAMES[info["cause"]]
    return info


@functools.lru_cache(maxsize=32)
def vs_experts_functions(params: CatMouseParams):
    """Jitted reset/step of the evader against :func:`~darl.agents.policy.expert_adversaries`.

    ``reset(key) -> (key, carry, obs, info)``,
    ``step(key, carry, action) -> (key, carry, obs, reward, terminated, truncated, info)``;
    ``carry = (env_state, adversary_obs, expert_memory)``."""
    policy = expert_adversaries(params)

    def reset_fn(key):
        key, k_env, k_pol = jax.random.split(key, 3)
        state, obs = stage2.reset(k_env, params)
        memory = policy.init(k_pol, state)
        return key, (state, obs["adversary"], memory), obs["evader"], stage2_info(state, params)

    def step_fn(key, carry, action):
        state, adv_obs, memory = carry
        key, k_pol, k_env = jax.random.split(key, 3)
        adv_action, memory = policy.act(k_pol, adv_obs, state, memory)
        actions = {"evader": action, "adversary": adv_action}
        state, obs, rewards, terminated, truncated, info = stage2.step(
            k_env, state, actions, params
        )
        info = dict(info, adversary_action=adv_action)
        return (
            key,
            (state, obs["adversary"], memory),
            obs["evader"],
            rewards["evader"],
            terminated["evader"],
            truncated,
            info,
        )

    return jax.jit(reset_fn), jax.jit(step_fn)


class CatMouseVsExpertsEnv(gymnasium.Env):
    """Stage II: the evader (the agent) against the blocker + collider experts.

    ``**overrides``: :class:`~darl.world.stage2.CatMouseParams` fields applied on top of
    :data:`~darl.world.stage2.TEST_PROTOCOL` (1 m collision, 3 m goal, 1024 steps, no cut-off,
    no leash). The experts' actions and memory are computed in the same jitted step as the
    world. Reward, ``terminated``: the evader's; ``truncated``: at ``max_steps``.

    ``info`` keys: ``evader_pos``, ``evader_vel`` (3,), ``adversary_pos``, ``adversary_vel``
    (K, 3), ``adversary_active``, ``adversary_distance`` (K,), ``adversary_action`` (K, 3, at
    steps: the experts' thrust), ``goal`` (3, the current one), ``goal_index`` (0 first goal,
    1 back to the start), ``distance``, ``min_adversary_distance`` (m), ``cause`` (int) and
    ``cause_name`` (running / goal / collision / out_of_bounds / timeout), ``result`` (int) and
    ``outcome`` (its name, success / partial / failure: the result so far), ``t``.
    """

    metadata = {"render_modes": [], "render_fps": 1}

    def __init__(self, render_mode: str | None = None, **overrides):
        _check_render_mode(render_mode, self.metadata)
        self.render_mode = render_mode
        self.params: CatMouseParams = TEST_PROTOCOL.replace(**overrides)
        self.observation_space = evader_observation_space(self.params)
        self.action_space = action_space()
        self._reset_fn, self._step_fn = vs_experts_functions(self.params)
        self._key = None
        self._carry = None
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; this env takes none")
        self._key, self._carry, obs, info = self._reset_fn(episode_key(self.np_random))
        self._done = False
        obs, info = jax.device_get((obs, info))
        return np.array(obs), stage2_names(to_python(info))

    def step(self, action):
        if self._done:
            raise gymnasium.error.ResetNeeded(
                "step() called on a finished (or never started) episode; call reset() first"
            )
        a = as_action(action)
        self._key, self._carry, *out = self._step_fn(self._key, self._carry, a)
        obs, reward, terminated, truncated, info = jax.device_get(out)
        terminated, truncated = bool(terminated), bool(truncated)
        self._done = terminated or truncated
        return np.array(obs), float(reward), terminated, truncated, stage2_names(to_python(info))

    def render(self):
        return None
