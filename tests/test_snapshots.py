"""Actor snapshots (``run.snapshot_interval``): a run writes its evader's actor every so many
env steps as an actor-only directory that ``darl evaluate`` plays, Stage II in its evader
phase only, and the snapshots do not change the training (the same weights bit for bit).

The configs are tests/test_resume_exact.py's, and ``run.snapshot_interval`` does not key the
compiled programs (:meth:`TrainConfig.for_compile`), so the suite compiles them once."""

import json

import jax
import numpy as np
import pytest
from test_resume_exact import STAGE2, assert_same, leaf_hashes

from darl.evaluate import loaders, players
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.evaluate.steady import ema_params, mean_last, steady_scores
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.actor_record import snapshot_dir, snapshot_steps
from darl.runfmt.config import load_config
from darl.train.stage1 import make_stage1_trainer, train_stage1
from darl.train.stage2 import make_stage2_trainer, train_stage2


def test_snapshot_interval_is_checked():
    with pytest.raises(ValueError, match="run.snapshot_interval"):
        load_config("smoke", ["run.snapshot_interval=-1"])


@pytest.fixture(scope="module")
def stage1_run(tmp_path_factory):
    """A smoke Stage I run with a snapshot every chunk (64 env steps): 8 snapshots."""
    base = load_config("smoke")
    config = load_config("smoke", ["run.snapshot_interval=64"])
    trainer = make_stage1_trainer(config)
    assert trainer.chunk is make_stage1_trainer(base).chunk  # one compilation for both
    d = tmp_path_factory.mktemp("snap1") / "s1"
    return config, d, train_stage1(config, d, trainer=trainer)


def test_stage1_snapshots_every_interval(stage1_run):
    config, d, out = stage1_run
    steps = snapshot_steps(d)
    assert steps == list(range(64, config.stage1.total_steps + 1, 64))
    meta = ckpt.read_metadata(snapshot_dir(d, steps[-1]), "evader_actor")
    assert meta["extra"] == {"stage": "stage1", "method": "BE"} and meta["step"] == steps[-1]
    _, snap = loaders.load_evader_actor(snapshot_dir(d, steps[-1]), config.stage2_test_env())
    assert leaf_hashes(snap) == leaf_hashes(out["final_state"].learner.actor_params)


def test_ema_params_averages_in_order():
    seq = [{"w": np.full(2, v, np.float32)} for v in (1.0, 3.0, 5.0)]
    got = [e["w"] for e in ema_params(seq, 0.5)]
    np.testing.assert_allclose(got, [[1, 1], [2, 2], [3.5, 3.5]])
    assert got[0].dtype == np.float32
    assert [e["w"][0] for e in ema_params(seq, 0.0)] == [1.0, 3.0, 5.0]
    with pytest.raises(ValueError, match="decay"):
        ema_params(seq, 1.0)


def test_steady_scores_read_the_snapshots(stage1_run):
    config, d, _ = stage1_run
    steps = snapshot_steps(d)
    kw = dict(endpoints=3, window=2, episodes=6, seed=3)
    r = steady_scores(d, ["zero"], decay=0.0, **kw)
    assert r["steps"] == steps[-3:]
    z = r["sets"]["zero"]
    assert sorted(z["snapshot"]) == [str(s) for s in steps[-4:]]
    params = config.stage2_test_env()
    adv = Player(FixedPolicy(players.resolve_adversaries("zero", params)))
    for s in steps[-4:]:  # each snapshot's success is its own evaluation's
        actor, p = loaders.load_evader_actor(snapshot_dir(d, s), params)
        got = evaluate_players(Player(actor, p), adv, params, 6, 3)["success"]["rate"]
        assert z["snapshot"][str(s)] == pytest.approx(got)
    snap = [z["snapshot"][str(s)] for s in steps[-4:]]
    assert z["final"]["values"] == snap[1:]
    assert z["mean_last"]["values"] == pytest.approx([np.mean(snap[i : i + 2]) for i in range(3)])
    assert z["ema"]["values"] == z["final"]["values"]  # decay 0: the EMA is the last actor
    assert z["final"]["sd"] == pytest.approx(np.std(snap[1:], ddof=1))
    with pytest.raises(ValueError, match="snapshots needed"):
        steady_scores(d, ["zero"], endpoints=8, window=2)


