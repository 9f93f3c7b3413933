"""Stage II: the cat-and-mouse game, one evader and K adversaries (docs/spec.md §4).

Pure functional API::

    state, obs = reset(key, params)
    state, obs, rewards, terminated, truncated, info = step(key, state, actions, params)

``obs`` and ``rewards`` are dicts ``{"evader": ..., "adversary": ...}`` where the adversary
entries stack the K adversaries on axis 0; ``actions`` likewise (``"evader"`` (3,),
``"adversary"`` (K, 3)). ``terminated`` is a dict of the evader flag (the episode's end) and the
adversaries' (K,) flags. An adversary that leaves the game (the leash, 40 m [ref]) terminates,
and with ``leash_ends_episode`` (default, [ref]: the reference's multi-agent wrapper ends every
agent's episode once one terminates) the whole episode ends there, the evader's last step
terminal with no reward of its own for it (cause ``leash``); without it the adversary leaves
alone and the game goes on.

Game: the evader must come within ``goal_radius`` of the goal, then of its start (the goal
switches after the first hit), without colliding with an adversary. Rewards, training
([ref]); d = the evader's distance to its current goal after the step:

===============================  =========  =========================================
event                            evader     each (active) adversary
===============================  =========  =========================================
every step                       -d/60      +d/60
evader reaches a goal            +1000      -1000
collision or d > 60 m (ends)     -1000      +500
adversary i beyond the leash     —          -1000 to i; i terminates (the episode ends)
===============================  =========  =========================================

A departed adversary is no longer sensed, cannot collide, receives 0 reward and 0 thrust.
Priority inside one step: collision > goal > out of bounds > leash > timeout.

Adversary i observation (paper eq. 2, full state), positions / 60 m, velocities /
velocity_scale: ``[p_e - p_i, v_e - v_i, g - p_i, v_i, (p_j - p_i, v_j - v_i) for j ≠ i]``,
12 + 6 (K - 1) values (18 with K = 2). Own velocity v_i is included **[decision]**: the count
of 18 values with two adversaries in docs/spec.md §4 needs it, and a tracking controller needs
it.

Outcome (``info["result"]``): 2 success (both goals), 1 partial (first goal only), 0 failure.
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
    LEASH,
    OUT_OF_BOUNDS,
    RUNNING,
    TIMEOUT,
    WorldParams,
    evader_observation,
    uniform_direction,
)

FAILURE, PARTIAL, SUCCESS = 0, 1, 2
RESULT_NAMES = ("failure", "partial", "success")


@dataclasses.dataclass(frozen=True)
class CatMouseParams(WorldParams):
    """Stage II configuration (training tolerances by default; see :data:`TEST_PROTOCOL`)."""

    num_adversaries: int = 2
    adversary_distance_min: float = 10.0  # m from the start, along the start-goal line [ref]
    adversary_distance_max: float = 30.0  # m [ref]
    adversary_offset_max: float = 6.0  # m, length of each adversary's random offset [ref]
    leash_distance: float | None = 40.0  # m, adversary leaves beyond this distance [ref]
    leash_ends_episode: bool = True  # [ref] the whole episode ends when an adversary leaves
    adversary_position_scale: float = 60.0  # m, adversary observation normalisation
    adversary_goal_penalty: float = 1000.0
    adversary_capture_reward: float = 500.0
    adversary_leash_penalty: float = 1000.0

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.leash_ends_episode, bool):
            raise ValueError(
                f"leash_ends_episode must be true or false, got {self.leash_ends_episode!r}"
            )
        check_int("num_adversaries", self.num_adversaries, low=0, high=64)
        check_float("adversary_distance_min", self.adversary_distance_min, low=0.0)
        check_float(
            "adversary_distance_max", self.adversary_distance_max, low=self.adversary_distance_min
        )
        check_float("adversary_offset_max", self.adversary_offset_max, low=0.0)
        check_float("leash_distance", self.leash_distance, low=0.0, low_open=True, optional=True)
        check_float(
            "adversary_position_scale", self.adversary_position_scale, low=0.0, low_open=True
        )
        check_float("adversary_goal_penalty", self.adversary_goal_penalty)
        check_float("adversary_capture_reward", self.adversary_capture_reward)
        check_float("adversary_leash_penalty", self.adversary_leash_penalty)
        far = self.adversary_distance_max + self.adversary_offset_max - self.body_radius
        if self.num_adversaries and far <= self.collision_radius:
            raise ValueError(
                "adversary_distance_max + adversary_offset_max - body_radius must exceed "
                f"collision_radius ({self.collision_radius:g} m) so that a start exists, "
                f"got {far:g} m"
            )

    @property
    def adversary_obs_dim(self) -> int:
        """12 + 6 (K - 1) values (18 with K = 2)."""
        return 12 + 6 * max(self.num_adversaries - 1, 0)


TEST_PROTOCOL = CatMouseParams(
    collision_radius=1.0,
    goal_radius=3.0,
    max_steps=1024,
    out_of_bounds=None,
    leash_distance=None,
)
"""The test protocol of docs/spec.md §5 (paper section IV): 1 m collision, 3 m goal, 1024 steps, no
60 m cut-off. The leash is off too **[decision]**: expert adversaries never leave the game."""


@struct.dataclass
class Stage2State:
    evader_pos: jnp.ndarray  # (3,) m
    evader_vel: jnp.ndarray  # (3,) m/s
    adv_pos: jnp.ndarray  # (K, 3) m
    adv_vel: jnp.ndarray  # (K, 3) m/s
    adv_active: jnp.ndarray  # (K,) bool, still in the game
    start: jnp.ndarray  # (3,) m, the evader's start (second goal)
    first_goal: jnp.ndarray  # (3,) m
    goal_index: jnp.ndarray  # int32: 0 heading to the goal, 1 returning to the start
    t: jnp.ndarray  # int32 steps taken

    @property
    def goal(self) -> jnp.ndarray:
        """The evader's current goal (m)."""
        return jnp.where(self.goal_index > 0, self.start, self.first_goal)


