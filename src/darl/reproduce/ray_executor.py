"""Running the jobs of ``darl reproduce`` on Ray (``--executor ray``): one Ray task per job.

:func:`run_jobs_ray` is the Ray counterpart of :func:`darl.reproduce.runner.run_jobs`: the same
jobs, the same status (states ``done`` / ``ran`` / ``failed`` / ``skipped`` /
``not_selected`` / ``blocked``, the same keys), the same ``status.json`` rewritten as each job
finishes and the same resume (finished jobs are skipped through their ``done.json``; a
killed training job resumes from its checkpoint inside :func:`~darl.reproduce.onejob.run_job`).
The driver schedules: a job is submitted as soon as every job it depends on has finished
successfully, at most ``max_concurrent`` at a time; each task calls
:func:`~darl.reproduce.onejob.run_job` with the job's JSON description and the root, and
nothing else. A job that raises is recorded as failed (``"ExcType: message"`` of the original
exception, the traceback in ``root/logs/<id>.traceback.txt``); its dependents are skipped and
every other job still runs.

Worker deaths: Ray reruns a task whose worker process died (killed, out of memory, its node
lost) up to ``max_retries`` times (default :data:`MAX_RETRIES`); the rerun of a training job
resumes from the job's last checkpoint, so it ends as an uninterrupted run would. Each start
of a job's task appends a line to ``root/logs/<id>.attempts.jsonl`` (:func:`record_attempt`:
this run's id, the attempt number, pid, host, the step of the checkpoint it found); the
driver logs a rerun (``[rerun]``) and puts the job's ``attempts`` (its starts in this run)
into its status entry. A job whose worker died more often than allowed is failed with
``"worker died (WorkerCrashedError) after N attempts ..."``; its dependents are skipped, as
for any failure.

Where things live:

* The run root must be on storage every worker reads and writes (a shared file system such
  as NFS, mounted at the same path on every node): tasks get its absolute path, read their
  inputs from it and write their outputs there. The driver writes ``plan.json``,
  ``status.json`` and the report into it.
* ``darl`` (and its JAX) must be installed on every node; Ray workers are fresh Python
  processes (never forks of the driver), so JAX being initialised in the driver does not
  matter.
* Each task asks for ``cpus_per_job`` CPUs and ``gpus_per_job`` GPUs. With ``gpus_per_job``
  0 (the default) the worker runs JAX on the CPU (``JAX_PLATFORMS=cpu``), even on a GPU node;
  with ``gpus_per_job > 0`` Ray sets the worker's ``CUDA_VISIBLE_DEVICES`` to the GPU(s) it
  assigned, so JAX (a CUDA build on the workers) sees those and no other; a fraction (e.g.
  0.5: two jobs per GPU) also turns off JAX's preallocation of most of the GPU's memory.

``address=None`` starts a private Ray instance on this machine (loopback only, no dashboard;
it uses every CPU and GPU Ray detects) and shuts it down afterwards; ``"auto"`` or
``"HOST:PORT"`` connects to a running cluster (``ray start --head``), which is left running.
When Ray is already initialised in this process, that instance is used as it is.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import traceback
import uuid
import warnings
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

from darl.files import atomic_write_text
from darl.reproduce.jobdirs import check_plan, is_done, log_name, write_status
from darl.reproduce.jobs import Job
from darl.reproduce.onejob import run_job

RAY_MISSING = "--executor ray needs Ray: pip install 'darl[cluster]'"
MAX_RETRIES = 3
"""Ray reruns a task whose worker died (killed, node lost) this many times by default
(``max_retries``); a training job resumes from its last checkpoint. A job that raises is not
retried."""
WORKER_DEATHS = ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError", "LocalRayletDiedError")
"""The ``ray.exceptions`` of a task whose worker process died (the ones Ray reruns)."""


OK = ("done", "ran")


class RayNotInstalled(RuntimeError):
    """Ray is not importable (the ``cluster`` extra is not installed)."""


def require_ray():
    """The ``ray`` module; :class:`RayNotInstalled` naming the extra when it is missing."""
    try:
        import ray
    except ImportError as e:
        raise RayNotInstalled(RAY_MISSING) from e
    return ray


def check_options(
    address: str | None = None,
    max_concurrent: int | None = None,
    cpus_per_job: int = 1,
    gpus_per_job: float = 0,
    max_retries: int = MAX_RETRIES,
) -> None:
    """Raise ``ValueError`` naming the field and the allowed values for a bad option."""

    def at_least(name, v, low=1):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")

    if address is not None and not (
        isinstance(address, str) and (address == "auto" or ":" in address)
    ):
        raise ValueError(
            f"ray_address must be 'auto', HOST:PORT or ray://HOST:PORT (or None: start a local "
            f"Ray instance), got {address!r}"
        )
    if max_concurrent is not None:
        at_least("max_concurrent", max_concurrent)
    at_least("cpus_per_job", cpus_per_job)
    at_least("max_retries", max_retries, 0)
    ok = (
        not isinstance(gpus_per_job, bool)
        and isinstance(gpus_per_job, int | float)
        and math.isfinite(gpus_per_job)
        and gpus_per_job >= 0
        and (gpus_per_job <= 1 or float(gpus_per_job).is_integer())
    )
    if not ok:
        raise ValueError(
            "gpus_per_job must be 0, a fraction in (0, 1] or a whole number of GPUs, "
            f"got {gpus_per_job!r}"
        )


def worker_env(gpus_per_job: float) -> dict[str, str]:
    """Environment variables of the job's worker (see the module docstring)."""
    if gpus_per_job == 0:
        return {"JAX_PLATFORMS": "cpu"}
    if gpus_per_job < 1:
        return {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    return {}


def attempts_file(root: Path, job_id: str) -> Path:
    """``root/logs/<id>.attempts.jsonl``: one line per start of the job's task."""
    return root / "logs" / f"{log_name(job_id)}.attempts.jsonl"


def read_attempts(root: Path, job_id: str, run_id: str | None = None) -> list[dict]:
    """The job's attempt records (of the run ``run_id`` only, when given)."""
    p = attempts_file(root, job_id)
    rows = []
    if p.is_file():
        for line in p.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:  # a line cut short by a kill
                continue
    return [r for r in rows if run_id is None or r.get("run") == run_id]


def _checkpoint_step(job: Job, root: Path) -> int | None:
    """The step of the training checkpoint in ``job``'s directory (None: none, or not a
    training job): where the job resumes from."""
    if job.kind not in ("stage1", "stage2"):
        return None
    from darl.runfmt import checkpoint as ckpt

    for name in ("checkpoint", "checkpoint.prev"):
        try:
            return int(ckpt.read_metadata(root / job.out, name)["step"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def record_attempt(job: Job, root: Path, run_id: str) -> dict:
    """Append this start of ``job``'s task (in the run ``run_id``) to its attempts file."""
    rec = {
        "run": run_id,
        "attempt": len(read_attempts(root, job.id, run_id)) + 1,
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "checkpoint_step": _checkpoint_step(job, root),
    }
    p = attempts_file(root, job.id)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "a") as f:
        f.write(json.dumps(rec) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return rec


def run_job_task(job: dict, root: str, run_id: str = "") -> dict:
    """The body of a job's Ray task: :func:`record_attempt`, then
    :func:`~darl.reproduce.onejob.run_job` of the job description ``job`` into ``root``; a job
    that raises gives ``{"ok": False, "error", "traceback"}`` (its traceback written under
    ``root/logs``) instead of a Ray error, so the original type and message are kept."""
    j = Job.from_dict(job)
    record_attempt(j, Path(root), run_id)
    t0 = time.perf_counter()
    try:
        done = run_job(j, root)
    except Exception as e:  # one job's failure must not lose the others' results
        tb = Path(root) / "logs" / f"{log_name(j.id)}.traceback.txt"
        atomic_write_text(tb, traceback.format_exc())
        return {
            "ok": False,
            "error": f"{type(e).__name__}: {e}",
            "traceback": str(tb.relative_to(root)),
            "wall_s": time.perf_counter() - t0,
        }
    return {"ok": True, "wall_s": done["wall_s"]}


def _connect(ray, address: str | None) -> bool:
    """Initialise Ray for ``address``; True when this call started the instance."""
    if ray.is_initialized():
        return False
    if address is not None:
        try:
            ray.init(address=address)
        except (ConnectionError, TimeoutError) as e:  # a usage error: say which address
            raise ValueError(f"no Ray cluster at ray_address={address!r}: {e}") from None
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # never report usage from here
    with warnings.catch_warnings():  # Ray's processes are fork + exec: JAX's warning is moot
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        ray.init(address="local", include_dashboard=False, _node_ip_address="127.0.0.1")
    return True


def _died_message(e: Exception, attempts: int, max_retries: int) -> str | None:
    """The status error of a task whose worker died (None: another Ray error)."""
    import ray.exceptions as rex

    deaths = tuple(getattr(rex, n) for n in WORKER_DEATHS if hasattr(rex, n))
    if not isinstance(e, deaths):
        return None
    s = "" if attempts == 1 else "s"
    return (
        f"worker died ({type(e).__name__}) after {attempts} attempt{s} (--max-retries "
        f"{max_retries}); rerun the command to resume it"
    )


def run_jobs_ray(
    jobs: Sequence[Job],
    root: str | Path,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
    address: str | None = None,
    max_concurrent: int | None = None,
    cpus_per_job: int = 1,
    gpus_per_job: float = 0,
    status_file: bool = True,
    max_retries: int = MAX_RETRIES,
) -> dict[str, dict]:
    """Run ``jobs`` into ``root`` as Ray tasks (dependencies first); return their status,
    as :func:`darl.reproduce.runner.run_jobs` does (same states and keys, ``status.json``
    rewritten as each job finishes when ``status_file``), plus ``attempts`` in the entry of
    each job started here. ``address``, ``max_concurrent`` (in-flight tasks; None: no limit
    beyond the cluster's resources), ``cpus_per_job``, ``gpus_per_job`` and ``max_retries``
    (reruns of a task whose worker died): see the module docstring. Raises ``ValueError`` for
    a bad option, an unknown dependency or ``only`` id, or a job directory holding other
    inputs, before any job runs; :class:`RayNotInstalled` without Ray."""
    check_options(address, max_concurrent, cpus_per_job, gpus_per_job, max_retries)
    root = Path(root).resolve()  # the tasks get the absolute path (shared storage)
    root.mkdir(parents=True, exist_ok=True)
    check_plan(jobs, root, only)
    ray = require_ray()
    sched = _Schedule(jobs, root, only, log, status_file)
    if not sched.waiting:
        if status_file:
            write_status(root, sched.status)
        return sched.status

    started = _connect(ray, address)
    task = ray.remote(run_job_task).options(
        num_cpus=cpus_per_job,
        num_gpus=gpus_per_job,
        max_retries=max_retries,
        runtime_env={"env_vars": worker_env(gpus_per_job)},
    )
    run_id = uuid.uuid4().hex  # tells this run's attempt records from earlier runs'

    def submit(j: Job):
        """Start ``j``'s Ray task; its ObjectRef."""
        return task.remote(j.to_dict(), str(root), run_id)

    try:
        while sched.waiting or sched.in_flight:
            sched.skip_or_submit(submit, max_concurrent)
            if not sched.in_flight:  # only jobs whose dependencies never finish (a cycle)
                sched.skip_cycle()
                break
            ready, _ = ray.wait(list(sched.in_flight), num_returns=1, timeout=2.0)
            sched.log_reruns(run_id)
            for ref in ready:
                j, t0 = sched.in_flight.pop(ref)
                sched.record(j.id, _finished_entry(ray, ref, j, t0, root, run_id, max_retries, log))
    finally:
        _stop(ray, sched.in_flight, started)
    status = {j.id: sched.status[j.id] for j in jobs}
    if status_file:
        write_status(root, status)
    return status


class _Schedule:
    """The driver's bookkeeping in :func:`run_jobs_ray`: every job's status, the jobs
    waiting for their dependencies and the tasks in flight."""

    def __init__(self, jobs: Sequence[Job], root: Path, only, log, status_file: bool):
        self.root, self.only, self.log, self.status_file = root, only, log, status_file
        self.by_id = {j.id: j for j in jobs}
        self.status: dict[str, dict] = {}
        self.waiting: list[Job] = []
        for j in jobs:
            if is_done(j, root):
                self.status[j.id] = {"state": "done", "kind": j.kind, "out": j.out}
            elif only is not None and j.id not in only:
                self.status[j.id] = {"state": "not_selected", "kind": j.kind, "out": j.out}
            else:
                self.waiting.append(j)
        self.n_todo, self.n_started = len(self.waiting), 0
        self.in_flight: dict = {}  # ObjectRef -> (job, start time)
        self.seen: dict[str, int] = {}  # job id -> attempts seen so far

    def record(self, job_id: str, entry: dict) -> None:
        """Set a job's status entry; rewrite ``status.json`` (plan order) with ``status_file``."""
        self.status[job_id] = entry
        if self.status_file:
            write_status(self.root, {k: self.status[k] for k in self.by_id if k in self.status})

    def skip_or_submit(self, submit, max_concurrent: int | None) -> None:
        """Skip the waiting jobs whose dependencies failed, submit those whose dependencies
        are done (plan order, at most ``max_concurrent`` in flight), until nothing changes."""
        status, waiting, in_flight = self.status, self.waiting, self.in_flight
        changed = True
        while changed:  # skip what cannot run, submit what can (plan order)
            changed = False
            for j in list(waiting):
                states = [status.get(d, {}).get("state") for d in j.deps]
                if None in states:  # a dependency is still waiting or running
                    continue
                bad = [d for d, s in zip(j.deps, states, strict=True) if s not in OK]
                if bad:  # the first one, as the local runner names it
                    d, st = bad[0], status[bad[0]]["state"]
                    blocked = st in ("not_selected", "blocked") and self.only is not None
                    waiting.remove(j)
                    changed = True
                    self.log(f"[skip] {j.id}: dependency {d} {st}")
                    self.record(
                        j.id,
                        {
                            "state": "blocked" if blocked else "skipped",
                            "kind": j.kind,
                            "out": j.out,
                            "reason": f"dependency {d} {st}",
                        },
                    )
                elif max_concurrent is None or len(in_flight) < max_concurrent:
                    waiting.remove(j)
                    self.n_started += 1
                    self.log(f"[run ] {j.id} ({self.n_started} of {self.n_todo} to run, on Ray)")
                    ref = submit(j)
                    in_flight[ref] = (j, time.perf_counter())

    def skip_cycle(self) -> None:
        """Skip every waiting job: nothing is in flight, so their dependencies never finish."""
        for j in self.waiting:
            self.log(f"[skip] {j.id}: dependency cycle")
            entry = {"state": "skipped", "kind": j.kind, "out": j.out}
            self.record(j.id, entry | {"reason": "dependency cycle in the plan"})

    def log_reruns(self, run_id: str) -> None:
        """Say when Ray reran a job in flight whose worker died (a new attempt record)."""
        for j, _t in self.in_flight.values():
            n = len(read_attempts(self.root, j.id, run_id))
            if n > self.seen.get(j.id, 1):
                self.log(f"[rerun] {j.id}: attempt {n} (its worker died; Ray reran it)")
                self.seen[j.id] = n


def _finished_entry(ray, ref, j: Job, t0: float, root: Path, run_id, max_retries, log) -> dict:
    """The status entry of a finished task: ``ran``, or ``failed`` with the error (the job's
    own, or the worker's death) and the traceback file; with the attempts of this run."""
    attempts = len(read_attempts(root, j.id, run_id))
    try:
        r = ray.get(ref)
    except Exception as e:  # the task itself died (worker lost, cancelled)
        tb = root / "logs" / f"{log_name(j.id)}.traceback.txt"
        atomic_write_text(tb, traceback.format_exc())
        died = _died_message(e, attempts, max_retries)
        r = {
            "ok": False,
            "error": died or f"{type(e).__name__}: {e}",
            "traceback": str(tb.relative_to(root)),
            "wall_s": time.perf_counter() - t0,
        }
    if r["ok"]:
        log(f"[done] {j.id} in {r['wall_s']:.1f} s")
        entry = {"state": "ran", "kind": j.kind, "out": j.out, "wall_s": r["wall_s"]}
        entry["attempts"] = attempts
    else:
        log(f"[FAIL] {j.id}: {r['error']} (traceback: {root / r['traceback']})")
        entry = {"state": "failed", "kind": j.kind, "out": j.out}
        entry |= {k: r[k] for k in ("error", "traceback", "wall_s")}
        entry["attempts"] = attempts
    return entry


def _stop(ray, in_flight: dict, started: bool) -> None:
    """Cancel the tasks still in flight (interrupted: they resume later); shut down the Ray
    instance this run started."""
    for ref in in_flight:  # interrupted: stop the running jobs (they resume later)
        try:
            ray.cancel(ref, force=True)
        except Exception:  # best effort: the instance may be gone already
            pass
    if started:
        ray.shutdown()
