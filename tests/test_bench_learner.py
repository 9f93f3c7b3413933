"""``darl bench learner`` at tiny sizes (no timing assertions) and the PyTorch reference."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.agents import sac as S
from darl.bench import learner as BL
from darl.cli import main

TINY = ["--hidden", "32,32", "--obs-dim", "20", "--batch", "16"]
TINY_RUN = [*TINY, "--updates-per-call", "2", "--repeats", "2", "--peak-size", "64", "--gap-s", "0"]


def _positive(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_flop_count_hand_example():
    # obs 4, act 2, one hidden layer of 8, batch 1: mm(i, o) = 2 i o
    f = BL.sac_update_flops(4, 2, (8,), 1)
    p = f["parts"]
    actor_fwd = 2 * (4 * 8 + 8 * 4)  # 4 -> 8 -> 2*act
    q_fwd = 2 * (6 * 8 + 8 * 1)  # 6 -> 8 -> 1
    assert p["next_action_actor_forward"] == p["actor_forward"] == actor_fwd
    assert p["target_critic_forward"] == p["critic_forward"] == p["policy_critic_forward"]
    assert p["critic_forward"] == 2 * q_fwd
    assert p["critic_backward"] == 2 * (q_fwd + 2 * 8 * 1)
    assert p["actor_backward"] == actor_fwd + 2 * 8 * 4
    assert p["policy_critic_backward"] == 2 * (2 * 8 * 1 + 2 * 2 * 8)
    assert f["model"] == sum(p.values())
    assert f["executed"] == f["model"] - 2 * 2 * 4 * 8


def test_paper_width_flop_count_magnitude():
    f = BL.sac_update_flops(906, 3, (512, 512), 256)
    assert 4.7e9 < f["model"] < 4.9e9
    assert f["executed"] < f["model"]


def test_critic_split_first_layer_matches_concatenation():
    """The critic's first layer (obs and action parts of one kernel) equals the plain MLP on
    concatenate([obs, action]) with the same parameters (names Dense_0..Dense_L, nn.Dense)."""
    from darl.agents.networks import Critic

    obs_dim, act_dim = 7, 3
    critic = Critic(hidden=(16, 8))
    obs = jax.random.normal(jax.random.key(0), (5, obs_dim))
    act = jax.random.uniform(jax.random.key(1), (5, act_dim), minval=-1.0, maxval=1.0)
    params = critic.init(jax.random.key(2), obs, act)
    q = critic.apply(params, obs, act)
    x = jnp.concatenate([obs, act], axis=-1)
    for k, name in enumerate(("q1", "q2")):
        tree = params["params"][name]
        assert sorted(tree) == ["Dense_0", "Dense_1", "Dense_2"]
        assert tree["Dense_0"]["kernel"].shape == (obs_dim + act_dim, 16)
        h = x
        for i in range(3):
            h = h @ tree[f"Dense_{i}"]["kernel"] + tree[f"Dense_{i}"]["bias"]
            h = jax.nn.relu(h) if i < 2 else h
        np.testing.assert_allclose(q[:, k], h[:, 0], rtol=1e-5, atol=1e-6)
    # unbatched inputs work too
    np.testing.assert_allclose(critic.apply(params, obs[0], act[0]), q[0], rtol=1e-5, atol=1e-6)


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_learner_cli_json(tmp_path, capsys):
    out = tmp_path / "learner.json"
    assert main(["bench", "learner", *TINY_RUN, "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed == written
    for key in (
        "machine",
        "config",
        "jax",
        "flops",
        "matmul_peak",
        "utilisation",
        "replay",
        "torch",
    ):
        assert key in printed
    d = printed
    assert d["config"]["hidden"] == [32, 32] and d["config"]["obs_dim"] == 20
    assert _positive(d["jax"]["updates_per_s"])
    assert math.isfinite(d["jax"]["final_critic_loss"])
    for k in ("per_update_model", "per_update_executed", "achieved_flop_per_s"):
        assert _positive(d["flops"][k])
    assert d["flops"]["per_update_xla_cost_analysis"] is None or _positive(
        d["flops"]["per_update_xla_cost_analysis"]
    )
    assert _positive(d["matmul_peak"]["flop_per_s"])
    assert all(_positive(v) for v in d["matmul_peak"]["by_shape_flop_per_s"].values())
    assert _positive(d["utilisation"]["achieved_over_peak"])
    assert isinstance(d["utilisation"]["met"], bool)
    assert d["replay"]["bytes_per_transition"] == 942
    assert d["replay"]["gb"] == pytest.approx(9.42)
    t = d["torch"]
    assert t["status"] in ("ok", "skipped")
    if t["status"] == "ok":
        assert _positive(t["updates_per_s"]) and _positive(t["ours_over_torch_speed"])
        assert math.isfinite(t["final_critic_loss"])
        # --torch-device auto: the reference runs where JAX runs
        assert t["device"] == ("cuda" if jax.default_backend() == "gpu" else "cpu")
        if t["device"] == "cuda":
            assert list(t["by_threads"]) == [str(t["threads"])]
    else:
        assert t["reason"]


def test_bench_learner_torch_device_errors(capsys):
    """A bad --torch-device is refused by the parser; cuda without CUDA is a clear error."""
    with pytest.raises(SystemExit):
        main(["bench", "learner", *TINY_RUN, "--torch-device", "tpu"])
    assert "--torch-device" in capsys.readouterr().err
    with pytest.raises(ValueError, match="torch_device must be one of"):
        BL.bench_learner(hidden=(8,), obs_dim=4, batch=4, torch_device="gpu")
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        return
    assert main(["bench", "learner", *TINY_RUN, "--torch-device", "cuda"]) == 2
    assert "torch sees no CUDA device" in capsys.readouterr().err


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_learner_no_torch(capsys):
    assert main(["bench", "learner", *TINY_RUN, "--no-torch", "--repeats", "1"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["torch"]["status"] == "skipped" and "no-torch" in d["torch"]["reason"]


def test_bench_learner_rejects_bad_hidden(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "learner", "--hidden", "32,x"])
    assert "--hidden" in capsys.readouterr().err


@pytest.mark.parametrize("output", ["linear", "sine"])
def test_torch_reference_matches_jax_losses(output):
    torch = pytest.importorskip("torch")
    obs_dim, act_dim, b = 20, 3, 16
    cfg = S.SACConfig(hidden=(32, 32), batch_size=b, output=output)
    sac = S.make_sac(cfg, obs_dim, act_dim)
    state = jax.jit(sac.init)(jax.random.key(0))
    k = jax.random.split(jax.random.key(1), 7)
    batch = {
        "obs": jax.random.normal(k[0], (b, obs_dim)),
        "action": jax.random.uniform(k[1], (b, act_dim), minval=-1.0, maxval=1.0),
        "reward": jax.random.normal(k[2], (b,)),
        "next_obs": jax.random.normal(k[3], (b, obs_dim)),
        "terminal": (jnp.arange(b) % 5 == 0).astype(jnp.float32),
    }
    c_loss, _ = sac.critic_loss(
        state.critic_params,
        state.target_critic_params,
        state.actor_params,
        state.log_alpha,
        batch,
        k[4],
    )
    a_loss, a_aux = sac.actor_loss(
        state.actor_params, state.critic_params, state.log_alpha, batch["obs"], k[5]
    )
    t_loss = sac.alpha_loss(state.log_alpha, a_aux["log_prob"])
    # the noise the JAX losses drew from their keys
    eps_next = np.array(jax.random.normal(k[4], (b, act_dim)))
    eps = np.array(jax.random.normal(k[5], (b, act_dim)))

    ref = BL.TorchSAC(cfg, obs_dim, act_dim, threads=1)
    ref.load_jax_state(state)
    tb = {key: torch.from_numpy(np.array(v, dtype=np.float32)) for key, v in batch.items()}
    tc, ta, tt, _ = ref.losses(tb, torch.from_numpy(eps_next), torch.from_numpy(eps))
    np.testing.assert_allclose(tc.item(), float(c_loss), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ta.item(), float(a_loss), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(tt.item(), float(t_loss), rtol=1e-4, atol=1e-5)

    # one full update from the same noise (SAC.update splits its key into the critic's and
    # the actor's key, in that order): finite losses and the same new parameters
    key = jax.random.key(2)
    k_critic, k_actor = jax.random.split(key)
    eps_next = torch.from_numpy(np.array(jax.random.normal(k_critic, (b, act_dim))))
    eps = torch.from_numpy(np.array(jax.random.normal(k_actor, (b, act_dim))))
    m = ref.update(tb, eps_next, eps)
    assert all(math.isfinite(float(v)) for v in m.values())
    new_state, metrics = jax.jit(sac.update)(state, batch, key)
    np.testing.assert_allclose(float(m["critic_loss"]), float(metrics["critic_loss"]), rtol=1e-4)
    np.testing.assert_allclose(float(m["actor_loss"]), float(metrics["actor_loss"]), rtol=1e-4)
    pairs = [
        (ref.actor, new_state.actor_params["params"]["MLP_0"]),
        (ref.q1, new_state.critic_params["params"]["q1"]),
        (ref.q2, new_state.critic_params["params"]["q2"]),
        (ref.t1, new_state.target_critic_params["params"]["q1"]),
        (ref.t2, new_state.target_critic_params["params"]["q2"]),
    ]
    for seq, tree in pairs:
        linears = [mod for mod in seq if isinstance(mod, torch.nn.Linear)]
        for i, lin in enumerate(linears):
            w = np.array(tree[f"Dense_{i}"]["kernel"]).T
            # Adam's first step is about lr * sign(grad): allow rare sign flips of tiny grads
            close = np.abs(lin.weight.detach().numpy() - w) <= 1e-6 + 1e-5 * np.abs(w)
            assert close.mean() > 0.99, (i, close.mean())
    np.testing.assert_allclose(ref.log_alpha.item(), float(new_state.log_alpha), atol=1e-6)


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bench_learner_bfloat16(capsys):
    """``--matmul-dtype bfloat16``: the learner, the peak matmuls and (when torch is there)
    the reference run in bfloat16, and the JSON says so."""
    assert main(["bench", "learner", *TINY_RUN, "--matmul-dtype", "bfloat16"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"]["matmul_dtype"] == "bfloat16"
    assert "bfloat16" in d["matmul_peak"]["rule"] and d["flops"]["bfloat16_note"]
    assert _positive(d["jax"]["updates_per_s"]) and math.isfinite(d["jax"]["final_critic_loss"])
    if d["torch"]["status"] == "ok":
        assert math.isfinite(d["torch"]["final_critic_loss"])
    with pytest.raises(SystemExit):
        main(["bench", "learner", "--matmul-dtype", "float16"])
    assert "--matmul-dtype" in capsys.readouterr().err
