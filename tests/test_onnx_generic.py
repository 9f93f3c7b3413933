"""Generic ONNX evaders: models without darl's metadata (trained elsewhere), read through an
inferred or stated observation layout (:mod:`darl.evaluate.onnx_policy`, "Generic models").

Marked ``export`` (onnx builds the models, onnxruntime plays them: the ``[export]`` extra).
The models are small linear maps built with onnx's helper API; the episodes are played in the
smoke world (42 observation values, 48 steps) so that each rollout compiles in seconds.
"""

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from darl import cli  # noqa: E402
from darl.agents.policy import Policy  # noqa: E402
from darl.evaluate.onnx_evader import load_onnx_evader, onnx_actor  # noqa: E402
from darl.evaluate.onnx_policy import OnnxActor, sidecar_path  # noqa: E402
from darl.evaluate.players import resolve_adversaries, resolve_evader  # noqa: E402
from darl.evaluate.protocol import evaluate  # noqa: E402
from darl.runfmt.config import load_config  # noqa: E402

pytestmark = pytest.mark.export

EPISODES = 4


@pytest.fixture(scope="module")
def smoke():
    return load_config("smoke").stage2_test_env()  # 6 x 6 histogram: 42 inputs


def _goal_seeking(dim: int, gain: float = 10.0, damping: float = 1.0) -> np.ndarray:
    """(dim, 3): action = gain · goal offset - damping · velocity (observation units)."""
    w = np.zeros((dim, 3), np.float32)
    w[0:3] = gain * np.eye(3)
    w[3:6] = -damping * np.eye(3)
    return w


