"""Actor snapshots (``run.snapshot_interval``): a run writes its evader's actor every so many
env steps as an actor-only directory that ``darl evaluate`` plays, Stage II in its evader
phase only, and the snapshots do not change the training (the same weights bit for bit).

The configs are tests/test_resume_exact.py's, and ``run.snapshot_interval`` does not key the
compiled programs (:meth:`TrainConfig.for_compile`), so the suite compiles them once."""

import jax
import pytest
from test_resume_exact import STAGE2, assert_same, leaf_hashes

from darl.evaluate import loaders
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.actor_record import snapshot_dir, snapshot_steps
from darl.runfmt.config import load_config
from darl.train.stage1 import make_stage1_trainer, train_stage1
from darl.train.stage2 import make_stage2_trainer, train_stage2


def test_snapshot_interval_is_checked():
    with pytest.raises(ValueError, match="run.snapshot_interval"):
        load_config("smoke", ["run.snapshot_interval=-1"])


def test_stage1_snapshots_every_interval(tmp_path):
    base = load_config("smoke")
    config = load_config("smoke", ["run.snapshot_interval=128"])
    trainer = make_stage1_trainer(config)
    assert trainer.chunk is make_stage1_trainer(base).chunk  # one compilation for both
    out = train_stage1(config, tmp_path / "s1", trainer=trainer)
    steps = snapshot_steps(tmp_path / "s1")
    assert steps == list(range(128, config.stage1.total_steps + 1, 128))
    meta = ckpt.read_metadata(snapshot_dir(tmp_path / "s1", steps[-1]), "evader_actor")
    assert meta["extra"] == {"stage": "stage1", "method": "BE"} and meta["step"] == steps[-1]
    last = snapshot_dir(tmp_path / "s1", steps[-1])
    params = config.stage2_test_env()
    _, snap = loaders.load_evader_actor(last, params)
    assert leaf_hashes(snap) == leaf_hashes(out["final_state"].learner.actor_params)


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
