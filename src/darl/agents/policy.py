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
    """``init(key, env_state) -> carry``, ``act(key, obs, env_state, carry) -> (action,
    carry)`` and a display ``name``. Optionally ``act_live(key, obs, env_state, carry, live)``:
    ``act`` told whether the episode is still running (``live``, a bool); the episode rollouts
    of :mod:`darl.world.rollout` call it where given, since a finished episode's action and
    carry are discarded. EVADE uses it to skip its planning there (it would replan every step
    inside a body it collided with); for a running episode it must return what ``act``
    returns."""

    init: Callable[[jax.Array, Any], Any]
    act: Callable[[jax.Array, jnp.ndarray, Any, Any], tuple[jnp.ndarray, Any]]
    name: str = "policy"
    act_live: Callable[..., tuple[jnp.ndarray, Any]] | None = None


def _no_carry(key, state):
    return ()


def scripted_evader(params: CatMouseParams) -> Policy:
    """Go-to-goal evader tracking its current goal with c(); blind to the adversaries."""

    def act(key, obs, state, carry):
        return experts.go_to_goal(state, params), carry

    return Policy(_no_carry, act, "scripted")


def _check_expert_args(params: CatMouseParams, roles, retarget_every) -> tuple[int, ...]:
    """``roles`` resolved (default: blocker, collider, ...) after checking it and the retarget
    interval; ValueError naming the bad one."""
    if (
        not isinstance(retarget_every, int)
        or isinstance(retarget_every, bool)
        or retarget_every < 1
    ):
        raise ValueError(f"retarget_every must be an integer >= 1, got {retarget_every!r}")
    if roles is None:
        roles = tuple(i % 2 for i in range(params.num_adversaries))
    roles = tuple(int(r) for r in roles)
    if len(roles) != params.num_adversaries or any(r not in (0, 1) for r in roles):
        raise ValueError(
            f"roles must give one of {experts.ROLE_NAMES} indices (0 or 1) per adversary "
            f"({params.num_adversaries}), got {roles}"
        )
    return roles


def reactive_evader(params: CatMouseParams, radius: float = experts.REACTIVE_RADIUS) -> Policy:
    """The rule-based reactive evader (:func:`darl.agents.experts.reactive`): flies at the
    speed limit and sidesteps adversaries within ``radius`` m (> 0)."""
    if isinstance(radius, bool) or not isinstance(radius, int | float) or not radius > 0:
        raise ValueError(f"radius must be a number > 0 (m), got {radius!r}")

    def act(key, obs, state, carry):
        return experts.reactive(state, params, float(radius)), carry

    return Policy(_no_carry, act, "reactive")


def sensed_reactive_evader(
    params: CatMouseParams, radius: float = experts.REACTIVE_RADIUS, tau: float = 1.0
) -> Policy:
    """The reactive rule reading only the evader's observation
    (:func:`darl.agents.experts.sensed_reactive`): what a learned evader could do with what it
    sees; ``radius`` m (> 0), ``tau`` the command's time constant in steps (>= 1)."""
    if isinstance(radius, bool) or not isinstance(radius, int | float) or not radius > 0:
        raise ValueError(f"radius must be a number > 0 (m), got {radius!r}")
    if isinstance(tau, bool) or not isinstance(tau, int | float) or not tau >= 1:
        raise ValueError(f"tau must be a number >= 1 (steps), got {tau!r}")

    def act(key, obs, state, carry):
        return experts.sensed_reactive(obs, params, float(radius), float(tau)), carry

    return Policy(_no_carry, act, "sensed-reactive")


def expert_adversaries(
    params: CatMouseParams,
    roles=None,
    controller=None,
    retarget_every: int = experts.RETARGET_EVERY,
    deterministic: bool = False,
) -> Policy:
    """The test protocol's experts (docs/spec.md §5): held relative goals fed to the learned
    controller c(); ``roles`` per slot (default: blocker, collider, blocker, ...).

    ``controller``: a :class:`darl.agents.controller.Controller` (default: the shipped one);
    ``retarget_every``: steps between goal updates (integer >= 1); ``deterministic``: the
    controller's mean action instead of a sample. Sampling uses the step keys of the rollout,
    which derive from the episode key, so the same seed gives the same games. The name is
    ``experts``, plus ``,det`` and ``,N=S`` where those differ from the defaults."""
    from darl.agents.controller import shipped_controller

    roles = _check_expert_args(params, roles, retarget_every)
    ctrl = shipped_controller() if controller is None else controller
    det = bool(deterministic)

    def init(key, state):
        return experts.held_goal_init(state, roles)

    def act(key, obs, state, carry):
        return experts.held_goal_actions(key, state, carry, roles, ctrl, retarget_every, det)

    name = "experts" + (",det" if det else "")
    if retarget_every != experts.RETARGET_EVERY:
        name += f",N={retarget_every}"
    return Policy(init, act, name)


def lqr_expert_adversaries(
    params: CatMouseParams,
    roles=None,
    tracker: TrackerConfig = TrackerConfig(),
    retarget_every: int = experts.RETARGET_EVERY,
) -> Policy:
    """The earlier LQR experts (target points tracked with full state feedback; the
    ``lqr-experts`` variant); ``roles`` per slot (default: blocker, collider, blocker, ...).

    ``tracker`` configures their controller c() (e.g. ``TrackerConfig(cruise_fraction=0.5)``
    for experts that cruise at half the speed limit, ``TrackerConfig(thrust_weight=1000.0)``
    for a slower-settling tracker) and ``retarget_every`` (steps, integer >= 1) how often they
    recompute their target points; the defaults are the test protocol's (docs/spec.md §5).

    The name is ``lqr-experts`` for the defaults, otherwise ``lqr-experts@F`` followed by
    ``,R=<thrust weight>`` / ``,N=<retarget interval>`` where those differ from the defaults
    (the spec syntax of :mod:`darl.evaluate.players`)."""
    if not isinstance(tracker, TrackerConfig):
        raise ValueError(f"tracker must be a TrackerConfig, got {tracker!r}")
    roles = _check_expert_args(params, roles, retarget_every)

    def init(key, state):
        return experts.expert_init(state, roles)

    def act(key, obs, state, carry):
        return experts.expert_actions(state, carry, params, roles, retarget_every, tracker)

    return Policy(init, act, "lqr-experts" + expert_variant_suffix(tracker, retarget_every))


def expert_variant_suffix(
    tracker: TrackerConfig, retarget_every: int = experts.RETARGET_EVERY
) -> str:
    """``""`` for the test protocol's experts, else ``"@F"`` plus ``",R=W"`` / ``",N=S"`` for the
    cruise fraction F, the LQR thrust weight W and the retarget interval S that differ from
    the defaults (``@F`` is always given then, e.g. ``"@0.9,R=1000"``). Other tracker weights
    are not named (they have no spec syntax)."""
    default = TrackerConfig()
    if tracker == default and retarget_every == experts.RETARGET_EVERY:
        return ""
    out = f"@{tracker.cruise_fraction:g}"
    if tracker.thrust_weight != default.thrust_weight:
        out += f",R={tracker.thrust_weight:g}"
    if retarget_every != experts.RETARGET_EVERY:
        out += f",N={retarget_every}"
    return out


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
