"""``darl reproduce --seeds K`` trains each training job's seeds together
(:mod:`darl.reproduce.batch`): the jobs stay one per seed (listable, runnable alone, each with
its own ``done.json``), a killed batch resumes as a batch, uneven seeds fall back to one at a
time, and ``--batch-seeds off`` turns it off (``auto``: off on a CPU). Smoke size, BE only (Stage I + evaluations)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from darl.reproduce import jobs as rj
from darl.reproduce import runner as rp
from darl.runfmt.config import load_config
from darl.train.stage1 import train_stage1

SIZES = dict(episodes=2, evade_episodes=2, crossplay_episodes=2, batch=2, expert_speeds=())


def _sizes():
    return rj.eval_sizes("smoke", **SIZES, expert_trackers=())


def _stage1_jobs(jobs):
    return [j for j in jobs if j.kind == "stage1"]


@pytest.fixture(scope="module")
def batched(tmp_path_factory):
    root = tmp_path_factory.mktemp("repro_batch")
    logs: list[str] = []
    r = rp.reproduce(
        root, "smoke", 2, methods="BE", sizes=_sizes(), log=logs.append, batch_seeds=True
    )
    return root, r, logs


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_seeds_of_stage1_train_together_as_per_seed_jobs(batched):
    root, r, logs = batched
    assert r.exit_code == 0
    ids = ["stage1/seed0", "stage1/seed1"]
    for i in ids:
        assert r.status[i]["state"] == "ran"
        assert r.status[i]["batched_with"] == ids
        job = next(j for j in r.jobs if j.id == i)
        done = json.loads((root / job.out / "done.json").read_text())
        assert done["batched_with"] == ids and done["inputs_sha"] == job.inputs_sha
        assert done["summary"]["env_steps"] == 512 and done["summary"]["updates"] > 0
        cfg = json.loads((root / job.out / "config.json").read_text())
        assert cfg["run"]["seed"] == job.inputs["seed"]
    assert any("stage1/seed0 + stage1/seed1 together" in line for line in logs)
    # the evaluations of both seeds ran on the batched evaders; a rerun runs nothing
    assert r.status["eval/BE/seed1"]["state"] == "ran"
    again = rp.reproduce(root, "smoke", 2, methods="BE", sizes=_sizes(), log=lambda s: None)
    assert {v["state"] for v in again.status.values()} == {"done"}


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_plan_is_unchanged_and_one_job_runs_alone(batched, tmp_path):
    _, r, _ = batched
    jobs = rj.plan_jobs("smoke", 2, methods="BE", sizes=_sizes())
    assert [j.to_dict() for j in jobs] == [j.to_dict() for j in r.jobs]
    status = rp.run_jobs(jobs, tmp_path, only=["stage1/seed1"], log=lambda s: None)
    assert status["stage1/seed1"]["state"] == "ran"
    assert "batched_with" not in status["stage1/seed1"]
    assert status["stage1/seed0"]["state"] == "not_selected"


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_killed_batch_resumes_together(tmp_path):
    jobs = rj.plan_jobs("smoke", 2, methods="BE", sizes=_sizes())
    s1 = _stage1_jobs(jobs)
    cfg = load_config(s1[0].inputs["preset"], s1[0].inputs["overrides"])
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seeds=(0, 1)))
    train_stage1(cfg, None, seed_dirs=[tmp_path / j.out for j in s1], stop_after_chunks=2)
    status = rp.run_jobs(s1, tmp_path, log=lambda s: None, batch_seeds=True)
    for j in s1:
        assert status[j.id]["batched_with"] == [k.id for k in s1]
        done = json.loads((tmp_path / j.out / "done.json").read_text())
        assert done["summary"]["resumed"] is True and done["summary"]["env_steps"] == 512


def test_uneven_seeds_and_no_batch_seeds_run_one_at_a_time(tmp_path):
    jobs = rj.plan_jobs("smoke", 2, methods="BE", sizes=_sizes())
    s1 = _stage1_jobs(jobs)
    cfg = load_config(s1[1].inputs["preset"], s1[1].inputs["overrides"])
    train_stage1(cfg, tmp_path / "uneven" / s1[1].out, stop_after_chunks=1)
    status = rp.run_jobs(s1, tmp_path / "uneven", log=lambda s: None, batch_seeds=True)
    assert all(status[j.id]["state"] == "ran" for j in s1)
    assert not any("batched_with" in status[j.id] for j in s1)
    status = rp.run_jobs(s1, tmp_path / "off", log=lambda s: None, batch_seeds=False)
    assert not any("batched_with" in status[j.id] for j in s1)


def test_batch_seeds_option(monkeypatch, tmp_path):
    import jax

    from darl.cli import main

    assert rp._batch(None) is (jax.default_backend() != "cpu")
    assert rp._batch(True) is True and rp._batch(False) is False
    seen = {}

    def fake(out, **kw):
        seen.update(kw)
        raise ValueError("stop here")

    monkeypatch.setattr(rp, "reproduce", fake)
    for flag, value in (("on", True), ("off", False), ("auto", None)):
        argv = ["reproduce", "--preset", "smoke", "--out", str(tmp_path), "--batch-seeds", flag]
        assert main(argv) == 2
        assert seen["batch_seeds"] is value


def test_run_seeds_is_not_a_reproduction_override():
    with pytest.raises(ValueError, match="--seeds K"):
        rj.plan_jobs("smoke", 2, overrides=["run.seeds=2"], methods="BE", sizes=_sizes())


def test_failed_batch_fails_every_seed_and_skips_dependents(tmp_path, monkeypatch):
    from darl.reproduce import batch

    def boom(group, root):
        raise RuntimeError("injected batch failure")

    monkeypatch.setattr(batch, "run_group", boom)
    jobs = rj.plan_jobs("smoke", 2, methods="BE", sizes=_sizes())
    status = rp.run_jobs(jobs, tmp_path, log=lambda s: None, batch_seeds=True)
    for s in (0, 1):
        st = status[f"stage1/seed{s}"]
        assert st["state"] == "failed" and "injected batch failure" in st["error"]
        assert (tmp_path / st["traceback"]).is_file()
        assert status[f"eval/BE/seed{s}"]["state"] == "skipped"
    on_disk = json.loads((tmp_path / "status.json").read_text())
    assert on_disk["stage1/seed1"]["state"] == "failed"
