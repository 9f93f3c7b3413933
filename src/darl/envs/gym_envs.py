"""Gymnasium adapters of the pure JAX environments (NumPy in, NumPy out).

* :class:`ObstacleAvoidanceEnv` (``darl/ObstacleAvoidance-v0``): Stage I, the evader among
  static obstacles (:mod:`darl.world.stage1`).
* :class:`CatMouseVsExpertsEnv` (``darl/CatMouseVsExperts-v0``): Stage II, the evader alone
  against the expert adversaries (blocker + collider) under the test protocol
  (:mod:`darl.world.stage2`, :data:`darl.world.stage2.TEST_PROTOCOL`).

Both take ``**overrides``: field names of the stage's parameter dataclass (unknown names raise a
``ValueError`` listing the allowed fields), e.g.
``gymnasium.make("darl/ObstacleAvoidance-v0", num_obstacles=3)``. Both also have a native
vector form (:mod:`darl.envs.vector`, ``gymnasium.make_vec(id, num_envs=N)``).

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
* ``render_mode``: ``None`` (``render()`` returns None) or ``"rgb_array"``: ``render()`` returns
  a (256, 512, 3) uint8 frame of the bodies, goal(s) and the trajectory so far
  (:mod:`darl.envs.render`); ``metadata["render_fps"]`` is the frame rate of recorded videos.
* ``info`` (at reset and at every step): NumPy arrays and Python scalars, see the classes; the
  ``outcome`` vocabulary is shared by every adapter (:mod:`darl.envs.common`).
* In a process forked from one that had initialised JAX, ``reset`` / ``step`` raise
  :class:`darl.envs.forksafe.ForkedJaxError` at once (instead of deadlocking).
"""

from __future__ import annotations

import functools

import gymnasium
import jax
import numpy as np

from darl.agents.policy import expert_adversaries
from darl.envs.common import (  # noqa: F401  (re-exported: the adapters' shared helpers)
    ACTION_SHAPE,
    action_space,
    as_action,
    episode_key,
    evader_observation_space,
    stage1_info,
    stage1_names,
    stage2_info,
    stage2_names,
    to_python,
)
from darl.envs.forksafe import check_not_forked
from darl.envs.render import RENDER_MODES, TrailRecorder, check_render_mode
from darl.world import stage1, stage2
from darl.world.stage1 import ObstacleAvoidanceParams
from darl.world.stage2 import TEST_PROTOCOL, CatMouseParams

METADATA = {"render_modes": RENDER_MODES, "render_fps": 30}


@functools.lru_cache(maxsize=32)
def stage1_functions(params: ObstacleAvoidanceParams):
    """Jitted ``reset(key, num_obstacles) -> (key, state, obs, info)`` and
    ``step(key, state, action) -> (key, state, obs, reward, terminated, truncated, info)``."""

    def reset_fn(key, num_obstacles):
        key, sub = jax.random.split(key)
        state, obs = stage1.reset(sub, params, num_obstacles)
        return key, state, obs, stage1_info(state, params)

    def step_fn(key, state, action):
        key, sub = jax.random.split(key)
        state, obs, reward, terminated, truncated, info = stage1.step(sub, state, action, params)
        return key, state, obs, reward, terminated, truncated, info

    return jax.jit(reset_fn), jax.jit(step_fn)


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


