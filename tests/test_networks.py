"""Float32 products of the networks and the tracker are true float32 on every backend.

JAX's default matmul precision lets GPUs with tensor cores compute float32 products in TF32;
the product asks for ``lax.Precision.HIGHEST`` instead (darl.agents.networks.F32_PRECISION).
These tests read the lowered programs (backend-independent) and check, on the CPU, that the
request changes nothing there.
"""

from __future__ import annotations

import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from darl.agents import networks
from darl.agents import sac as S
from darl.agents.control import track, tracker_gains
from darl.agents.networks import F32_PRECISION, MLP, Actor, Critic
from darl.world.common import WorldParams

OBS_DIM = 10
ACT_DIM = 3
HIDDEN = (24, 16)
B = 8

_DOT = re.compile(r"stablehlo\.dot_general[^\n]*")


def _dots(fn, *args) -> list[str]:
    return _DOT.findall(jax.jit(fn).lower(*args).as_text())


def _all_highest(dots: list[str]) -> bool:
    return bool(dots) and all("precision = [HIGHEST, HIGHEST]" in d for d in dots)


def _inputs():
    ko, ka = jax.random.split(jax.random.PRNGKey(3))
    return jax.random.normal(ko, (B, OBS_DIM)), jnp.tanh(jax.random.normal(ka, (B, ACT_DIM)))


def test_float32_sac_update_requests_highest_precision_in_every_product():
    """Actor, critic and the whole update (forward and every gradient product) ask for
    HIGHEST precision; a plain nn.Dense (the default precision) does not, so the check can
    tell them apart."""
    obs, act = _inputs()
    sac = S.make_sac(S.SACConfig(hidden=HIDDEN), OBS_DIM, ACT_DIM)
    state = sac.init(jax.random.PRNGKey(0))
    batch = {
        "obs": obs,
        "action": act,
        "reward": jnp.ones(B),
        "next_obs": obs + 0.1,
        "terminal": jnp.zeros(B),
    }
    others = jax.tree_util.tree_map(lambda x: x[None], state.actor_params)
    update_dots = _dots(
        lambda s, b, k: sac.update(s, b, k, 1.0, others), state, batch, jax.random.PRNGKey(1)
    )
    assert len(update_dots) >= 20  # forward and gradient products of actor and twin critic
    assert _all_highest(update_dots)
    assert _all_highest(_dots(sac.actor.apply, state.actor_params, obs))
    assert _all_highest(_dots(sac.critic.apply, state.critic_params, obs, act))

    plain = nn.Dense(4)
    p = plain.init(jax.random.PRNGKey(0), obs)
    assert not _all_highest(_dots(plain.apply, p, obs))


def test_bfloat16_output_layer_is_float32_at_highest_precision():
    obs, _ = _inputs()
    net = MLP(HIDDEN, 2, matmul_dtype="bfloat16")
    p = net.init(jax.random.PRNGKey(0), obs)
    dots = _dots(net.apply, p, obs)
    f32_dots = [d for d in dots if "bf16" not in d]
    assert len(f32_dots) == 1 and _all_highest(f32_dots)  # the output layer
    assert len(dots) > len(f32_dots)  # the hidden layers run on bfloat16 operands


def test_tracker_requests_highest_precision():
    gains = tracker_gains(WorldParams())
    pos = jnp.array([[1.0, 2.0, 3.0]])
    dots = _dots(lambda p, v, t: track(p, v, t, gains), pos, 0.1 * pos, 0.5 * pos)
    assert len(dots) == 2 and _all_highest(dots)


def test_highest_precision_is_the_default_computation_on_cpu():
    """On the CPU the request changes nothing: outputs and gradients of the float32 actor and
    critic equal, bit for bit, the same networks at the default precision (so runs and
    checkpoints made before the change reproduce)."""
    if jax.default_backend() != "cpu":
        return  # a statement about the CPU backend only
    obs, act = _inputs()
    actor, critic = Actor(HIDDEN, ACT_DIM), Critic(HIDDEN)
    pa = actor.init(jax.random.PRNGKey(0), obs)
    pc = critic.init(jax.random.PRNGKey(1), obs, act)

    def outputs(pa, pc):
        mean, log_std = actor.apply(pa, obs)
        return jnp.sum(mean * log_std) + jnp.sum(critic.apply(pc, obs, jnp.tanh(mean)) ** 2)

    fn = jax.jit(jax.value_and_grad(outputs, argnums=(0, 1)))
    with_highest = fn(pa, pc)
    # the same program with the HIGHEST requests dropped (default precision)
    saved = networks.F32_PRECISION
    networks.F32_PRECISION = None
    try:
        dots0 = _dots(outputs, pa, pc)
        default = jax.jit(jax.value_and_grad(outputs, argnums=(0, 1)))(pa, pc)
    finally:
        networks.F32_PRECISION = saved
    assert dots0 and not any("HIGHEST" in d for d in dots0)
    for x, y in zip(
        jax.tree_util.tree_leaves(with_highest), jax.tree_util.tree_leaves(default), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert F32_PRECISION == jax.lax.Precision.HIGHEST
