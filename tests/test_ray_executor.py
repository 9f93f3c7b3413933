"""``darl reproduce --executor ray`` (:mod:`darl.reproduce.ray_executor`).

Without Ray (default suite, cheap): ``--executor ray`` is a usage error naming the
``darl[cluster]`` extra, before anything is written; bad executor options are errors naming
the option and the allowed values.

With Ray (marked ``cluster``: ``pytest -m cluster``; skipped when Ray is absent), on a local
Ray instance for the module (loopback, 2 CPUs), ONE smoke reproduction of BE and DARL (Stage I
-> Stage II -> evaluations and cross-play: 8 jobs) is run twice, with the local executor into
one root and with Ray into another:

1. the two reports' ``results.json`` are equal, timings (``wall_s``) and Ray's ``attempts``
   removed; every job's status has the local runner's keys and ``attempts`` 1 (started once);
2. rerunning with Ray runs nothing (every job ``done``);
3. in a copy of the finished root, DARL's Stage II checkpoints are damaged and the job made to
   run again (its ``done.json`` and those of its dependents and of one independent evaluation
   removed): on Ray the Stage II job fails in its worker with the checkpoint loader's error
   and traceback, its dependents are skipped, the independent evaluation runs again to the
   same result, and ``status.json`` says so, state for state as the local executor does on
   an identical copy;
4. the command line on a root missing one result: a private Ray instance is started, only
   that job runs, exit status 0;
5. (no training) a plan of jobs of an unknown kind, which fail in their worker at once: the
   states failed / skipped / blocked / not_selected, with and without ``only``, equal the
   local runner's.

Killed workers (Ray's reruns, ``--max-retries``): ``tests/test_ray_faults.py``.

Cost: dominated by XLA compilation, in the test process and again in the Ray workers: about
3-5 minutes on the shared 2-core CPU (measured 3.0 and 4.8 min; 15.5 min with the machine at
load 20-25, 2026-12-17).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from darl.cli import main
from darl.reproduce import jobs as rj
from darl.reproduce import ray_executor as rx
from darl.reproduce import runner as rp

SIZES = dict(
    methods="BE,DARL",
    sizes=rj.eval_sizes(
        "smoke",
        episodes=4,
        evade_episodes=2,
        crossplay_episodes=2,
        batch=4,
        expert_speeds=(),
        expert_trackers=(),
    ),
)
JOBS = {
    "stage1/seed0",
    "stage2/darl/seed0",
    "eval/BE/seed0",
    "eval/DARL/seed0",
    "sensitivity/BE-vs-zero/seed0",
    "sensitivity/DARL-vs-zero/seed0",
    "crossplay/BE-vs-DARL/seed0",
    "crossplay/DARL-vs-DARL/seed0",
}
S2 = "stage2/darl/seed0"
S2_DEPENDENTS = {
    "eval/DARL/seed0",
    "sensitivity/DARL-vs-zero/seed0",
    "crossplay/BE-vs-DARL/seed0",
    "crossplay/DARL-vs-DARL/seed0",
}
TIMING_KEYS = {"wall_s"}
RUN_KEYS = TIMING_KEYS | {"attempts"}  # the report's job status: Ray's own count of starts


# --------------------------------------------------------------------------------------
# without Ray


def test_executor_ray_without_ray_is_a_usage_error_naming_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails
    out = tmp_path / "repro"
    rc = main(["reproduce", "--preset", "smoke", "--out", str(out), "--executor", "ray"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "darl: error: --executor ray needs Ray: pip install 'darl[cluster]'" in err
    assert "Traceback" not in err
    assert not out.exists()
    with pytest.raises(rx.RayNotInstalled, match=r"darl\[cluster\]"):
        rp.reproduce(out, "smoke", executor="ray")
    assert not out.exists()  # refused before plan.json


def test_executor_options_are_checked(tmp_path, capsys):
    with pytest.raises(ValueError, match="executor must be one of local, ray; got 'slurm'"):
        rp.reproduce(tmp_path, "smoke", executor="slurm")
    with pytest.raises(ValueError, match="only with executor='ray'"):
        rp.reproduce(tmp_path, "smoke", max_concurrent=2)
    for kw, msg in [
        (dict(max_concurrent=0), "max_concurrent must be an integer >= 1, got 0"),
        (dict(cpus_per_job=1.5), "cpus_per_job must be an integer >= 1, got 1.5"),
        (dict(gpus_per_job=-1), "gpus_per_job must be 0, a fraction in"),
        (dict(gpus_per_job=1.5), "gpus_per_job must be 0, a fraction in"),
        (dict(address="head-node"), "ray_address must be 'auto', HOST:PORT"),
        (dict(max_retries=-1), "max_retries must be an integer >= 0, got -1"),
        (dict(max_retries=True), "max_retries must be an integer >= 0, got True"),
    ]:
        with pytest.raises(ValueError, match=msg):
            rx.check_options(**kw)
    rx.check_options("auto", 4, 2, 0.5)
    rx.check_options("10.0.0.1:6379", None, 1, 2)
    rx.check_options(max_retries=0)
    with pytest.raises(ValueError, match="max_retries apply only with executor='ray'"):
        rp.reproduce(tmp_path, "smoke", max_retries=3)
    assert list(tmp_path.iterdir()) == []
    assert rx.worker_env(0) == {"JAX_PLATFORMS": "cpu"}
    assert rx.worker_env(0.5) == {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    assert rx.worker_env(1) == {}

    base = ["reproduce", "--preset", "smoke", "--out", str(tmp_path / "r")]
    assert main(base + ["--ray-address", "auto"]) == 2
    assert "--ray-address: only with --executor ray" in capsys.readouterr().err
    assert main(base + ["--max-retries", "0"]) == 2
    assert "--max-retries: only with --executor ray" in capsys.readouterr().err
    assert main(base + ["--executor", "ray", "--job", "stage1/seed0"]) == 2
    assert "--job runs its job(s) in this process" in capsys.readouterr().err
    for flag, value, msg in [
        ("--gpus-per-job", "-1", "--gpus-per-job takes 0, a fraction in (0, 1]"),
        ("--gpus-per-job", "1.5", "--gpus-per-job takes 0, a fraction in (0, 1]"),
        ("--ray-address", "head", "--ray-address takes auto, HOST:PORT"),
        ("--max-concurrent", "0", "--max-concurrent must be an integer >= 1"),
        ("--max-retries", "-1", "--max-retries must be an integer >= 0, got -1"),
        ("--max-retries", "two", "--max-retries must be an integer >= 0, got 'two'"),
        ("--executor", "slurm", "invalid choice: 'slurm'"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(base + ["--executor", "ray", flag, value])
        assert e.value.code == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# --------------------------------------------------------------------------------------
# with Ray


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    pytest.importorskip("ray")  # the module's Ray tests need both runs
    root = tmp_path_factory.mktemp("local")
    r = rp.reproduce(root, "smoke", 1, log=lambda s: None, **SIZES)
    assert r.exit_code == 0, rp.summary_text(r.status)
    return r


@pytest.fixture(scope="module")
def ray_run(tmp_path_factory, ray_instance, local_run):
    root = tmp_path_factory.mktemp("ray")
    logs = []
    r = rp.reproduce(root, "smoke", 1, log=logs.append, executor="ray", **SIZES)
    assert r.exit_code == 0, rp.summary_text(r.status)
    return r, logs


def _drop_timings(x, keys=TIMING_KEYS):
    if isinstance(x, dict):
        return {k: _drop_timings(v, keys) for k, v in x.items() if k not in keys}
    if isinstance(x, list):
        return [_drop_timings(v, keys) for v in x]
    return x


@pytest.mark.cluster
def test_ray_gives_the_local_results(local_run, ray_run):
    ray_r, logs = ray_run
    assert set(ray_r.status) == JOBS
    assert all(v["state"] == "ran" for v in ray_r.status.values())
    assert list(ray_r.status) == list(local_run.status)  # plan order, as the local runner
    for k, v in ray_r.status.items():  # the same keys, and how often the job was started
        assert set(local_run.status[k]) == {"state", "kind", "out", "wall_s"}
        assert set(v) == set(local_run.status[k]) | {"attempts"} and v["attempts"] == 1
    saved = json.loads((ray_r.root / "status.json").read_text())
    assert saved == ray_r.status
    assert any(s.startswith("[run ] stage2/darl/seed0") for s in logs)
    # Stage II started only after Stage I finished, the evaluations after their training
    events = [(s[:6], s[6:].split()[0]) for s in logs if s[:6] in ("[run ]", "[done]")]
    assert events.index(("[done]", "stage1/seed0")) < events.index(("[run ]", S2))
    assert events.index(("[done]", S2)) < events.index(("[run ]", "eval/DARL/seed0"))
    local = json.loads((local_run.report_dir / "results.json").read_text())
    remote = json.loads((ray_r.report_dir / "results.json").read_text())
    assert {k: v["attempts"] for k, v in remote["jobs"].items()} == dict.fromkeys(JOBS, 1)
    assert _drop_timings(remote, RUN_KEYS) == _drop_timings(local, RUN_KEYS)


@pytest.mark.cluster
def test_rerun_on_ray_resumes(ray_run):
    ray_r, _ = ray_run
    root = ray_r.root
    before = {j: (root / ray_r.status[j]["out"] / "done.json").read_text() for j in JOBS}
    logs = []
    r = rp.reproduce(root, "smoke", 1, log=logs.append, report=False, executor="ray", **SIZES)
    assert r.exit_code == 0
    assert {k: v["state"] for k, v in r.status.items()} == {j: "done" for j in JOBS}
    assert not any("attempts" in v for v in r.status.values())  # none started
    assert json.loads((root / "status.json").read_text()) == r.status
    assert not any(s.startswith("[run ]") for s in logs)
    after = {j: (root / ray_r.status[j]["out"] / "done.json").read_text() for j in JOBS}
    assert after == before


def _damaged_copy(src: Path, dst: Path) -> Path:
    """A copy of the finished root ``src`` in which DARL's Stage II must run again from
    checkpoints that are damaged (as after a disk fault), and ``eval/BE`` must run again."""
    shutil.copytree(src, dst)
    plan = {j["id"]: j for j in json.loads((dst / "plan.json").read_text())["jobs"]}
    for j in S2_DEPENDENTS | {S2, "eval/BE/seed0"}:
        (dst / plan[j]["out"] / "done.json").unlink()
    s2 = dst / plan[S2]["out"]
    damaged = sorted(s2.glob("checkpoint*.msgpack"))
    assert damaged
    for p in damaged:
        p.write_bytes(b"\0" * p.stat().st_size)
    return dst


@pytest.mark.cluster
def test_a_failing_job_on_ray_skips_its_dependents_only(tmp_path, local_run, ray_run):
    ray_r, _ = ray_run
    root = _damaged_copy(ray_r.root, tmp_path / "ray")
    logs = []
    r = rp.reproduce(root, "smoke", 1, log=logs.append, report=False, executor="ray", **SIZES)
    st = r.status
    assert r.exit_code == 1
    f = st[S2]
    assert f["state"] == "failed" and set(f) == {
        "state",
        "kind",
        "out",
        "error",
        "traceback",
        "wall_s",
        "attempts",
    }
    assert f["attempts"] == 1  # a job that raises is not rerun
    # the checkpoint loader's own exception, as raised in the worker
    assert f["error"].startswith(f"ValueError: no usable checkpoint in {root}")
    assert "corrupt checkpoint" in f["error"]
    assert f["traceback"] == "logs/stage2__darl__seed0.traceback.txt"
    tb = (root / f["traceback"]).read_text()
    assert tb.startswith("Traceback") and "load_checkpoint" in tb
    assert f["error"].split(": ", 1)[1] in tb
    for j in S2_DEPENDENTS:
        assert st[j]["state"] == "skipped", j
        assert st[j]["reason"] == f"dependency {S2} failed"
        assert not (root / st[j]["out"] / "done.json").exists()
    assert st["eval/BE/seed0"]["state"] == "ran" and st["eval/BE/seed0"]["attempts"] == 1
    out = "seed0/eval/BE/result.json"
    again, first = (json.loads((r / out).read_text()) for r in (root, ray_r.root))
    assert _drop_timings(again) == _drop_timings(first)
    assert st["stage1/seed0"]["state"] == st["sensitivity/BE-vs-zero/seed0"]["state"] == "done"
    assert json.loads((root / "status.json").read_text()) == st
    assert f"FAILED  {S2}: ValueError: no usable checkpoint" in rp.summary_text(st)

    # the local executor on an identical copy reports the same, state for state
    local = _damaged_copy(ray_r.root, tmp_path / "local")
    lr = rp.reproduce(local, "smoke", 1, log=lambda s: None, report=False, **SIZES)

    def norm(status, root):
        return {
            k: {
                f: str(v[f]).replace(str(root), "ROOT")
                for f in v
                if f not in ("wall_s", "attempts")
            }
            for k, v in status.items()
        }

    assert norm(st, root) == norm(lr.status, local)
    assert {k for k, v in st.items() if "attempts" in v} == {S2, "eval/BE/seed0"}  # started


@pytest.mark.cluster
def test_cli_on_ray_starts_its_own_instance_and_runs_what_is_missing(tmp_path, ray_run):
    ray_r, _ = ray_run
    root = tmp_path / "repro"
    shutil.copytree(ray_r.root, root)
    (root / "seed0/sensitivity/zero/BE/done.json").unlink()
    cmd = [
        str(Path(sys.executable).with_name("darl")),
        "reproduce",
        "--preset",
        "smoke",
        "--out",
        str(root),
    ]
    cmd += ["--methods", "BE,DARL", "--episodes", "4", "--evade-episodes", "2"]
    cmd += ["--crossplay-episodes", "2", "--batch", "4", "--expert-speeds", "none"]
    cmd += ["--expert-trackers", "none", "--no-report", "--executor", "ray"]
    cmd += ["--max-concurrent", "1", "--cpus-per-job", "1", "--gpus-per-job", "0"]
    env = dict(os.environ, RAY_ADDRESS="")  # never the test module's instance
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Started a local Ray instance" in p.stderr
    st = json.loads((root / "status.json").read_text())
    assert st["sensitivity/BE-vs-zero/seed0"]["state"] == "ran"
    assert st["sensitivity/BE-vs-zero/seed0"]["attempts"] == 1
    assert {k for k, v in st.items() if v["state"] == "done"} == JOBS - {
        "sensitivity/BE-vs-zero/seed0"
    }
    assert "jobs: 7 done, 1 ran" in p.stdout


def _bogus_plan():
    """X and W: jobs of an unknown kind (``run_job`` raises at once); Y needs X, Z needs Y."""
    from darl.reproduce.jobs import Job

    return [
        Job("x", "bogus", "x"),
        Job("y", "bogus", "y", ("x",)),
        Job("z", "bogus", "z", ("y",)),
        Job("w", "bogus", "w"),
    ]


@pytest.mark.cluster
def test_states_match_the_local_runner(tmp_path, ray_instance):
    """Failed, skipped, blocked and not_selected, with and without ``only``, state for state as
    :func:`runner.run_jobs` (jobs that fail in the worker at once: no training)."""

    def strip(status):  # timings, and the attempts that only Ray counts
        drop = ("wall_s", "attempts")
        return {k: {f: v for f, v in e.items() if f not in drop} for k, e in status.items()}

    for i, only in enumerate([None, ["x", "y"], ["y", "w"]]):
        a, b = tmp_path / f"ray{i}", tmp_path / f"local{i}"
        on_ray = rx.run_jobs_ray(_bogus_plan(), a, only=only, log=lambda s: None)
        local = rp.run_jobs(_bogus_plan(), b, only=only, log=lambda s: None)
        assert strip(on_ray) == strip(local), only
        assert json.loads((a / "status.json").read_text()) == on_ray
        assert (a / "logs/x.traceback.txt").exists() == (only is None or "x" in only)
    st = rx.run_jobs_ray(_bogus_plan(), tmp_path / "ray", max_concurrent=1, log=lambda s: None)
    assert st["x"]["state"] == st["w"]["state"] == "failed"
    assert st["x"]["attempts"] == st["w"]["attempts"] == 1
    again = rx.run_jobs_ray(_bogus_plan(), tmp_path / "ray", log=lambda s: None)
    assert again["x"]["attempts"] == 1  # this run's starts, not the earlier run's
    recs = rx.read_attempts(tmp_path / "ray", "x")
    assert [r["attempt"] for r in recs] == [1, 1] and recs[0]["run"] != recs[1]["run"]
    assert st["x"]["error"] == "ValueError: unknown job kind 'bogus'; allowed: " + ", ".join(
        rj.KINDS
    )
    assert st["y"] == {
        "state": "skipped",
        "kind": "bogus",
        "out": "y",
        "reason": "dependency x failed",
    }
    assert st["z"]["reason"] == "dependency y skipped"