class _Adapter(gymnasium.Env):
    """Shared step bookkeeping and rendering of the two adapters."""

    metadata = METADATA
    params: ObstacleAvoidanceParams | CatMouseParams

    def _setup(self, render_mode, params) -> None:
        check_render_mode(render_mode)
        self.render_mode = render_mode
        self.params = params
        self.observation_space = evader_observation_space(params)
        self.action_space = action_space()
        self._key = None
        self._carry = None
        self._done = True
        self._info: dict | None = None
        self._frames = TrailRecorder()

    def _begin(self, obs, info) -> tuple[np.ndarray, dict]:
        self._done = False
        self._info = info
        self._frames.start(info["evader_pos"], *self._scene_at_reset(info))
        return np.array(obs), info

    def step(self, action):
        check_not_forked()
        if self._done:
            raise gymnasium.error.ResetNeeded(
                "step() called on a finished (or never started) episode; call reset() first"
            )
        a = as_action(action)
        self._key, self._carry, *out = self._step_fn(self._key, self._carry, a)
        obs, reward, terminated, truncated, info = jax.device_get(out)
        terminated, truncated = bool(terminated), bool(truncated)
        self._done = terminated or truncated
        self._info = info = self._names(to_python(info))
        self._frames.add(info["evader_pos"])
        return np.array(obs), float(reward), terminated, truncated, info

    def render(self):
        """None without a render mode; with ``"rgb_array"`` the current (H, W, 3) uint8 frame."""
        if self.render_mode is None:
            return None
        if self._info is None:
            raise gymnasium.error.ResetNeeded("render() called before reset(); call reset() first")
        goal, bodies, active = self._scene(self._info)
        return self._frames.frame(
            goal, bodies, active, self.params.goal_radius, self.params.body_radius
        )


class ObstacleAvoidanceEnv(_Adapter):
    """Stage I obstacle avoidance as a Gymnasium env (see the module docstring).

    ``**overrides``: :class:`~darl.world.stage1.ObstacleAvoidanceParams` fields, e.g.
    ``num_obstacles=3`` or ``max_speed=None``. ``reset(options={"num_obstacles": n})`` sets the
    obstacle count of that episode (0 <= n <= max_obstacles) without recompiling.

    ``info`` keys: ``evader_pos``, ``evader_vel`` (3,), ``obstacle_pos``, ``obstacle_vel``
    (O, 3), ``obstacle_active`` (O,), ``goal`` (3,), ``distance``, ``min_obstacle_distance``
    (m), ``cause`` (int) and ``cause_name`` (running / goal / collision / out_of_bounds /
    timeout), ``result`` (2 goal reached, else 0) and ``result_name``, ``outcome`` (running,
    then success / failure; see :mod:`darl.envs.common`), ``num_obstacles`` (active count) and
    ``t`` (steps taken).
    """

    def __init__(self, render_mode: str | None = None, **overrides):
        self._setup(render_mode, ObstacleAvoidanceParams().replace(**overrides))
        self._reset_fn, self._step_fn = stage1_functions(self.params)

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
        check_not_forked()
        key, self._carry, obs, info = self._reset_fn(
            episode_key(self.np_random), np.asarray(n, np.int32)
        )
        self._key = key
        obs, info = jax.device_get((obs, info))
        return self._begin(obs, self._names(to_python(info)))

    _names = staticmethod(stage1_names)

    @staticmethod
    def _scene_at_reset(info):
        return info["goal"][None], info["obstacle_pos"][info["obstacle_active"]]

    @staticmethod
    def _scene(info):
        return 0, info["obstacle_pos"], info["obstacle_active"]


class CatMouseVsExpertsEnv(_Adapter):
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
    ``result_name`` (success / partial / failure: the result so far), ``outcome`` (running,
    then the result; see :mod:`darl.envs.common`), ``t``.
    """

    def __init__(self, render_mode: str | None = None, **overrides):
        self._setup(render_mode, TEST_PROTOCOL.replace(**overrides))
        self._reset_fn, self._step_fn = vs_experts_functions(self.params)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; this env takes none")
        check_not_forked()
        self._key, self._carry, obs, info = self._reset_fn(episode_key(self.np_random))
        obs, info = jax.device_get((obs, info))
        return self._begin(obs, self._names(to_python(info)))

    _names = staticmethod(stage2_names)

    @staticmethod
    def _scene_at_reset(info):
        # goals: the first goal, then the start (where the evader is at reset)
        return np.stack([info["goal"], info["evader_pos"]]), info["adversary_pos"]

    @staticmethod
    def _scene(info):
        return min(int(info["goal_index"]), 1), info["adversary_pos"], info["adversary_active"]
