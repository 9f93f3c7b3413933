"""``darl export`` (ONNX models of trained policies) and ``darl evaluate --evader FILE.onnx``.

Marked ``export`` (outside the default suite; CI runs ``pytest -m export`` after installing the
``[export]`` extra). One smoke Stage I run and one smoke Stage II DARL run (two sine-output
adversary policies) are trained once for the module and exported through the CLI; the
network variants (sine / tanh / bfloat16) are checked on freshly initialised actors.
"""

import dataclasses
import hashlib
import json
import shutil
import sys

import jax
import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from darl import cli  # noqa: E402
from darl.agents.sac import SACConfig, make_sac  # noqa: E402
from darl.evaluate import loaders  # noqa: E402
from darl.evaluate.onnx_evader import load_onnx_evader, onnx_actor  # noqa: E402
from darl.evaluate.onnx_policy import FORMAT, MissingExtraError, OnnxActor  # noqa: E402
from darl.evaluate.players import resolve_adversaries, resolve_evader  # noqa: E402
from darl.evaluate.protocol import evaluate  # noqa: E402
from darl.export.graph import actor_model  # noqa: E402
from darl.export.policy import jax_outputs, tolerance  # noqa: E402
from darl.runfmt.config import load_config  # noqa: E402
from darl.train.stage1 import train_stage1  # noqa: E402
from darl.train.stage2 import train_stage2  # noqa: E402
from darl.world import stage2  # noqa: E402
from darl.world.rollout import jit_rollout_catmouse  # noqa: E402

pytestmark = pytest.mark.export

OVERRIDES = ["run.seed=0", "run.progress=false"]
EPISODES = 8  # per evaluation: one compiled batch, shared by the tests below


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    c2 = load_config("smoke", OVERRIDES + ["stage2.method=darl"])
    train_stage1(load_config("smoke", OVERRIDES), root / "stage1")
    train_stage2(c2, root / "stage2", evader_dir=root / "stage1")
    models = {
        "s1": ["stage1", "--out", "s1_evader.onnx"],
        "s2": ["stage2", "--out", "s2_evader.onnx"],
        "adv1": ["stage2", "--policy", "1", "--out", "s2_adv1.onnx"],
    }
    out = {"root": root, "stage1": root / "stage1", "stage2": root / "stage2", "config": c2}
    for name, (run, flag, *rest) in models.items():
        args = [str(root / run), flag, *rest]
        args[-1] = str(root / args[-1])
        assert cli.main(["export", *args]) == 0
        out[name] = root / args[-1]
    return out


@pytest.fixture(scope="module")
def params(runs):
    return runs["config"].stage2_test_env()


def _real_observations(params, n=16):
    """Env observations (stage2.observe) at reset and with the adversaries moved within 8 m of
    the evader, so that the histogram is not empty."""
    keys = jax.random.split(jax.random.key(7), n)
    states, obs = jax.vmap(lambda k: stage2.reset(k, params))(keys)
    offsets = jax.random.uniform(jax.random.key(8), states.adv_pos.shape, minval=-6, maxval=6)
    near = states.replace(adv_pos=states.evader_pos[:, None, :] + offsets)
    obs2 = jax.vmap(lambda s: stage2.observe(s, params))(near)
    ev = np.concatenate([obs["evader"], obs2["evader"]])
    adv = np.concatenate([obs["adversary"], obs2["adversary"]]).reshape(
        -1, params.adversary_obs_dim
    )
    assert ev[:, 6:].max() > 0.1  # bodies were sensed
    return ev, adv


