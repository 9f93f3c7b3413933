"""The controller task, its trainer and the shipped controller c() (docs/spec.md §5)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl import cli
from darl.agents.controller import (
    REFERENCE_RESPONSE,
    load_controller,
    response_table,
    shipped_controller,
    shipped_controller_dir,
)
from darl.world import controller as task
from darl.world.common import GOAL, OUT_OF_BOUNDS, RUNNING

P = task.ControllerTaskParams()


def test_reset_draws_the_reference_starts():
    states, obs = jax.vmap(lambda k: task.reset(k, P))(jax.random.split(jax.random.key(0), 512))
    speed = np.linalg.norm(np.asarray(states.vel), axis=-1)
    assert np.all(speed <= 0.01 + 1e-7) and speed.max() > 0.008
    np.testing.assert_allclose(np.linalg.norm(np.asarray(states.goal), axis=-1), 40.0, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(states.pos), 0.0)
    # the observation is goal - state in m and m/s
    np.testing.assert_allclose(np.asarray(obs[:, :3]), np.asarray(states.goal), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(obs[:, 3:]), -np.asarray(states.vel), rtol=1e-6)


def _state(pos, vel, goal=(0.0, 0.0, 0.0)):
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return task.ControllerState(f(pos), f(vel), f(goal), jnp.zeros((), jnp.int32))


def test_rewards_and_endings():
    zero = jnp.zeros(3)
    # near the goal, slow: the 6-D tolerance is reached, +400
    s, obs, r, term, trunc, info = task.step(None, _state([0.05, 0, 0], [0, 0, 0]), zero, P)
    assert bool(term) and int(info["cause"]) == GOAL
    assert float(r) == pytest.approx(400.0 - float(info["distance"]) / 60.0, rel=1e-6)
    # 0.2 m away: running, -d/60
    s, obs, r, term, trunc, info = task.step(None, _state([0.2, 0, 0], [0, 0, 0]), zero, P)
    assert not bool(term) and int(info["cause"]) == RUNNING
    assert float(r) == pytest.approx(-0.2 / 60.0, rel=1e-3)
    # beyond 60 m: -400, terminated
    s, obs, r, term, trunc, info = task.step(None, _state([61.0, 0, 0], [0, 0, 0]), zero, P)
    assert bool(term) and int(info["cause"]) == OUT_OF_BOUNDS and float(r) < -400.0
    # the time limit
    st = _state([5.0, 0, 0], [0, 0, 0]).replace(t=jnp.int32(P.max_steps - 1))
    assert bool(task.step(None, st, zero, P)[4])
    with pytest.raises(ValueError, match="input_position_scale"):
        P.replace(input_position_scale=0.0)


def test_shipped_controller_reaches_the_goals_in_closed_loop():
    """From the task's starts (40 m goals), fed goal - state every step, the shipped controller
    ends at least 90% of 200 episodes within 1 m of the goal (the go-to-goal check of
    docs/spec.md §5), with mean and sampled actions; sampled, it reaches the task's 6-D
    tolerance (0.1) in 90%. The strong controller reaches the 6-D tolerance in 95% with both
    (its bound as the shipped one)."""
    for name, six_d in (("calibrated", (False, True)), ("strong", (True, True))):
        ctrl = shipped_controller(name)
        for det, tight in zip((True, False), six_d, strict=True):
            res = jax.jit(
                lambda k, det=det, ctrl=ctrl: task.closed_loop(
                    k, P, lambda kk, obs: ctrl.action(obs, kk, det), 200
                )
            )(jax.random.key(11))
            reached = np.asarray(res["cause"]) == GOAL
            near = reached | (np.asarray(res["final_distance"]) < 1.0)
            assert float(np.mean(near)) >= 0.9, (name, det, float(np.mean(near)))
            if tight:  # the strong controller keeps the bound it had as the shipped one
                floor = 0.95 if name == "strong" else 0.9
                assert float(np.mean(reached)) >= floor, (name, det, float(np.mean(reached)))
            assert np.all(np.asarray(res["length"]) <= P.max_steps)


def test_response_table_beside_the_reference():
    t = response_table(shipped_controller(), n_dirs=256)
    assert [r["distance_m"] for r in t["rows"]] == list(REFERENCE_RESPONSE)
    for r in t["rows"]:
        assert 0.0 <= r["norm_a"] <= np.sqrt(3.0) and -1.0 <= r["cosine"] <= 1.0
        assert (r["reference_norm_a"], r["reference_cosine"]) == REFERENCE_RESPONSE[r["distance_m"]]
    # a go-to-goal controller thrusts towards a held 1 m offset
    assert t["rows"][0]["cosine"] > 0.5 and t["rows"][0]["norm_a"] > 0.3
    assert len(t["bias_at_zero"]) == 3


def test_shipped_sidecar_records_how_it_was_trained():
    meta = json.loads((shipped_controller_dir() / "controller.json").read_text())
    assert meta["kind"] == "controller" and len(meta["sha256"]) == 64
    trained = meta["extra"]["trained"]
    for k in ("command", "env_steps", "seed", "candidate_at_env_step"):
        assert k in trained
    assert "darl train controller" in trained["command"]
    net = meta["extra"]["network"]
    assert (net["hidden"], net["activation"]) == ([256, 256], "tanh")  # the reference's recipe
    cal = meta["extra"]["calibration"]  # how it was chosen (docs/spec.md §5)
    assert cal["candidates_compared"] >= 10 and cal["seed11"]["score"] <= 1.0
    assert cal["seed12"]["score"] <= 1.0
    strong = json.loads((shipped_controller_dir("strong") / "controller.json").read_text())
    assert "wall_s" in strong["extra"]["trained"] and strong["sha256"] != meta["sha256"]
    assert all(isinstance(v[1], list) for v in meta["shapes"].values())


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_train_controller_command_smoke_resume_and_table(tmp_path, capsys):
    out = tmp_path / "ctl"
    argv = ["train", "controller", "--preset", "smoke", "--out", str(out), "--no-progress"]
    from darl.controller.train import train_controller
    from darl.runfmt.config import load_config

    config = load_config("smoke")
    # a killed run resumes exactly: 2 chunks, then the rest, equals one uninterrupted run
    train_controller(config, out, stop_after_chunks=2)
    assert not (out / "controller.msgpack").exists()
    assert cli.main(argv) == 2  # the directory holds a run: --resume is needed
    assert "pass --resume" in capsys.readouterr().err
    assert cli.main(argv + ["--resume"]) == 0
    ref = train_controller(config, tmp_path / "ref")
    a, b = load_controller(out), load_controller(tmp_path / "ref")
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert ref["env_steps"] == 512
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("eval/success_rate" in r for r in rows) and any(
        "train/critic_loss" in r for r in rows
    )
    assert (out / "tb").is_dir()
    meta = json.loads((out / "controller.json").read_text())
    assert meta["extra"]["trained"]["env_steps"] == 512
    # candidate actors every controller.candidate_interval (256) env steps, each a controller
    # directory with its evaluation's goal rates, the same on a resumed and an unbroken run
    from darl.controller.calibrate import controllers_of
    from darl.controller.train import candidate_dirs

    cands = candidate_dirs(out)
    assert [c.name for c in cands] == [c.name for c in candidate_dirs(tmp_path / "ref")]
    assert [int(c.name.removeprefix("step")) for c in cands] == [256, 512]
    cmeta = json.loads((cands[0] / "controller.json").read_text())["extra"]
    assert cmeta["trained"]["candidate_at_env_step"] == 256
    assert set(cmeta["trained"]["goal_rates"]) == {"mean", "sampled"}
    assert cmeta["network"]["activation"] == "tanh"
    found = controllers_of(out)  # the candidates, then the final controller
    assert [label for label, _ in found] == [str(c) for c in cands] + [str(out)]
    assert found[0][1].activation == "tanh"
    capsys.readouterr()
    assert cli.main(["controller", "--controller", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| 0.5 |" in text and "0.77" in text and "Closed loop" in text


def test_bad_controller_config_names_the_field():
    from darl.runfmt.config import load_config

    with pytest.raises(ValueError, match=r"controller\.total_steps"):
        load_config("smoke", ["controller.total_steps=0"])
    with pytest.raises(ValueError, match=r"controller_sac\.batch_size"):
        load_config("smoke", ["controller_sac.batch_size=0"])
    assert load_config("paper").controller_sac.hidden == (256, 256)
