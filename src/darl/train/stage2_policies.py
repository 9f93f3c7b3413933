"""The adversary policies of Stage II as a tuple inside a chunk (docs/spec.md §8): stacking and
unstacking the policies' learners and their due SAC updates, one policy after the other
(:func:`policy_updates`; why: ``docs/benchmarks.md``, "Adversary updates one policy at a
time"). Used by :mod:`darl.train.stage2_trainer`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from darl.agents.sac import SAC
from darl.train.toolkit import any_seed


def unstack(tree, n: int) -> tuple:
    """A pytree stacked on a leading axis of size ``n`` -> a tuple of ``n`` pytrees."""
    return tuple(jax.tree.map(lambda x, i=i: x[i], tree) for i in range(n))


def restack(trees: tuple):
    """Inverse of :func:`unstack`."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def policy_updates(
    sac: SAC,
    learners: tuple,
    batches: dict,
    key: jax.Array,
    n_eff,
    kl_weight,
    zeros: dict,
    axis: str | None = None,
) -> tuple[tuple, dict]:
    """``n_eff[i]`` SAC updates of each of the ``n`` adversary learners ``learners[i]`` (a
    tuple: one state per policy, so that a policy's update reads and writes only its arrays).

    ``batches`` leaves are ``[n, M, batch, ...]`` with ``M >= max(n_eff)``; update ``u`` of
    policy ``i`` uses ``batches[i, u]``, the key ``split(fold_in(key, u), n)[i]`` and, for
    ``n >= 2``, the other policies' actors as they are at the start of update round ``u``
    (the divergent loss, weight ``kl_weight``), so the policies of a round update
    simultaneously, as a ``vmap`` over a stack would, but each one only when due (``u <
    n_eff[i]``; the others keep their state bit for bit). The updates run one policy after
    the other (a policy due alone costs one update; ``docs/benchmarks.md``).
    Returns the learners and ``zeros`` (``{metric: [n]}``) plus each policy's summed update
    metrics. Inside a ``vmap`` over seeds (``axis``) a round runs while any seed has a due
    update, and a policy's update runs when it is due for any seed (each seed keeps its
    state where it is not due).
    """
    n_pol = len(learners)

    def body(u, carry):
        learners, sums = carry
        keys = jax.random.split(jax.random.fold_in(key, u), n_pol)
        actors = [s.actor_params for s in learners]
        new, per = [], []
        for i in range(n_pol):
            batch = jax.tree.map(lambda x, i=i: x[i, u], batches)
            others = None
            if n_pol >= 2:
                others = jax.tree.map(
                    lambda *a: jnp.stack(a), *[actors[j] for j in range(n_pol) if j != i]
                )

            def do(s, batch=batch, k=keys[i], others=others):
                s, m = sac.update(s, batch, k, kl_weight, others)
                return s, {name: m[name] for name in zeros}

            def keep(s):
                return s, {name: jnp.zeros((), jnp.float32) for name in zeros}

            if axis is None:
                s, m = jax.lax.cond(u < n_eff[i], do, keep, learners[i])
            else:

                def due(s, i=i, do=do):  # a select per seed: the seeds not due keep theirs
                    return jax.lax.cond(u < n_eff[i], do, keep, s)

                s, m = jax.lax.cond(any_seed(u < n_eff[i], axis), due, keep, learners[i])
            new.append(s)
            per.append(m)
        sums = {k: sums[k] + jnp.stack([m[k] for m in per]) for k in sums}
        return tuple(new), sums

    rounds = jnp.max(n_eff) if axis is None else jax.lax.pmax(jnp.max(n_eff), axis)
    return jax.lax.fori_loop(0, rounds, body, (tuple(learners), zeros))
