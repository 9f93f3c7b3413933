"""Stage I trainer at smoke size: update scheduling, curriculum, evaluation, exact resume."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl import cli
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config
from darl.train.logger import read_jsonl
from darl.train.stage1 import make_stage1_trainer, train_stage1
from darl.train.toolkit import (
    TrainingDiverged,
    check_finite,
    max_updates_per_iteration,
    update_ratio,
)


@pytest.fixture(scope="module")
def config():
    return load_config("smoke")


@pytest.fixture(scope="module")
def trainer(config):
    return make_stage1_trainer(config)


@pytest.fixture(scope="module")
def full_run(trainer, config, tmp_path_factory):
    out = tmp_path_factory.mktemp("s1_full")
    result = train_stage1(config, out, trainer=trainer)
    return out, result


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))


def test_update_ratio_is_exact():
    cfg = load_config("paper")  # the reference's RLlib rate: 0.64 / 256 = 1 update per 400
    assert update_ratio(cfg.sac) == (1, 400)
    assert update_ratio(load_config("paper", ["sac.training_intensity=3.0"]).sac) == (3, 256)
    assert max_updates_per_iteration(64, 3, 256) == 1
    cfg = load_config("smoke", ["sac.training_intensity=0.5", "sac.batch_size=3"])
    assert update_ratio(cfg.sac) == (1, 6)


def test_update_count_matches_intensity(full_run, config):
    out, result = full_run
    n = config.run.num_envs
    p, q = update_ratio(config.sac)
    iterations = result["env_steps"] // n
    learning_iterations = iterations - math.ceil(config.sac.warmup_steps / n)
    # floor(inserted-after-warm-up * intensity / batch), exactly (integer credit)
    assert result["updates"] == (learning_iterations * n * p) // q
    assert result["env_steps"] == 512


def test_logs_curriculum_and_evaluation(full_run, config):
    out, result = full_run
    rows = read_jsonl(out / "metrics.jsonl")
    assert rows[0]["step"] == 0 and "eval/success_rate" in rows[0]  # untrained policy
    rows = rows[1:]
    obst = [r["curriculum/num_obstacles"] for r in rows]
    assert obst[0] == config.stage1.o_min and obst[-1] == config.stage1.o_max
    assert obst == sorted(obst)
    evals = [r for r in rows if "eval/success_rate" in r]
    assert len(evals) == 512 // config.run.eval_interval
    last = evals[-1]
    total = sum(last[f"eval/{k}_rate"] for k in ("goal", "collision", "out_of_bounds", "timeout"))
    assert total == pytest.approx(1.0)
    assert any("train/critic_loss" in r for r in rows)
    for name in ("config.json", "versions.json", "checkpoint.msgpack", "evader.msgpack"):
        assert (out / name).exists()
    assert list((out / "tb").iterdir())
    assert ckpt.read_metadata(out)["kind"] == "stage1"


def test_resume_reproduces_uninterrupted_run(full_run, trainer, config, tmp_path):
    out_full, result_full = full_run
    part = train_stage1(config, tmp_path, stop_after_chunks=3, trainer=trainer)
    assert part["env_steps"] == 3 * config.run.num_envs * config.run.chunk_iterations
    with pytest.raises(ValueError, match="--resume"):
        train_stage1(config, tmp_path, trainer=trainer)
    resumed = train_stage1(config, tmp_path, resume=True, trainer=trainer)
    assert resumed["env_steps"] == result_full["env_steps"]
    assert resumed["updates"] == result_full["updates"]
    assert _leaves_equal(resumed["final_state"], result_full["final_state"])
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [r["step"] for r in read_jsonl(out_full / "metrics.jsonl")]


def test_resume_needs_a_checkpoint(config, trainer, tmp_path):
    with pytest.raises(FileNotFoundError):
        train_stage1(config, tmp_path, resume=True, trainer=trainer)


def test_warmup_is_random_then_policy(trainer):
    state = trainer.init(jax.random.PRNGKey(1))
    # during the warm-up no update happens
    state, acc = trainer.chunk(state, jnp.int32(1))
    assert int(acc["updates"]) == (16 * 4 - 32) * 3 // 16
    assert int(state.buffer.count.sum()) == 16 * 4


def test_check_finite_names_the_loss():
    check_finite({"train/critic_loss": 1.0})
    with pytest.raises(TrainingDiverged, match="train/critic_loss"):
        check_finite({"train/critic_loss": float("nan"), "train/actor_loss": 0.0})


def test_cli_errors(tmp_path, capsys):
    rc = cli.main(
        ["train", "stage1", "--preset", "smoke", "--out", str(tmp_path), "--set", "sac.nosuch=1"]
    )
    assert rc == 2
    assert "sac.nosuch" in capsys.readouterr().err
    rc = cli.main(
        ["train", "stage1", "--preset", "smoke", "--out", str(tmp_path / "x"), "--resume"]
    )
    assert rc == 2


def test_cli_stage1_end_to_end(full_run, tmp_path, capsys):
    # the CLI builds the same smoke config, so it reuses the cached compiled trainer
    out = tmp_path / "run"
    args = ["train", "stage1", "--preset", "smoke", "--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert '"env_steps": 512' in printed
    assert f'"updates": {full_run[1]["updates"]}' in printed
    assert (out / "evader.msgpack").exists() and (out / "config.json").exists()
    assert cli.main(args) == 2  # refuses to overwrite without --resume


def test_stage2_from_a_stage1_run_of_another_world_names_the_setting(tmp_path):
    from darl.train.stage1 import _world_hint

    cfg = load_config("smoke", ["env.histogram_bins=8"])
    (tmp_path / "config.json").write_text(cfg.to_json())
    hint = _world_hint(tmp_path, load_config("smoke").stage1_env().evader_obs_dim)
    assert f"saw {6 + 8 * 8} observation values: histogram_bins=8" in hint
    assert "--set env.histogram_bins=8" in hint
    assert _world_hint(tmp_path, cfg.stage1_env().evader_obs_dim) == ""


def test_sample_many_draws_only_sampleable_rows():
    from darl.agents import replay

    buf = replay.init_buffer(16, 2, 1, 0, 1)
    insert = jax.jit(replay.insert)
    for t in range(5):
        obs = jnp.array([[t], [100 + t]], jnp.float32)
        trunc = jnp.array([t == 2, False])
        buf = insert(
            buf, obs, jnp.zeros((2, 1)), jnp.zeros(2), jnp.zeros(2), trunc, jnp.ones(2, bool)
        )
    out = jax.jit(replay.sample_many, static_argnums=(2, 3))(buf, jax.random.PRNGKey(0), 7, 32)
    assert out["obs"].shape == (7, 32, 1)
    assert bool(out["nonempty"]) and int(jax.jit(replay.size)(buf)) == 7  # 8 rows - truncated
    drawn = set(np.asarray(out["obs"]).ravel().tolist())
    assert drawn <= {0.0, 1.0, 3.0, 100.0, 101.0, 102.0, 103.0}
    assert len(drawn) == 7  # every sampleable row appears in 224 draws
    nxt = np.asarray(out["next_obs"]).ravel() - np.asarray(out["obs"]).ravel()
    assert np.all(nxt == 1.0)


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bfloat16_run_independent_of_chunking():
    """bfloat16 acting kernels are cast once per update round; the run must not depend on
    where chunks end (1-iteration vs 6-iteration chunks, bit for bit)."""
    ov = ['sac.matmul_dtype="bfloat16"', "sac.warmup_steps=32"]
    states = []
    for iterations, chunks in ((1, 24), (6, 4)):
        trainer = make_stage1_trainer(
            load_config("smoke", [*ov, f"run.chunk_iterations={iterations}"])
        )
        state = trainer.init(jax.random.PRNGKey(3))
        for _ in range(chunks):
            state, _ = trainer.chunk(state, jnp.int32(2))
        states.append(jax.device_get(state))
    assert int(states[0].num_updates) > 4
    assert _leaves_equal(states[0], states[1])
