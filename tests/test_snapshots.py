"""Actor snapshots (``run.snapshot_interval``): a run writes its evader's actor every so many
env steps as an actor-only directory that ``darl evaluate`` plays, Stage II in its evader
phase only, and the snapshots do not change the training (the same weights bit for bit).

The configs are tests/test_resume_exact.py's, and ``run.snapshot_interval`` does not key the
compiled programs (:meth:`TrainConfig.for_compile`), so the suite compiles them once."""

import jax
import numpy as np
import pytest
from test_resume_exact import STAGE2, assert_same, leaf_hashes

from darl.evaluate import loaders, players
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.evaluate.steady import ema_params, steady_scores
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
