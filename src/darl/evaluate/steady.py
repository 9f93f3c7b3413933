"""A steadier score per run: its evader's success read at several points near the end of
training, from the run's actor snapshots (``run.snapshot_interval``, :mod:`darl.runfmt.
actor_record`), three ways:

* ``final``: the snapshot's own success (the paper's score: the weights where the run stops);
* ``mean_last``: the mean success of the ``window`` snapshots ending there;
* ``ema``: the success of an exponential moving average of the actor's weights over the
  snapshots up to there, ``θ̄_k = β θ̄_{k-1} + (1 - β) θ_k`` (``β`` = ``decay`` per snapshot,
  started at the first snapshot; weight averaging as in SWA, here at snapshot granularity, so
  training itself is untouched).

Each score is read at the last ``endpoints`` snapshots (as if the run had stopped there); its
*within-run spread* is the standard deviation over those endpoints, the part of a run's score
that depends on exactly when it stops. :func:`steady_scores` plays every snapshot and every
EMA it needs against each adversary set on the same fixed episode starts
(:func:`darl.evaluate.engine.evaluate_players`: one compiled rollout per set).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from darl.evaluate import loaders, players
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.runfmt.actor_record import snapshot_dir, snapshot_steps

SCORES = ("final", "mean_last", "ema")
VALIDATION_SUITE = ("zero", "lqr-experts@0.6", "lqr-experts,R=1000")
"""The adversary sets every choice is made on (the calibrated experts are the test)."""


def ema_params(actors: list[Any], decay: float) -> list[Any]:
    """The EMA of a sequence of actor parameter pytrees: element k is the average after
    the first k + 1 (the first is the first actor itself)."""
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"decay must be in [0, 1), got {decay!r}")
    out, avg = [], None
    for p in actors:
        p = jax.tree.map(lambda x: np.asarray(x, np.float64), p)
        avg = p if avg is None else jax.tree.map(lambda a, x: decay * a + (1 - decay) * x, avg, p)
        out.append(avg)
    dtypes = jax.tree.map(lambda x: np.asarray(x).dtype, actors[0]) if actors else None
    return [jax.tree.map(lambda x, t: x.astype(t), avg_k, dtypes) for avg_k in out]


def _plan(steps: list[int], endpoints: int, window: int) -> tuple[list[int], list[int]]:
    """``(endpoint steps, steps whose snapshot is played)``."""
    if endpoints < 1 or window < 1:
        raise ValueError(f"endpoints and window must be >= 1, got {endpoints}, {window}")
    need = endpoints + window - 1
    if len(steps) < need:
        raise ValueError(
            f"{need} snapshots needed (endpoints {endpoints} + window {window} - 1), "
            f"the run has {len(steps)}"
        )
    return steps[-endpoints:], steps[-need:]


def steady_scores(
    run_dir: str | Path,
    adversaries: list[str],
    *,
    endpoints: int = 5,
    window: int = 5,
    decay: float = 0.8,
    episodes: int = 200,
    seed: int = 7,
    batch: int = 500,
    actions: str = "sample",
    controller: str | None = None,
) -> dict:
    """The three scores of run ``run_dir`` at its last ``endpoints`` snapshots against each
    set of ``adversaries`` (``darl evaluate`` specs), in the run's test world.

    Returns ``{"run", "steps" (endpoint steps), "decay", "window", "episodes", "seed",
    "sets": {spec: {"snapshot": {step: success}, "final" | "mean_last" | "ema": {"values":
    [per endpoint], "mean", "sd"}}}}``; success rates in [0, 1].
    """
    run = Path(run_dir)
    steps = snapshot_steps(run)
    ends, played = _plan(steps, endpoints, window)
    params = players.world_params([str(snapshot_dir(run, steps[-1]))], "test")
    loaded = [loaders.load_evader_actor(snapshot_dir(run, s), params, actions) for s in steps]
    actor = loaded[0][0]
    emas = dict(zip(steps, ema_params([p for _, p in loaded], decay), strict=True))
    by_step = dict(zip(steps, (p for _, p in loaded), strict=True))
    out: dict[str, Any] = {
        "run": str(run),
        "steps": ends,
        "decay": decay,
        "window": window,
        "episodes": episodes,
        "seed": seed,
        "actions": actions,
        "sets": {},
    }
    for spec in adversaries:
        adv = Player(FixedPolicy(players.resolve_adversaries(spec, params, controller)))

        def play(p, _adv=adv, _spec=spec):
            r = evaluate_players(Player(actor, p), _adv, params, episodes, seed, batch, _spec)
            return float(r["success"]["rate"])

        snap = {s: play(by_step[s]) for s in played}
        ema = [play(emas[s]) for s in ends]
        idx = {s: i for i, s in enumerate(played)}
        final = [snap[s] for s in ends]
        mean_last = [
            float(np.mean([snap[t] for t in played[idx[s] - window + 1 : idx[s] + 1]]))
            for s in ends
        ]
        out["sets"][spec] = {
            "snapshot": {str(s): v for s, v in snap.items()},
            **{k: _spread(v) for k, v in zip(SCORES, (final, mean_last, ema), strict=True)},
        }
    return out


def mean_last(
    run_dir: str | Path,
    adversaries: Player,
    params,
    episodes: int,
    seed: int,
    batch: int = 500,
    window: int = 5,
    actions: str = "sample",
) -> dict:
    """The kept score of rule 6 (docs/notebook.md): the mean success of the run's last
    ``window`` actor snapshots against ``adversaries`` (a :class:`Player`) in world ``params``,
    each played on ``episodes // window`` episodes from the same starts (evaluation ``seed``),
    so that the score costs what one ``episodes``-episode evaluation does.

    Returns ``{"window", "steps", "episodes_each", "success": [per snapshot], "mean"}``
    (rates in [0, 1]). Raises ``ValueError`` when the run has fewer than ``window`` snapshots
    (train it with ``run.snapshot_interval``) or ``episodes < window``."""
    if window < 1 or episodes < window:
        raise ValueError(
            f"window must be in [1, episodes = {episodes}] for the mean of the last snapshots, "
            f"got {window!r}"
        )
    run = Path(run_dir)
    steps = snapshot_steps(run)
    if len(steps) < window:
        raise ValueError(
            f"{run}: {window} actor snapshots needed for the mean of the last {window}, the run "
            f"has {len(steps)} (train it with run.snapshot_interval > 0)"
        )
    each = episodes // window
    rates = []
    for s in steps[-window:]:
        actor, p = loaders.load_evader_actor(snapshot_dir(run, s), params, actions)
        r = evaluate_players(Player(actor, p), adversaries, params, each, seed, batch, str(s))
        rates.append(float(r["success"]["rate"]))
    return {
        "window": window,
        "steps": steps[-window:],
        "episodes_each": each,
        "success": rates,
        "mean": float(np.mean(rates)),
    }


def _spread(values: list[float]) -> dict:
    sd = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return {"values": values, "mean": float(np.mean(values)), "sd": sd}
