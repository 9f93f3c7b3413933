"""The go-to-goal controller task (docs/spec.md §5 [decision]; the reference's controller env
[ref]).

The experts' controller c() is learned on this single-body task: one spacecraft under the same
CW dynamics, thrust limit and speed governor as the game must reach a 6-D goal (a point 40 m
away in a uniform direction, at rest) and stay there.

Pure functional API (like :mod:`darl.world.stage1`)::

    state, obs = reset(key, params)
    state, obs, reward, terminated, truncated, info = step(key, state, action, params)

* start: at the origin, velocity of magnitude uniform in [0, ``start_speed_max``] m/s in a
  uniform direction; goal ``goal_distance`` (40 m) away in a uniform direction, velocity 0;
* observation: ``goal - state``, 6 values, in m and m/s (docs/spec.md §5); a network sees it
  through :func:`controller_input` (positions / ``input_position_scale``, velocities /
  ``velocity_scale``: the **[decision]** of input scaling, the same at training and at test);
* reward per step: ``-d / reward_distance_scale`` (d the position distance, m); ``+goal_bonus``
  when the 6-D distance ``|goal - state|`` (m and m/s mixed, as in the reference) falls below
  ``goal_tolerance`` (terminated); ``-far_penalty`` when d exceeds ``out_of_bounds``
  (terminated); truncated at ``max_steps``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from darl.config import check_float
from darl.world import dynamics
from darl.world.common import GOAL, OUT_OF_BOUNDS, RUNNING, TIMEOUT, WorldParams, uniform_direction

OBS_DIM = 6
#: WorldParams fields that the controller task takes from a run's ``[env]`` section (physics);
#: its rewards and limits are its own.
PHYSICS_FIELDS = (
    "semi_major_axis",
    "mass",
    "max_thrust",
    "substep_dt",
    "substeps",
    "max_speed",
    "governor",
    "velocity_scale",
)


@dataclasses.dataclass(frozen=True)
class ControllerTaskParams(WorldParams):
    """The controller task (units m, s, m/s). Physics fields are :class:`WorldParams`'."""

    start_speed_max: float = 0.01  # m/s [ref]
    goal_tolerance: float = 0.1  # 6-D distance of state and goal [ref]
    goal_bonus: float = 400.0  # [ref]
    far_penalty: float = 400.0  # [ref]
    input_position_scale: float = 1.0  # m, network input scaling [decision]

    def validate(self) -> None:
        super().validate()
        check_float("start_speed_max", self.start_speed_max, low=0.0)
        check_float("goal_tolerance", self.goal_tolerance, low=0.0, low_open=True)
        check_float("goal_bonus", self.goal_bonus)
        check_float("far_penalty", self.far_penalty)
        check_float("input_position_scale", self.input_position_scale, low=0.0, low_open=True)


@struct.dataclass
class ControllerState:
    pos: jnp.ndarray  # (3,) m
    vel: jnp.ndarray  # (3,) m/s
    goal: jnp.ndarray  # (3,) m (goal velocity is 0)
    t: jnp.ndarray  # int32 steps taken


def controller_input(
    g: jnp.ndarray, position_scale: float = 1.0, velocity_scale: float = 0.015
) -> jnp.ndarray:
    """The network input of a 6-value command ``g = goal - state`` (m, m/s): positions divided
    by ``position_scale`` (m), velocities by ``velocity_scale`` (m/s); float32, batched."""
    scale = jnp.asarray([position_scale] * 3 + [velocity_scale] * 3, jnp.float32)
    return (jnp.asarray(g, jnp.float32) / scale).astype(jnp.float32)


def observe(state: ControllerState, params: ControllerTaskParams) -> jnp.ndarray:
    """``goal - state`` (6 values: m, m/s), float32."""
    return jnp.concatenate([state.goal - state.pos, -state.vel]).astype(jnp.float32)


