"""Training a reproduction's seeds together: the ``stage1/seed<s>`` jobs of every seed (and
the ``stage2/<m>/seed<s>`` jobs of each method) as one batched run (:mod:`darl.train.seeds`).

The plan is unchanged: one job per seed, listable and runnable one by one (``--job``), each
with its own directory, ``job.json`` and ``done.json``. Only the local runner
(:func:`darl.reproduce.runner.run_jobs` with ``batch_seeds``) groups them: when it reaches a
training job, its siblings (same kind, method, preset and overrides but ``run.seed``) that are
not done, selected, have their dependencies done and stand at the same point (none started,
or all checkpointed at the same step) train with it in one program, each into its own job
directory, each resuming from its own checkpoint. Anything else (one sibling left, uneven
checkpoints, configs that differ in more than the seed) runs one job at a time as before.
A batched run that fails fails every job of the group (same error, one traceback each).
The job directories are handled as for one job (:mod:`darl.reproduce.jobdirs`).
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from darl.reproduce.jobdirs import (
    failed_entry,
    job_config,
    open_job_dir,
    train_summary,
    training_resumes,
    write_done,
)
from darl.reproduce.jobs import Job

TRAINING = ("stage1", "stage2")


def group_key(job: Job) -> str | None:
    """What a training job shares with the same job of the other seeds (``None``: not a
    training job)."""
    if job.kind not in TRAINING:
        return None
    inp = job.inputs
    ov = [o for o in inp["overrides"] if not str(o).replace(" ", "").startswith("run.seed=")]
    return json.dumps([job.kind, inp["preset"], inp.get("method"), ov])


def siblings(jobs: list[Job]) -> dict[str, list[Job]]:
    """Training job id -> every training job of its group (itself included), in plan order."""
    by_key: dict[str, list[Job]] = {}
    for j in jobs:
        k = group_key(j)
        if k is not None:
            by_key.setdefault(k, []).append(j)
    return {j.id: group for group in by_key.values() for j in group}


def _checkpoint_step(out: Path) -> int | None | str:
    """The step of ``out``'s training checkpoint, ``None`` without one, ``"?"`` unreadable."""
    from darl.runfmt import checkpoint as ckpt

    for name in ("checkpoint", "checkpoint.prev"):
        if ckpt.exists(out, name):
            try:
                return int(ckpt.read_metadata(out, name)["step"])
            except (OSError, ValueError, KeyError):
                return "?"
    return None


def batchable(group: list[Job], root: Path) -> bool:
    """Whether ``group`` (>= 2 jobs) can train as one batched run: the same resume point and
    configs that differ only in the seed."""
    if len(group) < 2:
        return False
    steps = {_checkpoint_step(root / j.out) for j in group}
    if len(steps) != 1 or "?" in steps:
        return False
    base = job_config(group[0].inputs)
    return all(job_config(j.inputs) == base.for_seed(j.inputs["seed"]) for j in group)


def run_group(group: list[Job], root: Path) -> dict[str, dict]:
    """Train the jobs of ``group`` together (see :func:`batchable`) and write every job's
    ``done.json``; returns ``{id: done}``. Raises what the training raises (partial runs are
    kept: running the jobs again resumes them, together or one by one)."""
    outs = [open_job_dir(j, root) for j in group]
    resume = all([training_resumes(out) for out in outs])  # batchable: all or none
    base = job_config(group[0].inputs)
    seeds = tuple(j.inputs["seed"] for j in group)
    config = dataclasses.replace(base, run=dataclasses.replace(base.run, seeds=seeds))
    t0 = time.perf_counter()
    if group[0].kind == "stage1":
        from darl.train.stage1 import train_stage1

        result = train_stage1(config, None, resume=resume, seed_dirs=outs)
    else:
        from darl.train.stage2 import train_stage2

        evaders = [root / j.inputs["evader_dir"] for j in group]
        result = train_stage2(config, None, resume=resume, seed_dirs=outs, seed_evaders=evaders)
    wall = time.perf_counter() - t0
    ids = [j.id for j in group]
    return {
        j.id: write_done(j, out, wall, train_summary(run, resume), batched_with=ids)
        for j, out, run in zip(group, outs, result["runs"], strict=True)
    }


def run_batched(group: list[Job], root: Path, status: dict, log: Callable[[str], None]) -> None:
    """Run ``group`` with :func:`run_group` and record every job's entry in ``status``:
    ``ran`` (with ``batched_with``) or, when the batched run raises, ``failed`` with the
    error and one traceback file per job (``root/logs``), as the local runner records a job."""
    ids = [k.id for k in group]
    t0 = time.perf_counter()
    try:
        dones = run_group(group, root)
    except Exception as e:  # every job of the batch failed; the runner goes on
        msg = f"{type(e).__name__}: {e}"
        text = traceback.format_exc()
        for k in group:
            status[k.id] = failed_entry(k, root, msg, text, t0)
        log(f"[FAIL] {' + '.join(ids)}: {msg}")
        return
    for k in group:
        status[k.id] = {
            "state": "ran",
            "kind": k.kind,
            "out": k.out,
            "wall_s": dones[k.id]["wall_s"],
            "batched_with": ids,
        }
    log(f"[done] {' + '.join(ids)} in {time.perf_counter() - t0:.1f} s")
