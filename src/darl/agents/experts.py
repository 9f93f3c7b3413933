"""Expert heuristic adversaries and the scripted go-to-goal evader (SPEC §5, paper Alg. 2).

Each expert recomputes a target point h() every ``retarget_every`` (N = 15 [ref]) steps and,
in between, steers to the held target with the tracking controller c()
(:mod:`darl.agents.control`):

* blocker: h() = midpoint between the evader and the evader's current goal [ref];
* collider: h() = the evader's position [ref].

The experts are pure functions of the environment state ("expert knowledge") and a small memory
(:class:`ExpertMemory`). ``roles`` assigns a role to every adversary slot, so either expert can
drive any slot; the test protocol uses one of each (``roles=(BLOCKER, COLLIDER)``).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from darl.agents.control import TrackerConfig, track, tracker_gains
from darl.world.stage2 import CatMouseParams, Stage2State

BLOCKER, COLLIDER = 0, 1
ROLE_NAMES = ("blocker", "collider")
RETARGET_EVERY = 15  # steps [ref]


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
