"""Running the jobs of ``darl reproduce`` (planned by :mod:`darl.reproduce.jobs`): all of them
locally (:func:`run_jobs`), plan + run + report (:func:`reproduce`).

One job is run by :func:`darl.reproduce.onejob.run_job` (given the root directory and nothing
else, so a cluster scheduler can run the same descriptions unchanged); the job directories and
the plan check are :mod:`darl.reproduce.jobdirs`. :func:`run_jobs` is the local sequential
runner (with :mod:`darl.reproduce.batch` for seeds trained together),
:func:`darl.reproduce.ray_executor.run_jobs_ray` the Ray one.

Resume and failures: a finished job writes ``done.json`` into its directory (with a hash of its
inputs) and is skipped afterwards; a job whose inputs changed (:mod:`darl.reproduce.jobs`:
``config_sha``, ``upstream``) runs again; a killed training job resumes from its checkpoint
through the trainers' ``resume``; a directory holding a job made from other inputs is refused.
A job that raises is recorded as failed (message, and the traceback in
``logs/<id>.traceback.txt``); its dependents are skipped; every other job still runs and every
finished result is kept. ``status.json`` in the root records the state of every job; the report
is written at the end.
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from darl.files import atomic_write_text
from darl.reproduce import batch as seed_batch
from darl.reproduce.jobdirs import check_conflict, check_plan, failed_entry, is_done, write_status
from darl.reproduce.jobs import (
    EVAL_SEED_BASE,
    EvalSizes,
    Job,
    eval_sizes,
    parse_methods,
    plan_jobs,
    validation_ids,
)
from darl.reproduce.onejob import run_job

__all__ = [
    "Reproduction",
    "failed_jobs",
    "plan_jobs",
    "reproduce",
    "run_job",
    "run_jobs",
    "summary_text",
]

# --------------------------------------------------------------------------------------
# the local runner


def run_jobs(
    jobs: Sequence[Job],
    root: str | Path,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
    status_file: bool = True,
    batch_seeds: bool = False,
    on_finished: Callable[[Job], None] | None = None,
) -> dict[str, dict]:
    """Run ``jobs`` (in order; dependencies first) into ``root``; return their status.
    ``on_finished(job)`` is called after each job that ran here finished (not for the seed
    batches); :func:`reproduce` writes the job's record with it.

    ``batch_seeds``: a training job's siblings of the other seeds that are ready train with
    it as one batched run (:mod:`darl.reproduce.batch`).

    Status per job id: ``{"state": s, ...}`` with ``s`` one of ``done`` (finished earlier,
    skipped), ``ran`` (finished now, with ``wall_s``), ``failed`` (``error``: the message,
    ``traceback``: the file under ``root/logs``), ``skipped`` (``reason``: the dependency that
    failed or was skipped), ``not_selected`` (outside ``only``) and ``blocked`` (selected with
    ``only`` but a dependency is not done). With ``status_file``, ``status.json`` in ``root``
    is rewritten after every job (jobs run one by one elsewhere, e.g. ``--job`` on a cluster,
    leave it alone: their ``done.json`` markers are the record).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    check_plan(jobs, root, only)
    status: dict[str, dict] = {}
    n_todo = sum(1 for j in jobs if not is_done(j, root) and (only is None or j.id in only))
    n_started = 0
    groups = seed_batch.siblings(list(jobs)) if batch_seeds else {}

    def ready(k: Job) -> bool:
        deps_ok = all(status.get(d, {}).get("state") in ("done", "ran") for d in k.deps)
        chosen = only is None or k.id in only
        return k.id not in status and chosen and deps_ok and not is_done(k, root)

    for j in jobs:
        if j.id in status:  # trained with a batch of seeds
            continue
        group = [k for k in groups.get(j.id, []) if ready(k)]
        if j in group and seed_batch.batchable(group, root):
            n_started += len(group)
            together = " + ".join(k.id for k in group)
            log(f"[run ] {together} together ({n_started} of {n_todo} to run)")
            seed_batch.run_batched(group, root, status, log)
            if status_file:
                write_status(root, status)
            continue
        if is_done(j, root):
            status[j.id] = {"state": "done", "kind": j.kind, "out": j.out}
            continue
        if only is not None and j.id not in only:
            status[j.id] = {"state": "not_selected", "kind": j.kind, "out": j.out}
            continue
        bad = [d for d in j.deps if status.get(d, {}).get("state") not in ("done", "ran")]
        if bad:
            d = bad[0]
            st = status.get(d, {}).get("state", "unknown")
            state = (
                "blocked" if st in ("not_selected", "blocked") and only is not None else "skipped"
            )
            status[j.id] = {
                "state": state,
                "kind": j.kind,
                "out": j.out,
                "reason": f"dependency {d} {st}",
            }
            log(f"[skip] {j.id}: dependency {d} {st}")
            if status_file:
                write_status(root, status)
            continue
        n_started += 1
        log(f"[run ] {j.id} ({n_started} of {n_todo} to run)")
        t0 = time.perf_counter()
        try:
            done = run_job(j, root)
        except Exception as e:  # one job's failure must not lose the others' results
            msg = f"{type(e).__name__}: {e}"
            status[j.id] = failed_entry(j, root, msg, traceback.format_exc(), t0)
            log(f"[FAIL] {j.id}: {msg} (traceback: {root / status[j.id]['traceback']})")
        else:
            status[j.id] = {"state": "ran", "kind": j.kind, "out": j.out, "wall_s": done["wall_s"]}
            log(f"[done] {j.id} in {done['wall_s']:.1f} s")
            if on_finished is not None:
                on_finished(j)
        if status_file:
            write_status(root, status)
    if status_file:
        write_status(root, status)
    return status


