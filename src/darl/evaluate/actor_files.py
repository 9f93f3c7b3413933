"""Learned players from a job record (:mod:`darl.reproduce.records`): a directory with the
run's ``config.json`` and the actor-only checkpoints ``evader_actor.*`` (and, from a Stage II
run, ``adversary_actors.*``) instead of the full training state.

:mod:`darl.evaluate.loaders` hands a directory to these functions when it holds
``evader_actor.json``; they return what its own functions return for a run directory, with
the same checks (observation shapes, integrity) and errors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from darl.runfmt import checkpoint as ckpt
from darl.runfmt.actor_record import ACTOR_KIND, ADVERSARY_KIND  # noqa: F401  (re-exported)


def is_actor_record(d: Path) -> bool:
    """Whether ``d`` holds an actor-only evader (a job record) and no full final evader."""
    return ckpt.exists(d, "evader_actor") and not ckpt.exists(d, "evader")


def record_meta(d: Path) -> dict:
    """The sidecar of ``d``'s ``evader_actor.*`` (its ``extra`` holds ``stage`` and
    ``method``)."""
    return ckpt.read_metadata(d, "evader_actor")


def load_evader(d: Path, params, det: bool):
    """``(LearnedActor, actor_params)`` of the record ``d`` (see
    :func:`darl.evaluate.loaders.load_evader_actor`)."""
    from darl.evaluate import loaders

    meta = record_meta(d)
    stage, label = meta["extra"]["stage"], meta["extra"]["method"]
    config = loaders.read_run_config(d)
    env = config.stage1_env() if stage == "stage1" else config.stage2_env()
    loaders._check_obs("evader", d, env.evader_obs_dim, params.evader_obs_dim, params)
    sac = loaders._sac(config.sac, env.evader_obs_dim)
    template = loaders._zeros_template(sac).actor_params
    try:
        actor_params, _ = ckpt.load_checkpoint(d, template, kind=ACTOR_KIND, name="evader_actor")
    except ValueError as e:
        raise ValueError(f"cannot load the evader of record {d}: {e}") from None
    actor = loaders.LearnedActor(config.sac, sac.obs_dim, "evader", f"{label} evader", det)
    return actor, jax.device_put(actor_params)


def load_adversaries(d: Path, params) -> tuple[Any, list[Any]]:
    """``(LearnedActor, [actor params])`` of the record ``d`` of a Stage II run (see
    :func:`darl.evaluate.loaders.load_adversary_actors`)."""
    from darl.evaluate import loaders

    if record_meta(d)["extra"]["stage"] != "stage2":
        raise ValueError(
            f"{d} is the record of a Stage I run: it has no learned adversaries; learned "
            "adversary policies come from a Stage II run"
        )
    if not ckpt.exists(d, "adversary_actors"):
        raise FileNotFoundError(f"no adversary_actors.* in the record {d}")
    config = loaders.read_run_config(d)
    env = config.stage2_env()
    loaders._check_obs("adversary", d, env.adversary_obs_dim, params.adversary_obs_dim, params)
    n = config.stage2.num_policies
    acfg = config.adversary_sac_resolved()
    sac = loaders._sac(acfg, env.adversary_obs_dim, float(config.stage2.kl_c))
    one = loaders._zeros_template(sac).actor_params
    template = {str(i): jax.tree.map(np.zeros_like, one) for i in range(n)}
    try:
        tree, _ = ckpt.load_checkpoint(d, template, kind=ADVERSARY_KIND, name="adversary_actors")
    except ValueError as e:
        raise ValueError(f"cannot load the adversaries of record {d}: {e}") from None
    label = config.stage2.method.upper()
    actor = loaders.LearnedActor(acfg, env.adversary_obs_dim, "adversaries", f"{label} adversaries")
    return actor, [jax.device_put(tree[str(i)]) for i in range(n)]
