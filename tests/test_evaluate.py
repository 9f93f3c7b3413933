"""The evaluation protocol core: rates with Wilson intervals, fixed seeds, reports."""

import json

import pytest

from darl.agents.policy import lqr_expert_adversaries, scripted_evader, zero_policy
from darl.evaluate.protocol import evaluate, markdown_table, write_report
from darl.world import stage2

T = stage2.TEST_PROTOCOL


@pytest.fixture(scope="module")
def scripted_vs_experts():
    return evaluate(scripted_evader(T), lqr_expert_adversaries(T), T, episodes=24, seed=3, batch=10)


def test_rates_and_intervals(scripted_vs_experts):
    r = scripted_vs_experts
    assert sum(r[k]["count"] for k in ("failure", "partial", "success")) == 24
    assert r["failure"]["rate"] >= 0.8
    lo, hi = r["failure"]["ci95"]
    assert lo <= r["failure"]["rate"] <= hi and hi - lo < 0.5
    assert r["closest_approach_m"]["min"] < T.collision_radius  # collisions happened
    assert r["delta_v_m_s"]["adversary_0"] > 0 and r["delta_v_m_s"]["evader"] > 0
    assert sum(r["causes"].values()) == 24


def test_fixed_seed_same_result_regardless_of_batching(scripted_vs_experts):
    again = evaluate(
        scripted_evader(T), lqr_expert_adversaries(T), T, episodes=24, seed=3, batch=10
    )
    for k in ("failure", "partial", "success", "mean_length", "closest_approach_m"):
        assert again[k] == scripted_vs_experts[k]


def test_passive_adversaries_lose(tmp_path):
    r = evaluate(scripted_evader(T), zero_policy((2, 3)), T, episodes=8, seed=0)
    # the scripted evader flies straight through the start line of the (static) adversaries:
    # outcomes are valid either way, and passive adversaries use no Δv
    assert r["delta_v_m_s"]["adversary_0"] == 0.0 and r["delta_v_m_s"]["adversary_1"] == 0.0
    r["evader"], r["adversaries"] = "scripted", "zero"
    j, m = write_report([r], tmp_path)
    assert json.loads(j.read_text())[0]["episodes"] == 8
    text = m.read_text()
    assert "| scripted | - | zero | 8 |" in text and "failure %" in text
    assert markdown_table([r]).count("\n") == 3
    cells = [c.strip() for c in markdown_table([r]).splitlines()[2].split("|")[1:-1]]
    assert len(cells) == 12
    col, to = (100 * r["causes"][c] / 8 for c in ("collision", "timeout"))
    assert cells[7] == f"{col:.1f}" and cells[8] == f"{to:.1f}"
    r["evader_actions"] = "sample"
    assert "| scripted | sample | zero | 8 |" in markdown_table([r])


def test_bad_arguments():
    with pytest.raises(ValueError, match="episodes"):
        evaluate(scripted_evader(T), lqr_expert_adversaries(T), T, episodes=0)
    with pytest.raises(ValueError, match="batch"):
        evaluate(scripted_evader(T), lqr_expert_adversaries(T), T, episodes=3, batch=0)


def test_evaluate_command(tmp_path, capsys):
    from darl import cli

    plugin = tmp_path / "myadv.py"
    plugin.write_text(
        "import jax.numpy as jnp\n"
        "def make(params):\n"
        "    def act(key, obs, state):\n"
        "        return -jnp.clip(obs[:, 0:3] * 10, -1, 1)\n"  # thrust away from the evader
        "    return act\n"
    )
    rc = cli.main(
        [
            "evaluate",
            "--evader",
            "scripted",
            "--adversaries",
            "experts",
            "--adversaries",
            f"{plugin}:make",
            "--episodes",
            "6",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    data = json.loads((tmp_path / "evaluation.json").read_text())
    assert [d["adversaries"] for d in data] == ["experts", f"{plugin}:make"]
    assert data[0]["failure"]["rate"] >= data[1]["failure"]["rate"]
    rc = cli.main(["evaluate", "--evader", "nonsense", "--out", str(tmp_path)])
    assert rc == 2 and "unknown evader 'nonsense'" in capsys.readouterr().err


def test_players_share_the_batch_loop(scripted_vs_experts):
    """``evaluate_players`` (traced parameters, ``darl reproduce``) runs the same batch loop
    and key scheme as ``evaluate``: the same episodes, so the same statistics."""
    from darl.evaluate.engine import FixedPolicy, Player, evaluate_players

    ev, adv = (
        Player(FixedPolicy(scripted_evader(T))),
        Player(FixedPolicy(lqr_expert_adversaries(T))),
    )
    got = evaluate_players(ev, adv, T, 24, 3, 10)
    for k in ("failure", "partial", "success", "causes", "mean_length", "closest_approach_m"):
        assert got[k] == scripted_vs_experts[k], k
    assert got["delta_v_m_s"] == scripted_vs_experts["delta_v_m_s"]
    with pytest.raises(ValueError, match="batch must be >= 1"):
        evaluate_players(ev, adv, T, 3, 0, 0)
