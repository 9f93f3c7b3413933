"""Tests of the bfloat16 mixed-precision path (``matmul_dtype``) of darl.agents.networks/sac."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.agents import sac as S
from darl.agents.networks import Actor, Critic, cast_hidden_kernels, mixed_dot

OBS_DIM = 12
ACT_DIM = 3
B = 64
HIDDEN = (48, 40)


def _round_bf16(x):
    return np.asarray(jnp.asarray(x, jnp.float32).astype(jnp.bfloat16).astype(jnp.float32))


def test_mixed_dot_matches_float64_product_of_rounded_operands():
    """Forward and both gradients equal, to float32 accumulation error, the float64 products
    of the bfloat16-rounded operands (and the rounded output cotangent)."""
    kx, kw, kg = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(kx, (5, 7, 33))  # leading axes are flattened and restored
    w = jax.random.normal(kw, (33, 20))
    g = jax.random.normal(kg, (5, 7, 20))
    y, vjp = jax.vjp(jax.jit(mixed_dot), x, w)
    dx, dw = vjp(g)
    assert y.dtype == dx.dtype == dw.dtype == jnp.float32
    assert y.shape == (5, 7, 20) and dx.shape == x.shape and dw.shape == w.shape
    xr = _round_bf16(x).astype(np.float64).reshape(-1, 33)
    wr = _round_bf16(w).astype(np.float64)
    gr = _round_bf16(g).astype(np.float64).reshape(-1, 20)
    np.testing.assert_allclose(np.asarray(y).reshape(-1, 20), xr @ wr, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(dx).reshape(-1, 33), gr @ wr.T, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(dw), xr.T @ gr, rtol=1e-5, atol=1e-5)
    # and the rounding is real: the float32 product differs
    exact = np.asarray(x, np.float64).reshape(-1, 33) @ np.asarray(w, np.float64)
    assert np.max(np.abs(np.asarray(y).reshape(-1, 20) - exact)) > 1e-3


def test_split_input_keeps_the_input_precise():
    """``split_input``: forward = x @ round(w) to ~16-bit input precision (the networks' mode);
    the gradient is the plain mixed-precision one."""
    kx, kw, kg = jax.random.split(jax.random.PRNGKey(3), 3)
    x = 100.0 * jax.random.normal(kx, (64, 40))
    w = jax.random.normal(kw, (40, 24))
    g = jax.random.normal(kg, (64, 24))
    split = jax.jit(lambda x, w: mixed_dot(x, w, "bfloat16", True))
    y, vjp = jax.vjp(split, x, w)
    x64, wr = np.asarray(x, np.float64), _round_bf16(w).astype(np.float64)
    want = x64 @ wr
    scale = np.abs(x64) @ np.abs(wr)
    assert np.max(np.abs(np.asarray(y) - want) / scale) < 2e-5
    plain_err = np.abs(np.asarray(jax.jit(mixed_dot)(x, w)) - want) / scale
    assert np.max(plain_err) > 5e-4  # rounding the input alone is ~100x coarser
    dx, dw = vjp(g)
    _, vjp_plain = jax.vjp(jax.jit(mixed_dot), x, w)
    for a, b in zip((dx, dw), vjp_plain(g), strict=True):
        np.testing.assert_array_equal(a, b)


def test_mixed_dot_under_vmap_matches_per_item():
    kx, kw = jax.random.split(jax.random.PRNGKey(1))
    x = jax.random.normal(kx, (2, 16, 9))
    w = jax.random.normal(kw, (2, 9, 4))

    def loss(x, w):
        return jnp.sum(jnp.sin(mixed_dot(x, w)))

    gx, gw = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(x, w)
    for i in range(2):
        ex, ew = jax.grad(loss, argnums=(0, 1))(x[i], w[i])
        np.testing.assert_allclose(gx[i], ex, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(gw[i], ew, rtol=1e-6, atol=1e-6)


def test_networks_same_parameters_and_close_outputs():
    """bfloat16 networks have the float32 networks' parameter tree (checkpoints interchange)
    and outputs within bfloat16 rounding of them; the output layer stays float32."""
    obs = jax.random.normal(jax.random.PRNGKey(2), (B, OBS_DIM))
    act = jax.random.uniform(jax.random.PRNGKey(3), (B, ACT_DIM), minval=-1, maxval=1)
    for f32, b16, args in (
        (Actor(HIDDEN, ACT_DIM), Actor(HIDDEN, ACT_DIM, matmul_dtype="bfloat16"), (obs,)),
        (Critic(HIDDEN), Critic(HIDDEN, matmul_dtype="bfloat16"), (obs, act)),
    ):
        params = f32.init(jax.random.PRNGKey(4), *args)
        params_b = b16.init(jax.random.PRNGKey(4), *args)
        assert jax.tree.structure(params) == jax.tree.structure(params_b)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(params_b), strict=True):
            assert a.dtype == b.dtype == jnp.float32
            np.testing.assert_array_equal(a, b)
        out = jax.tree.leaves(f32.apply(params, *args))
        out_b = jax.tree.leaves(b16.apply(params, *args))
        for a, b in zip(out, out_b, strict=True):
            assert b.dtype == jnp.float32
            scale = float(jnp.max(jnp.abs(a)))
            err = float(jnp.max(jnp.abs(a - b)))
            assert 0.0 < err < 0.03 * scale


def test_config_rejects_unknown_dtype():
    with pytest.raises(ValueError, match="sac.matmul_dtype.*float32.*bfloat16"):
        S.SACConfig(matmul_dtype="float16")
    with pytest.raises(ValueError, match="matmul_dtype"):
        Actor(HIDDEN, ACT_DIM, matmul_dtype="int8").init(
            jax.random.PRNGKey(0), jnp.zeros((1, OBS_DIM))
        )


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_bfloat16_updates_fit_a_q_target_like_float32():
    """300 bfloat16 updates fit Q* = 1 (terminal reward 1) as float32 updates do."""
    key = jax.random.PRNGKey(5)
    batch = {
        "obs": jax.random.normal(key, (B, OBS_DIM)),
        "action": jax.random.uniform(key, (B, ACT_DIM), minval=-1.0, maxval=1.0),
        "reward": jnp.ones((B,)),
        "next_obs": jax.random.normal(jax.random.PRNGKey(6), (B, OBS_DIM)),
        "terminal": jnp.ones((B,)),
    }
    finals = {}
    for dtype in ("float32", "bfloat16"):
        cfg = S.SACConfig(hidden=HIDDEN, batch_size=B, critic_lr=3e-3, matmul_dtype=dtype)
        sac = S.make_sac(cfg, OBS_DIM, ACT_DIM)
        state = sac.init(jax.random.PRNGKey(7))

        @jax.jit
        def train(state, key, sac=sac):
            def body(s, k):
                return sac.update(s, batch, k)

            return jax.lax.scan(body, state, jax.random.split(key, 300))

        final, metrics = train(state, jax.random.PRNGKey(8))
        closs = np.asarray(metrics["critic_loss"])
        assert np.all(np.isfinite(closs))
        finals[dtype] = final
        q = sac.critic.apply(final.critic_params, batch["obs"], batch["action"])
        assert float(jnp.max(jnp.abs(q - 1.0))) < 0.1, dtype
    d = jax.tree.map(
        lambda a, b: a - b, finals["float32"].actor_params, finals["bfloat16"].actor_params
    )
    assert float(sum(jnp.sum(x * x) for x in jax.tree.leaves(d))) > 0.0  # really another path


def test_acting_params_cast_once_same_actions():
    from darl.train.stage1 import acting_cache, acting_from, refresh_acting

    f32 = S.make_sac(S.SACConfig(hidden=HIDDEN), OBS_DIM, ACT_DIM)
    p32 = f32.init(jax.random.PRNGKey(9)).actor_params
    assert f32.acting_params(p32) is p32
    # float32 chunks carry no cache and act with the learner's parameters
    assert acting_cache(f32, p32) == () and refresh_acting(f32, jnp.array(True), p32, ()) == ()
    assert acting_from(f32, (), p32) is p32

    sac = S.make_sac(S.SACConfig(hidden=HIDDEN, matmul_dtype="bfloat16"), OBS_DIM, ACT_DIM)
    states = jax.vmap(sac.init)(jax.random.split(jax.random.PRNGKey(10), 2))  # stacked
    params = states.actor_params
    acting = jax.jit(lambda p: acting_cache(sac, p))(params)
    assert acting_from(sac, acting, params) is acting
    layers = acting["params"]["MLP_0"]
    assert layers["Dense_0"]["kernel"].dtype == layers["Dense_1"]["kernel"].dtype == jnp.bfloat16
    assert layers["Dense_2"]["kernel"].dtype == jnp.float32  # output layer
    assert all(layers[f"Dense_{i}"]["bias"].dtype == jnp.float32 for i in range(3))
    assert layers["Dense_0"]["kernel"].shape == params["params"]["MLP_0"]["Dense_0"]["kernel"].shape
    obs = jax.random.normal(jax.random.PRNGKey(11), (2, B, OBS_DIM))
    keys = jax.random.split(jax.random.PRNGKey(12), 2)
    act = jax.jit(jax.vmap(lambda p, o, k: sac.act(p, o, k, False)))
    np.testing.assert_array_equal(act(acting, obs, keys), act(params, obs, keys))

    # refresh: the cached cast until an update ran, then the new parameters' cast
    newer = jax.tree.map(lambda x: x + 1.0, params)
    kept = jax.jit(refresh_acting, static_argnums=0)(sac, jnp.array(False), newer, acting)
    fresh = jax.jit(refresh_acting, static_argnums=0)(sac, jnp.array(True), newer, acting)
    for a, b in zip(jax.tree.leaves(kept), jax.tree.leaves(acting), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(fresh), jax.tree.leaves(sac.acting_params(newer)), strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_bfloat16_networks_are_the_rounded_kernel_networks():
    """The bfloat16 actor and critic compute what the float32 networks compute from kernels
    rounded to bfloat16, to ~1e-5 (their inputs are split, see ``split_input``)."""
    obs = jax.random.normal(jax.random.PRNGKey(13), (B, OBS_DIM))
    act = jax.random.uniform(jax.random.PRNGKey(14), (B, ACT_DIM), minval=-1, maxval=1)
    for f32, b16, args in (
        (Critic(HIDDEN), Critic(HIDDEN, matmul_dtype="bfloat16"), (obs, act)),
        (Actor(HIDDEN, ACT_DIM), Actor(HIDDEN, ACT_DIM, matmul_dtype="bfloat16"), (obs,)),
    ):
        params = f32.init(jax.random.PRNGKey(15), *args)
        rounded = cast_hidden_kernels(params, len(HIDDEN), "bfloat16")
        rounded = jax.tree.map(lambda x: x.astype(jnp.float32), rounded)
        want = jax.tree.leaves(f32.apply(rounded, *args))
        got = jax.tree.leaves(b16.apply(params, *args))
        for a, b in zip(want, got, strict=True):
            err = float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a)))
            assert err < 1e-4, (type(f32).__name__, err)
