"""Aids to the Stage II evader phase that are not in the paper, as small pure pieces.

The paper's Alg. 1 (docs/spec.md §8) is :mod:`darl.train.stage2_trainer`; every option here
is off by default, and with all of them off each function below returns its input unchanged
(or the plain SAC update), so the trainer runs the paper's algorithm exactly. Each option's
study, positive or negative, is in docs/notebook.md.

- :func:`adversary_actions`: the adversaries' actions as the evader phase plays them (zero
  thrust in the episodes drawn unopposed, ``stage2.unopposed_fraction``);
- :func:`draw_unopposed`: the per-episode unopposed draw;
- :func:`term_weight`: the schedule of the anchor and cloning terms' weights;
- :func:`evader_update`: the evader's SAC update with the optional trust-region term to the
  Stage I evader (``stage2.anchor_kl``) and the optional behaviour-cloning term to the
  ``sensed-reactive`` rule (``stage2.teacher_bc``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from darl.agents import experts
from darl.agents.sac import SAC

ANCHOR_METRICS = ("anchor_kl", "anchor_weight")
"""The evader's extra update metrics when ``stage2.anchor_kl > 0``."""

TEACHER_METRICS = ("teacher_mse", "teacher_weight")
"""The evader's extra update metrics when ``stage2.teacher_bc > 0``."""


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


def term_weight(t, t_switch, weight: float, decay: int):
    """``weight`` at the handover ``t_switch``, falling linearly to 0 over ``decay`` env steps
    (``decay == 0``: constant); ``t`` in env steps."""
    if decay <= 0:
        return jnp.float32(weight)
    frac = jnp.clip((t - t_switch).astype(jnp.float32) / decay, 0.0, 1.0)
    return jnp.float32(weight) * (1.0 - frac)


def evader_update(sac: SAC, s2, env, anchor, t_switch, t):
    """The evader's SAC update of a Stage II chunk: ``sac.update`` with the trust-region term
    to ``anchor`` (the Stage I actor) when ``stage2.anchor_kl > 0`` and the imitation term to
    the ``sensed-reactive`` rule on the batch's observations (world ``env``) when
    ``stage2.teacher_bc > 0`` (its weight falling to 0 over ``stage2.teacher_bc_decay`` env
    steps after the handover, when that is set); plain ``sac.update`` otherwise (the
    paper's)."""
    if s2.anchor_kl <= 0 and s2.teacher_bc <= 0:
        return sac.update
    if s2.anchor_kl > 0:
        w = term_weight(t, t_switch, s2.anchor_kl, s2.anchor_kl_decay)
    else:
        anchor, w = None, 0.0
    w_bc = term_weight(t, t_switch, s2.teacher_bc, s2.teacher_bc_decay)

    def update(state, batch, key):
        rule = experts.sensed_reactive(batch["obs"], env) if s2.teacher_bc > 0 else None
        return sac.update(state, batch, key, 0.0, None, anchor, w, rule, w_bc)

    return update