def failed_jobs(status: dict[str, dict]) -> dict[str, dict]:
    """The jobs that failed or were skipped because of a failure."""
    return {k: v for k, v in status.items() if v["state"] in ("failed", "skipped")}


def summary_text(status: dict[str, dict]) -> str:
    """A short human summary: counts per state, then every failed / skipped job and why."""
    counts: dict[str, int] = {}
    for v in status.values():
        counts[v["state"]] = counts.get(v["state"], 0) + 1
    lines = ["jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))]
    for k, v in status.items():
        if v["state"] == "failed":
            lines.append(f"FAILED  {k}: {v['error']} (traceback: {v['traceback']})")
    for k, v in status.items():
        if v["state"] in ("skipped", "blocked"):
            lines.append(f"{v['state'].upper():7s} {k}: {v['reason']}")
    return "\n".join(lines)


def _batch(batch_seeds: bool | None) -> bool:
    """``batch_seeds`` of :func:`reproduce`, ``None`` resolved: on off the CPU."""
    if batch_seeds is not None:
        return bool(batch_seeds)
    import jax

    return jax.default_backend() != "cpu"


RAY_DEFAULTS = (None, None, 1, 0, None)
"""``ray_address``, ``max_concurrent``, ``cpus_per_job``, ``gpus_per_job``, ``max_retries`` of
:func:`reproduce` unset (the only values the local executor takes)."""


@dataclass
class Reproduction:
    """Result of :func:`reproduce`: the jobs, their status, the report dir and the exit code
    (0 when every selected job is done, 1 otherwise)."""

    root: Path
    jobs: list[Job]
    status: dict[str, dict]
    report_dir: Path | None
    exit_code: int
    wall_s: float = 0.0
    report_error: str | None = None


def reproduce(
    out: str | Path,
    preset: str = "quick",
    seeds: int = 1,
    overrides: Sequence[str] = (),
    methods: str | Sequence[str] | None = None,
    sizes: EvalSizes | None = None,
    only: Sequence[str] | None = None,
    report: bool = True,
    progress: bool = False,
    log: Callable[[str], None] = print,
    executor: str = "local",
    ray_address: str | None = None,
    max_concurrent: int | None = None,
    cpus_per_job: int = 1,
    gpus_per_job: float = 0,
    batch_seeds: bool | None = None,
    max_retries: int | None = None,
    records: str | Path | None = None,
    validation_only: bool = False,
) -> Reproduction:
    """Plan, run (skipping finished jobs) and report a reproduction into ``out``.

    The evaluation sizes are ``sizes``, one :class:`~darl.reproduce.jobs.EvalSizes` built
    with :func:`~darl.reproduce.jobs.eval_sizes` (``darl reproduce`` builds it once from its
    options) or, without it, the preset's ``[eval]`` with the overrides applied.

    Writes ``plan.json`` (every job description), ``status.json``, the job directories
    ``seed<s>/...`` and, with ``report``, the report in ``out/report``
    (:func:`darl.reproduce.report.write_report`; written even when jobs failed, from the
    results that exist). ``only``: run just these job ids (their dependencies must be done).
    ``validation_only``: run every job but the test (:func:`~darl.reproduce.jobs.is_test`);
    excludes ``only``.
    ``records``: a records directory (:mod:`darl.reproduce.records`): a job whose record is
    there with the same inputs is copied into ``out`` and counts as done (a fresh clone writes
    the report from the committed records without training), and every job that finishes
    leaves its record there.
    Raises ``ValueError`` for an unknown preset or method or a bad override before any job runs.
    ``batch_seeds`` (local executor): the seeds of each training job train together in one
    program (:mod:`darl.reproduce.batch`); ``False``: one seed after the other; ``None``
    (auto): batched when JAX runs on an accelerator, not on a CPU, where the learners are
    already compute-bound and batching measured no faster (``docs/benchmarks.md``, "Seeds
    as a batch axis").

    ``executor``: ``"local"`` (:func:`run_jobs`, one job after the other in this process) or
    ``"ray"`` (:func:`darl.reproduce.ray_executor.run_jobs_ray`: one Ray task per job, on a
    local Ray instance or, with ``ray_address`` ``"auto"`` / ``"HOST:PORT"``, a cluster whose
    workers share ``out``; at most ``max_concurrent`` at once, each with ``cpus_per_job``
    CPUs and ``gpus_per_job`` GPUs; a job whose worker died is rerun up to ``max_retries``
    times, None: :data:`~darl.reproduce.ray_executor.MAX_RETRIES`). The Ray options are
    ``ValueError`` with ``"local"``;
    without Ray installed, ``"ray"`` raises
    :class:`~darl.reproduce.ray_executor.RayNotInstalled` before anything is written.
    """
    t0 = time.perf_counter()
    ray_options = {
        "address": ray_address,
        "max_concurrent": max_concurrent,
        "cpus_per_job": cpus_per_job,
        "gpus_per_job": gpus_per_job,
        "max_retries": max_retries,
    }
    ray_options["max_retries"] = _check_executor(executor, **ray_options)
    root = Path(out)
    if sizes is None:
        sizes = eval_sizes(preset, overrides=overrides)
    jobs = plan_jobs(preset, seeds, overrides, methods, sizes, progress)
    if validation_only:
        if only is not None:
            raise ValueError("validation_only and only exclude each other")
        only = validation_ids(jobs)
    for j in jobs:  # refuse before plan.json is rewritten: the root keeps its own plan
        check_conflict(j, root)
    root.mkdir(parents=True, exist_ok=True)
    plan = _write_plan(root, jobs, only, preset, seeds, overrides, methods, sizes)
    on_finished = None if records is None else _restore_records(jobs, root, records, log)
    if executor == "ray":
        status = _run_on_ray(jobs, root, only, log, ray_options)
    else:
        status = run_jobs(
            jobs,
            root,
            only=only,
            log=log,
            status_file=only is None,
            batch_seeds=_batch(batch_seeds),
            on_finished=on_finished,
        )
    if records is not None:  # the jobs that finished in seed batches, on Ray, or earlier
        from darl.reproduce import records as rec

        made = rec.write_all(jobs, root, records)
        if made:
            log(f"[rec ] wrote {len(made)} record(s) into {records}")
    report_dir, report_error = _report(root, plan, status, log) if report else (None, None)
    selected = [k for k, v in status.items() if v["state"] != "not_selected"]
    ok = all(status[k]["state"] in ("done", "ran") for k in selected) and report_error is None
    return Reproduction(
        root, jobs, status, report_dir, 0 if ok else 1, time.perf_counter() - t0, report_error
    )


def _check_executor(
    executor: str,
    address: str | None,
    max_concurrent: int | None,
    cpus_per_job: int,
    gpus_per_job: float,
    max_retries: int | None,
) -> int | None:
    """Check the executor and its options (``ValueError``; ``RayNotInstalled`` for ``"ray"``
    without Ray); return ``max_retries``, resolved to the Ray default when unset."""
    if executor not in ("local", "ray"):
        raise ValueError(f"executor must be one of local, ray; got {executor!r}")
    if executor == "ray":
        from darl.reproduce import ray_executor

        if max_retries is None:
            max_retries = ray_executor.MAX_RETRIES
        ray_executor.check_options(address, max_concurrent, cpus_per_job, gpus_per_job, max_retries)
        ray_executor.require_ray()
    elif (address, max_concurrent, cpus_per_job, gpus_per_job, max_retries) != RAY_DEFAULTS:
        raise ValueError(
            "ray_address, max_concurrent, cpus_per_job, gpus_per_job and max_retries apply "
            "only with executor='ray'"
        )
    return max_retries


def _restore_records(
    jobs: list[Job], root: Path, records: str | Path, log
) -> Callable[[Job], None]:
    """Copy the jobs whose records are in ``records`` into ``root``; return the callback that
    writes a finished job's record there."""
    from darl.reproduce import records as rec

    held: list[str] = []
    got = rec.restore(jobs, records, root, held=held)
    if got:
        log(f"[rec ] {len(got)} job(s) done from the records in {records}")
    if held:
        log(
            f"[rec ] {len(held)} record(s) not used: their seed's training is not complete in "
            "the records (a Stage II run starts from Stage I's whole learner), so it runs again"
        )

    def on_finished(job):
        rec.write(job, root, records)

    return on_finished


def _write_plan(root: Path, jobs, only, preset, seeds, overrides, methods, sizes) -> dict:
    """The plan (inputs and every job description), written to ``root/plan.json`` unless
    ``only`` runs some jobs of a root that has one."""
    plan = {
        "preset": str(preset),
        "seeds": seeds,
        "overrides": list(overrides),
        "methods": list(parse_methods(methods)),
        "sizes": dataclasses.asdict(sizes),
        "eval_seed_base": EVAL_SEED_BASE,
        "jobs": [j.to_dict() for j in jobs],
    }
    if only is None or not (root / "plan.json").exists():
        atomic_write_text(root / "plan.json", json.dumps(plan, indent=1))
    return plan


def _run_on_ray(jobs, root: Path, only, log, ray_options: dict) -> dict[str, dict]:
    """Run the jobs with :func:`darl.reproduce.ray_executor.run_jobs_ray`; their status."""
    from darl.reproduce import ray_executor

    return ray_executor.run_jobs_ray(
        jobs, root, only=only, log=log, status_file=only is None, **ray_options
    )


def _report(root: Path, plan: dict, status: dict[str, dict], log) -> tuple[Path | None, str | None]:
    """Write the report; ``(report_dir, None)``, or ``(None, error)`` with the traceback in
    ``root/logs/report.traceback.txt`` when it fails (the job results are kept)."""
    from darl.reproduce.report import write_report

    try:
        return write_report(root, plan, status), None
    except Exception as e:  # keep the job results; say why the report is missing
        report_error = f"{type(e).__name__}: {e}"
        tb = root / "logs" / "report.traceback.txt"
        atomic_write_text(tb, traceback.format_exc())
        log(f"[FAIL] report: {report_error} (traceback: {tb})")
        return None, report_error
