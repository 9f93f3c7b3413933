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

Beyond the paper (0, the paper's static obstacles, in every preset):
``obstacle_speed`` > 0 makes every obstacle drift in a straight line at a constant velocity
drawn at reset (uniform direction, speed uniform in [0, obstacle_speed] m/s), so that the Stage
I evader meets moving bodies before Stage II. The drift is a straight line, not a
Clohessy-Wiltshire orbit (over an episode the difference is a few cm at GEO); obstacles may
leave the region and the sensor range. At 0 the positions, keys and rewards are those of the
static task bit for bit (the velocity key is folded from the reset key, not split from it).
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
    stack_histograms,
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
    obstacle_region_fraction: float = 0.45  # ball radius = fraction × goal_distance [ref]
    obstacle_clearance: float = 5.0  # m, minimum distance of obstacle centres to start and goal
    obstacle_speed: float = 0.0  # m/s, largest drift speed of an obstacle (beyond the paper: 0)

    def validate(self) -> None:
        super().validate()
        check_int("max_obstacles", self.max_obstacles, low=0, high=1000)
        check_int("num_obstacles", self.num_obstacles, low=0, high=self.max_obstacles)
        check_float("obstacle_region_fraction", self.obstacle_region_fraction, low=0.0)
        check_float("obstacle_clearance", self.obstacle_clearance, low=0.0)
        check_float("obstacle_speed", self.obstacle_speed, low=0.0)
        region = self.obstacle_region_fraction * self.goal_distance
        if self.max_obstacles and self.obstacle_clearance >= region + 0.5 * self.goal_distance:
            raise ValueError(
                f"obstacle_clearance must be < obstacle region radius + goal_distance / 2 "
                f"= {region + 0.5 * self.goal_distance:g} m so that obstacles can be placed, "
                f"got {self.obstacle_clearance!r}"
            )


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
    obstacle_vel: jnp.ndarray  # (O, 3) obstacle drift velocities, m/s (0 unless obstacle_speed)
    active: jnp.ndarray  # (O,) bool, which obstacles exist
    t: jnp.ndarray  # int32, steps taken
    #: (k, m²) the last k histograms, newest first, when ``histogram_stack`` k > 1; else None
    hists: jnp.ndarray | None = None


def _place_obstacle(key, goal, params: ObstacleAvoidanceParams):
    """Rejection sampling: uniform in the region ball, ≥ clearance from start (0) and goal."""
    region = params.obstacle_region_fraction * params.goal_distance
    mid = 0.5 * goal

    def draw(k):
        return mid + uniform_in_ball(k, region)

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


def _drift_velocities(key: jax.Array, params: ObstacleAvoidanceParams) -> jnp.ndarray:
    """(O, 3) obstacle velocities (m/s): uniform directions, speeds uniform in [0,
    ``obstacle_speed``]; zeros (and no draw) when it is 0. The key is folded from the reset
    key, so the static task's draws are unchanged."""
    n = params.max_obstacles
    if params.obstacle_speed == 0.0:
        return jnp.zeros((n, 3), jnp.float32)
    k_dir, k_speed = jax.random.split(jax.random.fold_in(key, 0x0B57))
    speed = jax.random.uniform(k_speed, (n, 1)) * params.obstacle_speed
    return (uniform_direction(k_dir, (n,)) * speed).astype(jnp.float32)


def observe(state: Stage1State, params: ObstacleAvoidanceParams) -> jnp.ndarray:
    """The evader observation (906 values by default), float32. With ``histogram_stack`` > 1
    the stack is the state's (a state built without one gets the current histogram repeated)."""
    hist = state.hists if state.hists is not None else _histogram(state, params)
    return evader_observation(params, state.pos, state.vel, state.goal, hist)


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
        obstacle_vel=_drift_velocities(key, params),
        active=active,
        t=jnp.zeros((), jnp.int32),
    )
    if params.histogram_stack > 1:
        state = state.replace(hists=stack_histograms(params, None, _histogram(state, params)))
    return state, observe(state, params)


def _histogram(state: Stage1State, params: ObstacleAvoidanceParams) -> jnp.ndarray:
    pts = sensing.body_points(state.obstacles, params.body_radius, params.points_per_body)
    return sensing.proximity_histogram(
        state.pos, pts, state.active, params.histogram_bins, params.sensor_range
    )


def step(key: jax.Array, state: Stage1State, action: jnp.ndarray, params: ObstacleAvoidanceParams):
    """One environment step (15 s). ``action``: (3,) in [-1, 1] (sanitised: NaN → 0, ±inf → ±1,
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
    )
    new = state.replace(pos=pos, vel=vel, t=state.t + 1)
    if params.obstacle_speed > 0.0:
        new = new.replace(obstacles=new.obstacles + new.obstacle_vel * params.dt)
    pts = sensing.body_points(new.obstacles, params.body_radius, params.points_per_body)
    hist = sensing.proximity_histogram(
        pos, pts, new.active, params.histogram_bins, params.sensor_range
    )
    if params.histogram_stack > 1:
        new = new.replace(hists=stack_histograms(params, state.hists, hist))
        hist = new.hists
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
        "obstacle_vel": new.obstacle_vel,
        "obstacle_active": new.active,
        "goal": new.goal,
        "distance": d,
        "min_obstacle_distance": min_dist,
        "cause": cause,
        "num_obstacles": jnp.sum(new.active).astype(jnp.int32),
        "t": new.t,
    }
    return new, obs, reward.astype(jnp.float32), terminated, truncated, info
