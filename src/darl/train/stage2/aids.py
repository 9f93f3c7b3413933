"""Aids to the Stage II evader phase that are not in the paper, as small pure pieces.

The paper's Alg. 1 (docs/spec.md §8) is :mod:`darl.train.stage2.trainer`; every option here
is off by default, and with all of them off each function below returns its input unchanged,
so the trainer runs the paper's algorithm exactly. Each option's study, positive or negative,
is in docs/notebook.md (with those of the aids since removed: the anchor to the Stage I
evader, the cloning term and the adaptive handover).

- :func:`adversary_actions`: the adversaries' actions as the evader phase plays them (zero
  thrust in the episodes drawn unopposed, ``stage2.unopposed_fraction``);
- :func:`draw_unopposed`: the per-episode unopposed draw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def adversary_actions(actions, s2, evader_phase, unopposed):
    """The adversaries' actions ``[N, K, 3]`` as played: zero in the evader phase's episodes
    drawn unopposed (``unopposed`` ``[N]``, ``stage2.unopposed_fraction``); unchanged in the
    adversary phase and when the option is off."""
    if s2.unopposed_fraction > 0:
        actions = jnp.where((unopposed & evader_phase)[:, None, None], 0.0, actions)
    return actions


def draw_unopposed(key, done, unopposed, fraction: float):
    """Each env whose episode just ended (``done`` ``[N]``) plays its next episode unopposed
    with probability ``fraction``; the others keep their draw. Off (``fraction == 0``): the
    draws are returned as they are (all False, as the trainer starts them)."""
    if fraction <= 0:
        return unopposed
    new = jax.random.bernoulli(key, fraction, done.shape)
    return jnp.where(done, new, unopposed)
