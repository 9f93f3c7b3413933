"""Vectorised execution: an auto-reset wrapper and whole-batch episode rollouts.

Policies are plain pure functions (see :mod:`darl.agents.policy`)::

    carry = policy.init(key, env_state)
    action, carry = policy.act(key, obs, env_state, carry)

so any evader (scripted, planner, learned) and any adversary set runs in one compiled program.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from darl.world import stage1, stage2
from darl.world.dynamics import sanitize_action


def act_while_running(policy, live, key, obs, state, carry):
    """``policy.act(key, obs, state, carry)``, or ``policy.act_live(..., live)`` where the
    policy has it (told whether the episode is still running, so it may skip work whose
    result the rollout discards)."""
    act_live = getattr(policy, "act_live", None)
    if act_live is None:
        return policy.act(key, obs, state, carry)
    return act_live(key, obs, state, carry, live)


def auto_reset(reset_fn: Callable, step_fn: Callable, observe_fn: Callable | None = None):
    """Wrap ``step_fn`` so a finished episode restarts at once (gymnax / JaxMARL style).

    The returned ``step(key, state, action, params)`` returns the same tuple as ``step_fn``, but
    when the episode ended (evader terminated or truncated) ``state`` and ``obs`` are those of a
    fresh episode; the finished episode's last observation is in ``info["final_obs"]`` and
    ``info["done"]`` flags the reset. ``reset_fn(key, params) -> (state, obs)``.

    With ``observe_fn(state, params)`` the observation is computed once, from the selected state,
    instead of for both the stepped and the reset state (the step's own observation is then only
    computed if ``final_obs`` is used): about 1.4× faster for vectorised Stage II rollouts.
    """

    def step(key, state, action, params):
        k_step, k_reset = jax.random.split(key)
        new, obs, reward, term, trunc, info = step_fn(k_step, state, action, params)
        ev_term = term["evader"] if isinstance(term, dict) else term
        done = ev_term | trunc
        st_r, obs_r = reset_fn(k_reset, params)
        state_out = jax.tree.map(lambda a, b: jnp.where(done, a, b), st_r, new)
        if observe_fn is None:
            obs_out = jax.tree.map(lambda a, b: jnp.where(done, a, b), obs_r, obs)
        else:
            obs_out = observe_fn(state_out, params)
        info = dict(info, final_obs=obs, done=done)
        return state_out, obs_out, reward, term, trunc, info

    return step


class EpisodeSummary(NamedTuple):
    """Per-episode results of :func:`rollout_catmouse` (leading axis: episodes)."""

    result: jnp.ndarray  # int32: 0 failure, 1 partial, 2 success
    cause: jnp.ndarray  # int32 end cause (darl.world.common CAUSE_NAMES)
    length: jnp.ndarray  # int32 steps
    evader_return: jnp.ndarray  # float32
    adversary_return: jnp.ndarray  # (E, K) float32
    closest_approach: jnp.ndarray  # float32 m, min evader-to-adversary-point distance
    evader_delta_v: jnp.ndarray  # float32 m/s, Σ |a| dt
    adversary_delta_v: jnp.ndarray  # (E, K) float32 m/s
    trajectory: Any  # None, or dict of (E, T+1, ...) arrays when record=True


def rollout_catmouse(
    key: jax.Array,
    params: stage2.CatMouseParams,
    evader,
    adversary,
    num_episodes: int,
    record: bool = False,
    gamma: float = 1.0,
) -> EpisodeSummary:
    """Play ``num_episodes`` Stage II episodes to the end in one compiled call.

    ``evader`` and ``adversary`` are policies (``init``/``act``); the adversary policy returns
    (K, 3) actions. Each episode runs ``params.max_steps`` scan steps and is frozen once it ends.
    ``gamma``: ``evader_return`` is the discounted sum ``sum_t gamma^t r_t`` (1, the default:
    the plain episode return; the adversaries' returns are always undiscounted). Call under
    ``jax.jit`` with ``params``, the policies, ``num_episodes``, ``record`` and ``gamma``
    static (:func:`jit_rollout_catmouse` does that).
    """
    dt = params.dt
    accel_unit = params.max_thrust / params.mass

    def one(k):
        k_reset, k_ev, k_adv, k_run = jax.random.split(k, 4)
        state, obs = stage2.reset(k_reset, params)
        carry_e = evader.init(k_ev, state)
        carry_a = adversary.init(k_adv, state)
        zero_k = jnp.zeros(params.num_adversaries, jnp.float32)
        init = dict(
            state=state,
            obs=obs,
            ce=carry_e,
            ca=carry_a,
            done=jnp.zeros((), bool),
            result=jnp.zeros((), jnp.int32),
            cause=jnp.zeros((), jnp.int32),
            length=jnp.zeros((), jnp.int32),
            ret_e=jnp.zeros(()),
            disc=jnp.ones(()),
            ret_a=zero_k,
            closest=jnp.full((), jnp.inf),
            dv_e=jnp.zeros(()),
            dv_a=zero_k,
        )

        def body(c, k_t):
            k1, k2 = jax.random.split(k_t)
            alive = ~c["done"]
            a_e, ce = act_while_running(evader, alive, k1, c["obs"]["evader"], c["state"], c["ce"])
            a_a, ca = adversary.act(k2, c["obs"]["adversary"], c["state"], c["ca"])
            acts = {"evader": a_e, "adversary": a_a}
            st, obs, rew, term, trunc, info = stage2.step(k_t, c["state"], acts, params)
            live_a = c["state"].adv_active & alive
            thrust_e = jnp.linalg.norm(sanitize_action(a_e)) * accel_unit * dt
            thrust_a = jnp.linalg.norm(sanitize_action(a_a), axis=-1) * accel_unit * dt
            ended = term["evader"] | trunc
            new = dict(
                state=jax.tree.map(lambda a, b: jnp.where(alive, a, b), st, c["state"]),
                obs=jax.tree.map(lambda a, b: jnp.where(alive, a, b), obs, c["obs"]),
                ce=jax.tree.map(lambda a, b: jnp.where(alive, a, b), ce, c["ce"]),
                ca=jax.tree.map(lambda a, b: jnp.where(alive, a, b), ca, c["ca"]),
                done=c["done"] | ended,
                result=jnp.where(alive, info["result"], c["result"]),
                cause=jnp.where(alive & ended, info["cause"], c["cause"]),
                length=c["length"] + alive.astype(jnp.int32),
                ret_e=c["ret_e"] + jnp.where(alive, c["disc"] * rew["evader"], 0.0),
                disc=c["disc"] * gamma,
                ret_a=c["ret_a"] + jnp.where(alive, rew["adversary"], 0.0),
                closest=jnp.where(
                    alive, jnp.minimum(c["closest"], info["min_adversary_distance"]), c["closest"]
                ),
                dv_e=c["dv_e"] + jnp.where(alive, thrust_e, 0.0),
                dv_a=c["dv_a"] + jnp.where(live_a, thrust_a, 0.0),
            )
            out = None
            if record:
                s = new["state"]
                out = dict(
                    evader_pos=s.evader_pos,
                    adversary_pos=s.adv_pos,
                    goal=s.goal,
                    adversary_active=s.adv_active,
                    alive=alive,
                    histogram=new["obs"]["evader"][6 : 6 + params.histogram_size],
                )
            return new, out

        final, traj = jax.lax.scan(body, init, jax.random.split(k_run, params.max_steps))
        if record:
            first = dict(
                evader_pos=state.evader_pos,
                adversary_pos=state.adv_pos,
                goal=state.goal,
                adversary_active=state.adv_active,
                alive=jnp.ones((), bool),
                histogram=obs["evader"][6 : 6 + params.histogram_size],
            )
            traj = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, traj)
        return EpisodeSummary(
            result=final["result"],
            cause=final["cause"],
            length=final["length"],
            evader_return=final["ret_e"],
            adversary_return=final["ret_a"],
            closest_approach=final["closest"],
            evader_delta_v=final["dv_e"],
            adversary_delta_v=final["dv_a"],
            trajectory=traj,
        )

    return jax.vmap(one)(jax.random.split(key, num_episodes))


jit_rollout_catmouse = jax.jit(rollout_catmouse, static_argnums=(1, 2, 3, 4, 5, 6))
"""Compiled :func:`rollout_catmouse` (params, policies, num_episodes, record and gamma
static)."""


def rollout_stage1(
    key: jax.Array,
    params: stage1.ObstacleAvoidanceParams,
    evader,
    num_episodes: int,
    num_obstacles=None,
):
    """Play ``num_episodes`` Stage I episodes in one call; returns a dict of per-episode arrays:
    ``cause`` (int32), ``length``, ``return``, ``success`` (bool). The policy ``act`` receives
    the Stage I state in place of the Stage II one."""

    def one(k):
        k_reset, k_pol, k_run = jax.random.split(k, 3)
        state, obs = stage1.reset(k_reset, params, num_obstacles)
        carry = evader.init(k_pol, state)
        init = (
            state,
            obs,
            carry,
            jnp.zeros((), bool),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), jnp.int32),
            jnp.zeros(()),
        )

        def body(c, k_t):
            state, obs, carry, done, cause, length, ret = c
            alive = ~done
            a, carry2 = act_while_running(evader, alive, k_t, obs, state, carry)
            st, ob, r, term, trunc, info = stage1.step(k_t, state, a, params)
            sel = lambda x, y: jax.tree.map(lambda p, q: jnp.where(alive, p, q), x, y)
            ended = term | trunc
            return (
                sel(st, state),
                sel(ob, obs),
                sel(carry2, carry),
                done | ended,
                jnp.where(alive & ended, info["cause"], cause),
                length + alive.astype(jnp.int32),
                ret + jnp.where(alive, r, 0.0),
            ), None

        (_, _, _, _, cause, length, ret), _ = jax.lax.scan(
            body, init, jax.random.split(k_run, params.max_steps)
        )
        return {"cause": cause, "length": length, "return": ret, "success": cause == 1}

    return jax.vmap(one)(jax.random.split(key, num_episodes))
