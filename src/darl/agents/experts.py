"""Expert heuristic adversaries and the scripted go-to-goal evader (docs/spec.md §5, paper Alg. 2).

The test protocol's experts (:func:`held_goal_actions`, the reference's semantics [ref]):
every ``retarget_every`` (N = 15) steps adversary i computes a 6-value **relative goal**

* blocker: g = (m - p_i, ½ v_e - v_i), m the midpoint of the evader and its current goal;
* collider: g = (p_e - p_i, v_e - v_i)

(m and m/s), rescaled to unit length when its norm exceeds 1.5 (:data:`RESCALE_ABOVE`), and
**holds** it: every step its action is c(g) of the learned go-to-goal controller
(:mod:`darl.agents.controller`), sampled by default, with no feedback from its own motion
until the next retarget, so it thrusts along a stale direction and overshoots.

The earlier experts (:func:`expert_actions`, the ``lqr-experts`` variant) hold a target
*point* h() instead and steer to it every step with the LQR tracker of
:mod:`darl.agents.control` (full state feedback):

* blocker: h() = midpoint between the evader and the evader's current goal;
* collider: h() = the evader's position.

The experts are pure functions of the environment state ("expert knowledge") and a small memory
(:class:`ExpertMemory`). ``roles`` assigns a role to every adversary slot, so either expert can
drive any slot; the test protocol uses one of each (``roles=(BLOCKER, COLLIDER)``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from darl.agents.control import TrackerConfig, track, tracker_gains
from darl.world.stage2 import CatMouseParams, Stage2State

BLOCKER, COLLIDER = 0, 1
ROLE_NAMES = ("blocker", "collider")
RETARGET_EVERY = 15  # steps [ref]
RESCALE_ABOVE = 1.5  # norm of the 6-value relative goal above which it becomes a unit vector [ref]


@struct.dataclass
class HeldGoalMemory:
    goals: jnp.ndarray  # (K, 6) held relative goals (m, m/s)
    age: jnp.ndarray  # int32 steps since the last retarget


def relative_goals(state: Stage2State, roles: jnp.ndarray) -> jnp.ndarray:
    """Fresh relative goals g (K, 6) for the given roles (K,), rescaled to unit length where
    their norm exceeds :data:`RESCALE_ABOVE` (module docstring)."""
    roles = jnp.asarray(roles, jnp.int32)
    blocker = (roles == BLOCKER)[:, None]
    mid = 0.5 * (state.evader_pos + state.goal)
    dp = jnp.where(blocker, mid[None], state.evader_pos[None]) - state.adv_pos
    dv = jnp.where(blocker, 0.5, 1.0) * state.evader_vel[None] - state.adv_vel
    g = jnp.concatenate([dp, dv], axis=-1)
    norm = jnp.linalg.norm(g, axis=-1, keepdims=True)
    return jnp.where(norm > RESCALE_ABOVE, g / jnp.maximum(norm, 1e-12), g)


def held_goal_init(state: Stage2State, roles) -> HeldGoalMemory:
    """Memory at an episode start: relative goals computed from the initial state."""
    return HeldGoalMemory(goals=relative_goals(state, roles), age=jnp.zeros((), jnp.int32))


def held_goal_actions(
    key,
    state: Stage2State,
    memory: HeldGoalMemory,
    roles,
    controller,
    retarget_every: int = RETARGET_EVERY,
    deterministic: bool = False,
):
    """Normalised thrust (K, 3) = c(g) of the held goals, and the updated memory. The goals
    are recomputed when ``memory.age`` reaches ``retarget_every``; ``controller`` is a
    :class:`darl.agents.controller.Controller`; ``key`` draws the sampled actions."""
    refresh = memory.age >= retarget_every
    goals = jnp.where(refresh, relative_goals(state, roles), memory.goals)
    age = jnp.where(refresh, 0, memory.age)
    u = controller.action(goals, key, deterministic)
    return u, HeldGoalMemory(goals=goals, age=age + 1)


@struct.dataclass
class ExpertMemory:
    targets: jnp.ndarray  # (K, 3) held target points, m
    age: jnp.ndarray  # int32 steps since the last retarget


def expert_targets(state: Stage2State, roles: jnp.ndarray) -> jnp.ndarray:
    """Fresh target points h() (K, 3) m for the given roles (K,)."""
    mid = 0.5 * (state.evader_pos + state.goal)
    return jnp.where((roles == BLOCKER)[:, None], mid[None], state.evader_pos[None])


def expert_init(state: Stage2State, roles) -> ExpertMemory:
    """Memory at an episode start: targets computed from the initial state."""
    roles = jnp.asarray(roles, jnp.int32)
    return ExpertMemory(targets=expert_targets(state, roles), age=jnp.zeros((), jnp.int32))


def expert_actions(
    state: Stage2State,
    memory: ExpertMemory,
    params: CatMouseParams,
    roles,
    retarget_every: int = RETARGET_EVERY,
    tracker: TrackerConfig = TrackerConfig(),
):
    """Normalised thrust (K, 3) of the expert adversaries and their updated memory.

    The targets are refreshed when ``memory.age`` reaches ``retarget_every``; the returned
    memory has its age advanced by one step.
    """
    roles = jnp.asarray(roles, jnp.int32)
    refresh = memory.age >= retarget_every
    targets = jnp.where(refresh, expert_targets(state, roles), memory.targets)
    age = jnp.where(refresh, 0, memory.age)
    gains = tracker_gains(params, tracker)
    u = track(state.adv_pos, state.adv_vel, targets, gains)
    return u, ExpertMemory(targets=targets, age=age + 1)


def go_to_goal(
    state: Stage2State, params: CatMouseParams, tracker: TrackerConfig = TrackerConfig()
):
    """The scripted evader: tracks its current goal with c(), ignoring the adversaries."""
    return track(state.evader_pos, state.evader_vel, state.goal, tracker_gains(params, tracker))


REACTIVE_RADIUS = 9.0  # m: the reactive evader sidesteps adversaries closer than this [decision]


def reactive(state: Stage2State, params: CatMouseParams, radius: float = REACTIVE_RADIUS):
    """A rule-based evader (a probe of the test protocol, not a method of the paper): it flies
    at the speed limit towards its current goal (slowing within 0.75 m per 0.015 m/s) and adds
    a push away from every active adversary closer than ``radius`` (m), growing linearly from
    0 at ``radius`` to 1.5 v_max at contact; thrust is a proportional velocity command. It
    reads the adversaries' exact positions (privileged, like the experts); ``radius`` 9 m is
    inside the 10 m sensor range."""
    rel = state.evader_pos[None] - state.adv_pos
    r = jnp.linalg.norm(rel, axis=-1, keepdims=True)
    near = (r < radius) & state.adv_active[:, None]
    push = jnp.where(near, rel / jnp.maximum(r, 1e-6) * (radius - r) / radius, 0.0)
    to_goal = state.goal - state.evader_pos
    return _reactive_thrust(to_goal, state.evader_vel, jnp.sum(push, axis=0), params)


def _reactive_thrust(to_goal, vel, push, params: CatMouseParams, tau: float = 1.0):
    """The reactive rules' command: the speed limit towards the goal (slowing within 0.75 m
    per 0.015 m/s), plus ``1.5 v_max * push``, as a proportional velocity command clipped to
    [-1, 1] that closes the velocity error over ``tau`` steps of full thrust (``tau = 1``:
    nearly bang-bang, full thrust for an error of one step's dv). ``to_goal`` (m), ``vel``
    (m/s) and ``push`` have the action on their last axis."""
    v_max = params.max_speed if params.max_speed is not None else params.velocity_scale
    dv_step = params.max_thrust / params.mass * params.dt  # m/s per step at full thrust
    d = jnp.linalg.norm(to_goal, axis=-1, keepdims=True)
    v_des = to_goal / jnp.maximum(d, 1e-6) * jnp.minimum(v_max, 0.02 * d)
    v_des = v_des + 1.5 * v_max * push
    return jnp.clip((v_des - vel) / (tau * dv_step), -1.0, 1.0)


def _bin_directions(m: int) -> np.ndarray:
    """(m², 3) unit vectors at the centres of the histogram's bins (index azimuth * m +
    elevation, as :func:`darl.world.sensing.proximity_histogram`)."""
    az = (np.arange(m) + 0.5) / m * 2.0 * np.pi - np.pi
    el = (np.arange(m) + 0.5) / m * np.pi - np.pi / 2.0
    a, e = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def sensed_reactive(
    obs: jnp.ndarray, params: CatMouseParams, radius: float = REACTIVE_RADIUS, tau: float = 1.0
):
    """:func:`reactive` reading only the evader's own observation (what a learned evader
    sees): the goal offset, its velocity and the newest proximity histogram. Every occupied
    bin whose closest point lies within ``radius`` (m, measured to the body's centre: bin
    distance + ``body_radius``) pushes away along the bin's centre direction with weight
    (radius - r) / radius; the pushes are summed and divided by √(occupied bins), so a near
    body covering many bins does not count as many bodies. ``tau`` (steps, >= 1): the
    command's time constant (:func:`_reactive_thrust`); 1, the rule's own, saturates at a
    velocity error of one step's dv, while ``v_max / dv_step`` (13.3 steps in the paper's
    world) makes the command linear in the observed velocity error up to the speed limit (a
    probe of a smooth teacher: too slow to dodge, docs/notebook.md). A probe and a teacher
    (beyond the paper), not a method of the paper."""
    m = params.histogram_bins
    hist = obs[..., 6 : 6 + m * m]  # the m² histogram after goal and velocity
    r = params.sensor_range * (1.0 - hist) + params.body_radius
    w = jnp.where(hist > 0, jnp.clip((radius - r) / radius, 0.0, None), 0.0)
    n = jnp.maximum(jnp.sum(w > 0, axis=-1, keepdims=True), 1)
    push = -(w @ jnp.asarray(_bin_directions(m), jnp.float32)) / jnp.sqrt(n)
    to_goal = obs[..., :3] * params.goal_distance
    return _reactive_thrust(to_goal, obs[..., 3:6] * params.velocity_scale, push, params, tau)
