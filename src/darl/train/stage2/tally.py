"""What one Stage II chunk counts: the per-chunk sums a chunk returns for logging.

Pure functions of one iteration's outcome; :func:`darl.train.stage2.run.chunk_summary` turns the
sums into means. Nothing here changes what the trainer learns.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from darl.train.toolkit import count_finished
from darl.world.common import CAUSE_NAMES


def tally_zeros(n_pol: int, evader_metrics: dict, adversary_metrics: dict) -> dict:
    """The empty sums of a chunk with ``n_pol`` adversary policies (``evader_metrics``: the
    evader's update metrics as zeros; ``adversary_metrics``: the adversaries' metric names)."""
    return dict(
        episodes=jnp.zeros((), jnp.int32),
        results=jnp.zeros((3,), jnp.int32),
        causes=jnp.zeros((len(CAUSE_NAMES),), jnp.int32),
        draws=jnp.zeros((n_pol,), jnp.int32),
        ended_per_policy=jnp.zeros((n_pol,), jnp.float32),
        evader_return_sum=jnp.zeros((), jnp.float32),
        adversary_return_sum=jnp.zeros((n_pol,), jnp.float32),
        evader_updates=jnp.zeros((), jnp.int32),
        evader_metric_sums=evader_metrics,
        adversary_updates=jnp.zeros((n_pol,), jnp.int32),
        adversary_metric_sums={k: jnp.zeros((n_pol,), jnp.float32) for k in adversary_metrics},
        kl_weight=jnp.zeros((), jnp.float32),
        unopposed_episodes=jnp.zeros((), jnp.int32),
    )


def tally(
    acc, *, done, info, draw, new_draw, ret_e, ret_a, unopposed_done, evader, adversary, kl_weight
):
    """``acc`` plus one iteration: ``done`` ``[N]`` the envs whose episode ended, ``info`` the
    step's info (``result``, ``cause``), ``draw`` / ``new_draw`` ``[N]`` the ended and the next
    episode's policy, ``ret_e`` ``[N]`` / ``ret_a`` ``[N, K]`` the episode returns so far,
    ``unopposed_done`` ``[N]`` ended episodes that were played unopposed, ``evader`` /
    ``adversary``: ``(updates, metric sums)`` of the iteration, ``kl_weight`` its w(t)."""
    n_pol = acc["draws"].shape[0]
    one_pol = jax.nn.one_hot(draw, n_pol, dtype=jnp.float32) * done[:, None]
    (e_done, e_sums), (a_done, a_sums) = evader, adversary
    return dict(
        episodes=acc["episodes"] + jnp.sum(done, dtype=jnp.int32),
        results=acc["results"] + count_finished(info["result"], 3, done),
        causes=acc["causes"] + count_finished(info["cause"], len(CAUSE_NAMES), done),
        draws=acc["draws"] + count_finished(new_draw, n_pol, done),
        ended_per_policy=acc["ended_per_policy"] + jnp.sum(one_pol, axis=0),
        evader_return_sum=acc["evader_return_sum"] + jnp.sum(jnp.where(done, ret_e, 0.0)),
        adversary_return_sum=acc["adversary_return_sum"]
        + jnp.sum(one_pol * jnp.sum(ret_a, axis=1)[:, None], axis=0),
        evader_updates=acc["evader_updates"] + e_done,
        evader_metric_sums={k: acc["evader_metric_sums"][k] + e_sums[k] for k in e_sums},
        adversary_updates=acc["adversary_updates"] + a_done,
        adversary_metric_sums={k: acc["adversary_metric_sums"][k] + a_sums[k] for k in a_sums},
        kl_weight=kl_weight,
        unopposed_episodes=acc["unopposed_episodes"] + jnp.sum(unopposed_done, dtype=jnp.int32),
    )
