"""Learned players from training run directories (darl.evaluate.loaders).

One smoke-size Stage I run and one Stage II (MA: two adversary policies) run are made once for
the module. Their configs equal those ``darl reproduce --preset smoke`` builds for seed 0, so
the trainers' compiled functions are shared with tests/test_reproduce.py in one pytest process.
"""

import json
import shutil

import jax
import numpy as np
import pytest

from darl.evaluate import loaders, players
from darl.evaluate.engine import FixedPolicy, Player, evaluate_players
from darl.evaluate.protocol import evaluate
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config
from darl.train.stage1 import train_stage1
from darl.train.stage2 import train_stage2

OVERRIDES = ["run.seed=0", "run.progress=false"]
# every test loads the module's trained runs: the slow CI step (docs/test-suite.md)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    c1 = load_config("smoke", OVERRIDES)
    c2 = load_config("smoke", OVERRIDES + ["stage2.method=ma"])
    train_stage1(c1, root / "stage1")
    train_stage2(c2, root / "stage2_ma", evader_dir=root / "stage1")
    return {"root": root, "stage1": root / "stage1", "stage2": root / "stage2_ma", "config": c2}


@pytest.fixture(scope="module")
def params(runs):
    return runs["config"].stage2_test_env()


def _obs(params, key=0):
    from darl.world import stage2

    state, obs = stage2.reset(jax.random.key(key), params)
    return state, obs


def test_evader_policies_act_with_mean_or_sampled_actions(runs, params):
    state, obs = _obs(params)
    for d in (runs["stage1"], runs["stage2"]):
        pol = loaders.load_evader_policy(d, params, "mean")
        players.validate_policy(pol, params, "evader", str(d))
        carry = pol.init(jax.random.key(1), state)
        a1, _ = pol.act(jax.random.key(2), obs["evader"], state, carry)
        a2, _ = pol.act(jax.random.key(3), obs["evader"], None, carry)  # env_state ignored
        assert a1.shape == (3,)
        np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
        assert np.all(np.abs(np.asarray(a1)) <= 1.0)
        # the default samples (the paper's test): the key draws it, the same key repeats it
        sam = loaders.load_evader_policy(d, params)
        s1, _ = sam.act(jax.random.key(2), obs["evader"], state, carry)
        s2, _ = sam.act(jax.random.key(3), obs["evader"], state, carry)
        s1b, _ = sam.act(jax.random.key(2), obs["evader"], state, carry)
        assert not np.allclose(np.asarray(s1), np.asarray(s2))
        np.testing.assert_array_equal(np.asarray(s1), np.asarray(s1b))
        assert np.all(np.abs(np.asarray(s1)) <= 1.0)
    assert loaders.load_evader_policy(runs["stage1"], params).name == "BE evader"
    assert loaders.load_evader_policy(runs["stage2"], params).name == "MA evader"
    assert loaders.run_kind(runs["stage1"]) == "stage1"
    assert loaders.run_kind(runs["stage2"]) == "stage2"


