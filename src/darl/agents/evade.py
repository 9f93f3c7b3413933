"""EVADE: the authors' look-ahead path planner, as a jit-able evader policy (docs/spec.md §6).

A vector-field-histogram style planner with no learning. Every plan starts at the evader's
current position p₀ (the *plan origin*) and sees only the body points closer than the sensor
range R (10 m) to p₀ (partial observability, as the learned evader):

1. **Polar grid.** Around p₀, ``angle_bins`` (30) azimuth × ``angle_bins`` elevation sections with
   the histogram's conventions (:mod:`darl.world.sensing`: azimuth ``atan2(y, x)`` over [-π, π),
   elevation ``asin(z / r)`` over [-π/2, π/2], flat angular index ``azimuth_bin * m +
   elevation_bin``) times ``shells`` (5) radial shells of width R / shells (2 m). A bin is
   occupied if a point falls in it; each occupied bin keeps the mean of its points (m).
2. **Greedy waypoint chain**, one shell outward at a time. The candidate of an angular bin in
   shell s is its centre: direction of the bin's centre angles at the shell's middle radius
   (s + ½) R / shells (1, 3, 5, 7, 9 m). Among the shell's free bins whose centre is at least
   ``clearance`` (6 m) from every occupied bin's mean point, take the one of lowest cost:

   * shell 1: the angle (rad) between the goal direction g - p₀ and the bin direction;
   * shell s ≥ 2: the angle between (g - w) and (c - w) plus ``turn_weight`` (0.2) × the turn
     angle between the previous segment and (c - w), w the previous waypoint, c the candidate.

   If the goal lies in the chosen bin within reach, the goal itself ends the chain.
3. **Smoothing**: a uniform Catmull-Rom spline through p₀ and the waypoints, sampled at
   ``path_points`` (10) parameter values after p₀ (the last one is the chain's end).
4. **Tracking** with the tracking controller c() of the heuristics
   (:func:`darl.agents.control.track`): the points are followed one by one, a point is popped
   within ``pop_radius`` (0.1 m). A new plan is made when the path runs out, when a remaining path
   point lies within ``replan_clearance`` (5 m) of a body point currently in sensor range, or when
   the goal changes (Stage II goal switch).

Usable in both environments: ``env_state`` is a :class:`~darl.world.stage1.Stage1State` (point
cloud: the active obstacles' points) or a :class:`~darl.world.stage2.Stage2State` (the active
adversaries' points); the type is dispatched at trace time. Everything has static shapes (fixed
arrays of waypoints with masks, a fixed 10-point path) so the policy runs inside ``lax.scan`` +
``vmap`` rollouts. Under ``vmap`` the replanning ``lax.cond`` becomes a select, i.e. a plan is
computed every step; a plan costs about ``shells × m² × N`` distance evaluations (N body points).
The default program (``evade_policy(..., plan_when_due=True)``) plans only where due, the fast
way of :mod:`darl.agents.evade_fast`, with the same plans.

Decisions where docs/spec.md §6 is silent:

* [decision] Bin centres sit at the middle radius of their shell; a shell-s bin is "within
  reach" of the goal when the goal's distance from p₀ is below the shell's outer radius
  (s + 1) R / shells and the goal falls in the same angular bin (so a goal nearer than the shell,
  straight along the chosen direction, also ends the chain).
* [decision] Fallbacks when no bin qualifies: in shell 1, take the least-bad free bin, the one
  whose centre is farthest from the nearest occupied mean (an escape move; cost breaks no tie,
  the first such bin wins); if shell 1 has no free bin at all, the plan is a *hold*: every path
  point is p₀ and c() brakes there. In shells ≥ 2 the chain simply ends at the previous
  waypoint (the evader follows the shorter chain and replans at its end).
* [decision] The spline is the uniform Catmull-Rom curve with clamped end points (the first and
  last control points repeated), so it passes through every waypoint; the 10 samples are
  uniform in the spline parameter. With a chain of n waypoints, t_j = (j + 1) / 10 · n.
* [decision] ``pass_through=True`` (default): c() is given a *carrot*, the current path point
  pushed along the ray from the evader through it to the distance ``error_radius`` of c() (3 m,
  where c() starts to slow down), and a point is also popped once passed (the evader beyond the
  plane through the point normal to the path there). c() then cruises along the path instead of
  stopping at each of the ten points; the carrot distance is cut to the remaining path length
  when the path ends at the goal or is a hold, so c() stops there. This is needed with our
  c(): tracked literally it slows down exponentially (time constant ≈ 15 steps) towards every
  point, about 30 steps per 0.9 m path point, and no 40 m episode ends within 1024 steps.
  ``pass_through=False`` is the literal variant (target = the point, pop within 0.1 m only).
* [decision] The replan test compares the remaining path points with the *raw* body points in
  range, with ``replan_clearance`` = 5 m, 1 m below the planning ``clearance``. The plan clears
  bin *centres* from bin *means*; raw points and the spline between waypoints sit up to about
  1 m closer, so with the full 6 m a fresh path often fails the test at once and the planner
  replans nearly every step (measured, one obstacle on the start-goal line: about 100 plans per
  episode instead of 6, 10% longer episodes, closest approach 5.0 m instead of 5.6 m).
  ``replan_clearance=None`` means "= clearance".
* [decision] A goal change is a move of the goal by more than ``goal_change_tol`` (1 mm).
* [decision] No pop after a replan: a fresh plan's first point is always tracked first (a hold
  plan would otherwise pop itself at once).
* [decision] ``init`` plans from the episode's first state; ``EvadeCarry.replans`` counts the
  plans made (the initial one included), a diagnostic.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from darl.agents import evade_fast
from darl.agents.control import TrackerConfig, track, tracker_gains
from darl.agents.policy import Policy
from darl.config import check_float, check_int
from darl.sparse_cond import sparse_cond
from darl.world import sensing
from darl.world.common import WorldParams
from darl.world.stage1 import Stage1State
from darl.world.stage2 import Stage2State


@dataclasses.dataclass(frozen=True)
class EvadeConfig:
    """EVADE planner settings (docs/spec.md §6). Lengths in m, angles in rad."""

    angle_bins: int = 30  # sections per angle (azimuth and elevation)
    shells: int = 5  # radial shells over the sensor range
    sensor_range: float | None = None  # m; None: the environment's sensor_range (10 m)
    clearance: float = 6.0  # m, bin centre to every occupied bin's mean point
    turn_weight: float = 0.2  # weight of the turn angle in the cost (from shell 2 on)
    path_points: int = 10  # samples of the smoothed path
    pop_radius: float = 0.1  # m, a path point within this distance is reached
    replan_clearance: float | None = 5.0  # m, remaining path point vs points; None: clearance
    pass_through: bool = True  # carrot tracking + pop passed points (see module docstring)
    goal_change_tol: float = 1e-3  # m, a larger goal move triggers a replan
    tracker: TrackerConfig = TrackerConfig()

    def __post_init__(self):
        check_int("angle_bins", self.angle_bins, low=1, high=360)
        check_int("shells", self.shells, low=1, high=100)
        check_float("sensor_range", self.sensor_range, low=0.0, low_open=True, optional=True)
        check_float("clearance", self.clearance, low=0.0)
        check_float("turn_weight", self.turn_weight, low=0.0)
        check_int("path_points", self.path_points, low=1, high=1000)
        check_float("pop_radius", self.pop_radius, low=0.0)
        check_float("replan_clearance", self.replan_clearance, low=0.0, optional=True)
        check_float("goal_change_tol", self.goal_change_tol, low=0.0)
        if not isinstance(self.pass_through, bool):
            raise ValueError(f"pass_through must be a bool, got {self.pass_through!r}")
        if not isinstance(self.tracker, TrackerConfig):
            raise ValueError(f"tracker must be a TrackerConfig, got {self.tracker!r}")


@struct.dataclass
class EvadeCarry:
    """Planner memory carried between steps."""

    path: jnp.ndarray  # (path_points, 3) planned path, m (world frame)
    index: jnp.ndarray  # int32, index of the point being tracked (path_points: path used up)
    goal: jnp.ndarray  # (3,) the goal the path was planned for, m
    brake: jnp.ndarray  # bool, the path ends at a stop point (the goal, or a hold)
    replans: jnp.ndarray  # int32, plans made so far (diagnostic)


class _Grid:
    """Static polar-grid geometry (NumPy float32): bin directions and shell radii."""

    def __init__(self, m: int, shells: int, sensor_range: float):
        az = -math.pi + (np.arange(m) + 0.5) * (2 * math.pi / m)
        el = -math.pi / 2 + (np.arange(m) + 0.5) * (math.pi / m)
        a, e = np.meshgrid(az, el, indexing="ij")  # flat index = ia * m + ie
        u = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
        self.m, self.shells, self.sensor_range = m, shells, float(sensor_range)
        self.width = self.sensor_range / shells  # m
        self.dirs = u.reshape(m * m, 3).astype(np.float32)  # (m², 3) unit vectors
        self.r_mid = ((np.arange(shells) + 0.5) * self.width).astype(np.float32)  # (S,) m
        self.r_out = ((np.arange(shells) + 1.0) * self.width).astype(np.float32)  # (S,) m


def _angle_bin(rel: jnp.ndarray, r: jnp.ndarray, m: int) -> jnp.ndarray:
    """Flat angular bin index (histogram conventions) of relative vectors (..., 3)."""
    az = jnp.arctan2(rel[..., 1], rel[..., 0])
    el = jnp.arcsin(jnp.clip(rel[..., 2] / jnp.where(r > 0, r, 1.0), -1.0, 1.0))
    ia = jnp.clip(jnp.floor((az + jnp.pi) * (m / (2 * jnp.pi))), 0, m - 1).astype(jnp.int32)
    ie = jnp.clip(jnp.floor((el + jnp.pi / 2) * (m / jnp.pi)), 0, m - 1).astype(jnp.int32)
    return ia * m + ie


_angle = evade_fast.angle


def _catmull_rom(ctrl: jnp.ndarray, n_ctrl: jnp.ndarray, num: int) -> jnp.ndarray:
    """``num`` samples of the clamped uniform Catmull-Rom spline through the first ``n_ctrl``
    rows of ``ctrl`` (C, 3), at parameters t_j = (j + 1) / num · (n_ctrl - 1)."""
    last = jnp.maximum(n_ctrl - 1, 0)
    t = (jnp.arange(1, num + 1, dtype=ctrl.dtype) / num) * last.astype(ctrl.dtype)
    i = jnp.clip(jnp.floor(t).astype(jnp.int32), 0, jnp.maximum(last - 1, 0))
    u = (t - i.astype(ctrl.dtype))[:, None]
    p0, p1, p2, p3 = (ctrl[jnp.clip(i + k, 0, last)] for k in (-1, 0, 1, 2))
    return 0.5 * (
        2.0 * p1
        + (p2 - p0) * u
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u**2
        + (3.0 * p1 - p0 - 3.0 * p2 + p3) * u**3
    )


def plan_path(
    origin: jnp.ndarray,
    goal: jnp.ndarray,
    points: jnp.ndarray,
    mask: jnp.ndarray,
    config: EvadeConfig,
    sensor_range: float,
    fast: bool = True,
):
    """One EVADE plan from ``origin`` (3,) m towards ``goal`` (3,) m.

    Args:
      points: (N, 3) body points, m (world frame); mask: (N,) bool, which exist.
      sensor_range: R (m), used when ``config.sensor_range`` is None.
      fast: the nearest means and the chain the way of :mod:`darl.agents.evade_fast` (one
        point per occupied bin; approximate bin costs with error bounds), the plain
        computation (``fast=False``) for a plan those cannot decide: the plain plan, from
        several times fewer operations.

    Returns ``(path, brake, waypoints, valid)``: the smoothed path (path_points, 3) m, whether it
    ends at a stop point (the goal, or a hold), the chain (shells, 3) m (unused rows repeat the
    last waypoint) and its validity mask (shells,).
    """
    grid = _grid(config, sensor_range)
    m2, n_sh = grid.m * grid.m, grid.shells
    dtype = origin.dtype
    rel = points - origin
    r = jnp.linalg.norm(rel, axis=-1)
    # the barrier keeps XLA from constant-folding a whole plan when the mask is a constant
    # (e.g. a world without bodies), which takes seconds of compile time
    inside = jax.lax.optimization_barrier(mask & (r < grid.sensor_range))
    shell = jnp.clip(jnp.floor(r / grid.width), 0, n_sh - 1).astype(jnp.int32)
    flat = jnp.where(inside, shell * m2 + _angle_bin(rel, r, grid.m), n_sh * m2)
    seg = n_sh * m2 + 1  # the last segment collects the points out of range
    sums = jax.ops.segment_sum(jnp.where(inside[:, None], rel, 0.0), flat, seg)
    counts = jax.ops.segment_sum(inside.astype(dtype), flat, seg)
    occupied = (counts[:-1] > 0).reshape(n_sh, m2)
    means = sums[flat] / jnp.maximum(counts[flat], 1.0)[:, None]  # (N, 3) each point's bin mean

    # squared distance from every bin centre to the nearest occupied bin's mean, (S, m²)
    dirs = jnp.asarray(grid.dirs, dtype)
    r_mid = jnp.asarray(grid.r_mid, dtype)
    q2 = jnp.where(inside, jnp.sum(means * means, axis=-1), jnp.inf)  # (N,)
    r2 = (r_mid**2)[:, None]

    # a loop over the points with an (S, m²) running minimum: contiguous, vectorised updates
    # and no (S, m², N) or (m², N) intermediate (this part of a batched plan: ~2x faster on a
    # CPU than one reduction; whole EVADE rollouts barely change)
    def nearest(n, acc):
        q = means[n]
        proj = dirs[:, 0] * q[0] + dirs[:, 1] * q[1] + dirs[:, 2] * q[2]  # (m²,)
        return jnp.minimum(acc, r2 + q2[n] - 2.0 * r_mid[:, None] * proj[None])

    free = ~occupied
    g = goal - origin
    rg = jnp.linalg.norm(g)
    goal_bin = _angle_bin(g, rg, grid.m)
    if fast:
        qs, qq, count = evade_fast.unique_means(means, q2, flat, inside, seg)
        d2 = evade_fast.nearest_sq(qs, qq, count, dirs, r_mid)
        allowed = free & (d2 >= config.clearance**2)
        waypoints, valid, at_goal, overflow = evade_fast.chain(
            g, rg, goal_bin, allowed, free, d2, dirs, r_mid, grid.r_out, config.turn_weight
        )
    else:
        d2 = jax.lax.fori_loop(0, means.shape[0], nearest, jnp.full((n_sh, m2), jnp.inf, dtype))
        allowed = free & (d2 >= config.clearance**2)
        waypoints, valid, at_goal = _plain_chain(
            g, rg, goal_bin, allowed, free, d2, dirs, r_mid, grid, config
        )
    n_way = jnp.sum(valid.astype(jnp.int32))
    ctrl = jnp.concatenate([jnp.zeros((1, 3), dtype), waypoints])
    path = origin + _catmull_rom(ctrl, n_way + 1, config.path_points)
    brake = at_goal | (n_way == 0)
    out = (path, brake, origin + waypoints, valid)
    if not fast:
        return out
    # where a shortcut could not decide, the plain plan (only for those plans under vmap)
    plain = functools.partial(plan_path, config=config, sensor_range=sensor_range, fast=False)
    return sparse_cond(
        overflow, lambda op: plain(*op[0]), lambda op: op[1], ((origin, goal, points, mask), out)
    )


def _plain_chain(g, rg, goal_bin, allowed, free, d2, dirs, r_mid, grid, config):
    """The plain greedy waypoint chain (module docstring, step 2): ``(waypoints (S, 3) m
    relative to the origin, valid (S,), at_goal)``; the oracle of :func:`evade_fast.chain`."""
    dtype = dirs.dtype
    prev = jnp.zeros(3, dtype)
    prev_seg = g
    active = jnp.ones((), bool)
    at_goal = jnp.zeros((), bool)
    waypoints, valid = [], []
    for s in range(grid.shells):
        centres = r_mid[s] * dirs  # (m², 3)
        to_c = centres - prev
        cost = _angle(g - prev, to_c)
        if s > 0:
            cost = cost + config.turn_weight * _angle(prev_seg, to_c)
        best = jnp.argmin(jnp.where(allowed[s], cost, jnp.inf))
        ok = jnp.any(allowed[s])
        if s == 0:  # fallback: the free bin farthest from the occupied means
            escape = jnp.argmax(jnp.where(free[0], d2[0], -jnp.inf))
            best = jnp.where(ok, best, escape)
            ok = jnp.any(free[0])
        take = active & ok
        goal_in = (rg < grid.r_out[s]) & (goal_bin == best)
        wp, prev, prev_seg, at_goal = evade_fast.chain_step(
            take, goal_in, g, centres[best], prev, prev_seg, at_goal
        )
        waypoints.append(wp)
        valid.append(take)
        active = take & ~goal_in
    return jnp.stack(waypoints), jnp.stack(valid), at_goal


@functools.lru_cache(maxsize=32)
def _grid(config: EvadeConfig, sensor_range: float) -> _Grid:
    rng = config.sensor_range if config.sensor_range is not None else sensor_range
    return _Grid(config.angle_bins, config.shells, rng)


def scene(env_state, params: WorldParams):
    """``(pos, vel, goal, points (N, 3), mask (N,))`` of either environment's state (m, m/s).

    Stage I: the obstacles' points, Stage II: the adversaries' points (dispatch at trace time).
    """
    if isinstance(env_state, Stage1State):
        pos, vel, centres, active = (
            env_state.pos,
            env_state.vel,
            env_state.obstacles,
            env_state.active,
        )
    elif isinstance(env_state, Stage2State):
        pos, vel, centres, active = (
            env_state.evader_pos,
            env_state.evader_vel,
            env_state.adv_pos,
            env_state.adv_active,
        )
    else:
        raise TypeError(f"EVADE needs a Stage1State or Stage2State, got {type(env_state).__name__}")
    pts = sensing.body_points(
        centres, params.body_radius, params.points_per_body, params.point_layout
    )
    mask = jnp.broadcast_to(active[:, None], pts.shape[:2]).reshape(-1)
    return pos, vel, env_state.goal, pts.reshape(-1, 3), mask


def _path_unsafe(path, index, pos, points, mask, clearance, sensor_range):
    """True when a remaining path point (index on) lies within ``clearance`` (m) of a body point
    in sensor range of ``pos``."""
    in_range = mask & (jnp.linalg.norm(points - pos, axis=-1) < sensor_range)
    d = jnp.linalg.norm(path[:, None, :] - points[None], axis=-1)  # (L, N)
    d = jnp.where(in_range[None], d, jnp.inf)
    near = jnp.min(d, axis=-1, initial=jnp.inf) < clearance
    ahead = jnp.arange(path.shape[0]) >= index
    return jnp.any(near & ahead)


@functools.lru_cache(maxsize=32)
def evade_policy(
    params: WorldParams, config: EvadeConfig = EvadeConfig(), plan_when_due: bool = True
) -> Policy:
    """The EVADE planner as an evader :class:`~darl.agents.policy.Policy` for ``params``'s world
    (Stage I :class:`ObstacleAvoidanceParams` or Stage II :class:`CatMouseParams`).

    ``act`` returns the normalised thrust (3,) in [-1, 1] and the updated :class:`EvadeCarry`.
    Calls with equal arguments return the same (hashable) policy, so jit caches are shared.

    ``plan_when_due`` (default): under ``vmap`` a step plans only for the episodes whose replan
    is due (:func:`darl.sparse_cond.sparse_cond`, ordered by their body points in range, 1/8
    of the batch per call) and still running (``act_live``), with ``plan_path(fast=True)``,
    and the replan test is :func:`darl.agents.evade_fast.path_unsafe`; False: the plain
    program, where the replanning ``lax.cond`` becomes a select and every episode computes a
    full plain plan every step. Both make the same plans and replan decisions (evade_fast has
    the one kind of exception measured: an exact tie of two bins' costs, which XLA rounds by
    how it compiles the program); tests/test_evade.py checks every result, cause and length
    episode by episode; docs/benchmarks.md has the speeds.
    """
    gains = tracker_gains(params, config.tracker)
    rng = config.sensor_range if config.sensor_range is not None else params.sensor_range
    replan_clear = config.clearance if config.replan_clearance is None else config.replan_clearance
    num = config.path_points
    if plan_when_due:  # due plans with about as many points in range made together
        cond = functools.partial(
            sparse_cond, chunk=evade_fast.plan_chunk, priority=evade_fast.points_in_range(rng)
        )
    else:
        cond = jax.lax.cond
    unsafe_test = (
        functools.partial(evade_fast.path_unsafe, plain=_path_unsafe)
        if plan_when_due
        else _path_unsafe
    )

    def plan(pos, goal, points, mask):
        path, brake, _, _ = plan_path(
            pos, goal, points, mask, config, params.sensor_range, fast=plan_when_due
        )
        return path, brake

    def init(key, env_state):
        pos, _, goal, points, mask = scene(env_state, params)
        path, brake = plan(pos, goal, points, mask)
        return EvadeCarry(
            path=path,
            index=jnp.zeros((), jnp.int32),
            goal=goal,
            brake=brake,
            replans=jnp.ones((), jnp.int32),
        )

    # the branches take every input as the operand (no closures), as sparse_cond's vmap needs
    def replan(op):
        pos, goal, points, mask, carry, _ = op
        new_path, brake = plan(pos, goal, points, mask)
        return EvadeCarry(
            path=new_path,
            index=jnp.zeros((), jnp.int32),
            goal=goal,
            brake=brake,
            replans=carry.replans + 1,
        )

    def keep(op):
        carry, index = op[4], op[5]
        return carry.replace(index=index)

    def act_live(key, obs, env_state, carry: EvadeCarry, live):
        pos, vel, goal, points, mask = scene(env_state, params)
        path = carry.path
        j = jnp.arange(num)
        # pop: points within pop_radius (and, with pass_through, points already passed)
        popped = jnp.linalg.norm(path - pos, axis=-1) < config.pop_radius
        if config.pass_through:
            nxt = jnp.concatenate([path[1:] - path[:-1], path[-1:] - path[-2:-1]])
            if num == 1:
                nxt = jnp.zeros_like(path)
            passed = jnp.sum((pos - path) * nxt, axis=-1) > 0.0
            passed = passed & ~((j == num - 1) & carry.brake)
            popped = popped | passed
        stop = (j >= carry.index) & ~popped
        index = jnp.min(jnp.where(stop, j, num)).astype(jnp.int32)

        moved = jnp.linalg.norm(goal - carry.goal) > config.goal_change_tol
        unsafe = unsafe_test(path, index, pos, points, mask, replan_clear, rng)
        need = ((index >= num) | unsafe | moved) & live  # a finished episode plans no more
        carry = cond(need, replan, keep, (pos, goal, points, mask, carry, index))
        i = jnp.minimum(carry.index, num - 1)
        target = carry.path[i]
        if config.pass_through:
            d = target - pos
            dist = jnp.linalg.norm(d)
            seg = jnp.linalg.norm(carry.path[1:] - carry.path[:-1], axis=-1)
            rest = dist + jnp.sum(jnp.where(j[1:] > i, seg, 0.0))
            lead = jnp.where(carry.brake, jnp.minimum(rest, gains.error_radius), gains.error_radius)
            scale = jnp.where(dist > 1e-6, jnp.maximum(1.0, lead / jnp.maximum(dist, 1e-6)), 1.0)
            target = pos + d * scale
        return track(pos, vel, target, gains), carry

    def act(key, obs, env_state, carry: EvadeCarry):
        return act_live(key, obs, env_state, carry, jnp.ones((), bool))

    return Policy(init, act, "evade", act_live=act_live if plan_when_due else None)