def _adversary_obs(state: Stage2State, params: CatMouseParams) -> jnp.ndarray:
    k = params.num_adversaries
    ps, vs = params.adversary_position_scale, params.velocity_scale
    pi, vi = state.adv_pos, state.adv_vel  # (K, 3)
    parts = [
        (state.evader_pos - pi) / ps,
        (state.evader_vel - vi) / vs,
        (state.goal - pi) / ps,
        vi / vs,
    ]
    if k > 1:
        # others[i, r] = the r-th adversary other than i
        idx = jnp.array([[j for j in range(k) if j != i] for i in range(k)])
        rel_p = (pi[idx] - pi[:, None, :]) / ps  # (K, K-1, 3)
        rel_v = (vi[idx] - vi[:, None, :]) / vs
        parts.append(jnp.concatenate([rel_p, rel_v], axis=-1).reshape(k, -1))
    return jnp.concatenate(parts, axis=-1).astype(jnp.float32).reshape(k, params.adversary_obs_dim)


def _points(state: Stage2State, params: CatMouseParams) -> jnp.ndarray:
    return sensing.body_points(
        state.adv_pos, params.body_radius, params.points_per_body, params.point_layout
    )


def _histogram(state: Stage2State, params: CatMouseParams) -> jnp.ndarray:
    return sensing.proximity_histogram(
        state.evader_pos,
        _points(state, params),
        state.adv_active,
        params.histogram_bins,
        params.sensor_range,
    )


def observe(state: Stage2State, params: CatMouseParams) -> dict:
    """Observations of every agent: evader (6 + m²,) and adversaries (K, 12 + 6 (K-1))."""
    hist = _histogram(state, params)
    return {
        "evader": evader_observation(params, state.evader_pos, state.evader_vel, state.goal, hist),
        "adversary": _adversary_obs(state, params),
    }