def test_metadata_states_layout_action_and_provenance(runs, capsys):
    # the adversary's sine actor keeps the reference's one hidden layer (sac.sine_layers)
    for name, run, role, hidden in (
        ("s1", "stage1", "evader", "32,32"),
        ("adv1", "stage2", "adversary", "32"),
    ):
        actor = OnnxActor(runs[name])
        meta = actor.metadata
        assert meta["darl.format"] == FORMAT and meta["darl.role"] == role
        sha = hashlib.sha256((runs[run] / "config.json").read_bytes()).hexdigest()
        assert meta["darl.config_sha256"] == sha
        assert json.loads(meta["darl.config_json"]) == json.loads(
            (runs[run] / "config.json").read_text()
        )
        assert meta["darl.version"] == __import__("darl").__version__
        segments = json.loads(meta["darl.obs_layout_json"])
        assert sum(s["size"] for s in segments) == int(meta["darl.obs_dim"]) == actor.obs_dim
        assert [s["start"] for s in segments] == list(
            np.cumsum([0] + [s["size"] for s in segments])[:-1]
        )
        assert meta["darl.max_thrust_n"] == "0.15" and meta["darl.action_high"] == "1.0"
        assert meta["darl.activation"] == "relu" and meta["darl.hidden"] == hidden
        assert [o.name for o in actor.session.get_outputs()] == ["action", "log_std", "mean"]
    ev = OnnxActor(runs["s2"]).metadata
    assert ev["darl.obs_dim"] == "42" and ev["darl.histogram_bins"] == "6"
    assert ev["darl.output"] == "linear" and "clipped to [-20, 2]" in ev["darl.outputs"]
    assert "[6:42] proximity_histogram" in ev["darl.obs_layout"]
    adv = OnnxActor(runs["adv1"]).metadata
    assert adv["darl.output"] == "sine" and adv["darl.policy"] == "adversary 1"
    assert adv["darl.obs_dim"] == "18" and adv["darl.num_adversaries"] == "2"
    assert adv["darl.method"] == "DARL" and "[12:15] other_0_offset" in adv["darl.obs_layout"]


def test_onnx_actions_equal_jax_on_random_and_real_observations(runs, params):
    ev_obs, adv_obs = _real_observations(params)
    rng = np.random.default_rng(1)
    ev_actor, ev_p = loaders.load_evader_actor(runs["stage2"], params, "mean")
    ad_actor, ad_ps = loaders.load_adversary_actors(runs["stage2"], params)
    cases = [(runs["s2"], ev_actor, ev_p, ev_obs), (runs["adv1"], ad_actor, ad_ps[1], adv_obs)]
    s1_actor, s1_p = loaders.load_evader_actor(runs["stage1"], params, "mean")
    cases.append((runs["s1"], s1_actor, s1_p, ev_obs))
    for path, actor, p, real in cases:
        onnx = OnnxActor(path)
        rand = rng.uniform(-1.5, 1.5, (32, actor.obs_dim)).astype(np.float32)
        for obs in (rand, real):
            got = onnx.run(obs)
            want = jax_outputs(actor.config, actor.obs_dim, p, obs)
            for k in ("action", "log_std", "mean"):
                np.testing.assert_allclose(
                    got[k], want[k], rtol=0, atol=1e-5, err_msg=f"{path} {k}"
                )
            # the policy darl evaluate plays (LearnedActor, deterministic) acts the same
            pol_act = actor.policy(p).act(jax.random.key(0), obs, None, ())[0]
            np.testing.assert_allclose(got["action"], np.asarray(pol_act), rtol=0, atol=1e-5)
        assert np.all(np.abs(got["action"]) <= 1.0)


