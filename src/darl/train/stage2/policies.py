"""The adversary policies of Stage II (docs/spec.md §8): their per-policy buffers
(:func:`route_adversaries`), their integer update credits (:func:`adversary_schedule`) and,
as a tuple inside a chunk, their due SAC updates, one policy after the other
(:func:`adversary_updates`, :func:`policy_updates`; why: ``docs/benchmarks.md``, "Adversary
updates one policy at a time"), with the stacking and unstacking of their learners. Used by
the phases of :mod:`darl.train.stage2.phases`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC
from darl.train.toolkit import any_seed

if TYPE_CHECKING:
    from darl.train.stage2.phases import Stage2Setup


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


def route_adversaries(buffers, obs, actions, reward, terminal, trunc, active, draw, n_pol):
    """Alg. 1's per-policy buffers (step 3 of :mod:`darl.train.stage2.phases`): slot
    ``(e, j)`` of ``[N, K]`` goes to column ``e * K + j`` of buffer ``draw[e]`` iff adversary
    ``j`` was still in the game. Returns the stacked buffers and the transitions inserted per
    policy ``[n]``."""
    n_envs, k_adv = active.shape
    cols = n_envs * k_adv
    route = (draw[None, :, None] == jnp.arange(n_pol)[:, None, None]) & active[None]
    route = route.reshape(n_pol, cols)
    trunc_a = jnp.broadcast_to(trunc[:, None], (n_envs, k_adv)).reshape(cols)
    flat = (
        obs.reshape(cols, -1),
        actions.reshape(cols, actions.shape[-1]),
        reward.reshape(cols),
        terminal.reshape(cols),
    )
    buffers = jax.vmap(lambda b, m: replay.insert(b, *flat, trunc_a, m))(buffers, route)
    return buffers, jnp.sum(route, axis=1, dtype=jnp.int32)


def adversary_schedule(credit, inserted, p: int, q: int, learn, due_now):
    """Exact integer update credits of the adversary policies (step 4 of
    :mod:`darl.train.stage2.phases`): ``p / q`` updates per transition inserted into a
    policy's buffer (or per env step, as the caller counts) while ``learn``; the whole
    updates are due at a group end or at the flush (``due_now``). Returns (updates due
    ``[n]``, new credit)."""
    credit = credit + jnp.where(learn, inserted * p, 0)
    due = jnp.where(due_now, credit // q, 0).astype(jnp.int32)
    return due, credit - due * q


def adversary_updates(ctx: Stage2Setup, learners, buffers, key, n_k, t, axis):
    """``n_k[i]`` updates of policy ``i`` (:func:`policy_updates`, the divergent loss at
    ``w(t)``), from one sampling pass of ``max_a`` batches per policy; nothing runs when no
    policy is due. Returns (learners, metric sums ``[n]``, updates done ``[n]``)."""
    acfg, n_pol = ctx.acfg, ctx.n_pol

    def do(operand):
        learners, key = operand
        k_s, k_u = jax.random.split(key)
        batches = replay.sample_many_stacked(
            buffers, k_s, ctx.max_a, acfg.batch_size, axis, acfg.n_step, acfg.gamma
        )
        nonempty = batches.pop("nonempty")
        n_eff = jnp.where(nonempty, n_k, 0).astype(jnp.int32)
        w = ctx.kl_weight(t)

        zeros = {k: jnp.zeros((n_pol,), jnp.float32) for k in ctx.zeros_a}
        learners, sums = policy_updates(ctx.sac_a, learners, batches, k_u, n_eff, w, zeros, axis)
        return learners, sums, n_eff

    def skip(operand):
        zeros = {k: jnp.zeros((n_pol,), jnp.float32) for k in ctx.zeros_a}
        return operand[0], zeros, jnp.zeros((n_pol,), jnp.int32)

    return jax.lax.cond(any_seed(jnp.any(n_k > 0), axis), do, skip, (learners, key))
