"""The native vector envs (darl.envs.vector) through gymnasium.make_vec."""

from __future__ import annotations

import importlib.util
import json
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import darl  # noqa: F401  (registers the gymnasium ids)
from darl.bench import adapters as adapter_bench

IDS = ["darl/ObstacleAvoidance-v0", "darl/CatMouseVsExperts-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_next_step(env_id):
    venv = gymnasium.make_vec(
        env_id, num_envs=3, vectorization_mode="vector_entry_point", max_steps=4
    )
    assert isinstance(venv, VectorEnv) and venv.num_envs == 3
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.observation_space.shape == (3, 906)
    obs, infos = venv.reset(seed=7)
    # env i starts the single env's episode of seed 7 + i
    single = gymnasium.make(env_id, max_steps=4)
    for i in range(3):
        np.testing.assert_array_equal(single.reset(seed=7 + i)[0], obs[i])
    s_obs = [single.reset(seed=8)[0]]
    acts = np.random.default_rng(0).uniform(-1, 1, (6, 3, 3)).astype(np.float32)
    for t in range(6):
        obs, rew, term, trunc, infos = venv.step(acts[t])
        assert obs.dtype == np.float32 and rew.shape == (3,) and infos["_outcome"].all()
        if t < 4:
            s_obs.append(single.step(acts[t, 1])[0])
            # the same episode as the single env (batched float ops: rounding differences only)
            np.testing.assert_allclose(s_obs[-1], obs[1], rtol=1e-5, atol=1e-6)
        if t == 3:
            assert trunc.all() and list(infos["outcome"]) == ["failure"] * 3
            assert list(infos["cause_name"]) == ["timeout"] * 3
        if t == 4:  # the reset step: action ignored, reward 0, no flags
            assert not (term | trunc).any() and (rew == 0).all() and (infos["t"] == 0).all()
            assert list(infos["outcome"]) == ["running"] * 3
        if t == 5:
            assert (infos["t"] == 1).all()
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 3\)"):
        venv.step(np.zeros((2, 3)))
    venv.close()


def test_make_vec_same_step_and_errors():
    venv = gymnasium.make_vec(IDS[0], num_envs=2, max_steps=3, autoreset_mode="SameStep")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    with pytest.raises(RuntimeError, match="call reset"):
        venv.step(np.zeros((2, 3)))
    venv.reset(seed=0)
    for _ in range(3):
        obs, rew, term, trunc, infos = venv.step(np.zeros((2, 3), np.float32))
    assert trunc.all() and infos["_final_obs"].all() and (infos["t"] == 0).all()
    assert infos["final_obs"].shape == (2, 906) and not np.array_equal(infos["final_obs"], obs)
    assert list(infos["final_info"]["outcome"]) == ["failure"] * 2
    with pytest.raises(ValueError, match="num_envs"):
        gymnasium.make_vec(IDS[0], num_envs=0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        gymnasium.make_vec(IDS[0], num_envs=2, autoreset_mode="Sometimes")
    with pytest.raises(ValueError, match="bogus"):
        gymnasium.make_vec(IDS[0], num_envs=2, bogus=1)
    with pytest.raises(ValueError, match="foo"):
        venv.reset(options={"foo": 1})


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_vector_bench_helper():
    # SameStep at N = 4: shares its compilation with test_bench_envs_cli_small (all three
    # bench tests of the module run in the slow step)
    rate = adapter_bench.vector_steps_per_second(
        IDS[0], num_envs=4, n_steps=5, seed=0, autoreset_mode="SameStep"
    )
    assert rate > 0


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_envs_cli_small(tmp_path, capsys):
    # darl bench envs at tiny sizes: the adapters' rows beside the raw batched env (no timing
    # asserts); N = 256 is not measured, so the target is not decided
    from darl.cli import main

    out = tmp_path / "envs.json"
    argv = ["bench", "envs", "--batch-sizes", "2", "--steps", "2", "--repeats", "1"]
    argv += ["--adapter-steps", "6", "--vector-sizes", "4", "--adapter-envs", "ObstacleAvoidance"]
    assert main([*argv, "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == result
    rep = result["adapters"]
    assert (
        rep["vector_sizes"] == [4] and "lax.scan" in rep["method"] and "Not timed" in rep["method"]
    )
    have_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    assert "CatMouseVsExperts" not in rep
    rows = rep["ObstacleAvoidance"]
    assert set(rows) == {"gymnasium_1", "vector_4", "sb3_4"}
    for key in ("gymnasium_1", "vector_4", *(["sb3_4"] if have_sb3 else [])):
        r = rows[key]
        assert r["steps_per_s"] > 0 and r["raw_steps_per_s"] > 0
        assert r["ratio"] == pytest.approx(r["steps_per_s"] / r["raw_steps_per_s"])
    # the single env and the vector envs at N = 4 stand beside their own raw rates (N = 1, 4)
    assert rows["gymnasium_1"]["raw_steps_per_s"] != rows["vector_4"]["raw_steps_per_s"]
    if have_sb3:
        assert rows["sb3_4"]["raw_steps_per_s"] == rows["vector_4"]["raw_steps_per_s"]
    else:
        assert rows["sb3_4"] == {"skipped": adapter_bench.SB3_MISSING}
    assert rep["pettingzoo_catmouse_v0"] > 0
    assert rep["target"]["met"] is None and "N = 256" in rep["target"]["note"]
    assert rep["target"]["description"] == adapter_bench.TARGET


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_adapter_report_without_sb3(monkeypatch):
    # SB3 absent (None in sys.modules makes the import fail): its rows say so; the compiled
    # programs are those of test_bench_envs_cli_small (same module), so this is cheap
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    rep = adapter_bench.adapter_report(6, (4,), 1, envs=("ObstacleAvoidance",))
    assert rep["ObstacleAvoidance"]["sb3_4"] == {"skipped": adapter_bench.SB3_MISSING}
    assert "pip install -e '.[clients]'" in adapter_bench.SB3_MISSING
    assert rep["ObstacleAvoidance"]["vector_4"]["steps_per_s"] > 0


def test_bench_envs_bad_sizes():
    from darl.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "envs", "--vector-sizes", "16,0"])
    with pytest.raises(ValueError, match="vector_sizes entries must be integers >= 1"):
        adapter_bench.adapter_report(vector_sizes=(16, 0))
    with pytest.raises(ValueError, match=r"envs must be names among \['ObstacleAvoidance'"):
        adapter_bench.adapter_report(envs=("CartPole",))
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        adapter_bench.raw_vector_steps_per_second(IDS[0], num_envs=0)
