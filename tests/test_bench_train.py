"""``darl bench train`` at smoke size: valid JSON with the expected keys (no timing asserts)."""

import json

import pytest

from darl.cli import main


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_train_smoke(tmp_path, capsys):
    out = tmp_path / "bench" / "train.json"
    rc = main(
        [
            "bench",
            "train",
            "--preset",
            "smoke",
            "--method",
            "sa",  # one adversary policy: the shortest compile
            "--num-envs",
            "4",
            "--iterations",
            "8",
            "--repeats",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed == written
    assert not list(out.parent.glob("*.tmp"))
    for key in ("machine", "load_avg_before", "load_avg_after", "method", "config", "phases"):
        assert key in written
    assert len(written["load_avg_before"]) == 3
    assert set(written["targets_met"]) == {"adversary", "adversary_all_in_game", "evader"}
    assert all(isinstance(v, bool) for v in written["targets_met"].values())
    cfg = written["config"]
    assert cfg["stage2_method"] == "sa" and cfg["n_policies"] == 1
    assert cfg["preset"] == "smoke" and cfg["num_envs"] == 4 and cfg["env_steps_per_chunk"] == 32
    assert cfg["evader_bytes_per_transition"] > 0
    assert cfg["matmul_dtype"] == cfg["adversary_matmul_dtype"] == "float32"
    for ph in ("adversary", "adversary_all_in_game", "evader"):
        p = written["phases"][ph]
        assert p["env_steps_per_s"] > 0
        assert p["updates_per_s"] > 0
        assert all(u > 0 for u in p["updates_per_chunk"])
        assert 0 < p["share_outside_updates"]
        # the time in updates and the share are two views of the same best chunk
        best = min(p["chunk_s"])
        assert abs(p["time_in_updates_s"] + p["time_no_updates_s"] - best) < 1e-9 or (
            p["time_in_updates_s"] == 0.0
        )
        if p["env_steps_per_s_updates_only"] is not None:
            assert p["env_steps_per_s_updates_only"] > p["env_steps_per_s"]
        t = p["targets"]
        assert t["env_steps_per_s"] == 2650.0 and t["share_outside_updates_max"] == 0.15
        assert isinstance(t["env_steps_per_s_met"], bool)
        assert isinstance(t["share_outside_updates_met"], bool)
    adv = written["phases"]["adversary"]
    assert 0 < adv["adversary_slot_activity"] <= 1
    # without the leash no adversary leaves: at least as many slots stay active
    full = written["phases"]["adversary_all_in_game"]
    assert adv["adversary_slot_activity"] <= full["adversary_slot_activity"] <= 1
    assert written["phases"]["no_updates"]["env_steps_per_s"] > 0


def test_bench_config_matmul_dtype():
    from darl.bench.train import bench_config

    cfg = bench_config("smoke", 4, 8, matmul_dtype="bfloat16")
    assert cfg.sac.matmul_dtype == cfg.adversary_sac.matmul_dtype == "bfloat16"
    assert bench_config("smoke", 4, 8).sac.matmul_dtype == "float32"


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_train_seeds_smoke(tmp_path, capsys):
    """``--seeds 1,2``: per seed count and phase, env steps/s summed over seeds and the wall
    time against one seed (the one-seed chunk of a separate run)."""
    out = tmp_path / "seeds.json"
    argv = ["bench", "train", "--preset", "smoke", "--method", "sa", "--num-envs", "4"]
    argv += ["--iterations", "8", "--repeats", "1", "--seeds", "1,2", "--out", str(out)]
    assert main(argv) == 0
    written = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == written
    assert written["config"]["seeds"] == [1, 2]
    assert set(written["seeds"]) == {"1", "2"}
    for k, row in written["seeds"].items():
        for phase in ("no_updates", "adversary", "evader"):
            r = row[phase]
            assert r["env_steps_per_s_summed"] == pytest.approx(int(k) * 32 / min(r["chunk_s"]))
            assert r["wall_ratio_vs_one_seed"] > 0
    assert written["seeds"]["1"]["evader"]["wall_ratio_vs_one_seed"] == 1.0
    assert written["seeds"]["2"]["evader"]["updates_per_s_summed"] > 0
    assert "K = 3 not measured" in written["target"]["note"]


def test_bench_train_seeds_refuses_bad_counts(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "train", "--seeds", "0,2"])
    assert "--seeds entries must be >= 1" in capsys.readouterr().err