@pytest.mark.parametrize(
    "output,activation,dtype",
    [("sine", "tanh", "float32"), ("linear", "tanh", "bfloat16"), ("sine", "relu", "bfloat16")],
)
def test_network_variants(tmp_path, output, activation, dtype):
    """sine / tanh / bfloat16 actors. bfloat16 is exported as float32 weights with the hidden
    kernels rounded to bfloat16 as the trained network computes (within 1e-4 of JAX, the input
    split's rounding; unrounded float32 kernels would differ by ~3e-3); float32 within 1e-5."""
    cfg = SACConfig(hidden=(16, 16), output=output, activation=activation, matmul_dtype=dtype)
    obs_dim = 42
    p = make_sac(cfg, obs_dim, 3).init(jax.random.key(3)).actor_params
    meta = {"darl.format": FORMAT, "darl.role": "evader", "darl.obs_dim": str(obs_dim)}
    obs = np.random.default_rng(2).uniform(-2, 2, (64, obs_dim)).astype(np.float32)
    want = jax_outputs(cfg, obs_dim, p, obs)

    def diff(model):
        path = tmp_path / "m.onnx"
        path.write_bytes(model.SerializeToString())
        got = OnnxActor(path).run(obs)
        return max(float(np.max(np.abs(got[k] - want[k]))) for k in want), got

    d, got = diff(actor_model(cfg, obs_dim, p, meta))
    assert d <= tolerance(dtype) <= 1e-4
    if dtype == "float32":
        assert d <= 1e-5
    else:
        unrounded = dataclasses.replace(cfg, matmul_dtype="float32")  # the same weights
        assert diff(actor_model(unrounded, obs_dim, p, meta))[0] > 10 * d
    if output == "sine":
        assert np.all(np.abs(got["log_std"]) <= 1.0)


def test_pure_callback_batches_over_episodes(runs, params):
    policy = load_onnx_evader(runs["s2"], params)
    assert load_onnx_evader(runs["s2"], params) is policy  # cached: one compiled rollout
    actor = onnx_actor(policy)
    obs, _ = _real_observations(params, 3)  # (6, D)
    calls, rows = actor.calls, actor.rows
    act = jax.jit(jax.vmap(lambda o: policy.act(None, o, None, ())[0]))
    out = np.asarray(act(obs))
    assert (actor.calls - calls, actor.rows - rows) == (1, 6)  # one onnxruntime call for all
    np.testing.assert_array_equal(out, actor.run(obs)["action"])
    # inside the rollout (jit(vmap(scan))): one call per step for all episodes
    key = jax.random.split(jax.random.key(0), 1)[0]
    adversaries = resolve_adversaries("experts", params)
    calls, rows = actor.calls, actor.rows
    jax.block_until_ready(jit_rollout_catmouse(key, params, policy, adversaries, EPISODES, False))
    steps = params.max_steps
    assert (actor.calls - calls, actor.rows - rows) == (steps, steps * EPISODES)