def _draw_adversaries(key, goal, params: CatMouseParams):
    """K start positions (m): a point at a shared distance s ~ U[min, max] on the start-goal
    line, plus for each adversary its own offset e_i (a uniform direction times a length
    ~ U[0, offset_max]): adversary i at s u + e_i."""
    k = params.num_adversaries
    k1, k2, k3 = jax.random.split(key, 3)
    u = goal / jnp.linalg.norm(goal)
    s = jax.random.uniform(
        k1, (), minval=params.adversary_distance_min, maxval=params.adversary_distance_max
    )
    length = jax.random.uniform(k2, (k,), maxval=params.adversary_offset_max)
    offs = uniform_direction(k3, (k,)) * length[:, None]
    return s * u + offs


def reset(key: jax.Array, params: CatMouseParams):
    """Start an episode (docs/spec.md §4): evader at rest at the origin, goal ``goal_distance``
    away in a uniform direction, adversaries at rest on the start-goal line at one shared
    distance in [min, max] m, each offset by an independent random vector of length in
    [0, offset_max] m. Starts in collision are redrawn. Returns ``(state, obs)``."""
    k_goal, k_adv = jax.random.split(key)
    goal = (uniform_direction(k_goal) * params.goal_distance).astype(jnp.float32)
    zero = jnp.zeros(3, jnp.float32)

    def in_collision(adv):
        pts = sensing.body_points(
            adv, params.body_radius, params.points_per_body, params.point_layout
        )
        mask = jnp.ones(params.num_adversaries, bool)
        return sensing.collides(zero, pts, mask, params.collision_radius)

    def body(carry):
        k, _ = carry
        k, sub = jax.random.split(k)
        return k, _draw_adversaries(sub, goal, params).astype(jnp.float32)

    k_adv, sub = jax.random.split(k_adv)
    first = _draw_adversaries(sub, goal, params).astype(jnp.float32)
    _, adv = jax.lax.while_loop(lambda c: in_collision(c[1]), body, (k_adv, first))
    kk = params.num_adversaries
    state = Stage2State(
        evader_pos=zero,
        evader_vel=zero,
        adv_pos=adv,
        adv_vel=jnp.zeros((kk, 3), jnp.float32),
        adv_active=jnp.ones(kk, bool),
        start=zero,
        first_goal=goal,
        goal_index=jnp.zeros((), jnp.int32),
        t=jnp.zeros((), jnp.int32),
    )
    return state, observe(state, params)


def check_actions(actions: dict, params: CatMouseParams) -> None:
    """Shape check of an actions dict (static, at trace time)."""
    if not isinstance(actions, dict) or set(actions) != {"evader", "adversary"}:
        raise ValueError("actions must be a dict with keys 'evader' and 'adversary'")
    if jnp.shape(actions["evader"]) != (3,):
        raise ValueError(
            f"actions['evader'] must have shape (3,), got {jnp.shape(actions['evader'])}"
        )
    want = (params.num_adversaries, 3)
    if jnp.shape(actions["adversary"]) != want:
        raise ValueError(
            f"actions['adversary'] must have shape {want}, got {jnp.shape(actions['adversary'])}"
        )