def _model(
    path,
    w: np.ndarray,
    *,
    batch="batch",
    width=None,
    tanh=False,
    inputs=("obs",),
    out_name="action",
):
    """A linear ONNX model ``obs @ w`` (``tanh`` of it with ``tanh``), no darl metadata."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    width = w.shape[0] if width is None else width
    xs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [batch, width]) for n in inputs]
    out = [batch, w.shape[1]]
    y = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out)
    nodes = [helper.make_node("MatMul", [inputs[0], "w"], ["lin" if tanh else out_name])]
    if tanh:
        nodes.append(helper.make_node("Tanh", ["lin"], [out_name]))
    g = helper.make_graph(nodes, "linear", xs, [y], [numpy_helper.from_array(w, "w")])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    onnx.save(m, str(path))
    return path


def _jax_linear(w: np.ndarray) -> Policy:
    wj = jnp.asarray(w)

    def act(key, obs, state, carry):
        return obs @ wj, carry

    return Policy(lambda key, state: (), act, "jax linear")


def _rates(r: dict) -> tuple:
    return tuple(r[k]["rate"] for k in ("success", "partial", "failure")), r["mean_length"]


def test_generic_model_plays_like_the_same_jax_policy(smoke, tmp_path):
    w = _goal_seeking(smoke.evader_obs_dim)
    path = _model(tmp_path / "linear.onnx", w)
    policy = resolve_evader(str(path), smoke)
    actor = onnx_actor(policy)
    assert actor.generic and actor.role == "evader" and actor.metadata == {}
    lay = actor.layout
    assert (lay.obs_dim, lay.histogram_bins) == (42, 6)
    assert (lay.squash, lay.input, lay.output, lay.batch, lay.stated) == (
        "none",
        "obs",
        "action",
        None,
        (),
    )
    zero = resolve_adversaries("zero", smoke)
    got = evaluate(policy, zero, smoke, EPISODES, seed=3, batch=EPISODES)
    want = evaluate(_jax_linear(w), zero, smoke, EPISODES, seed=3, batch=EPISODES)
    assert _rates(got) == _rates(want)
    assert actor.calls > 0 and actor.rows == EPISODES * actor.calls  # one batched call a step
    assert load_onnx_evader(path, smoke) is policy  # cached: jit reuses the rollout


def test_fixed_batch_of_one_runs_row_by_row(smoke, tmp_path):
    w = _goal_seeking(smoke.evader_obs_dim)
    path = _model(tmp_path / "batch1.onnx", w, batch=1)
    policy = resolve_evader(str(path), smoke)
    assert onnx_actor(policy).layout.batch == 1
    obs = np.random.default_rng(0).normal(size=(5, 42)).astype(np.float32)
    np.testing.assert_allclose(onnx_actor(policy)(obs), obs @ w, rtol=1e-5, atol=1e-5)
    zero = resolve_adversaries("zero", smoke)
    got = evaluate(policy, zero, smoke, 3, seed=1, batch=3)
    assert _rates(got) == _rates(evaluate(_jax_linear(w), zero, smoke, 3, seed=1, batch=3))


def test_squash_and_sidecar(smoke, tmp_path):
    w = _goal_seeking(42, gain=3.0)
    path = _model(tmp_path / "raw.onnx", w)
    obs = np.random.default_rng(1).normal(size=(7, 42)).astype(np.float32)
    raw = obs @ w
    assert np.abs(raw).max() > 1.5
    np.testing.assert_allclose(OnnxActor(path)(obs), raw, rtol=1e-5, atol=1e-5)
    first = load_onnx_evader(path, smoke)
    side = sidecar_path(path)
    assert side.name == "raw.onnx.json"
    side.write_text(json.dumps({"histogram_bins": 6, "squash": "tanh", "output": "action"}))
    actor = OnnxActor(path)
    assert actor.layout.stated == ("histogram_bins", "output", "squash")
    np.testing.assert_allclose(actor(obs), np.tanh(raw), rtol=1e-5, atol=1e-5)
    second = load_onnx_evader(path, smoke)  # a new sidecar is a new layout
    assert second is not first and onnx_actor(second).layout.squash == "tanh"
    dyn = _model(tmp_path / "dynamic.onnx", w, width="width")  # the width is not in the graph
    with pytest.raises(ValueError, match=re.escape('"histogram_bins": M')):
        OnnxActor(dyn)
    sidecar_path(dyn).write_text(json.dumps({"histogram_bins": 6}))
    assert OnnxActor(dyn).obs_dim == 42


def _err(path, match):
    with pytest.raises(ValueError) as e:
        OnnxActor(path)
    msg = str(e.value)
    for part in match:
        assert part in msg, (part, msg)
    return msg


def test_unusable_layouts_name_the_problem_and_the_fix(tmp_path):
    m = _model(tmp_path / "four.onnx", np.zeros((42, 4), np.float32))
    _err(m, ["darl.format", "generic evader", "(batch, 3)", "'action'", "('batch', 4)"])
    m = _model(tmp_path / "odd.onnx", np.zeros((50, 3), np.float32))
    _err(m, ["input width 50 is not 6 + m²", "odd.onnx.json", "histogram_bins"])
    m = _model(tmp_path / "two.onnx", np.zeros((42, 3), np.float32), inputs=("a", "b"))
    _err(m, ["2 inputs ['a', 'b']", '{"input": "NAME"}'])
    m = _model(tmp_path / "side.onnx", np.zeros((42, 3), np.float32))
    side = sidecar_path(m)
    for data, parts in [
        ({"bins": 6}, ["unknown key(s) ['bins']", "histogram_bins"]),
        (
            {"histogram_bins": 5},
            ["one 5 × 5 histogram (31 = 6 + 5² inputs)", "42 wide", "correct side.onnx.json"],
        ),
        ({"obs_dim": 40}, ["obs_dim=40", "42 wide"]),
        ({"squash": "sigmoid"}, ["'squash' must be one of ['none', 'tanh']"]),
        ({"histogram_stack": 2}, ["histogram_stack=2", "stacked histograms", "git checkout"]),
        ({"output": "mu"}, ["names output 'mu'", "['action']"]),
        ([6], ["must be a JSON object"]),
    ]:
        side.write_text(json.dumps(data))
        _err(m, parts)
    side.write_text("{not json")
    _err(m, ["not a readable JSON layout sidecar"])
    # a stated 8 x 8 histogram of a 262-wide model (6 + 16²) is checked against the width
    m = _model(tmp_path / "stack.onnx", np.zeros((262, 3), np.float32))
    sidecar_path(m).write_text(json.dumps({"histogram_bins": 8}))
    _err(m, ["one 8 × 8 histogram (70 = 6 + 8² inputs)", "262 wide"])


def test_removed_histogram_stack_is_ignored_at_1_and_refused_otherwise(tmp_path):
    """Stacked histograms were removed: a sidecar or model metadata stating one histogram
    (``histogram_stack`` 1, what every darl export wrote) loads, any other count is refused."""
    import onnx

    from darl.runfmt.sections import RETIRED_KEYS

    commit = RETIRED_KEYS[("env", "histogram_stack")][1]
    path = _model(tmp_path / "one.onnx", _goal_seeking(42))
    sidecar_path(path).write_text(json.dumps({"histogram_stack": 1}))
    assert OnnxActor(path).layout.stated == ()
    sidecar_path(path).unlink()
    for k in ("1", "3"):
        model = onnx.load(str(path))
        onnx.helper.set_model_props(model, {"darl.histogram_stack": k})
        onnx.save(model, str(tmp_path / f"meta{k}.onnx"))
    assert OnnxActor(tmp_path / "meta1.onnx").obs_dim == 42
    _err(tmp_path / "meta3.onnx", ["histogram_stack=3", "have since been removed", commit])


def test_world_mismatch_names_both_sizes_and_the_preset(tmp_path):
    quick = load_config("quick").stage2_test_env()
    paper = load_config("paper").stage2_test_env()
    big = _model(tmp_path / "paper.onnx", _goal_seeking(906))
    with pytest.raises(ValueError) as e:
        resolve_evader(str(big), quick)
    msg = str(e.value)
    for part in [
        "expects 906 inputs = 6 + 30² (one 30 × 30 histogram, inferred from its input width)",
        "the world of this evaluation gives 262 = 6 + 16² (histogram_bins=16",
        "pass --preset paper (its world has one 30 × 30 histogram)",
        "retrain the model in a 16 × 16 world",
    ]:
        assert part in msg, (part, msg)
    small = _model(tmp_path / "quick.onnx", _goal_seeking(262))
    with pytest.raises(ValueError, match=re.escape("pass --preset quick")):
        resolve_evader(str(small), paper)
    odd = _model(tmp_path / "odd.onnx", _goal_seeking(6 + 20 * 20))
    with pytest.raises(ValueError, match=re.escape("--set env.histogram_bins=20")):
        resolve_evader(str(odd), paper)
    assert resolve_evader(str(small), quick).name == "generic onnx evader quick.onnx"


def test_darl_evaluate_plays_a_generic_model(smoke, tmp_path, capsys):
    path = _model(tmp_path / "linear.onnx", _goal_seeking(42))
    out = tmp_path / "eval"
    args = ["evaluate", "--evader", str(path), "--adversaries", "zero", "--episodes", "2"]
    assert cli.main([*args, "--preset", "smoke", "--out", str(out)]) == 0
    (result,) = json.loads((out / "evaluation.json").read_text())
    assert result["episodes"] == 2 and result["evader"] == str(path)
    capsys.readouterr()
    # no --preset: a generic model carries no world, so the paper's test world is used
    assert cli.main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "42 inputs = 6 + 6²" in err and "906 = 6 + 30²" in err and "--preset smoke" in err


def test_jax_callback_shapes(smoke, tmp_path):
    """The generic model's pure_callback under vmap: one call for the whole batch."""
    w = _goal_seeking(42)
    actor = OnnxActor(_model(tmp_path / "v.onnx", w))
    obs = jnp.asarray(np.random.default_rng(2).normal(size=(6, 42)), jnp.float32)
    got = jax.jit(jax.vmap(actor.jax_act))(obs)
    np.testing.assert_allclose(np.asarray(got), np.asarray(obs) @ w, rtol=1e-5, atol=1e-5)
    assert (actor.calls, actor.rows) == (1, 6)
