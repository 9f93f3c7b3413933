"""The one evaluation loop (docs/spec.md §5 test protocol): episodes in batches, then statistics.

:func:`play_batches` is the batch loop every evaluation runs through: it splits the seed's key
into one key per batch (so episode i of seed s always gets the same start, whatever the
evader), plays each batch with one compiled rollout call and summarises the episodes
(:func:`summarize_episodes`). Two front ends feed it:

* :func:`darl.evaluate.protocol.evaluate` (``darl evaluate``): policies as static arguments;
* :func:`evaluate_players` (``darl reproduce``): :class:`Player` s whose network parameters
  are traced arguments, so every run of one network structure shares one compiled rollout.

Both give the same episodes and statistics for the same seed.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from darl.evaluate.stats import wilson_interval
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import EpisodeSummary, rollout_catmouse


def play_batches(
    rollout: Callable[[jax.Array, int], EpisodeSummary],
    params: stage2.CatMouseParams,
    episodes: int,
    seed: int,
    batch: int = 500,
    name: str = "",
) -> dict:
    """Play ``episodes`` episodes as ``rollout(key, n)`` calls of at most ``batch`` episodes
    and return their statistics (:func:`summarize_episodes`) with ``wall_s``.

    The key scheme: ``jax.random.split(jax.random.key(seed), ceil(episodes / batch))``, one key
    per batch. Raises ``ValueError`` naming ``episodes`` or ``batch`` when one is < 1.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.key(seed), -(-episodes // batch))
    parts = []
    for i, k in enumerate(keys):
        n = min(batch, episodes - i * batch)
        s = rollout(k, n)
        parts.append(jax.tree.map(np.asarray, s._replace(trajectory=None)))
    out = summarize_episodes(parts, params, episodes, seed, name)
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarize_episodes(
    parts: list, params: stage2.CatMouseParams, episodes: int, seed: int, name: str = ""
) -> dict:
    """The JSON-ready statistics of batches of :class:`~darl.world.rollout.EpisodeSummary`
    (NumPy arrays; trajectories ignored): outcome rates with 95% Wilson intervals, end causes,
    mean length (steps), closest approach (m), mean Δv per agent (m/s), mean evader return."""
    cat = {
        f: np.concatenate([getattr(p, f) for p in parts])
        for f in parts[0]._fields
        if f != "trajectory"
    }
    res = cat["result"]
    out = {"name": name, "episodes": episodes, "seed": seed, "protocol": _protocol(params)}
    for code, label in enumerate(stage2.RESULT_NAMES):
        k = int(np.sum(res == code))
        lo, hi = wilson_interval(k, episodes)
        out[label] = {"rate": k / episodes, "ci95": [lo, hi], "count": k}
    out["causes"] = {
        CAUSE_NAMES[c]: int(np.sum(cat["cause"] == c)) for c in range(len(CAUSE_NAMES))
    }
    out["mean_length"] = float(np.mean(cat["length"]))
    closest = cat["closest_approach"]
    finite = np.isfinite(closest)
    out["closest_approach_m"] = {
        "mean": float(np.mean(closest[finite])) if finite.any() else None,
        "min": float(np.min(closest[finite])) if finite.any() else None,
    }
    out["delta_v_m_s"] = {
        "evader": float(np.mean(cat["evader_delta_v"])),
        **{
            f"adversary_{j}": float(np.mean(cat["adversary_delta_v"][:, j]))
            for j in range(cat["adversary_delta_v"].shape[1])
        },
    }
    out["mean_evader_return"] = float(np.mean(cat["evader_return"]))
    return out


def _protocol(params: stage2.CatMouseParams) -> dict:
    return {
        "collision_radius_m": params.collision_radius,
        "goal_radius_m": params.goal_radius,
        "max_steps": params.max_steps,
        "out_of_bounds_m": params.out_of_bounds,
        "num_adversaries": params.num_adversaries,
    }


# --------------------------------------------------------------------------------------
# players with traced parameters (one compile per network structure, not per run)


class FixedPolicy(NamedTuple):
    """A structure for a player without parameters (EVADE, the experts): ``policy(_)``."""

    fixed: Any  # a darl.agents.policy.Policy

    def policy(self, _params: Any):
        return self.fixed


class Player(NamedTuple):
    """A player for :func:`evaluate_players`: a hashable ``structure`` with
    ``structure.policy(params) -> Policy`` and its (traced) ``params`` pytree."""

    structure: Any
    params: Any = None
    name: str = ""


@functools.partial(jax.jit, static_argnums=(1, 2, 4, 6))
def _rollout_players(key, env, ev_struct, ev_params, adv_struct, adv_params, n):
    s = rollout_catmouse(key, env, ev_struct.policy(ev_params), adv_struct.policy(adv_params), n)
    return s._replace(trajectory=None)


def _bare(structure):
    """Drop display names from a structure so equal networks share one compiled rollout."""
    return (
        structure._replace(name="")
        if hasattr(structure, "_replace") and hasattr(structure, "name")
        else structure
    )


def evaluate_players(
    evader: Player,
    adversary: Player,
    params: stage2.CatMouseParams,
    episodes: int,
    seed: int,
    batch: int = 500,
    name: str = "",
) -> dict:
    """The test-protocol statistics of :func:`darl.evaluate.protocol.evaluate` for players
    whose parameters are traced arguments (the same :func:`play_batches` loop and key scheme,
    so the same episodes and results; equal network structures share one compiled rollout).

    Returns a JSON-ready dict: ``failure`` / ``partial`` / ``success`` (``rate``, ``ci95``
    95% Wilson interval, ``count``), ``causes``, ``mean_length`` (steps),
    ``closest_approach_m``, ``delta_v_m_s`` (m/s per agent), ``mean_evader_return``, ``wall_s``.
    """
    ev_s, adv_s = _bare(evader.structure), _bare(adversary.structure)

    def rollout(key, n):
        return _rollout_players(key, params, ev_s, evader.params, adv_s, adversary.params, n)

    return play_batches(rollout, params, episodes, seed, batch, name)