def test_onnx_evader_plays_like_the_jax_mean_policy(runs, params, tmp_path):
    """Same episodes (per-episode result, cause, length, returns, closest approach, Δv) as the
    run directory with --evader-actions mean, directly and through `darl evaluate`."""
    key = jax.random.split(jax.random.key(0), 1)[0]  # evaluate's first batch key for seed 0
    adversaries = resolve_adversaries("experts", params)
    ev_onnx = resolve_evader(str(runs["s2"]), params)
    ev_jax = resolve_evader(str(runs["stage2"]), params, "mean")
    a = jit_rollout_catmouse(key, params, ev_onnx, adversaries, EPISODES, False)
    b = jit_rollout_catmouse(key, params, ev_jax, adversaries, EPISODES, False)
    for f in ("result", "cause", "length"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for f in ("evader_return", "closest_approach", "evader_delta_v", "adversary_delta_v"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-5, atol=1e-6, err_msg=f)
    out = tmp_path / "eval"
    args = ["evaluate", "--evader", str(runs["s2"]), "--evader", str(runs["stage2"])]
    args += ["--evader-actions", "mean", "--preset", "smoke", "--episodes", str(EPISODES)]
    assert cli.main([*args, "--batch", str(EPISODES), "--out", str(out)]) == 0
    r_onnx, r_jax = json.loads((out / "evaluation.json").read_text())
    for k in ("failure", "partial", "success", "causes", "mean_length"):
        assert r_onnx[k] == r_jax[k], k
    direct = evaluate(ev_onnx, adversaries, params, EPISODES, 0, EPISODES)
    assert direct["causes"] == r_onnx["causes"]
    assert r_onnx["evader_actions"] == "mean"
    # without --preset the model plays in the world of the run it was exported from
    from darl.evaluate.players import world_params

    assert world_params([str(runs["s2"])]) == params
    out2 = tmp_path / "eval2"
    args = ["evaluate", "--evader", str(runs["s2"]), "--episodes", str(EPISODES)]
    assert cli.main([*args, "--batch", str(EPISODES), "--out", str(out2)]) == 0
    (r2,) = json.loads((out2 / "evaluation.json").read_text())
    assert r2["causes"] == r_onnx["causes"]


def _err(capsys, argv) -> str:
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("darl: error: ") and "\n" not in err, err
    return err


def test_bad_export_input(runs, tmp_path, capsys):
    out = str(tmp_path / "m.onnx")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "not a darl training run directory" in _err(capsys, ["export", str(empty), "--out", out])
    cfg_only = tmp_path / "cfg_only"
    cfg_only.mkdir()
    shutil.copy(runs["stage2"] / "config.json", cfg_only)
    assert "no checkpoint in" in _err(capsys, ["export", str(cfg_only), "--out", out])
    err = _err(capsys, ["export", str(runs["stage2"]), "--policy", "2", "--out", out])
    assert "2 learned adversary policies" in err and "[0, 1]" in err
    err = _err(capsys, ["export", str(runs["stage2"]), "--policy", "first", "--out", out])
    assert "'evader'" in err and "integer k >= 0" in err
    err = _err(capsys, ["export", str(runs["stage1"]), "--policy", "0", "--out", out])
    assert "Stage I run" in err
    assert ".onnx file" in _err(capsys, ["export", str(runs["stage1"]), "--out", out + ".txt"])
    assert not (tmp_path / "m.onnx").exists() and not list(tmp_path.glob(".*tmp"))


def test_bad_model_input(runs, params, tmp_path, capsys):
    import onnx
    from onnx import TensorProto, helper

    ev = ["evaluate", "--preset", "smoke", "--episodes", "1", "--out", str(tmp_path), "--evader"]
    foreign = tmp_path / "foreign.onnx"  # a valid ONNX model without darl's metadata
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 42])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["batch", 42])
    g = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g", [x], [y])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    onnx.save(m, foreign)
    err = _err(capsys, [*ev, str(foreign)])
    assert "not a darl policy model" in err and "darl.format" in err
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a protobuf at all")
    assert "not a readable ONNX model" in _err(capsys, [*ev, str(garbage)])
    assert "does not exist" in _err(capsys, [*ev, str(tmp_path / "missing.onnx")])
    err = _err(capsys, [*ev, str(runs["adv1"])])
    assert "adversary policy" in err and "evader model" in err
    paper = ["evaluate", "--preset", "paper", "--episodes", "1", "--out", str(tmp_path)]
    err = _err(capsys, [*paper, "--evader", str(runs["s2"])])
    assert "(42,)" in err and "(906,)" in err and "--preset" in err


def test_missing_extra_names_it(runs, params, tmp_path, capsys, monkeypatch):
    copy = tmp_path / "copy.onnx"  # a file the loader has not cached
    shutil.copy(runs["s2"], copy)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(MissingExtraError, match=r"\[export\] extra"):
        load_onnx_evader(copy, params)
    err = _err(
        capsys, ["evaluate", "--preset", "smoke", "--evader", str(copy), "--out", str(tmp_path)]
    )
    assert "onnxruntime is not installed" in err and "[export]" in err
    monkeypatch.setitem(sys.modules, "onnx", None)
    err = _err(capsys, ["export", str(runs["stage1"]), "--out", str(tmp_path / "m.onnx")])
    assert "onnx is not installed" in err and "pip install -e '.[export]'" in err
