"""The one small policy interface shared by every agent (experts, planners, learned actors).

A policy is a pair of pure functions bound to one environment configuration::

    carry = policy.init(key, env_state)                        # at every episode start
    action, carry = policy.act(key, obs, env_state, carry)     # every step

``obs`` is the agent's own observation (the evader's (6 + m²,) vector, or the adversaries'
(K, D) stack); ``env_state`` is available for privileged policies (the experts, the scripted
evader) and ignored by learned ones. Evader actions have shape (3,), adversary actions (K, 3),
in [-1, 1]. Policies are hashable (NamedTuples of functions) so they can be static arguments of
``jax.jit``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from darl.agents import experts
from darl.agents.control import TrackerConfig
from darl.world.stage2 import CatMouseParams


class Policy(NamedTuple):
    init: Callable[[jax.Array, Any], Any]
    act: Callable[[jax.Array, jnp.ndarray, Any, Any], tuple[jnp.ndarray, Any]]
    name: str = "policy"


def _no_carry(key, state):
    return ()


def scripted_evader(params: CatMouseParams) -> Policy:
    """Go-to-goal evader tracking its current goal with c(); blind to the adversaries."""

    def act(key, obs, state, carry):
        return experts.go_to_goal(state, params), carry

    return Policy(_no_carry, act, "scripted")


def expert_adversaries(
    params: CatMouseParams, roles=None, tracker: TrackerConfig = TrackerConfig()
) -> Policy:
    """The expert heuristics; ``roles`` per slot (default: blocker, collider, blocker, ...).

    ``tracker`` configures their controller c() (e.g. ``TrackerConfig(cruise_fraction=0.5)``
    for experts that cruise at half the speed limit); the default is the test protocol's."""
    if not isinstance(tracker, TrackerConfig):
        raise ValueError(f"tracker must be a TrackerConfig, got {tracker!r}")
    if roles is None:
        roles = tuple(i % 2 for i in range(params.num_adversaries))
    roles = tuple(int(r) for r in roles)
    if len(roles) != params.num_adversaries or any(r not in (0, 1) for r in roles):
        raise ValueError(
            f"roles must give one of {experts.ROLE_NAMES} indices (0 or 1) per adversary "
            f"({params.num_adversaries}), got {roles}"
        )

    def init(key, state):
        return experts.expert_init(state, roles)

    def act(key, obs, state, carry):
        return experts.expert_actions(state, carry, params, roles, tracker=tracker)

    name = "experts" if tracker == TrackerConfig() else f"experts@{tracker.cruise_fraction:g}"
    return Policy(init, act, name)


def zero_policy(shape: tuple[int, ...]) -> Policy:
    """No thrust (for instance for absent or passive adversaries)."""

    def act(key, obs, state, carry):
        return jnp.zeros(shape, jnp.float32), carry

    return Policy(_no_carry, act, "zero")


def random_policy(shape: tuple[int, ...]) -> Policy:
    """Uniform random actions in [-1, 1]."""

    def act(key, obs, state, carry):
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0), carry

    return Policy(_no_carry, act, "random")
