"""Worker deaths under ``darl reproduce --executor ray`` (marked ``cluster``).

A real Ray worker is killed (``SIGKILL`` of its pid, which the task writes into
``logs/<job>.attempts.jsonl`` as it starts) in the middle of a smoke Stage I, once its first
checkpoint is on disk (the smoke preset's every 128 env steps; ``stage1.total_steps`` raised to
8192, 128 chunks, so that the run is still going when it is killed):

1. with reruns allowed (``max_retries`` 1), Ray reruns the job in a new worker, which resumes
   from the checkpoint (``done.json``: ``resumed``; the metrics rows up to the checkpoint step
   were written before the kill, the later ones after it; the second attempt found the
   checkpoint) and ends bit for bit where an uninterrupted run of the same job ends (the local
   executor's, in this process: the same ``checkpoint`` and ``evader`` bytes, the same metrics
   rows without timings, the same summary); ``status.json`` says 2 attempts, the log
   ``[rerun]``;
2. with ``darl reproduce --max-retries 0`` (the command line, its own private Ray instance),
   the killed Stage I is failed with ``worker died (WorkerCrashedError) after 1 attempt``, its
   dependents are skipped, the jobs that do not need it (EVADE's evaluations) run, the command
   exits 1 with that message, and the partial run keeps its checkpoint for the next run.

Cost: three Stage I compilations (killed worker, rerun, reference) and a private Ray instance
with two evaluations: 3.5-5.5 minutes on the shared 2-core CPU beside a training run (measured
3.5 and 5.3 min for both tests, 2026-12-17).
"""

import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from darl.reproduce import jobs as rj
from darl.reproduce import ray_executor as rx
from darl.reproduce import runner as rp
from darl.runfmt import checkpoint as ckpt
from darl.train.logger import read_jsonl

pytestmark = pytest.mark.cluster

OVERRIDES = ["stage1.total_steps=8192", "run.eval_interval=1024"]
SIZES = rj.eval_sizes(
    "smoke", episodes=2, evade_episodes=2, crossplay_episodes=2, batch=2, expert_speeds=()
)
S1 = "stage1/seed0"


def _stage1_job():
    jobs = rj.plan_jobs("smoke", 1, OVERRIDES, "BE", SIZES)
    return next(j for j in jobs if j.id == S1)


def _kill_after_first_checkpoint(root: Path, out: Path, done=lambda: False, limit=400):
    """Wait for the Stage I task's first attempt and its first checkpoint, SIGKILL that
    worker; return (pid, the checkpoint step seen, the times just before and after the kill)."""
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end and not done():
        recs = rx.read_attempts(root, S1)
        if recs and ckpt.exists(out):
            try:
                step = ckpt.read_metadata(out)["step"]
            except (OSError, ValueError):  # between the two files of a save
                continue
            assert not (out / "done.json").exists(), "Stage I ended before it was killed"
            pid = recs[0]["pid"]
            t_kill = time.time()
            os.kill(pid, signal.SIGKILL)
            return pid, step, (t_kill, time.time())
        time.sleep(0.05)
    raise AssertionError("Stage I never wrote a checkpoint to be killed after")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _rows(out: Path) -> list[dict]:
    """metrics.jsonl without the timings."""
    rows = read_jsonl(out / "metrics.jsonl")
    return [{k: v for k, v in r.items() if k != "time" and not k.startswith("perf/")} for r in rows]


def _summary(out: Path) -> dict:
    s = json.loads((out / "done.json").read_text())["summary"]
    return {k: v for k, v in s.items() if k not in ("wall_s", "env_steps_per_s", "resumed")}


