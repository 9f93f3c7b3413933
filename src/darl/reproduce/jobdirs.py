"""The job directories of a reproduction and the plan check: what every executor of the jobs
(the local runner :mod:`darl.reproduce.runner`, the seed batches :mod:`darl.reproduce.batch`,
the Ray tasks :mod:`darl.reproduce.ray_executor`) and one job (:mod:`darl.reproduce.onejob`)
share.

A job's directory is ``root / job.out``: its ``job.json`` (the description, written by
:func:`open_job_dir` after :func:`check_conflict`), its outputs and, once finished, its
``done.json`` (:func:`write_done`, with the inputs hash that :func:`is_done` checks). The root
holds ``status.json`` (:func:`write_status`) and the tracebacks of failed jobs under
``logs/`` (:func:`failed_entry`).

This module imports no other executor module of :mod:`darl.reproduce` (only
:mod:`darl.reproduce.jobs`), so they all import it and none imports another back.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from darl.files import atomic_write_text
from darl.reproduce.jobs import Job


def job_config(inputs: dict):
    """The run config of a job's ``inputs`` (its preset and overrides)."""
    from darl.runfmt.config import load_config

    return load_config(inputs["preset"], inputs["overrides"])


def training_resumes(out: Path) -> bool:
    """Whether the training job directory ``out`` holds a checkpoint to resume; without one
    (killed before its first checkpoint) everything but ``job.json`` is removed."""
    from darl.runfmt import checkpoint as ckpt

    if ckpt.exists(out) or ckpt.exists(out, "checkpoint.prev"):
        return True
    if out.exists():
        for p in out.iterdir():
            if p.name != "job.json":
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    return False


def train_summary(result: dict, resume: bool) -> dict:
    """A training run's summary for ``done.json``: JSON-able, without its state."""
    summary = {k: v for k, v in result.items() if k != "final_state"}
    summary["resumed"] = bool(resume)
    return json.loads(json.dumps(summary, default=float))


def is_done(job: Job, root: str | Path) -> bool:
    """Whether ``job`` finished earlier (``done.json`` with the same inputs hash)."""
    p = Path(root) / job.out / "done.json"
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("inputs_sha") == job.inputs_sha
    except (OSError, ValueError):
        return False


def job_states(root: str | Path, plan: dict, status: dict | None = None) -> dict:
    """``{job id: entry}`` for every job of ``plan`` (the ``plan.json`` dict), read from the
    job directories: ``{"state": "done"}`` where a matching ``done.json`` says so (``"ran"``
    kept when ``status`` has it), else the job's ``status.json`` entry if there is one, else
    ``{"state": "not run"}``. The markers are the record: ``darl reproduce --job ID`` finishes
    jobs without writing ``status.json``, and a status written earlier can be stale."""
    status = status or {}
    out = {}
    for d in plan.get("jobs", []):
        job = Job.from_dict(d)
        old = status.get(job.id, {})
        if is_done(job, root):
            out[job.id] = old if old.get("state") == "ran" else {"state": "done"}
        elif old.get("state") not in (None, "done", "ran"):
            out[job.id] = old  # failed or skipped: the status says why
        else:
            out[job.id] = {"state": "not run"}
    return out


def check_conflict(job: Job, root: str | Path) -> None:
    """Raise ``ValueError`` when ``job``'s directory holds a job made from other inputs."""
    p = Path(root) / job.out / "job.json"
    if not p.is_file():
        return
    try:
        old = Job.from_dict(json.loads(p.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return  # unreadable description: it is rewritten when the job runs
    if old.inputs_sha != job.inputs_sha:
        diff = sorted(
            k for k in set(old.inputs) | set(job.inputs) if old.inputs.get(k) != job.inputs.get(k)
        )
        raise ValueError(
            f"{p.parent} holds job {old.id!r} made from other inputs (differing: {diff}); "
            "use another --out or delete that directory"
        )


def open_job_dir(job: Job, root: Path) -> Path:
    """``job``'s directory, created, with its ``job.json`` (after :func:`check_conflict`)."""
    check_conflict(job, root)
    out = root / job.out
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "job.json", json.dumps(job.to_dict(), indent=1))
    return out


def write_done(job: Job, out: Path, wall_s: float, summary: dict, **extra) -> dict:
    """Write and return ``job``'s ``done.json`` (its inputs hash marks it finished)."""
    done = {
        "id": job.id,
        "inputs_sha": job.inputs_sha,
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": wall_s,
        **extra,
        "summary": summary,
    }
    atomic_write_text(out / "done.json", json.dumps(done, indent=1))
    return done


def log_name(job_id: str) -> str:
    """The file name stem of a job's files under ``root/logs``."""
    return job_id.replace("/", "__")


def write_status(root: Path, status: dict[str, dict]) -> None:
    """(Re)write ``root/status.json``."""
    atomic_write_text(root / "status.json", json.dumps(status, indent=1))


def check_plan(jobs: Sequence[Job], root: Path, only: Sequence[str] | None) -> None:
    """Refuse a plan before any job runs (``ValueError``): a dependency on an unknown job, a
    job directory holding other inputs (:func:`check_conflict`), an unknown ``only`` id."""
    by_id = {j.id: j for j in jobs}
    for j in jobs:
        for d in j.deps:
            if d not in by_id:
                raise ValueError(f"job {j.id!r} depends on unknown job {d!r}")
        check_conflict(j, root)
    if only is not None:
        unknown = sorted(set(only) - set(by_id))
        if unknown:
            raise ValueError(f"unknown job id(s) {unknown}; `darl reproduce --list` lists them")


def failed_entry(job: Job, root: Path, msg: str, trace: str, t0: float) -> dict:
    """The status entry of a job that raised (``msg``: ``"ExcType: message"``), its traceback
    ``trace`` written to ``root/logs/<id>.traceback.txt``; ``t0``: its start time."""
    tb = root / "logs" / f"{log_name(job.id)}.traceback.txt"
    atomic_write_text(tb, trace)
    return {
        "state": "failed",
        "kind": job.kind,
        "out": job.out,
        "error": msg,
        "traceback": str(tb.relative_to(root)),
        "wall_s": time.perf_counter() - t0,
    }
