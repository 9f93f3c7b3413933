"""A ``lax.cond`` whose batched (``vmap``) form runs the expensive branch only where it is due.

Under ``jax.vmap`` a ``lax.cond`` with a batched predicate becomes a select: both branches are
computed for every batch element. :func:`sparse_cond` has the same meaning as
``lax.cond(pred, true_fn, false_fn, operand)`` for one element, but its ``vmap`` rule
(:func:`jax.custom_batching.custom_vmap`) computes ``false_fn`` (the cheap branch) for the
whole batch and ``true_fn`` only for the elements whose predicate is true: a ``lax.while_loop``
gathers the next ``chunk`` due elements (a fixed-size batch, padded; shapes stay static; by
index, or by a given priority), applies ``vmap(true_fn)`` to them and scatters the results
back, until none is left. A step where no element is due runs no ``true_fn`` at all.

Per element the same operations run on the same inputs, so results equal those of the select
whenever ``true_fn`` acts on each batch element on its own (no reduction over the batch), which
is what ``vmap`` of a per-element function gives; EVADE's test checks this episode by episode
(tests/test_evade.py). Under nested ``vmap`` the inner level gets the rule and the outer levels
batch it as ordinary code (correct, but the outer levels pay for every element again).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

#: default chunk: the batch size / CHUNK_DIVISOR (rounded up), so a step with d due elements
#: runs ceil(d / chunk) planner calls of ``chunk`` elements (at most 1/16 of the batch wasted)
CHUNK_DIVISOR = 16


def default_chunk(batch: int) -> int:
    """Due elements gathered per ``true_fn`` call for a batch of ``batch`` elements."""
    return max(1, -(-batch // CHUNK_DIVISOR))


def sparse_cond(
    pred: jax.Array,
    true_fn: Callable[[Any], Any],
    false_fn: Callable[[Any], Any],
    operand: Any,
    chunk: Callable[[int], int] = default_chunk,
    priority: Callable[[Any], jax.Array] | None = None,
):
    """``lax.cond(pred, true_fn, false_fn, operand)`` for one element; under ``vmap``, ``true_fn``
    runs only on the elements with ``pred`` true, ``chunk(batch)`` elements per call.

    ``pred`` is a scalar bool; ``operand`` any pytree of arrays; both branches must return
    pytrees of the same structure, shapes and dtypes. ``priority(operand)`` (an int32 scalar,
    optional): the due elements go to ``true_fn`` in ascending priority (ties by index)
    instead of by index, e.g. to put elements of similar cost in one call; the results are
    the same.
    """

    @custom_vmap
    def run(p, x):
        return jax.lax.cond(p, true_fn, false_fn, x)

    @run.def_vmap
    def run_vmap(axis_size, in_batched, p, x):
        p_b, x_b = in_batched
        p = p if p_b else jnp.broadcast_to(p, (axis_size,))
        x = jax.tree.map(
            lambda a, b: a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))), x, x_b
        )
        out = jax.vmap(false_fn)(x)
        size = min(int(chunk(axis_size)), axis_size)
        due = jnp.sum(p.astype(jnp.int32))
        if priority is None:  # the due elements by index
            (order,) = jnp.nonzero(p, size=axis_size, fill_value=axis_size)
        else:  # by priority: the due ones first (keys below 2^30), then the others
            key = jnp.clip(jax.vmap(priority)(x).astype(jnp.int32), 0, 2**30)
            order = jnp.argsort(jnp.where(p, key, 2**31 - 1), stable=True).astype(jnp.int32)

        def pending(c):
            return c[0] < due

        def one_chunk(c):
            start, acc = c
            # the next `size` due elements; padding points past the batch end
            at = start + jnp.arange(size, dtype=jnp.int32)
            idx = jnp.where(at < due, order[jnp.minimum(at, axis_size - 1)], axis_size)
            take = jnp.minimum(idx, axis_size - 1)
            res = jax.vmap(true_fn)(jax.tree.map(lambda a: a[take], x))
            acc = jax.tree.map(lambda o, r: o.at[idx].set(r, mode="drop"), acc, res)
            return start + size, acc

        _, out = jax.lax.while_loop(pending, one_chunk, (jnp.zeros((), jnp.int32), out))
        return out, jax.tree.map(lambda _: True, out)

    return run(pred, operand)
