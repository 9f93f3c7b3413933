"""Running one job of ``darl reproduce`` (:func:`run_job`) and what each job kind does
(:data:`RUNNERS`): train Stage I or Stage II, evaluate an evader against adversaries, cross-play.

:func:`run_job` runs one job given the root directory and nothing else, so a cluster scheduler
can run the same descriptions unchanged (one process per job, dependencies as scheduler
dependencies): the local runner (:func:`darl.reproduce.runner.run_jobs`) and the Ray tasks
(:mod:`darl.reproduce.ray_executor`) both call it. Evaluations go through
:func:`darl.evaluate.engine.evaluate_players` (the test protocol of docs/spec.md §5). A killed
training job resumes from its checkpoint through the trainers' ``resume``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.files import atomic_write_text
from darl.reproduce.jobdirs import (
    job_config,
    open_job_dir,
    train_summary,
    training_resumes,
    write_done,
)
from darl.reproduce.jobs import KINDS, Job


def _train(job: Job, root: Path) -> dict:
    out = root / job.out
    resume = training_resumes(out)
    config = job_config(job.inputs)
    if job.kind == "stage1":
        result = train_stage1(config, out, resume=resume)
    else:
        result = train_stage2(
            config, out, evader_dir=root / job.inputs["evader_dir"], resume=resume
        )
    return train_summary(result, resume)


def train_stage1(config, out, resume=False):
    """Indirection to :func:`darl.train.stage1.train_stage1` (patchable)."""
    from darl.train.stage1 import train_stage1 as f

    return f(config, out, resume=resume)


def train_stage2(config, out, evader_dir=None, resume=False):
    """Indirection to :func:`darl.train.stage2.train_stage2` (patchable)."""
    from darl.train.stage2 import train_stage2 as f

    return f(config, out, evader_dir=evader_dir, resume=resume)


def _evader_player(spec: str, root: Path, params, actions: str = "sample") -> Player:
    from darl.evaluate import loaders, players

    if spec == "evade":
        return Player(FixedPolicy(players.resolve_evader("evade", params)), None, "EVADE")
    actor, p = loaders.load_evader_actor(root / spec, params, actions)
    return Player(actor, p, actor.name)


def _actions(inp: dict) -> str:
    """How the job's learned evader acts (jobs planned before the option: the mean)."""
    return inp.get("evader_actions", "mean")


def _eval(job: Job, root: Path) -> dict:
    from darl.evaluate import players

    inp = job.inputs
    params = job_config(inp).stage2_test_env()
    evader = _evader_player(inp["evader"], root, params, _actions(inp))
    adv = players.resolve_adversaries(inp["adversaries"], params, inp.get("controller"))
    experts = Player(FixedPolicy(adv))
    r = evaluate_players(
        evader,
        experts,
        params,
        inp["episodes"],
        inp["eval_seed"],
        inp["batch"],
        name=f"{inp['method']} vs {inp['adversaries']}",
    )
    r |= {"method": inp["method"], "evader": inp["method"], "adversaries": inp["adversaries"]}
    r["evader_actions"] = "-" if inp["evader"] == "evade" else _actions(inp)
    r["training_seed"] = inp["seed"]
    r |= players.adversary_controller(inp["adversaries"], inp.get("controller")) or {}
    if inp.get("steady_window"):  # the kept score: the mean of the run's last snapshots
        from darl.evaluate.steady import mean_last

        r["steady"] = mean_last(
            root / inp["evader"],
            experts,
            params,
            inp["episodes"],
            inp["eval_seed"],
            inp["batch"],
            inp["steady_window"],
            _actions(inp),
        )
    atomic_write_text(root / job.out / "result.json", json.dumps(r, indent=1))
    out = {k: r[k]["rate"] for k in ("failure", "partial", "success")}
    return out | ({"steady_success": r["steady"]["mean"]} if "steady" in r else {})


def _crossplay(job: Job, root: Path) -> dict:
    from darl.evaluate import loaders

    inp = job.inputs
    params = job_config(inp).stage2_test_env()
    evader = _evader_player(inp["evader_dir"], root, params, _actions(inp))
    actor, plist = loaders.load_adversary_actors(root / inp["adversary_dir"], params)
    results = []
    for i, p in enumerate(plist):
        label = f"{inp['adversary_method']}/{i}"
        r = evaluate_players(
            evader,
            Player(actor, p, label),
            params,
            inp["episodes"],
            inp["eval_seed"],
            inp["batch"],
            name=f"{inp['evader_method']} vs {label}",
        )
        r |= {"evader": inp["evader_method"], "adversaries": label, "policy_index": i}
        r["evader_actions"] = _actions(inp)
        results.append(r)
    out = {
        "evader": inp["evader_method"],
        "adversary_method": inp["adversary_method"],
        "training_seed": inp["seed"],
        "results": results,
    }
    atomic_write_text(root / job.out / "result.json", json.dumps(out, indent=1))
    return {r["adversaries"]: r["success"]["rate"] for r in results}


RUNNERS: dict[str, Callable[[Job, Path], dict]] = {
    "stage1": _train,
    "stage2": _train,
    "eval": _eval,
    "crossplay": _crossplay,
    "sensitivity": _eval,
}


def run_job(job: Job, root: str | Path) -> dict:
    """Run one job (its dependencies must be done) and write its ``done.json``.

    Returns the job's small JSON-able summary. Raises whatever the job raises; a partial
    training run is kept so that running the job again resumes it.
    """
    root = Path(root)
    if job.kind not in RUNNERS:
        raise ValueError(f"unknown job kind {job.kind!r}; allowed: {', '.join(KINDS)}")
    out = open_job_dir(job, root)
    t0 = time.perf_counter()
    summary = RUNNERS[job.kind](job, root)
    return write_done(job, out, time.perf_counter() - t0, summary)
