"""Job records: what a finished job of ``darl reproduce`` leaves to commit, so that a fresh
clone writes the report, tables and figures without training anything, and its evaders can
be evaluated (``zoo:``, :mod:`darl.evaluate.zoo`).

A record is the directory ``<records>/<job.out>`` (the job's own path under the root, e.g.
``seed0/stage2/darl``) holding

* every job: ``job.json`` and ``done.json`` (the description and the finished marker with its
  inputs hash: a record counts only for a job with the same inputs);
* ``eval`` / ``sensitivity`` / ``crossplay``: ``result.json``;
* ``stage1`` / ``stage2``: ``config.json``, ``versions.json``, ``metrics.jsonl`` (the curves of
  the report's figures), ``evader_actor.{msgpack,json}`` (the final evader's actor
  parameters only, checkpoint format of :mod:`darl.runfmt.checkpoint`, kind
  :data:`darl.runfmt.actor_record.ACTOR_KIND`) and, for Stage II,
  ``adversary_actors.{msgpack,json}`` (the learned adversary policies' actors, kind
  :data:`darl.runfmt.actor_record.ADVERSARY_KIND`); no critic, optimiser or buffer;
* ``record.json``: the job id, the git commit of the code that wrote it (when known), and the
  ``sha256`` and size of every file above. :func:`restore` checks them.

:func:`write` makes the record of a finished job (atomically per file; the record's
``record.json`` last, so a record without it is incomplete and ignored); :func:`restore` copies
the records of a plan's jobs into a root whose job is not done there, so the runner counts it as
done (:func:`darl.reproduce.jobdirs.is_done`); a Stage I record only with the records of every
Stage II run of its seed (they cannot continue from an actor alone), so a seed whose records
stop part way trains again from its Stage I.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import jax

from darl.files import atomic_write_text
from darl.reproduce.jobdirs import is_done
from darl.reproduce.jobs import Job
from darl.runfmt.actor_record import ADVERSARY_KIND, save_evader_actor

COMMON = ("job.json", "done.json")
RESULT_FILES = ("result.json",)
TRAIN_FILES = ("config.json", "versions.json", "metrics.jsonl")
RECORD = "record.json"


def _commit() -> str | None:
    """The git commit of this package's checkout (``+dirty`` when it has changes), if any."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return sha.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _actor_files(run: Path, rec: Path, stage: str) -> list[str]:
    """Write the actor-only checkpoints of the finished run ``run`` into ``rec``."""
    from darl.evaluate import loaders
    from darl.runfmt import checkpoint as ckpt

    config = loaders.read_run_config(run)
    test_env = config.stage2_test_env()
    step = int(ckpt.read_metadata(run, "evader").get("step", 0))
    _, actor_params = loaders.load_evader_actor(run, test_env)
    method = "BE" if stage == "stage1" else config.stage2.method.upper()
    extra = {"stage": stage, "method": method}
    names = save_evader_actor(rec, actor_params, step=step, stage=stage, method=method)
    if stage == "stage2":
        _, plist = loaders.load_adversary_actors(run, test_env)
        tree = {str(i): jax.device_get(p) for i, p in enumerate(plist)}
        ckpt.save_checkpoint(
            rec, tree, step=step, kind=ADVERSARY_KIND, name="adversary_actors", extra=extra
        )
        for n in ("adversary_actors.msgpack", "adversary_actors.json"):
            (rec / n.replace(".", ".prev.", 1)).unlink(missing_ok=True)  # no kept previous
            names.append(n)
    return names


def _sha(path: Path) -> tuple[str, int]:
    from darl.runfmt.durable import file_sha256

    return file_sha256(path)


