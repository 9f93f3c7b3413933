"""Actor-only files: a learned evader (or a run's adversary policies) without critic,
optimiser or buffers, in a directory that also holds the run's ``config.json``.

Two producers write them: a job record (:mod:`darl.reproduce.records`, the final actors of a
finished run) and a training run's actor snapshots (``run.snapshot_interval``: the evader's
actor every so many env steps, in ``<run>/snapshots/<step>/``). One reader loads them
(:mod:`darl.evaluate.actor_files`), so a snapshot directory plays wherever a run directory
does: ``darl evaluate --evader RUN/snapshots/000001200000``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax

from darl.runfmt import checkpoint as ckpt
from darl.runfmt import durable

ACTOR_KIND = "evader_actor"
"""Checkpoint kind of ``evader_actor.*``: the actor parameters of a run's evader."""
ADVERSARY_KIND = "adversary_actors"
"""Checkpoint kind of ``adversary_actors.*``: ``{"0": actor params, "1": ...}``."""
SNAPSHOTS = "snapshots"
"""The sub-directory of a run that holds its actor snapshots, one ``<step:012d>`` each."""


def save_evader_actor(
    directory: str | Path,
    actor_params: Any,
    *,
    step: int,
    stage: str,
    method: str,
    config_json: str | None = None,
    extra: dict | None = None,
) -> list[str]:
    """Write ``evader_actor.{msgpack,json}`` (kind :data:`ACTOR_KIND`, sidecar ``extra``
    holding ``stage`` ("stage1" / "stage2") and ``method`` ("BE", "DARL", ...)) into
    ``directory``, and ``config.json`` when given; no ``.prev`` copy is kept. Returns the
    names written."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    names = []
    if config_json is not None:
        durable.write_atomic(d / "config.json", config_json.encode())
        names.append("config.json")
    ckpt.save_checkpoint(
        d,
        jax.device_get(actor_params),
        step=step,
        kind=ACTOR_KIND,
        name="evader_actor",
        extra={"stage": stage, "method": method, **(extra or {})},
    )
    (d / "evader_actor.prev.msgpack").unlink(missing_ok=True)
    (d / "evader_actor.prev.json").unlink(missing_ok=True)
    return [*names, "evader_actor.msgpack", "evader_actor.json"]


def snapshot_dir(run_dir: str | Path, step: int) -> Path:
    """``<run_dir>/snapshots/<step:012d>``: the actor snapshot of env step ``step``."""
    return Path(run_dir) / SNAPSHOTS / f"{int(step):012d}"


def snapshot_steps(run_dir: str | Path) -> list[int]:
    """The env steps of a run's complete actor snapshots, ascending."""
    root = Path(run_dir) / SNAPSHOTS
    if not root.is_dir():
        return []
    return sorted(
        int(p.name)
        for p in root.iterdir()
        if p.name.isdigit() and ckpt.exists(p, "evader_actor") and (p / "config.json").exists()
    )
