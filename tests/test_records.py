"""Job records (darl.reproduce.records) and the zoo (darl.evaluate.zoo), on job directories
written by hand: an untrained Stage I evader and an untrained MA Stage II run in the files
the trainers write (config.json, evader.*, checkpoint.*), and an evaluation job's
result.json. No training, so this runs in the default suite; the whole path from a real
smoke reproduction is tests/test_reproduce.py's (slow)."""

import json
import shutil

import jax
import numpy as np
import pytest

from darl.agents.sac import make_sac
from darl.evaluate import loaders, players, zoo
from darl.reproduce import jobs as rj
from darl.reproduce import records
from darl.reproduce.jobdirs import is_done, open_job_dir, write_done
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config


def _run_dir(job, root, stage: str, key: int):
    """A finished training job directory as the trainers leave it (untrained weights)."""
    config = load_config(job.inputs["preset"], job.inputs["overrides"])
    out = open_job_dir(job, root)
    (out / "config.json").write_text(config.to_json())
    env = config.stage1_env() if stage == "stage1" else config.stage2_env()
    sac = make_sac(config.sac, env.evader_obs_dim, 3)
    learner = jax.device_get(sac.init(jax.random.PRNGKey(key)))
    ckpt.save_checkpoint(out, learner, step=123, kind=f"{stage}_evader", name="evader")
    (out / "metrics.jsonl").write_text('{"step": 0, "x": 1.0}\n')
    if stage == "stage2":
        acfg = config.adversary_sac_resolved()
        asac = make_sac(acfg, env.adversary_obs_dim, 3, c_kl=float(config.stage2.kl_c))
        ps = [asac.init(jax.random.PRNGKey(key + i)).actor_params for i in range(2)]
        stacked = jax.tree.map(lambda *xs: np.stack(xs), *jax.device_get(ps))
        state = {"adversaries": {"actor_params": stacked}}
        ckpt.save_checkpoint(out, state, step=123, kind="stage2", method=config.stage2.method)
    write_done(job, out, 1.0, {"env_steps": 123})
    return out


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    base = tmp_path_factory.mktemp("rec")
    root, recs = base / "root", base / "records"
    plan = rj.plan_jobs("smoke", 1, methods="BE,MA", sizes=rj.eval_sizes("smoke"))
    by_id = {j.id: j for j in plan}
    s1, s2 = by_id["stage1/seed0"], by_id["stage2/ma/seed0"]
    _run_dir(s1, root, "stage1", 1)
    _run_dir(s2, root, "stage2", 2)
    ev = next(j for j in plan if j.kind == "eval" and j.inputs["method"] == "MA")
    out = open_job_dir(ev, root)
    (out / "result.json").write_text(json.dumps({"success": {"rate": 0.25}}))
    write_done(ev, out, 1.0, {"success": 0.25})
    made = records.write_all(plan, root, recs)
    return {"plan": plan, "root": root, "recs": recs, "made": made, "s1": s1, "s2": s2, "ev": ev}


def test_records_hold_the_finished_jobs_small(made):
    assert sorted(made["made"]) == sorted([made["s1"].id, made["s2"].id, made["ev"].id])
    rec = made["recs"] / made["s2"].out
    names = {p.name for p in rec.iterdir()}
    assert {"record.json", "job.json", "done.json", "config.json", "metrics.jsonl"} <= names
    assert {"evader_actor.msgpack", "adversary_actors.msgpack"} <= names
    assert not names & {"evader.msgpack", "checkpoint.msgpack"}  # no critic, no optimiser
    full = (made["root"] / made["s2"].out / "evader.msgpack").stat().st_size
    assert (rec / "evader_actor.msgpack").stat().st_size < full / 2
    meta = json.loads((rec / "record.json").read_text())
    assert meta["job"] == made["s2"].id and set(meta["files"]) == names - {"record.json"}
    # the rest is not done: no record
    assert records.read(made["recs"], made["plan"][-1]) is None
    assert records.write_all(made["plan"], made["root"], made["recs"]) == []  # up to date


def test_a_fresh_root_counts_recorded_jobs_as_done(made, tmp_path):
    got = records.restore(made["plan"], made["recs"], tmp_path)
    assert sorted(got) == sorted(made["made"])
    assert all(is_done(made[k], tmp_path) for k in ("s1", "s2", "ev"))
    assert not any(is_done(j, tmp_path) for j in made["plan"] if j.id not in got)
    r = json.loads((tmp_path / made["ev"].out / "result.json").read_text())
    assert r["success"]["rate"] == 0.25
    # another job's inputs (another preset) are not satisfied by these records
    other = rj.plan_jobs("smoke", 1, ["stage1.total_steps=4096"], "BE", rj.eval_sizes("smoke"))
    assert records.restore(other, made["recs"], tmp_path / "other") == []


def test_a_seed_recorded_only_to_its_stage1_trains_again(made, tmp_path):
    """A Stage I record without the records of the Stage II runs that start from it is not
    taken (a Stage II run needs Stage I's critic and optimiser, which no record holds), nor is
    anything that depends on a job not taken; the ids left out are reported."""
    recs = tmp_path / "records"
    shutil.copytree(made["recs"], recs)
    shutil.rmtree(recs / made["s2"].out)  # the MA run's record is missing
    held = []
    assert records.restore(made["plan"], recs, tmp_path / "root", held=held) == []
    assert sorted(held) == sorted([made["s1"].id, made["ev"].id])
    assert not any(is_done(j, tmp_path / "root") for j in made["plan"])
    # with the Stage I run done in the root itself, the other records are taken again
    root = tmp_path / "root2"
    shutil.copytree(made["root"] / made["s1"].out, root / made["s1"].out)
    shutil.copytree(made["recs"], recs, dirs_exist_ok=True)
    assert sorted(records.restore(made["plan"], recs, root)) == sorted(
        [made["s2"].id, made["ev"].id]
    )


