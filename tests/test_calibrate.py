"""The docs/spec.md §5 calibration of the experts' controller (``darl controller calibrate``), the
reference recipe's config, the named shipped controllers and the ``experts,c=NAME`` variant."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl import cli
from darl.agents.controller import (
    NAMED_CONTROLLERS,
    controller_from,
    load_controller,
    shipped_controller,
    shipped_controller_dir,
)
from darl.agents.networks import Actor
from darl.controller import calibrate as cal
from darl.evaluate.expert_specs import parse_expert_variant
from darl.evaluate.players import _allowed, resolve_adversaries
from darl.runfmt.config import load_config
from darl.world import stage2

T = stage2.TEST_PROTOCOL


def test_reference_recipe_config_and_activation_names():
    c = load_config("paper")
    s = c.controller_sac
    assert (s.hidden, s.activation, s.actor_lr, s.training_intensity, s.target_entropy) == (
        (256, 256),
        "tanh",
        3e-4,
        3.0,
        0.1,
    )
    assert (s.batch_size, s.gamma) == (256, 0.99)
    assert c.controller.total_steps == 20_000_000 and c.controller.candidate_interval > 0
    assert c.sac.activation == "relu"  # the evader keeps the ReLU of docs/spec.md §7
    with pytest.raises(ValueError, match=r"controller_sac\.activation.*relu.*tanh"):
        load_config("smoke", ['controller_sac.activation="sigmoid"'])
    with pytest.raises(ValueError, match=r"controller\.candidate_interval"):
        load_config("smoke", ["controller.candidate_interval=-1"])


def test_tanh_activation_changes_the_network_not_its_parameters():
    x = jnp.linspace(-3, 3, 12).reshape(2, 6)
    relu, tanh = Actor((8, 8), 3), Actor((8, 8), 3, activation="tanh")
    p = relu.init(jax.random.key(0), x)
    assert jax.tree.structure(p) == jax.tree.structure(tanh.init(jax.random.key(0), x))
    m_r, _ = relu.apply(p, x)
    m_t, _ = tanh.apply(p, x)
    assert not np.allclose(np.asarray(m_r), np.asarray(m_t))
    with pytest.raises(ValueError, match="activation must be one of"):
        Actor((8,), 3, activation="gelu").init(jax.random.key(0), x)


def test_named_controllers_ship_with_the_package():
    assert set(NAMED_CONTROLLERS) == {"calibrated", "strong"}
    default, strong = shipped_controller(), shipped_controller("strong")
    assert controller_from(None) is default and controller_from("strong") is strong
    assert default.sha256 != strong.sha256
    for name in NAMED_CONTROLLERS:
        d = shipped_controller_dir(name)
        assert (d / "controller.msgpack").is_file() and (d / "controller.json").is_file()
        assert load_controller(d).sha256 == shipped_controller(name).sha256
    assert strong.activation == "relu"
    with pytest.raises(ValueError, match="controller name must be one of"):
        shipped_controller("weak")


def test_expert_variant_with_a_named_controller():
    assert parse_expert_variant("experts,c=strong", _allowed("adversaries")) == (
        "experts",
        None,
        None,
        None,
        False,
        "strong",
    )
    assert parse_expert_variant("blocker,det,c=strong,N=30", _allowed("adversaries"))[3:] == (
        30,
        True,
        "strong",
    )
    for bad, match in (
        ("experts,c=weak", "must be one of calibrated, strong"),
        ("experts,c=strong,c=strong", "c is given twice"),
        ("lqr-experts,c=strong", "R=W"),
    ):
        with pytest.raises(ValueError, match=match):
            resolve_adversaries(bad, T)
    a = resolve_adversaries("experts,c=strong", T)
    b = resolve_adversaries("experts", T, controller="strong")
    assert a.name == "experts,c=strong" and b.name == "experts"
    # the named controller drives the experts: same actions as --controller strong
    state, obs = stage2.reset(jax.random.key(1), T)
    key = jax.random.key(2)
    ua, _ = a.act(key, obs["adversary"], state, a.init(key, state))
    ub, _ = b.act(key, obs["adversary"], state, b.init(key, state))
    uc, _ = (d := resolve_adversaries("experts", T)).act(
        key, obs["adversary"], state, d.init(key, state)
    )
    np.testing.assert_array_equal(np.asarray(ua), np.asarray(ub))
    assert not np.allclose(np.asarray(ua), np.asarray(uc))


def test_judge_scores_against_the_spec_table():
    exact = {
        ev: {k: {"pct": v, "ci95_pct": [v, v]} for k, v in figs.items()}
        for ev, figs in cal.SPEC_TARGETS.items()
    }
    score, checks = cal.judge(exact)
    assert score == 0.0 and all(c["pass"] for c in checks.values())
    exact["scripted"]["success"]["pct"] = cal.SPEC_TARGETS["scripted"]["success"] + 9.0
    score, checks = cal.judge(exact)
    assert score == pytest.approx(1.5) and not checks["scripted/success"]["pass"]
    assert checks["reactive/success"]["pass"]


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_calibrate_command_writes_targets_and_rates(tmp_path, capsys):
    out = tmp_path / "cal"
    argv = ["controller", "calibrate", "--episodes", "6", "--batch", "6", "--out", str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "target % (docs/spec.md §5)" in text and "| scripted | success |" in text
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["targets_pct"] == cal.SPEC_TARGETS
    assert doc["tolerance_pp"]["scripted/success"] == 6.0
    (rec,) = doc["ranked"]
    assert rec["sha256"] == shipped_controller().sha256 and rec["episodes"] == 6
    for ev in ("scripted", "reactive"):
        total = sum(rec["rates"][ev][k]["pct"] for k in ("failure", "partial", "success"))
        assert total == pytest.approx(100.0)
    assert set(rec["go_to_goal"]) == {"mean", "sampled", "ok"}
    # same seed, same result; the figures are those of `darl evaluate` on the same episodes
    again = cal.calibrate(shipped_controller(), episodes=6, seed=11, batch=6)
    assert again["rates"] == rec["rates"]
    from darl.evaluate.players import resolve_evader
    from darl.evaluate.protocol import evaluate

    r = evaluate(resolve_evader("reactive", T), resolve_adversaries("experts", T), T, 6, 11, 6)
    assert 100 * r["success"]["rate"] == pytest.approx(rec["rates"]["reactive"]["success"]["pct"])


def test_calibrate_names_what_is_missing(tmp_path):
    assert cli.main(["controller", "calibrate", "--controller", str(tmp_path)]) == 2
    assert cli.main(["controller", "calibrate", "--controller", str(tmp_path / "no")]) == 2


def test_evaluation_json_names_the_controller(tmp_path):
    from darl.evaluate.players import adversary_controller

    default, strong = shipped_controller().sha256, shipped_controller("strong").sha256
    assert adversary_controller("experts") == {
        "controller": "calibrated",
        "controller_sha256": default,
    }
    assert adversary_controller("blocker,det,c=strong")["controller_sha256"] == strong
    assert adversary_controller("experts", "strong")["controller_sha256"] == strong
    assert adversary_controller("lqr-experts,R=1000") is None
    assert adversary_controller("zero") is None
    out = tmp_path / "ev"
    argv = ["evaluate", "--adversaries", "experts,c=strong", "--adversaries", "zero"]
    assert cli.main(argv + ["--episodes", "4", "--batch", "4", "--out", str(out)]) == 0
    rows = json.loads((out / "evaluation.json").read_text())
    assert rows[0]["controller_sha256"] == strong and "controller_sha256" not in rows[1]