def test_stage2_snapshots_in_the_evader_phase_and_change_nothing(tmp_path):
    base = load_config("smoke", STAGE2)
    config = load_config("smoke", [*STAGE2, "run.snapshot_interval=1024"])
    trainer = make_stage2_trainer(config)
    assert trainer.chunk is make_stage2_trainer(base).chunk
    evader = trainer.evader_sac.init(jax.random.PRNGKey(42))
    plain = train_stage2(base, tmp_path / "plain", evader_learner=evader)
    snap = train_stage2(config, tmp_path / "snap", evader_learner=evader, trainer=trainer)
    assert_same(snap["final_state"], plain["final_state"], "Stage II with snapshots")
    assert snapshot_steps(tmp_path / "plain") == []
    # t_update = 2048: the actor before it is Stage I's; snapshots at 3072 and 4096
    assert snapshot_steps(tmp_path / "snap") == [3072, 4096]
    params = config.stage2_test_env()
    first = snapshot_dir(tmp_path / "snap", 3072)
    meta = ckpt.read_metadata(first, "evader_actor")
    assert meta["extra"] == {"stage": "stage2", "method": "DARL"}
    actor, a = loaders.load_evader_actor(first, params)
    _, b = loaders.load_evader_actor(snapshot_dir(tmp_path / "snap", 4096), params)
    assert actor.name == "DARL evader"
    final = snap["final_state"].evader.actor_params
    assert leaf_hashes(b) == leaf_hashes(final) and leaf_hashes(a) != leaf_hashes(final)


def test_mean_last_plays_the_last_snapshots(stage1_run):
    """The kept score of ``darl reproduce`` (``eval.steady_window``): the mean success of the
    last K snapshots, each on ``episodes // K`` episodes from the same starts."""
    config, d, _ = stage1_run
    steps = snapshot_steps(d)
    params = config.stage2_test_env()
    adv = Player(FixedPolicy(players.resolve_adversaries("zero", params)))
    r = mean_last(d, adv, params, episodes=7, seed=3, window=3)
    assert r["steps"] == steps[-3:] and r["episodes_each"] == 2 and r["window"] == 3
    for s, got in zip(steps[-3:], r["success"], strict=True):
        actor, p = loaders.load_evader_actor(snapshot_dir(d, s), params)
        want = evaluate_players(Player(actor, p), adv, params, 2, 3)["success"]["rate"]
        assert got == pytest.approx(want)
    assert r["mean"] == pytest.approx(np.mean(r["success"]))
    with pytest.raises(ValueError, match="9 actor snapshots needed"):
        mean_last(d, adv, params, episodes=20, seed=3, window=9)
    with pytest.raises(ValueError, match="window must be in"):
        mean_last(d, adv, params, episodes=2, seed=3, window=3)


def test_reproduce_eval_job_reports_the_kept_score(stage1_run, tmp_path):
    """With ``eval.steady_window`` the Table 1 jobs of trained evaders carry it, play the
    snapshots (:func:`mean_last`), and Table 1 gets the column; off, nothing changes."""
    import shutil

    from darl.reproduce import jobs as rj
    from darl.reproduce import onejob, tables

    config, d, _ = stage1_run
    ov = ["run.snapshot_interval=64"]
    sizes = rj.eval_sizes("smoke", episodes=4, batch=4, overrides=[*ov, "eval.steady_window=2"])
    plan = rj.plan_jobs("smoke", 1, ov, methods="EVADE,BE", sizes=sizes)
    by_id = {j.id: j for j in plan}
    job = by_id["eval/BE/seed0"]
    assert job.inputs["steady_window"] == 2
    assert "steady_window" not in by_id["eval/EVADE/seed0"].inputs
    assert all("steady_window" not in j.inputs for j in plan if j.kind == "sensitivity")
    off = rj.plan_jobs("smoke", 1, ov, methods="EVADE,BE", sizes=rj.eval_sizes("smoke", 4, batch=4))
    assert "steady_window" not in {j.id: j for j in off}["eval/BE/seed0"].inputs
    # run.snapshot_interval (0) is not hashed: the plain preset's jobs keep their hash
    plain = rj.config_sha(load_config("smoke"), "stage1")
    assert rj.config_sha(load_config("smoke", ["run.snapshot_interval=0"]), "stage1") == plain
    assert rj.config_sha(load_config("smoke", ov), "stage1") != plain

    shutil.copytree(d, tmp_path / job.inputs["evader"])
    (tmp_path / job.out).mkdir(parents=True)
    summary = onejob._eval(job, tmp_path)
    r = json.loads((tmp_path / job.out / "result.json").read_text())
    adv = Player(FixedPolicy(players.resolve_adversaries("experts", config.stage2_test_env())))
    want = mean_last(d, adv, config.stage2_test_env(), 4, job.inputs["eval_seed"], 4, 2)
    assert r["steady"] == want and summary["steady_success"] == want["mean"]

    entry = {"available": True, "episodes": 4, "seeds": [0], "steady": tables.pool_steady([r])}
    entry |= tables.pool([r])
    md = tables.table1_markdown({"methods": {"BE": entry, "EVADE": {"available": False}}})
    head, rule, be, evade = md.splitlines()
    assert "mean of the last 2 snapshots" in head
    assert head.count("|") == rule.count("|") == be.count("|") == evade.count("|")
    assert f"{100 * want['mean']:.1f}" in be.split("|")[10]
    assert "snapshots" not in tables.table1_markdown({"methods": {"BE": dict(entry, steady=None)}})