def test_recorded_players_equal_the_runs(made):
    run, rec = made["root"] / made["s2"].out, made["recs"] / made["s2"].out
    params = load_config("smoke", made["s2"].inputs["overrides"]).stage2_test_env()
    for actions in ("sample", "mean"):
        a_run, p_run = loaders.load_evader_actor(run, params, actions)
        a_rec, p_rec = loaders.load_evader_actor(rec, params, actions)
        assert a_run == a_rec
        for x, y in zip(jax.tree.leaves(p_run), jax.tree.leaves(p_rec), strict=True):
            np.testing.assert_array_equal(x, y)
    (a1, l1), (a2, l2) = (loaders.load_adversary_actors(d, params) for d in (run, rec))
    assert a1 == a2 and len(l1) == len(l2) == 2
    for x, y in zip(jax.tree.leaves(l1), jax.tree.leaves(l2), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="Stage I run"):
        loaders.load_adversary_actors(made["recs"] / made["s1"].out, params)


def test_a_corrupt_record_is_refused(made, tmp_path):
    recs = tmp_path / "recs"
    shutil.copytree(made["recs"], recs)
    f = recs / made["s1"].out / "evader_actor.msgpack"
    data = bytearray(f.read_bytes())
    data[-1] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt record"):
        records.restore(made["plan"], recs, tmp_path / "root")


def test_zoo_specs_name_the_records(made, tmp_path):
    base = tmp_path / "zoo"
    shutil.copytree(made["recs"], base / "smoke")
    d = zoo.expand("zoo:smoke/MA/seed0", base)
    assert d == str(base / "smoke" / made["s2"].out)
    assert zoo.expand("zoo:smoke/ma/seed0#1", base) == d + "#1"
    assert zoo.expand("zoo:smoke/BE/seed0", base).endswith(made["s1"].out)
    rows = zoo.listing(base)
    assert [(r["method"], r["seed"]) for r in rows] == [("BE", 0), ("MA", 0)]
    meta = json.loads((base / "smoke" / made["s2"].out / "record.json").read_text())
    assert rows[1]["sha256"] == meta["files"]["evader_actor.msgpack"]["sha256"]
    assert "zoo:smoke/MA/seed0" in zoo.listing_markdown(base)
    with pytest.raises(FileNotFoundError, match="no such record.*shipped: zoo:smoke/BE/seed0"):
        zoo.expand("zoo:smoke/DARL/seed0", base)
    with pytest.raises(ValueError, match="expected zoo:<preset>/<METHOD>/seed<s>"):
        zoo.expand("zoo:smoke/MA", base)
    with pytest.raises(ValueError, match="method must be one of"):
        zoo.expand("zoo:smoke/EVADE/seed0", base)


def test_players_resolve_zoo_specs(made, tmp_path, monkeypatch):
    base = tmp_path / "zoo"
    shutil.copytree(made["recs"], base / "smoke")
    monkeypatch.setattr(zoo, "root", lambda: base)
    params = players.world_params(["zoo:smoke/MA/seed0"])
    assert params == load_config("smoke", made["s2"].inputs["overrides"]).stage2_test_env()
    ev = players.resolve_evader("zoo:smoke/MA/seed0", params)
    assert ev.name.startswith("MA")
    adv = players.resolve_adversaries("zoo:smoke/MA/seed0#1", params)
    assert adv.name.endswith("1")


def test_the_shipped_records_stay_small():
    """The records the package ships (``zoo:``; the Table 1 evaders and their adversaries) stay
    under 30 MB in all, and every record in them is complete: its files match record.json."""
    base = zoo.root()
    files = [p for p in base.rglob("*") if p.is_file()] if base.is_dir() else []
    assert sum(p.stat().st_size for p in files) < 30 * 2**20
    for meta in (p for p in files if p.name == records.RECORD):
        listed = json.loads(meta.read_text())["files"]
        for name, want in listed.items():
            got = meta.parent / name
            assert got.is_file() and got.stat().st_size == want["bytes"], got


def test_this_commit_plans_the_jobs_the_shipped_records_hold():
    """A fresh clone restores the shipped Table 1 instead of training it again: this commit's
    plan of ``darl reproduce --preset quick --seeds 10`` gives every recorded job the inputs
    (config, episodes, seeds, upstream jobs) that its record was made with, so each one counts
    as done (darl.reproduce.jobdirs). A change to the preset or to the job inputs that would
    retrain the table fails here."""
    base = zoo.root() / "quick"
    done = {p.parent.relative_to(base).as_posix(): p for p in base.rglob("done.json")}
    if not done:
        pytest.skip("no quick records shipped")
    jobs = {j.out: j for j in rj.plan_jobs("quick", 10, (), None, rj.eval_sizes("quick"), False)}
    stale = [
        out
        for out, p in done.items()
        if out not in jobs or json.loads(p.read_text())["inputs_sha"] != jobs[out].inputs_sha
    ]
    assert not stale, f"{len(stale)} of {len(done)} records no longer match: {stale[:5]}"
