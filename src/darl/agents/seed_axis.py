"""Predicates across a ``vmap`` over training seeds (:mod:`darl.train.seeds`).

Inside ``vmap`` a ``lax.cond`` on a per-seed (batched) predicate becomes a select that runs
both branches for every seed. The trainers' and the replay buffer's branches therefore test a
predicate reduced across the seed axis (unbatched, so the ``cond`` stays a branch) and keep
each seed's own result inside the branch. With ``axis=None`` (a single run) every function
returns its argument unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

SEED_AXIS = "seed"
"""The ``vmap`` axis name of a batch of training seeds."""


def any_seed(pred: jax.Array, axis: str | None) -> jax.Array:
    """``pred`` (a scalar bool), or, inside a ``vmap`` named ``axis``, whether it holds for
    ANY seed."""
    if axis is None:
        return pred
    return jax.lax.pmax(pred.astype(jnp.int32), axis) > 0


def all_seeds(pred: jax.Array, axis: str | None) -> jax.Array:
    """``pred`` (a scalar bool), or, inside a ``vmap`` named ``axis``, whether it holds for
    EVERY seed."""
    if axis is None:
        return pred
    return jax.lax.pmin(pred.astype(jnp.int32), axis) > 0
