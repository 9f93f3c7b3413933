"""What a Stage II run measures besides training (SPEC §8; diagnostics of issue 17).

- :func:`make_evaluate`: the validation curve, the evader against the expert blocker +
  collider under the test protocol, and the same episodes against adversaries that never
  thrust (``zero/...``: does the evader still fly to its goal at all?);
- :func:`make_handover`: the handover balance, the evader (BE at the switch) against the
  trained adversary policies in the training world, as in training (sampled actions, one
  policy per episode), at the moment the evader starts learning;
- :func:`anchor_weight`: the schedule of the optional trust-region term to the Stage I
  evader (``stage2.anchor_kl``, ``stage2.anchor_kl_decay``), and of the optional cloning
  term (``stage2.teacher_bc``, ``stage2.teacher_bc_decay``);
- :func:`evader_update`: the evader's update with the optional anchor and imitation terms.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents import experts
from darl.agents.policy import expert_adversaries, zero_policy
from darl.agents.sac import SAC
from darl.train.toolkit import EvalPolicy
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import rollout_catmouse

END_CAUSES = ("collision", "out_of_bounds", "timeout")
"""How a failed or partial episode ended; logged as ``train/<cause>_rate`` (training episodes
that ended in the chunk) and ``eval/<cause>_rate`` (a success ends by ``goal``)."""

ANCHOR_METRICS = ("anchor_kl", "anchor_weight")
"""The evader's extra update metrics when ``stage2.anchor_kl > 0``."""

TEACHER_METRICS = ("teacher_mse", "teacher_weight")
"""The evader's extra update metrics when ``stage2.teacher_bc > 0``."""


def anchor_weight(t, t_switch, weight: float, decay: int):
    """``weight`` at the handover ``t_switch``, falling linearly to 0 over ``decay`` env steps
    (``decay == 0``: constant); ``t`` in env steps."""
    if decay <= 0:
        return jnp.float32(weight)
    frac = jnp.clip((t - t_switch).astype(jnp.float32) / decay, 0.0, 1.0)
    return jnp.float32(weight) * (1.0 - frac)


def _evader(sac: SAC, actor_params, deterministic: bool) -> EvalPolicy:
    acting = sac.acting_params(actor_params)

    def act(k, obs, env_state, carry):
        return sac.act(acting, obs, k, deterministic), carry

    return EvalPolicy(lambda k, s: (), act, "evader")


def _rates(res) -> dict:
    return {
        "failure_rate": jnp.mean(res.result == stage2.FAILURE),
        "partial_rate": jnp.mean(res.result == stage2.PARTIAL),
        "success_rate": jnp.mean(res.result == stage2.SUCCESS),
        **{f"{c}_rate": jnp.mean(res.cause == CAUSE_NAMES.index(c)) for c in END_CAUSES},
        "evader_return_mean": jnp.mean(res.evader_return),
        "length_mean": jnp.mean(res.length),
    }


def make_evaluate(
    sac: SAC, test_env: stage2.CatMouseParams, episodes: int, stochastic: bool
) -> Callable[[Any, jax.Array], dict]:
    """``evaluate(evader_actor_params, key)``: rates of the mean-action evader against the
    experts and (``zero/<rate>``) against adversaries that never thrust, on the same episode
    starts; with ``stochastic`` also the sampling evader's (``stochastic/...``)."""
    experts = expert_adversaries(test_env)
    still = zero_policy((test_env.num_adversaries, 3))

    def one_mode(actor_params, key, deterministic):
        ev = _evader(sac, actor_params, deterministic)
        out = _rates(rollout_catmouse(key, test_env, ev, experts, episodes))
        zero = _rates(rollout_catmouse(key, test_env, ev, still, episodes))
        out.update({f"zero/{k}": zero[k] for k in ("success_rate", "timeout_rate")})
        return out

    def evaluate(actor_params, key):
        out = one_mode(actor_params, key, True)
        if stochastic:
            sto = one_mode(actor_params, key, False)
            out.update({f"stochastic/{k}": v for k, v in sto.items()})
        return out

    return evaluate


def make_handover(
    sac_e: SAC, sac_a: SAC, env: stage2.CatMouseParams, n_pol: int, episodes: int
) -> Callable[[Any, Any, jax.Array], dict]:
    """``handover(evader_actor_params, adversary_actor_params, key)``: the sampling evader's
    success rate against each trained adversary policy (``adversary_actor_params`` stacked
    over the ``n_pol`` policies; sampled actions, as in training) in the training world
    ``env``, ``episodes`` per policy: ``win_rate`` (their mean) and ``win_rate_<i>``."""

    def against(actor_e, actor_a, key):
        acting = sac_a.acting_params(actor_a)

        def act(k, obs, env_state, carry):
            return sac_a.act(acting, obs, k, False), carry

        adv = EvalPolicy(lambda k, s: (), act, "adversaries")
        res = rollout_catmouse(key, env, _evader(sac_e, actor_e, False), adv, episodes)
        return jnp.mean(res.result == stage2.SUCCESS)

    def handover(actor_e, actors_a, key):
        keys = jax.random.split(key, n_pol)
        per = [
            against(actor_e, jax.tree.map(lambda x, i=i: x[i], actors_a), keys[i])
            for i in range(n_pol)
        ]
        return {
            "win_rate": jnp.mean(jnp.stack(per)),
            **{f"win_rate_{i}": w for i, w in enumerate(per)},
        }

    return handover


def evader_update(sac: SAC, s2, env, anchor, t_switch, t):
    """The evader's SAC update of a Stage II chunk: ``sac.update`` with the trust-region term
    to ``anchor`` (the Stage I actor) when ``stage2.anchor_kl > 0`` and the imitation term to
    the ``sensed-reactive`` rule on the batch's observations (world ``env``) when
    ``stage2.teacher_bc > 0`` (its weight falling to 0 over ``stage2.teacher_bc_decay`` env
    steps after the handover, when that is set); plain ``sac.update`` otherwise (the paper's)."""
    if s2.anchor_kl <= 0 and s2.teacher_bc <= 0:
        return sac.update
    if s2.anchor_kl > 0:
        w = anchor_weight(t, t_switch, s2.anchor_kl, s2.anchor_kl_decay)
    else:
        anchor, w = None, 0.0
    w_bc = anchor_weight(t, t_switch, s2.teacher_bc, s2.teacher_bc_decay)

    def update(state, batch, key):
        rule = experts.sensed_reactive(batch["obs"], env) if s2.teacher_bc > 0 else None
        return sac.update(state, batch, key, 0.0, None, anchor, w, rule, w_bc)

    return update