def reset(key: jax.Array, params: ControllerTaskParams):
    """Start an episode (module docstring). Returns ``(state, obs)``."""
    k_goal, k_dir, k_speed = jax.random.split(key, 3)
    goal = uniform_direction(k_goal) * params.goal_distance
    speed = jax.random.uniform(k_speed, (), maxval=params.start_speed_max)
    vel = uniform_direction(k_dir) * speed
    if params.max_speed is not None:
        vel = jnp.clip(vel, -params.max_speed, params.max_speed)
    state = ControllerState(
        pos=jnp.zeros(3, jnp.float32),
        vel=vel.astype(jnp.float32),
        goal=goal.astype(jnp.float32),
        t=jnp.zeros((), jnp.int32),
    )
    return state, observe(state, params)


def step(key: jax.Array, state: ControllerState, action: jnp.ndarray, params):
    """One step (12 s of motion) with ``action`` (3,) in [-1, 1] (sanitised like every env). Returns
    ``(state, obs, reward, terminated, truncated, info)``; ``key`` is unused."""
    del key
    if action.shape[-1:] != (3,):
        raise ValueError(f"action must have shape (3,), got {action.shape}")
    accel = dynamics.thrust_acceleration(action, params.max_thrust, params.mass)
    pos, vel = dynamics.propagate(
        state.pos,
        state.vel,
        accel,
        params.mean_motion,
        params.substep_dt,
        params.substeps,
        params.max_speed,
        params.governor,
    )
    new = state.replace(pos=pos, vel=vel, t=state.t + 1)
    obs = observe(new, params)
    d = jnp.linalg.norm(new.goal - pos)
    d6 = jnp.linalg.norm(obs)
    reached = d6 < params.goal_tolerance
    far = (
        (d > params.out_of_bounds) & ~reached
        if params.out_of_bounds is not None
        else jnp.zeros((), bool)
    )
    terminated = reached | far
    truncated = (new.t >= params.max_steps) & ~terminated
    reward = (
        -d / params.reward_distance_scale
        + jnp.where(reached, params.goal_bonus, 0.0)
        - jnp.where(far, params.far_penalty, 0.0)
    )
    cause = jnp.select([reached, far, truncated], [GOAL, OUT_OF_BOUNDS, TIMEOUT], RUNNING).astype(
        jnp.int32
    )
    info = {"distance": d, "distance6": d6, "cause": cause, "t": new.t}
    return new, obs, reward.astype(jnp.float32), terminated, truncated, info


def closed_loop(key: jax.Array, params: ControllerTaskParams, act, n_episodes: int):
    """``n_episodes`` episodes of the task in one batch with ``act(key, obs) -> action``
    (``obs`` the (E, 6) raw ``goal - state``). Returns per-episode ``cause`` (end cause; GOAL
    when the 6-D tolerance was reached), ``length`` (steps), ``final_distance`` (m, position
    error when the episode ended) and ``return``."""
    k_reset, k_run = jax.random.split(key)
    state, obs = jax.vmap(lambda k: reset(k, params))(jax.random.split(k_reset, n_episodes))
    vstep = jax.vmap(lambda s, a: step(k_run, s, a, params))
    zeros_i = jnp.zeros((n_episodes,), jnp.int32)
    init = (state, obs, zeros_i, zeros_i, jnp.zeros((n_episodes,)), jnp.zeros((n_episodes,)))

    def body(carry, k):
        st, ob, cause, length, ret, dist = carry
        running = cause == RUNNING
        new, ob2, r, term, trunc, info = vstep(st, act(k, ob))
        keep = lambda a, b: jnp.where(running.reshape(running.shape + (1,) * (a.ndim - 1)), a, b)
        st = jax.tree.map(keep, new, st)
        cause = jnp.where(running, info["cause"], cause)
        length = length + running.astype(jnp.int32)
        ret = ret + jnp.where(running, r, 0.0)
        dist = jnp.where(running, info["distance"], dist)
        return (st, keep(ob2, ob), cause, length, ret, dist), None

    keys = jax.random.split(k_run, params.max_steps)
    (_, _, cause, length, ret, dist), _ = jax.lax.scan(body, init, keys)
    return {"cause": cause, "length": length, "final_distance": dist, "return": ret}
