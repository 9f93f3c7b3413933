"""Stage II's options beyond the paper at smoke size (docs/spec.md, departures): the adaptive
handover, the trust-region anchor to the Stage I evader, unopposed episodes, the cloning term,
and the run's diagnostics (the handover balance, the evaluation
against adversaries that never thrust)."""

import jax
import numpy as np
import pytest

from darl.train.config import load_config
from darl.train.logger import read_jsonl
from darl.train.stage2 import make_stage2_trainer, train_stage2
from darl.train.stage2_aids import (
    adversary_actions,
    term_weight,
)

BASE = [
    "stage2.method=darl",
    "run.num_envs=32",
    "run.chunk_iterations=4",
    "env.max_steps=3",
    "stage2.total_steps=2048",
    "stage2.t_update=1024",
    "stage2.kl_t_stop=768",
    "run.eval_interval=512",
    "run.eval_episodes=8",
    "run.checkpoint_interval=100000",
    "sac.buffer_capacity=2048",
    "adversary_sac.buffer_capacity=2048",
]
LEVERS = [
    "stage2.handover_win_rate=0.99",
    "stage2.anchor_kl=10.0",
    "stage2.anchor_kl_decay=512",
    "stage2.unopposed_fraction=0.5",
]


@pytest.fixture(scope="module")
def configs():
    return load_config("smoke", BASE), load_config("smoke", BASE + LEVERS)


@pytest.fixture(scope="module")
def evader(configs):
    return make_stage2_trainer(configs[0]).evader_sac.init(jax.random.PRNGKey(3))


@pytest.fixture(scope="module")
def lever_run(configs, evader, tmp_path_factory):
    out = tmp_path_factory.mktemp("levers") / "run"
    summary = train_stage2(configs[1], out, evader_learner=evader)
    return summary, read_jsonl(out / "metrics.jsonl")


def test_option_errors():
    for key, bad in (
        ("handover_win_rate", "1.0"),
        ("handover_win_rate", "-0.1"),
        ("anchor_kl", "-1.0"),
        ("anchor_kl_decay", "-5"),
        ("unopposed_fraction", "1.0"),
    ):
        with pytest.raises(ValueError, match=f"stage2.{key}"):
            load_config("smoke", [f"stage2.{key}={bad}"])


def test_term_weight_schedule():
    assert float(term_weight(np.int32(100), np.int32(100), 10.0, 0)) == 10.0
    assert float(term_weight(np.int32(5000), np.int32(100), 10.0, 0)) == 10.0
    assert float(term_weight(np.int32(100), np.int32(100), 10.0, 400)) == pytest.approx(10.0)
    assert float(term_weight(np.int32(300), np.int32(100), 10.0, 400)) == pytest.approx(5.0)
    assert float(term_weight(np.int32(900), np.int32(100), 10.0, 400)) == 0.0


