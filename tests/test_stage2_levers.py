"""Stage II's options beyond the paper at smoke size (docs/spec.md, departures): unopposed
episodes, and the run's diagnostics (the handover balance, the evaluation against adversaries
that never thrust)."""

import jax
import numpy as np
import pytest

from darl.runfmt.config import load_config
from darl.runfmt.sections import RetiredOptionError
from darl.train.logger import read_jsonl
from darl.train.stage2 import make_stage2_trainer, train_stage2
from darl.train.stage2.aids import adversary_actions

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
LEVERS = ["stage2.unopposed_fraction=0.5"]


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
    with pytest.raises(ValueError, match="stage2.unopposed_fraction"):
        load_config("smoke", ["stage2.unopposed_fraction=1.0"])


@pytest.mark.parametrize(
    "setting",
    [
        "stage2.handover_win_rate=0.5",
        "stage2.anchor_kl=10.0",
        "stage2.anchor_kl_decay=512",
        "stage2.teacher_bc=50.0",
        "stage2.teacher_bc_decay=128",
    ],
)
def test_removed_aids_name_their_last_commit(setting):
    """The aids retired so that the learner keeps to the paper: any value but off is a
    :class:`RetiredOptionError` naming the last commit that has them; off still loads."""
    with pytest.raises(RetiredOptionError, match="git checkout 74e58d7"):
        load_config("smoke", [setting])
    assert load_config("smoke", [setting.split("=")[0] + "=0"]) == load_config("smoke")


def test_defaults_keep_the_paper_schedule(configs, evader):
    trainer = make_stage2_trainer(configs[0])
    state = trainer.init(jax.random.PRNGKey(0), evader)
    assert int(state.t_switch) == configs[0].stage2.t_update
    assert not bool(np.any(np.asarray(state.unopposed)))


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_levers_change_nothing_in_the_adversary_phase(configs, evader):
    """Until the handover the option is inert: the same adversaries, envs and evader, bit for
    bit, as a run without it."""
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


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_handover_at_t_update_and_its_measurement(lever_run, configs):
    summary, rows = lever_run
    hand = [r for r in rows if "handover/win_rate" in r]
    assert len(hand) == 1
    t_switch = hand[0]["handover/t_switch"]
    # the paper's fixed handover, measured at the end of the chunk that ends the phase
    assert hand[0]["step"] == t_switch == configs[1].stage2.t_update
    assert 0.0 <= hand[0]["handover/win_rate"] <= 1.0
    assert {"handover/win_rate_0", "handover/win_rate_1"} <= set(hand[0])
    phase = {r["step"]: r["train/phase_evader"] for r in rows if "train/phase_evader" in r}
    assert all(v == float(s > t_switch) for s, v in phase.items())
    first_evader = [r for r in rows if r["step"] > t_switch and "evader/updates_in_chunk" in r]
    assert first_evader and first_evader[0]["evader/updates_in_chunk"] > 0
    assert all(r["evader/updates_in_chunk"] == 0 for r in rows if 0 < r["step"] <= t_switch)
    assert int(summary["evader_updates"]) > 0


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_unopposed_episodes_in_the_evader_phase(lever_run):
    _, rows = lever_run
    t_switch = next(r["handover/t_switch"] for r in rows if "handover/t_switch" in r)
    after = [r for r in rows if r["step"] > t_switch and r.get("evader/updates_in_chunk", 0)]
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