def test_a_killed_worker_is_rerun_and_resumes_to_the_uninterrupted_result(tmp_path, ray_instance):
    job = _stage1_job()
    root = tmp_path / "ray"
    out = root / job.out
    logs, box = [], {}

    def drive():
        box["status"] = rx.run_jobs_ray([job], root, log=logs.append, max_retries=1)

    t = threading.Thread(target=drive, daemon=True)
    t.start()
    pid, step, t_kill = _kill_after_first_checkpoint(root, out, done=lambda: not t.is_alive())
    t.join(timeout=600)
    assert not t.is_alive() and "status" in box, logs
    st = box["status"][S1]
    assert st["state"] == "ran", st
    assert st["attempts"] == 2
    assert json.loads((root / "status.json").read_text()) == box["status"]
    assert f"[rerun] {S1}: attempt 2 (its worker died; Ray reran it)" in logs

    first, second = rx.read_attempts(root, S1)
    assert (first["attempt"], second["attempt"]) == (1, 2) and first["run"] == second["run"]
    assert first["pid"] == pid != second["pid"]
    assert first["checkpoint_step"] is None
    resumed_at = second["checkpoint_step"]
    assert resumed_at is not None and 128 <= step <= resumed_at < 8192
    # resumed, not restarted: the rows up to the checkpoint are the killed worker's
    assert json.loads((out / "done.json").read_text())["summary"]["resumed"] is True
    rows = read_jsonl(out / "metrics.jsonl")
    assert [r["step"] for r in rows] == sorted({r["step"] for r in rows})  # no step twice
    assert rows[0]["step"] == 0 and rows[-1]["step"] == 8192
    before = [r["step"] for r in rows if r["time"] < t_kill[1]]
    after = [r["step"] for r in rows if r["time"] > t_kill[0]]
    assert before == [r["step"] for r in rows if r["step"] <= resumed_at]
    assert after == [r["step"] for r in rows if r["step"] > resumed_at]

    # an uninterrupted run of the same job (local executor) ends at the same bytes
    ref_root = tmp_path / "local"
    ref = rp.run_jobs([job], ref_root, log=lambda s: None)
    assert ref[S1]["state"] == "ran"
    ref_out = ref_root / job.out
    for name in ("checkpoint.msgpack", "evader.msgpack"):
        assert _sha(out / name) == _sha(ref_out / name), name
    assert _rows(out) == _rows(ref_out)
    assert _summary(out) == _summary(ref_out)


def test_a_job_killed_more_often_than_allowed_fails_and_the_others_finish(tmp_path):
    pytest.importorskip("ray")
    root = tmp_path / "repro"
    cmd = [str(Path(sys.executable).with_name("darl")), "reproduce", "--preset", "smoke"]
    cmd += ["--out", str(root), "--methods", "EVADE,BE", "--episodes", "2", "--batch", "2"]
    cmd += ["--expert-speeds", "none", "--expert-trackers", "none", "--no-report"]
    cmd += ["--executor", "ray", "--max-retries", "0"]
    for o in OVERRIDES:
        cmd += ["--set", o]
    env = dict(os.environ, RAY_ADDRESS="")  # a private instance, never another test's
    o_path, e_path = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with open(o_path, "w") as o_file, open(e_path, "w") as e_file:
        p = subprocess.Popen(cmd, stdout=o_file, stderr=e_file, text=True, env=env)
        try:
            out = root / "seed0/stage1"
            pid, _, _ = _kill_after_first_checkpoint(root, out, done=lambda: p.poll() is not None)
            p.wait(timeout=600)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    stdout = o_path.read_text()
    assert p.returncode == 1, stdout + e_path.read_text()
    died = "worker died (WorkerCrashedError) after 1 attempt (--max-retries 0); rerun the command"
    st = json.loads((root / "status.json").read_text())
    f = st[S1]
    assert f["state"] == "failed" and f["attempts"] == 1
    assert f["error"] == died + " to resume it"
    assert f"FAILED  {S1}: {died}" in stdout
    assert "WorkerCrashedError" in (root / f["traceback"]).read_text()
    assert [r["pid"] for r in rx.read_attempts(root, S1)] == [pid]  # never rerun
    for j in ("eval/BE/seed0", "sensitivity/BE-vs-zero/seed0"):
        assert st[j] == {
            "state": "skipped",
            "kind": st[j]["kind"],
            "out": st[j]["out"],
            "reason": f"dependency {S1} failed",
        }
        assert f"SKIPPED {j}: dependency {S1} failed" in stdout
    for j in ("eval/EVADE/seed0", "sensitivity/EVADE-vs-zero/seed0"):
        assert st[j]["state"] == "ran" and st[j]["attempts"] == 1, st[j]
        assert (root / st[j]["out"] / "result.json").is_file()
    assert "jobs: 1 failed, 2 ran, 2 skipped" in stdout
    assert "exit status 1" in stdout
    assert ckpt.exists(out) and not (out / "done.json").exists()  # the next run resumes it