def step(key: jax.Array, state: Stage2State, actions: dict, params: CatMouseParams):
    """One environment step (12 s of motion) of every body. Actions are sanitised (NaN → 0, ±inf → ±1,
    clipped to [-1, 1]). Returns ``(state, obs, rewards, terminated, truncated, info)``.
    ``key`` is unused (deterministic dynamics), kept for a uniform API."""
    del key
    check_actions(actions, params)
    acts = jnp.concatenate(
        [
            jnp.asarray(actions["evader"], jnp.float32)[None],
            jnp.asarray(actions["adversary"], jnp.float32).reshape(-1, 3),
        ]
    )
    acts = jnp.where(
        jnp.concatenate([jnp.ones(1, bool), state.adv_active])[:, None],
        dynamics.sanitize_action(acts),
        0.0,
    )
    pos0 = jnp.concatenate([state.evader_pos[None], state.adv_pos])
    vel0 = jnp.concatenate([state.evader_vel[None], state.adv_vel])
    accel = dynamics.thrust_acceleration(acts, params.max_thrust, params.mass)
    pos, vel = dynamics.propagate(
        pos0,
        vel0,
        accel,
        params.mean_motion,
        params.substep_dt,
        params.substeps,
        params.max_speed,
        params.governor,
    )
    # departed adversaries stay where they left
    keep = jnp.concatenate([jnp.ones(1, bool), state.adv_active])[:, None]
    pos = jnp.where(keep, pos, pos0)
    vel = jnp.where(keep, vel, vel0)
    ep, ev, ap, av = pos[0], vel[0], pos[1:], vel[1:]

    active = state.adv_active
    pts = sensing.body_points(ap, params.body_radius, params.points_per_body, params.point_layout)
    min_dist = sensing.min_distance(ep, pts, active)
    collision = min_dist < params.collision_radius
    goal = state.goal
    d = jnp.linalg.norm(goal - ep)
    hit = (d < params.goal_radius) & ~collision
    second = hit & (state.goal_index > 0)
    oob = (
        (d > params.out_of_bounds) & ~collision & ~hit
        if params.out_of_bounds is not None
        else jnp.zeros((), bool)
    )
    goal_index = state.goal_index + hit.astype(jnp.int32)
    t = state.t + 1
    done = collision | second | oob
    truncated = (t >= params.max_steps) & ~done

    adv_dist = jnp.linalg.norm(ap - ep, axis=-1)
    if params.leash_distance is not None:
        leaves = active & (adv_dist > params.leash_distance) & ~done
    else:
        leaves = jnp.zeros_like(active)
    # the reference's wrapper ends every agent's episode once one agent terminates: the
    # evader's last step is then terminal with no reward of its own for it
    leash_end = jnp.any(leaves) if params.leash_ends_episode else jnp.zeros((), bool)
    truncated = truncated & ~leash_end

    crash = collision | oob
    r_e = (
        -d / params.reward_distance_scale
        + jnp.where(hit, params.goal_reward, 0.0)
        - jnp.where(crash, params.crash_penalty, 0.0)
    )
    r_a = (
        d / params.reward_distance_scale
        - jnp.where(hit, params.adversary_goal_penalty, 0.0)
        + jnp.where(crash, params.adversary_capture_reward, 0.0)
        - jnp.where(leaves, params.adversary_leash_penalty, 0.0)
    )
    r_a = jnp.where(active, r_a, 0.0)

    new = Stage2State(
        evader_pos=ep,
        evader_vel=ev,
        adv_pos=ap,
        adv_vel=av,
        adv_active=active & ~leaves,
        start=state.start,
        first_goal=state.first_goal,
        goal_index=goal_index,
        t=t,
    )
    obs = observe(new, params)
    cause = jnp.select(
        [collision, second, oob, leash_end, truncated],
        [COLLISION, GOAL, OUT_OF_BOUNDS, LEASH, TIMEOUT],
        RUNNING,
    ).astype(jnp.int32)
    result = jnp.minimum(goal_index, 2).astype(jnp.int32)
    rewards = {"evader": r_e.astype(jnp.float32), "adversary": r_a.astype(jnp.float32)}
    ended = done | leash_end
    terminated = {"evader": ended, "adversary": (ended & active) | leaves}
    info = {
        "evader_pos": ep,
        "evader_vel": ev,
        "adversary_pos": ap,
        "adversary_vel": av,
        "adversary_active": new.adv_active,
        "adversary_distance": adv_dist,
        "goal": new.goal,
        "goal_index": goal_index,
        "distance": d,
        "min_adversary_distance": min_dist,
        "cause": cause,
        "result": result,
        "t": t,
    }
    return new, obs, rewards, terminated, truncated, info