def write(job: Job, root: str | Path, records: str | Path) -> Path:
    """The record of the finished ``job`` of ``root`` in ``records`` (see the module);
    returns its directory. ValueError when the job is not done in ``root``."""
    root, records = Path(root), Path(records)
    if not is_done(job, root):
        raise ValueError(f"job {job.id} is not done in {root}: no record to write")
    src, rec = root / job.out, records / job.out
    rec.mkdir(parents=True, exist_ok=True)
    (rec / RECORD).unlink(missing_ok=True)  # incomplete until rewritten
    names = list(COMMON)
    if job.kind in ("stage1", "stage2"):
        names += [n for n in TRAIN_FILES if (src / n).is_file()]
    else:
        names += list(RESULT_FILES)
    for n in names:
        tmp = rec / f".{n}.tmp"
        shutil.copyfile(src / n, tmp)
        tmp.replace(rec / n)
    if job.kind in ("stage1", "stage2"):
        names += _actor_files(src, rec, job.kind)
    files = {}
    for n in names:
        sha, size = _sha(rec / n)
        files[n] = {"sha256": sha, "bytes": size}
    meta = {"job": job.id, "kind": job.kind, "commit": _commit(), "files": files}
    atomic_write_text(rec / RECORD, json.dumps(meta, indent=1, sort_keys=True))
    return rec


def read(records: str | Path, job: Job) -> dict | None:
    """``record.json`` of ``job``'s record, its files checked (sha256, size); ``None`` when
    there is none or it belongs to other inputs. ValueError for a corrupt record."""
    rec = Path(records) / job.out
    if not (rec / RECORD).is_file() or not is_done(job, _as_root(rec, job)):
        return None
    meta = json.loads((rec / RECORD).read_text())
    for n, f in meta.get("files", {}).items():
        p = rec / n
        if not p.is_file() or _sha(p) != (f["sha256"], f["bytes"]):
            raise ValueError(f"corrupt record {rec}: {n} is missing or differs from {RECORD}")
    return meta


def _as_root(rec: Path, job: Job) -> Path:
    """The directory that holds ``rec`` as ``root / job.out`` (to reuse :func:`is_done`)."""
    root = rec
    for _ in Path(job.out).parts:
        root = root.parent
    return root


TRAINING = ("stage1", "stage2")


def _usable(jobs: list[Job], done: set[str], recorded: set[str]) -> set[str]:
    """The recorded jobs that a root can take from their records: those whose dependencies
    are done or taken too, and, for a training job that another training job starts from
    (Stage I, which every Stage II run of its seed continues), only when each such dependent
    is done or taken too: a record holds the actors, not the critic and optimiser state a
    Stage II run starts from, so a seed whose records stop after Stage I trains again whole
    rather than on top of a record it cannot continue."""
    take = set(recorded)
    later: dict[str, list[str]] = {}  # job id -> the training jobs that start from it
    for k in jobs:
        if k.kind in TRAINING:
            for d in k.deps:
                later.setdefault(d, []).append(k.id)
    changed = True
    while changed:
        changed = False
        for j in jobs:
            if j.id not in take:
                continue
            deps_ok = all(d in done or d in take for d in j.deps)
            next_ok = all(k in done or k in take for k in later.get(j.id, ()))
            if not (deps_ok and next_ok):
                take.discard(j.id)
                changed = True
    return take


def restore(
    jobs: list[Job], records: str | Path, root: str | Path, held: list[str] | None = None
) -> list[str]:
    """Copy into ``root`` the records of the ``jobs`` not done there whose record matches their
    inputs and that the root can build on (:func:`_usable`); returns their ids. The copied job
    directories then count as done. The ids of matching records left out are appended to
    ``held`` when it is given."""
    records, root = Path(records), Path(root)
    done = {j.id for j in jobs if is_done(j, root)}
    metas = {j.id: m for j in jobs if j.id not in done and (m := read(records, j)) is not None}
    take = _usable(jobs, done, set(metas))
    if held is not None:
        held.extend(k for k in metas if k not in take)
    got = []
    for job in jobs:
        if job.id not in take:
            continue
        meta = metas[job.id]
        dst = root / job.out
        dst.mkdir(parents=True, exist_ok=True)
        for n in sorted(meta["files"], key=lambda n: n == "done.json"):  # done.json last
            tmp = dst / f".{n}.tmp"
            shutil.copyfile(records / job.out / n, tmp)
            tmp.replace(dst / n)
        got.append(job.id)
    return got


def write_all(jobs: list[Job], root: str | Path, records: str | Path) -> list[str]:
    """Write the record of every job done in ``root`` whose record is missing or stale;
    returns their ids."""
    made = []
    for job in jobs:
        if is_done(job, root):
            try:
                if read(records, job) is not None:
                    continue
            except ValueError:
                pass  # corrupt: write it again
            write(job, root, records)
            made.append(job.id)
    return made
