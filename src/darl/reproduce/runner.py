"""Running the jobs of ``darl reproduce`` (planned by :mod:`darl.reproduce.jobs`): one job
(:func:`run_job`), all of them locally (:func:`run_jobs`), plan + run + report
(:func:`reproduce`).

:func:`run_job` runs one job given the root directory and nothing else, so a cluster scheduler
can run the same descriptions unchanged (one process per job, dependencies as scheduler
dependencies); :func:`run_jobs` is the local sequential runner. Evaluations go through
:func:`darl.evaluate.engine.evaluate_players` (the test protocol of SPEC §5).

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
import shutil
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.files import atomic_write_text
from darl.reproduce import batch as seed_batch
from darl.reproduce.jobs import (
    EVAL_SEED_BASE,
    KINDS,
    EvalSizes,
    Job,
    eval_sizes,
    parse_methods,
    plan_jobs,
)

# --------------------------------------------------------------------------------------
# running one job


def _config(inputs: dict):
    from darl.train.config import load_config

    return load_config(inputs["preset"], inputs["overrides"])


def training_resumes(out: Path) -> bool:
    """Whether the training job directory ``out`` holds a checkpoint to resume; without one
    (killed before its first checkpoint) everything but ``job.json`` is removed."""
    from darl.train import checkpoint as ckpt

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


def _train(job: Job, root: Path) -> dict:
    out = root / job.out
    resume = training_resumes(out)
    config = _config(job.inputs)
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
    params = _config(inp).stage2_test_env()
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
    atomic_write_text(root / job.out / "result.json", json.dumps(r, indent=1))
    return {k: r[k]["rate"] for k in ("failure", "partial", "success")}


def _crossplay(job: Job, root: Path) -> dict:
    from darl.evaluate import loaders

    inp = job.inputs
    params = _config(inp).stage2_test_env()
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


def is_done(job: Job, root: str | Path) -> bool:
    """Whether ``job`` finished earlier (``done.json`` with the same inputs hash)."""
    p = Path(root) / job.out / "done.json"
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("inputs_sha") == job.inputs_sha
    except (OSError, ValueError):
        return False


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


# --------------------------------------------------------------------------------------
# the local runner


def _log_name(job_id: str) -> str:
    return job_id.replace("/", "__")


def _write_status(root: Path, status: dict[str, dict]) -> None:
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
    tb = root / "logs" / f"{_log_name(job.id)}.traceback.txt"
    atomic_write_text(tb, trace)
    return {
        "state": "failed",
        "kind": job.kind,
        "out": job.out,
        "error": msg,
        "traceback": str(tb.relative_to(root)),
        "wall_s": time.perf_counter() - t0,
    }


def run_jobs(
    jobs: Sequence[Job],
    root: str | Path,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
    status_file: bool = True,
    batch_seeds: bool = False,
) -> dict[str, dict]:
    """Run ``jobs`` (in order; dependencies first) into ``root``; return their status.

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
                _write_status(root, status)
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
                _write_status(root, status)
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
        if status_file:
            _write_status(root, status)
    if status_file:
        _write_status(root, status)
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
    episodes: int | None = None,
    evade_episodes: int | None = None,
    crossplay_episodes: int | None = None,
    batch: int | None = None,
    expert_speeds: Sequence[float] | None = None,
    expert_trackers: Sequence[float] | None = None,
    evader_actions: str | None = None,
    controller: str | None = None,
    only: Sequence[str] | None = None,
    report: bool = True,
    progress: bool = False,
    log: Callable[[str], None] = print,
    sizes: EvalSizes | None = None,
    executor: str = "local",
    ray_address: str | None = None,
    max_concurrent: int | None = None,
    cpus_per_job: int = 1,
    gpus_per_job: float = 0,
    batch_seeds: bool | None = None,
) -> Reproduction:
    """Plan, run (skipping finished jobs) and report a reproduction into ``out``.

    The evaluation sizes are ``sizes`` (``darl reproduce`` builds them once with
    :func:`eval_sizes`) or, without it, :func:`eval_sizes` of the preset, the overrides and
    ``episodes`` ... ``controller`` (giving both is a ``ValueError``).

    Writes ``plan.json`` (every job description), ``status.json``, the job directories
    ``seed<s>/...`` and, with ``report``, the report in ``out/report``
    (:func:`darl.reproduce.report.write_report`; written even when jobs failed, from the
    results that exist). ``only``: run just these job ids (their dependencies must be done).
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
    CPUs and ``gpus_per_job`` GPUs). The Ray options are ``ValueError`` with ``"local"``;
    without Ray installed, ``"ray"`` raises
    :class:`~darl.reproduce.ray_executor.RayNotInstalled` before anything is written.
    """
    t0 = time.perf_counter()
    if executor not in ("local", "ray"):
        raise ValueError(f"executor must be one of local, ray; got {executor!r}")
    if executor == "ray":
        from darl.reproduce import ray_executor

        ray_executor.check_options(ray_address, max_concurrent, cpus_per_job, gpus_per_job)
        ray_executor.require_ray()
    elif (ray_address, max_concurrent, cpus_per_job, gpus_per_job) != (None, None, 1, 0):
        raise ValueError(
            "ray_address, max_concurrent, cpus_per_job and gpus_per_job apply only with "
            "executor='ray'"
        )
    root = Path(out)
    loose = dict(
        episodes=episodes,
        evade_episodes=evade_episodes,
        crossplay_episodes=crossplay_episodes,
        batch=batch,
        expert_speeds=expert_speeds,
        expert_trackers=expert_trackers,
        evader_actions=evader_actions,
        controller=controller,
    )
    if sizes is None:
        sizes = eval_sizes(preset, **loose, overrides=overrides)
    elif any(v is not None for v in loose.values()):
        given = sorted(k for k, v in loose.items() if v is not None)
        raise ValueError(f"give either sizes or {given}, not both")
    jobs = plan_jobs(preset, seeds, overrides, methods, sizes, progress)
    for j in jobs:  # refuse before plan.json is rewritten: the root keeps its own plan
        check_conflict(j, root)
    root.mkdir(parents=True, exist_ok=True)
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
    if executor == "ray":
        status = ray_executor.run_jobs_ray(
            jobs,
            root,
            only=only,
            log=log,
            address=ray_address,
            max_concurrent=max_concurrent,
            cpus_per_job=cpus_per_job,
            gpus_per_job=gpus_per_job,
            status_file=only is None,
        )
    else:
        status = run_jobs(
            jobs,
            root,
            only=only,
            log=log,
            status_file=only is None,
            batch_seeds=_batch(batch_seeds),
        )
    report_dir, report_error = None, None
    if report:
        from darl.reproduce.report import write_report

        try:
            report_dir = write_report(root, plan, status)
        except Exception as e:  # keep the job results; say why the report is missing
            report_error = f"{type(e).__name__}: {e}"
            tb = root / "logs" / "report.traceback.txt"
            atomic_write_text(tb, traceback.format_exc())
            log(f"[FAIL] report: {report_error} (traceback: {tb})")
    selected = [k for k, v in status.items() if v["state"] != "not_selected"]
    ok = all(status[k]["state"] in ("done", "ran") for k in selected) and report_error is None
    return Reproduction(
        root, jobs, status, report_dir, 0 if ok else 1, time.perf_counter() - t0, report_error
    )
