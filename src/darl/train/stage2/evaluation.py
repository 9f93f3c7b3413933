"""What a Stage II run measures besides training (docs/spec.md §8).

- :func:`make_evaluate`: the validation curve, the evader against the expert blocker +
  collider under the test protocol, and the same episodes against adversaries that never
  thrust (``zero/...``: does the evader still fly to its goal at all?);
- :func:`make_handover`: the handover balance, the evader (BE at the switch) against the
  trained adversary policies in the training world, as in training (sampled actions, one
  policy per episode), at the moment the evader starts learning.

The evader-phase aid beyond the paper (unopposed episodes) is in :mod:`darl.train.stage2.aids`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents.policy import expert_adversaries, zero_policy
from darl.agents.sac import SAC
from darl.train.toolkit import EvalPolicy
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import rollout_catmouse

END_CAUSES = ("collision", "out_of_bounds", "timeout")
"""How a failed or partial episode ended; logged as ``train/<cause>_rate`` (training episodes
that ended in the chunk) and ``eval/<cause>_rate`` (a success ends by ``goal``)."""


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