def test_stage2_evader_weights_are_the_final_ones(runs, params):
    """The loaded actor is the final evader.* learner (not the Stage I one it started from)."""
    cfg = runs["config"]
    from darl.agents.sac import make_sac

    sac = make_sac(cfg.sac, params.evader_obs_dim, 3)
    template = jax.tree.map(
        lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(sac.init, jax.random.PRNGKey(0))
    )
    final, _ = ckpt.load_checkpoint(runs["stage2"], template, kind="stage2_evader", name="evader")
    _, p = loaders.load_evader_actor(runs["stage2"], params)
    for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(final.actor_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_players_checkpoint_hook_delegates(runs, params):
    pol = players.resolve_evader(str(runs["stage2"]), params)
    state, obs = _obs(params)
    a, _ = pol.act(jax.random.key(0), obs["evader"], state, pol.init(jax.random.key(0), state))
    ref = loaders.load_evader_policy(runs["stage2"], params)
    b, _ = ref.act(jax.random.key(0), obs["evader"], state, ())
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_adversary_policies_one_per_learned_policy(runs, params):
    pols = loaders.load_adversary_policies(runs["stage2"], params)
    assert [p.name for p in pols] == ["MA adversary 0", "MA adversary 1"]
    state, obs = _obs(params)
    acts = []
    for p in pols:
        players.validate_policy(p, params, "adversaries", p.name)
        a, _ = p.act(jax.random.key(0), obs["adversary"], state, p.init(jax.random.key(0), state))
        assert a.shape == (params.num_adversaries, 3)
        acts.append(np.asarray(a))
    # every slot is driven by the same actor: slot j's action is the actor on obs[j]
    actor, plist = loaders.load_adversary_actors(runs["stage2"], params)
    from darl.agents.sac import make_sac

    sac = make_sac(actor.config, actor.obs_dim, 3)
    for i, p in enumerate(plist):
        for j in range(params.num_adversaries):
            want = sac.act(p, obs["adversary"][j], jax.random.key(9), True)
            np.testing.assert_allclose(acts[i][j], np.asarray(want), rtol=1e-6, atol=1e-6)
    assert not np.allclose(acts[0], acts[1])  # two distinct policies


def test_learned_adversary_spec(runs, params, tmp_path, capsys):
    """``RUN_DIR#k`` names learned policy k of a Stage II run for ``darl evaluate`` / ``render``;
    bad indices, a bare multi-policy run and a Stage I run give errors naming the choices."""
    from darl import cli

    d = runs["stage2"]
    state, obs = _obs(params)
    pols = loaders.load_adversary_policies(d, params)
    for k in (0, 1):
        got = players.resolve_adversaries(f"{d}#{k}", params)
        a, _ = got.act(jax.random.key(0), obs["adversary"], state, got.init(None, state))
        b, _ = pols[k].act(jax.random.key(0), obs["adversary"], state, ())
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match=r"2 learned adversary policies; name one of .*#0, .*#1"):
        players.resolve_adversaries(str(d), params)
    for bad in ("2", "-1", "x", ""):
        with pytest.raises(ValueError, match=r"integer in \[0, 1\].*got"):
            players.resolve_adversaries(f"{d}#{bad}", params)
    with pytest.raises(ValueError, match="no learned adversaries"):
        players.resolve_adversaries(f"{runs['stage1']}#0", params)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        players.resolve_adversaries(str(tmp_path / "nope#0"), params)
    out = tmp_path / "eval"
    rc = cli.main(
        ["evaluate", "--evader", str(runs["stage1"]), "--adversaries", f"{d}#1",
         "--adversaries", "experts", "--episodes", "4", "--batch", "4", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    rows = json.loads((out / "evaluation.json").read_text())
    rows = rows["results"] if isinstance(rows, dict) else rows
    assert {r["adversaries"] for r in rows} == {f"{d}#1", "experts"}
    want = evaluate(loaders.load_evader_policy(runs["stage1"], params), pols[1], params, 4, 0, 4)
    got = next(r for r in rows if r["adversaries"] == f"{d}#1")
    assert got["causes"] == want["causes"] and got["success"] == want["success"]


def test_evaluate_players_matches_evaluate(runs, params):
    """Traced-parameter evaluation gives exactly the episodes of darl.evaluate.protocol."""
    experts = players.resolve_adversaries("experts", params)
    ref = evaluate(loaders.load_evader_policy(runs["stage1"], params), experts, params, 6, 3, 4)
    actor, p = loaders.load_evader_actor(runs["stage1"], params)
    got = evaluate_players(Player(actor, p), Player(FixedPolicy(experts)), params, 6, 3, 4)
    for k in ("failure", "partial", "success", "causes", "mean_length", "mean_evader_return"):
        assert got[k] == ref[k], k


def test_wrong_kind_errors(runs, params, tmp_path):
    with pytest.raises(ValueError, match="Stage I run.*no learned adversaries"):
        loaders.load_adversary_policies(runs["stage1"], params)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        loaders.load_evader_policy(tmp_path / "nope", params)
    with pytest.raises(FileNotFoundError, match="not a finished darl training run"):
        loaders.load_evader_policy(tmp_path, params)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        loaders.load_evader_policy(f, params)


def test_unfinished_run_error(runs, params, tmp_path):
    d = tmp_path / "partial"
    shutil.copytree(runs["stage1"], d)
    for name in ("evader", "evader.prev"):
        for p in ckpt.paths(d, name):
            p.unlink(missing_ok=True)
    with pytest.raises(ValueError, match="has not finished"):
        loaders.load_evader_policy(d, params)


def test_corrupt_checkpoint_errors(runs, params, tmp_path):
    d = tmp_path / "corrupt"
    shutil.copytree(runs["stage2"], d)
    data, _ = ckpt.paths(d, "evader")
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="corrupt"):
        loaders.load_evader_policy(d, params)
    data, _ = ckpt.paths(d, "checkpoint")
    data.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        loaders.load_adversary_policies(d, params)
    (d / "config.json").unlink()
    meta = json.loads(ckpt.paths(d, "evader")[1].read_text())
    assert meta["config"]  # the sidecar config is the fallback
    assert loaders.read_run_config(d).sac == runs["config"].sac


def test_observation_shape_mismatch_names_both(runs, params):
    other = params.replace(histogram_bins=params.histogram_bins + 1)
    n_run, n_par = params.evader_obs_dim, other.evader_obs_dim
    with pytest.raises(ValueError, match=rf"shape \({n_run},\).*shape \({n_par},\)"):
        loaders.load_evader_policy(runs["stage1"], other)
    three = params.replace(num_adversaries=3)
    with pytest.raises(
        ValueError, match=rf"\({params.adversary_obs_dim},\).*\({three.adversary_obs_dim},\)"
    ):
        loaders.load_adversary_policies(runs["stage2"], three)
    with pytest.raises(ValueError, match="observations of shape"):
        players.resolve_evader(str(runs["stage1"]), other)


def test_world_follows_the_evader_run(runs, params, tmp_path):
    """``darl evaluate`` / ``darl render`` play a run's evader in that run's world (smoke:
    6 x 6 histogram), not the paper's 30 x 30 one; --preset picks a config's world."""
    from darl import cli
    from darl.world import stage2

    assert players.world_params([str(runs["stage1"])]) == params
    assert players.world_params(["scripted", str(runs["stage2"])], "train") == (
        runs["config"].stage2_env()
    )
    assert players.world_params(["scripted"]) == stage2.TEST_PROTOCOL
    assert players.world_params([], preset="smoke") == load_config("smoke").stage2_test_env()
    with pytest.raises(ValueError, match="--set needs --preset"):
        players.world_params([], overrides=["env.histogram_bins=8"])
    other = tmp_path / "other"
    shutil.copytree(runs["stage1"], other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["env"]["histogram_bins"] = 8
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="different worlds"):
        players.world_params([str(runs["stage1"]), str(other)])
    rc = cli.main(
        [
            "evaluate",
            "--evader",
            str(runs["stage1"]),
            "--adversaries",
            "lqr-experts@0.5",
            "--episodes",
            "3",
            "--batch",
            "3",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert rc == 0
    (r,) = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert r["adversaries"] == "lqr-experts@0.5" and r["episodes"] == 3
    assert r["evader_actions"] == "sample"  # the paper's test: learned evaders sample
    assert "| evader actions |" in (tmp_path / "ev" / "evaluation.md").read_text()