def test_defaults_keep_the_paper_schedule(configs, evader):
    trainer = make_stage2_trainer(configs[0])
    state = trainer.init(jax.random.PRNGKey(0), evader)
    assert int(state.t_switch) == configs[0].stage2.t_update
    assert state.anchor is None and not bool(np.any(np.asarray(state.unopposed)))


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_levers_change_nothing_in_the_adversary_phase(configs, evader):
    """Until the handover the options are inert: the same adversaries, envs and evader, bit for
    bit, as a run without them."""
    plain, levers = (make_stage2_trainer(c) for c in configs)
    a = plain.init(jax.random.PRNGKey(0), evader)
    b = levers.init(jax.random.PRNGKey(0), evader)
    for _ in range(3):  # 3 chunks of 128 env steps, all before t_switch
        a, _ = plain.chunk(a)
        b, _ = levers.chunk(b)
    assert int(b.iteration) * 32 < int(b.t_switch)
    for field in ("adversaries", "evader", "env_state", "draw", "key", "adversary_credit"):
        for x, y in zip(
            jax.tree.leaves(getattr(a, field)), jax.tree.leaves(getattr(b, field)), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=field)
    # the anchor is the evader the run started from
    for x, y in zip(jax.tree.leaves(b.anchor), jax.tree.leaves(evader.actor_params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_adaptive_handover_and_its_measurement(lever_run, configs):
    summary, rows = lever_run
    warmup = configs[1].adversary_sac.warmup_steps
    hand = [r for r in rows if "handover/win_rate" in r]
    assert len(hand) == 1
    t_switch = hand[0]["handover/t_switch"]
    # 3-step episodes are never won, so the target 0.99 ends the phase at the first chunk end
    # after the adversaries' warm-up, long before t_update
    assert hand[0]["step"] == t_switch
    assert warmup < t_switch < configs[1].stage2.t_update
    assert 0.0 <= hand[0]["handover/win_rate"] <= 1.0
    assert {"handover/win_rate_0", "handover/win_rate_1"} <= set(hand[0])
    phase = {r["step"]: r["train/phase_evader"] for r in rows if "train/phase_evader" in r}
    assert all(v == float(s > t_switch) for s, v in phase.items())
    first_evader = [r for r in rows if r["step"] > t_switch and "evader/updates_in_chunk" in r]
    assert first_evader and first_evader[0]["evader/updates_in_chunk"] > 0
    assert all(r["evader/updates_in_chunk"] == 0 for r in rows if 0 < r["step"] <= t_switch)
    assert int(summary["evader_updates"]) > 0


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_anchor_and_unopposed_episodes_in_the_evader_phase(lever_run):
    _, rows = lever_run
    t_switch = next(r["handover/t_switch"] for r in rows if "handover/t_switch" in r)
    after = [r for r in rows if r["step"] > t_switch and r.get("evader/updates_in_chunk", 0)]
    weights = [r["evader/anchor_weight"] for r in after]
    assert weights[0] > weights[-1] >= 0.0 and max(weights) <= 10.0
    assert all(r["evader/anchor_kl"] >= 0.0 for r in after)
    assert all("train/unopposed_episodes" not in r for r in rows if 0 < r["step"] <= t_switch)
    shares = [r["train/unopposed_episodes"] / r["train/episodes"] for r in after[1:]]
    assert 0.3 < float(np.mean(shares)) < 0.7  # stage2.unopposed_fraction = 0.5


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_evaluations_include_unopposed_success(lever_run):
    _, rows = lever_run
    evals = [r for r in rows if "eval/success_rate" in r]
    assert evals and all(0.0 <= r["eval/zero/success_rate"] <= 1.0 for r in evals)
    assert all("eval/zero/timeout_rate" in r for r in evals)
    # the sampling evader's too, when the run evaluates it (run.eval_stochastic)
    assert all(
        ("eval_stochastic/zero/success_rate" in r) == ("eval_stochastic/success_rate" in r)
        for r in evals
    )


def test_unopposed_actions_only_in_the_evader_phase():
    """``adversary_actions`` zeroes the thrust of the episodes drawn unopposed, in the evader
    phase only, and leaves every action as it is when the option is off."""
    actions = np.ones((4, 2, 3), np.float32)
    unopposed = np.array([True, False, True, False])
    on = load_config("smoke", ["stage2.unopposed_fraction=0.5"]).stage2
    off = load_config("smoke").stage2
    out = np.asarray(adversary_actions(actions, on, True, unopposed))
    np.testing.assert_array_equal(out[[0, 2]], 0.0)
    np.testing.assert_array_equal(out[[1, 3]], 1.0)
    np.testing.assert_array_equal(np.asarray(adversary_actions(actions, on, False, unopposed)), 1.0)
    np.testing.assert_array_equal(np.asarray(adversary_actions(actions, off, True, unopposed)), 1.0)


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_teacher_bc_term_in_the_evader_phase(evader):
    """``stage2.teacher_bc`` adds the imitation term to the evader's updates (its metric
    ``teacher_mse`` in [0, 4], summed per chunk); here without the anchor (the study runs
    it with the anchor, both terms through :func:`darl.train.stage2_aids.evader_update`)."""
    cfg = load_config("smoke", BASE + ["stage2.teacher_bc=5.0"])
    trainer = make_stage2_trainer(cfg)
    st = trainer.init(jax.random.PRNGKey(0), evader)
    for _ in range(10):
        st, m = trainer.chunk(st)
    assert int(m["evader_updates"]) > 0
    mse = float(m["evader_metric_sums"]["teacher_mse"]) / int(m["evader_updates"])
    assert 0.0 < mse <= 4.0
    with pytest.raises(ValueError, match="stage2.teacher_bc"):
        load_config("smoke", ["stage2.teacher_bc=-1.0"])


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_teacher_bc_weight_decays_after_the_handover(evader):
    """With ``stage2.teacher_bc_decay=128`` the cloning weight is 5 at the handover (1024 env
    steps) and falls linearly to 0 at 1152: the chunk after the handover (1024-1151) updates
    with weights in (0, 5), mean about 2.5; the next (1152-1279) with weight 0 while the
    term's error is still measured; without the decay the weight stays 5."""

    def weights(extra):
        cfg = load_config("smoke", BASE + ["stage2.teacher_bc=5.0", *extra])
        trainer = make_stage2_trainer(cfg)
        st = trainer.init(jax.random.PRNGKey(0), evader)
        out = []
        for _ in range(10):
            st, m = trainer.chunk(st)
            n = int(m["evader_updates"])
            sums = m["evader_metric_sums"]
            out.append((n, float(sums["teacher_weight"]) / max(n, 1), float(sums["teacher_mse"])))
        return out

    decayed = weights(["stage2.teacher_bc_decay=128"])
    (n9, w9, _), (n10, w10, mse10) = decayed[8], decayed[9]
    assert n9 > 0 and n10 > 0
    assert 1.0 < w9 < 4.0, w9
    assert w10 == 0.0 and mse10 > 0.0
    (_, w_const, _) = weights([])[9]
    assert w_const == pytest.approx(5.0)
    with pytest.raises(ValueError, match="stage2.teacher_bc_decay"):
        load_config("smoke", ["stage2.teacher_bc_decay=-1"])
