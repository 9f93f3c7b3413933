"""Stage I: single-agent obstacle avoidance (docs/spec.md §3).

Pure functional API::

    state, obs = reset(key, params, num_obstacles)      # num_obstacles may be traced
    state, obs, reward, terminated, truncated, info = step(key, state, action, params)

Both are ``jit``- and ``vmap``-able; ``params`` is a frozen dataclass (a static argument).
Obstacles live in arrays of static size ``params.max_obstacles`` with an ``active`` mask, so the
curriculum can change the obstacle count without recompiling.

Rewards (docs/spec.md §3 [ref]); d = distance to the goal after the step, t = 0-based step index:
  * every step, the last included: ``-d / 60``;
  * goal reached (d < goal_radius): ``+1000``, terminated;
  * collision, or d > out_of_bounds: ``-(1000 - min(t, 1000))``, terminated;
  * step ``max_steps``: truncated.
If several events happen in one step, the priority is collision > goal > out of bounds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from darl.config import check_float, check_int
from darl.world import dynamics, sensing
from darl.world.common import (
    COLLISION,
    GOAL,
    OUT_OF_BOUNDS,
    RUNNING,
    TIMEOUT,
    WorldParams,
    evader_observation,
    uniform_direction,
    uniform_in_ball,
)


@dataclasses.dataclass(frozen=True)
class ObstacleAvoidanceParams(WorldParams):
    """Stage I configuration. Inherits physics and sensing from :class:`WorldParams`.

    ``num_obstacles`` is the count used when ``reset`` is called without one; the trainer's
    curriculum passes its own (see :func:`curriculum_obstacles`).
    """

    max_obstacles: int = 5  # static array size (o_max)
    num_obstacles: int = 5  # default count at reset, in [0, max_obstacles]
    obstacle_region_fraction: float = 0.55  # region radius = fraction × goal_distance [ref]:
    # 1.1 × d/2 (22 m for the 40 m goal), sim_prompters/control_prompter.py
    obstacle_radial: str = "radius"  # offsets uniform in "radius" [ref] or in "volume"
    obstacle_clearance: float = 5.0  # m, minimum distance of obstacle centres to start and goal

    def validate(self) -> None:
        super().validate()
        check_int("max_obstacles", self.max_obstacles, low=0, high=1000)
        check_int("num_obstacles", self.num_obstacles, low=0, high=self.max_obstacles)
        check_float("obstacle_region_fraction", self.obstacle_region_fraction, low=0.0)
        check_float("obstacle_clearance", self.obstacle_clearance, low=0.0)
        if self.obstacle_radial not in OBSTACLE_RADIAL:
            raise ValueError(
                f"obstacle_radial must be one of {OBSTACLE_RADIAL}, got {self.obstacle_radial!r}"
            )
        region = self.obstacle_region_fraction * self.goal_distance
        if self.max_obstacles and self.obstacle_clearance >= region + 0.5 * self.goal_distance:
            raise ValueError(
                f"obstacle_clearance must be < obstacle region radius + goal_distance / 2 "
                f"= {region + 0.5 * self.goal_distance:g} m so that obstacles can be placed, "
                f"got {self.obstacle_clearance!r}"
            )


OBSTACLE_RADIAL = ("radius", "volume")
"""Radial laws of Stage I obstacle offsets from the midpoint (:func:`_place_obstacle`)."""


def curriculum_obstacles(
    fraction: float,
    o_max: int = 5,
    o_min: int = 1,
    start: float = 0.10,
    end: float = 0.85,
) -> int:
    """Obstacle count for a training fraction in [0, 1] (docs/spec.md §3, paper, [ref]).

    ``o_min`` for fraction < ``start``, rising linearly to ``o_max`` at ``end`` (floored to an
    integer), ``o_max`` from then on.
    """
    check_float("fraction", fraction, low=0.0, high=1.0)
    if fraction < start:
        return int(o_min)
    if fraction >= end:
        return int(o_max)
    return int(o_min + (o_max - o_min) * (fraction - start) / (end - start))


@struct.dataclass
class Stage1State:
    pos: jnp.ndarray  # (3,) evader position, m
    vel: jnp.ndarray  # (3,) evader velocity, m/s
    goal: jnp.ndarray  # (3,) goal position, m
    obstacles: jnp.ndarray  # (O, 3) obstacle centres, m
    active: jnp.ndarray  # (O,) bool, which obstacles exist
    t: jnp.ndarray  # int32, steps taken


def _place_obstacle(key, goal, params: ObstacleAvoidanceParams):
    """Rejection sampling around the start-goal midpoint, ≥ clearance from start (0) and goal.

    ``obstacle_radial="radius"`` [ref]: a uniform direction times ``U(0, 1) × region`` (the
    reference's prompter: uniform in radius, so obstacles crowd towards the midpoint, density ∝
    1/r²); ``"volume"``: uniform in the region ball."""
    region = params.obstacle_region_fraction * params.goal_distance
    mid = 0.5 * goal

    def draw(k):
        if params.obstacle_radial == "volume":
            return mid + uniform_in_ball(k, region)
        k1, k2 = jax.random.split(k)
        return mid + uniform_direction(k1) * (region * jax.random.uniform(k2))

    def bad(c):
        return (jnp.linalg.norm(c) < params.obstacle_clearance) | (
            jnp.linalg.norm(c - goal) < params.obstacle_clearance
        )

    def body(carry):
        k, _ = carry
        k, sub = jax.random.split(k)
        return k, draw(sub)

    key, sub = jax.random.split(key)
    _, c = jax.lax.while_loop(lambda kc: bad(kc[1]), body, (key, draw(sub)))
    return c


def observe(state: Stage1State, params: ObstacleAvoidanceParams) -> jnp.ndarray:
    """The evader observation (906 values by default), float32."""
    return evader_observation(params, state.pos, state.vel, state.goal, _histogram(state, params))


def reset(key: jax.Array, params: ObstacleAvoidanceParams, num_obstacles=None):
    """Start an episode: evader at rest at the origin, goal ``goal_distance`` away in a uniform
    direction, ``num_obstacles`` (default ``params.num_obstacles``; clamped to
    [0, max_obstacles] when traced) obstacles. Returns ``(state, obs)``."""
    if num_obstacles is None:
        num_obstacles = params.num_obstacles
    elif isinstance(num_obstacles, int):
        check_int("num_obstacles", num_obstacles, low=0, high=params.max_obstacles)
    k_goal, k_obs = jax.random.split(key)
    goal = uniform_direction(k_goal) * params.goal_distance
    keys = jax.random.split(k_obs, max(params.max_obstacles, 1))[: params.max_obstacles]
    obstacles = jax.vmap(lambda k: _place_obstacle(k, goal, params))(keys).reshape(-1, 3)
    active = jnp.arange(params.max_obstacles) < jnp.clip(num_obstacles, 0, params.max_obstacles)
    zero = jnp.zeros(3, jnp.float32)
    state = Stage1State(
        pos=zero,
        vel=zero,
        goal=goal.astype(jnp.float32),
        obstacles=obstacles.astype(jnp.float32),
        active=active,
        t=jnp.zeros((), jnp.int32),
    )
    return state, observe(state, params)


def _histogram(state: Stage1State, params: ObstacleAvoidanceParams) -> jnp.ndarray:
    pts = sensing.body_points(
        state.obstacles, params.body_radius, params.points_per_body, params.point_layout
    )
    return sensing.proximity_histogram(
        state.pos, pts, state.active, params.histogram_bins, params.sensor_range
    )


def step(key: jax.Array, state: Stage1State, action: jnp.ndarray, params: ObstacleAvoidanceParams):
    """One environment step (12 s of motion). ``action``: (3,) in [-1, 1] (sanitised: NaN → 0, ±inf → ±1,
    then clipped). Returns ``(state, obs, reward, terminated, truncated, info)``. ``key`` is
    unused (the dynamics are deterministic) but kept for a uniform API."""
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
    pts = sensing.body_points(
        new.obstacles, params.body_radius, params.points_per_body, params.point_layout
    )
    hist = sensing.proximity_histogram(
        pos, pts, new.active, params.histogram_bins, params.sensor_range
    )
    obs = evader_observation(params, pos, vel, new.goal, hist)

    d = jnp.linalg.norm(new.goal - pos)
    min_dist = sensing.min_distance(pos, pts, new.active)
    collision = min_dist < params.collision_radius
    reached = (d < params.goal_radius) & ~collision
    oob = (
        (d > params.out_of_bounds) & ~collision & ~reached
        if params.out_of_bounds is not None
        else jnp.zeros((), bool)
    )
    terminated = collision | reached | oob
    truncated = (new.t >= params.max_steps) & ~terminated
    penalty = params.crash_penalty - jnp.minimum(state.t, 1000).astype(jnp.float32)
    reward = (
        -d / params.reward_distance_scale
        + jnp.where(reached, params.goal_reward, 0.0)
        - jnp.where(collision | oob, penalty, 0.0)
    )
    cause = jnp.select(
        [collision, reached, oob, truncated], [COLLISION, GOAL, OUT_OF_BOUNDS, TIMEOUT], RUNNING
    ).astype(jnp.int32)
    info = {
        "evader_pos": pos,
        "evader_vel": vel,
        "obstacle_pos": new.obstacles,
        "obstacle_vel": jnp.zeros_like(new.obstacles),
        "obstacle_active": new.active,
        "goal": new.goal,
        "distance": d,
        "min_obstacle_distance": min_dist,
        "cause": cause,
        "num_obstacles": jnp.sum(new.active).astype(jnp.int32),
        "t": new.t,
    }
    return new, obs, reward.astype(jnp.float32), terminated, truncated, info
