"""Tests of darl.agents.sac and darl.agents.networks (tiny networks, CPU-friendly)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy import stats

from darl.agents import sac as S
from darl.agents.networks import Actor, Critic

OBS_DIM = 4
ACT_DIM = 2
B = 16
HIDDEN = (32, 32)


def _batch(key, terminal=0.0, reward_scale=1.0, batch_size=B):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    return {
        "obs": jax.random.normal(k1, (batch_size, OBS_DIM)),
        "action": jax.random.uniform(k2, (batch_size, ACT_DIM), minval=-1.0, maxval=1.0),
        "reward": reward_scale * jax.random.normal(k3, (batch_size,)),
        "next_obs": jax.random.normal(k4, (batch_size, OBS_DIM)),
        "terminal": jnp.full((batch_size,), terminal, jnp.float32),
    }


@pytest.fixture(scope="module")
def sac():
    cfg = S.SACConfig(hidden=HIDDEN, batch_size=B)
    return S.make_sac(cfg, OBS_DIM, ACT_DIM)


@pytest.fixture(scope="module")
def state(sac):
    return jax.jit(sac.init)(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def update_fn(sac):
    return jax.jit(sac.update)


@pytest.fixture(scope="module")
def sample_fn(sac):
    return jax.jit(sac.sample_and_log_prob)


@pytest.fixture(scope="module")
def apply_actor(sac):
    return jax.jit(sac.actor.apply)


# ---------------------------------------------------------------- config


def test_default_config_matches_spec():
    c = S.SACConfig()
    assert (c.gamma, c.batch_size, c.tau, c.init_temperature) == (0.99, 256, 0.005, 1.0)
    assert (c.actor_lr, c.critic_lr, c.alpha_lr) == (3e-4, 3e-4, 3e-4)
    assert (c.target_entropy, c.grad_clip, c.hidden) == (0.3, 10.0, (512, 512))
    assert (c.warmup_steps, c.training_intensity, c.buffer_capacity) == (1500, 3.0, 1_000_000)
    assert S.updates_per_insert(c) == pytest.approx(3.0 / 256)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"gamma": 1.5}, "sac.gamma"),
        ({"gamma": 1.0}, "sac.gamma"),
        ({"gamma": float("nan")}, "sac.gamma"),
        ({"tau": 0.0}, "sac.tau"),
        ({"actor_lr": float("inf")}, "sac.actor_lr"),
        ({"critic_lr": -1e-3}, "sac.critic_lr"),
        ({"grad_clip": 0.0}, "sac.grad_clip"),
        ({"init_temperature": 0.0}, "sac.init_temperature"),
        ({"target_entropy": float("-inf")}, "sac.target_entropy"),
        ({"batch_size": 0}, "sac.batch_size"),
        ({"batch_size": True}, "sac.batch_size"),
        ({"hidden": ()}, "sac.hidden"),
        ({"hidden": (32, 0)}, "sac.hidden"),
        ({"output": "tanh"}, "sac.output"),
        ({"warmup_steps": -1}, "sac.warmup_steps"),
        ({"training_intensity": 0.0}, "sac.training_intensity"),
        ({"buffer_capacity": 0}, "sac.buffer_capacity"),
        ({"critic_loss": "l1"}, "sac.critic_loss"),
        ({"sine_layers": "last"}, "sac.sine_layers"),
    ],
)
def test_config_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        S.SACConfig(**kwargs)


def test_unreachable_target_entropy_rejected():
    with pytest.raises(ValueError, match="target_entropy"):
        S.make_sac(S.SACConfig(hidden=HIDDEN, target_entropy=0.7), OBS_DIM, 1)


# ---------------------------------------------------------------- networks


@pytest.mark.parametrize("output", ["sine", "linear"])
def test_actor_outputs_bounded_for_huge_inputs(output):
    actor = Actor(hidden=HIDDEN, act_dim=ACT_DIM, output=output)
    params = jax.jit(actor.init)(jax.random.PRNGKey(1), jnp.zeros((1, OBS_DIM)))
    obs = 1e6 * jax.random.normal(jax.random.PRNGKey(2), (64, OBS_DIM))
    mean, log_std = jax.jit(actor.apply)(params, obs)
    assert mean.shape == log_std.shape == (64, ACT_DIM)
    if output == "sine":
        assert float(jnp.max(jnp.abs(mean))) <= 1.0
        assert float(jnp.max(jnp.abs(log_std))) <= 1.0
        # the final layer output is huge, so sin() is genuinely doing the bounding
        assert float(jnp.max(jnp.abs(mean))) > 0.1
    else:
        assert float(jnp.max(jnp.abs(mean))) > 10.0  # linear mean is unbounded
        assert float(jnp.min(log_std)) >= -20.0 and float(jnp.max(log_std)) <= 2.0
        assert float(jnp.max(log_std)) == 2.0 or float(jnp.min(log_std)) == -20.0


def test_critic_twin_shape_and_independence():
    critic = Critic(hidden=HIDDEN)
    params = jax.jit(critic.init)(
        jax.random.PRNGKey(3), jnp.zeros((1, OBS_DIM)), jnp.zeros((1, ACT_DIM))
    )
    q = jax.jit(critic.apply)(params, jnp.ones((5, OBS_DIM)), jnp.ones((5, ACT_DIM)))
    assert q.shape == (5, 2)
    assert not np.allclose(q[:, 0], q[:, 1])


def test_act_in_range_and_deterministic(sac, state, apply_actor):
    obs = 100.0 * jax.random.normal(jax.random.PRNGKey(4), (32, OBS_DIM))
    key = jax.random.PRNGKey(5)
    act = jax.jit(sac.act)  # the flag is traced, one compilation for both modes
    a_det = act(state.actor_params, obs, key, True)
    a_sto = act(state.actor_params, obs, key, False)
    mean, _ = apply_actor(state.actor_params, obs)
    np.testing.assert_allclose(a_det, jnp.tanh(mean), rtol=1e-5)
    assert a_sto.shape == (32, ACT_DIM)
    assert float(jnp.max(jnp.abs(a_sto))) <= 1.0
    assert not np.allclose(a_det, a_sto)


# ---------------------------------------------------------------- log-probability


def test_tanh_gaussian_log_prob_matches_scipy_float64():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(50, 3))
    log_std = rng.uniform(-2.0, 1.0, size=(50, 3))
    u = rng.uniform(-8.0, 8.0, size=(50, 3))  # includes |u| where float32 tanh(u)^2 == 1
    ref = stats.norm.logpdf(u, mean, np.exp(log_std)) - np.log1p(-(np.tanh(u) ** 2))
    got = S.tanh_gaussian_log_prob(
        jnp.asarray(u, jnp.float32),
        jnp.asarray(mean, jnp.float32),
        jnp.asarray(log_std, jnp.float32),
    )
    np.testing.assert_allclose(np.asarray(got), ref.sum(-1), rtol=1e-4, atol=1e-3)
    # naive float32 formula would be -inf / nan at large |u|; ours is finite
    assert np.all(np.isfinite(np.asarray(got)))


def test_tanh_gaussian_density_integrates_to_one():
    # change of variables check in 1-D: int_{-1}^{1} pi(a) da = 1
    # non-uniform grid in a, dense near +-1 where the density concentrates for wide Gaussians
    u = np.linspace(-15.0, 15.0, 300_001)
    a = np.tanh(u)
    for m, ls in [(0.0, 0.0), (0.7, -0.5), (-1.5, 0.8)]:
        logp = jax.jit(S.tanh_gaussian_log_prob)(
            jnp.asarray(u[:, None], jnp.float32), jnp.float32([m]), jnp.float32([ls])
        )
        integral = np.trapezoid(np.exp(np.asarray(logp, np.float64)), a)
        assert integral == pytest.approx(1.0, abs=2e-3)


def test_sample_and_log_prob_matches_independent_computation(state, sample_fn, apply_actor):
    obs = jax.random.normal(jax.random.PRNGKey(6), (256, OBS_DIM))
    action, log_prob = sample_fn(state.actor_params, obs, jax.random.PRNGKey(7))
    mean, log_std = apply_actor(state.actor_params, obs)
    a = np.asarray(action, np.float64)
    assert np.max(np.abs(a)) < 1.0
    u = np.arctanh(a)
    ref = stats.norm.logpdf(u, np.asarray(mean, np.float64), np.exp(np.asarray(log_std)))
    ref = (ref - np.log1p(-(np.tanh(u) ** 2))).sum(-1)
    np.testing.assert_allclose(np.asarray(log_prob), ref, rtol=1e-3, atol=2e-3)


# ---------------------------------------------------------------- TD target & temperature


def test_td_target_hand_example():
    reward = jnp.array([1.0, 2.0, -0.5])
    terminal = jnp.array([0.0, 1.0, 0.0])
    next_q = jnp.array([[3.0, 5.0], [100.0, 100.0], [-1.0, -2.0]])
    next_log_prob = jnp.array([0.5, 7.0, -1.0])
    y = S.td_target(reward, terminal, next_q, next_log_prob, alpha=0.2, gamma=0.9)
    expected = [
        1.0 + 0.9 * (3.0 - 0.2 * 0.5),  # min over twins = 3, minus alpha log pi
        2.0,  # terminal: no bootstrap
        -0.5 + 0.9 * (-2.0 - 0.2 * -1.0),
    ]
    np.testing.assert_allclose(y, expected, rtol=1e-6)


def test_critic_loss_terminal_ignores_next_state(sac, state, squared_update):
    batch = _batch(jax.random.PRNGKey(8), terminal=1.0)
    loss, aux = jax.jit(sac.critic_loss)(
        state.critic_params,
        state.target_critic_params,
        state.actor_params,
        state.log_alpha,
        batch,
        jax.random.PRNGKey(9),
    )
    q = jax.jit(sac.critic.apply)(state.critic_params, batch["obs"], batch["action"])
    x = np.asarray(q) - np.asarray(batch["reward"])[:, None]
    # the default critic loss is RLlib's Huber (delta 1), as in the reference's SAC
    huber = np.where(np.abs(x) < 1.0, 0.5 * x**2, np.abs(x) - 0.5)
    assert np.any(np.abs(x) >= 1.0) and np.any(np.abs(x) < 1.0)  # both branches are exercised
    assert float(loss) == pytest.approx(np.sum(np.mean(huber, 0)), rel=1e-5)
    assert float(aux["td_target_mean"]) == pytest.approx(float(jnp.mean(batch["reward"])))
    squared = squared_update[0]
    loss_sq, _ = jax.jit(squared.critic_loss)(
        state.critic_params,
        state.target_critic_params,
        state.actor_params,
        state.log_alpha,
        batch,
        jax.random.PRNGKey(9),
    )
    assert float(loss_sq) == pytest.approx(np.sum(np.mean(0.5 * x**2, 0)), rel=1e-5)


def test_td_loss_is_rllibs_huber_with_bounded_gradient():
    """RLlib's ``huber_loss(x, delta=1)``: 0.5 x^2 inside |x| < 1, |x| - 0.5 outside; so a TD
    error of 1000 (a goal reward the critic has not learnt yet) pulls with gradient 1, not 1000."""
    x = jnp.array([-1000.0, -1.5, -0.5, 0.0, 0.25, 1.0, 3.0])
    np.testing.assert_allclose(
        np.asarray(S.td_loss(x, "huber")), [999.5, 1.0, 0.125, 0.0, 0.03125, 0.5, 2.5]
    )
    np.testing.assert_allclose(np.asarray(S.td_loss(x, "squared")), 0.5 * np.asarray(x) ** 2)
    g = jax.vmap(jax.grad(lambda e: S.td_loss(e, "huber")))(x)
    np.testing.assert_allclose(np.asarray(g), [-1.0, -1.0, -0.5, 0.0, 0.25, 1.0, 1.0])
    with pytest.raises(ValueError, match="critic loss"):
        S.td_loss(x, "l1")


def test_sine_actor_has_the_references_layers():
    """The reference's sine network builds ``hiddens[:-1]`` then the sine layer: 512 x 512 is one
    hidden layer of 512 and the sine output; ``sine_layers="all"`` keeps both hidden layers."""
    obs = jnp.zeros((1, OBS_DIM))
    for layers, n_dense in (("reference", 2), ("all", 3)):
        cfg = S.SACConfig(hidden=HIDDEN, output="sine", sine_layers=layers)
        assert len(S.actor_hidden(cfg)) == n_dense - 1
        params = Actor(S.actor_hidden(cfg), ACT_DIM, "sine").init(jax.random.PRNGKey(0), obs)
        mlp = params["params"]["MLP_0"]
        assert sorted(mlp) == [f"Dense_{i}" for i in range(n_dense)]
        assert mlp["Dense_0"]["kernel"].shape == (OBS_DIM, HIDDEN[0])
        assert mlp[f"Dense_{n_dense - 1}"]["kernel"].shape == (HIDDEN[0], 2 * ACT_DIM)
        sac_sine = S.make_sac(cfg, OBS_DIM, ACT_DIM)
        st = sac_sine.init(jax.random.PRNGKey(1))
        assert sorted(st.actor_params["params"]["MLP_0"]) == sorted(mlp)
        mean, log_std = sac_sine.actor.apply(st.actor_params, obs + 3.0)
        assert float(jnp.max(jnp.abs(mean))) <= 1.0 and float(jnp.max(jnp.abs(log_std))) <= 1.0
    # a linear output keeps every hidden layer whatever sine_layers says
    assert S.actor_hidden(S.SACConfig(hidden=HIDDEN)) == HIDDEN


@pytest.mark.parametrize("entropy, direction", [(2.0, -1), (-2.0, +1)])
def test_alpha_loss_gradient_direction(entropy, direction):
    log_prob = jnp.full((8,), -entropy)
    g = jax.grad(S.alpha_loss)(jnp.float32(0.3), log_prob, 0.3)
    # gradient descent moves log_alpha by -g: the sign of the step must equal `direction`
    assert np.sign(-float(g)) == direction
    assert float(g) == pytest.approx(math.exp(0.3) * (entropy - 0.3), rel=1e-5)
    # the reference's form (RLlib): the same direction without the factor alpha
    g_ref = jax.grad(S.alpha_loss)(jnp.float32(0.3), log_prob, 0.3, "log_alpha")
    assert float(g_ref) == pytest.approx(entropy - 0.3, rel=1e-5)
    with pytest.raises(ValueError, match="log_alpha"):
        S.alpha_loss(jnp.float32(0.3), log_prob, 0.3, "alpha2")


def test_alpha_loss_option_reaches_the_update():
    """``sac.alpha_loss`` picks the form the learner's update differentiates."""
    logp = jnp.full((4,), -1.0)
    for form, factor in (("alpha", 0.5), ("log_alpha", 1.0)):
        cfg = S.SACConfig(hidden=HIDDEN, alpha_loss=form, target_entropy=0.3)
        sac = S.make_sac(cfg, OBS_DIM, ACT_DIM)
        g = jax.grad(sac.alpha_loss)(jnp.log(jnp.float32(0.5)), logp)
        assert float(g) == pytest.approx(factor * (1.0 - 0.3), rel=1e-5), form
    with pytest.raises(ValueError, match=r"sac\.alpha_loss must be one of"):
        S.SACConfig(alpha_loss="alpha2")


def _with_log_std(actor_params, value):
    """Actor params whose pre-squash log-std is ``value`` everywhere (final-layer surgery)."""
    p = jax.tree_util.tree_map(jnp.asarray, actor_params)
    mlp = p["params"]["MLP_0"]
    last = sorted(mlp, key=lambda name: int(name.split("_")[-1]))[-1]
    kernel, bias = mlp[last]["kernel"], mlp[last]["bias"]
    mlp[last] = {
        "kernel": kernel.at[:, ACT_DIM:].set(0.0),
        "bias": bias.at[ACT_DIM:].set(value),
    }
    return p


@pytest.mark.parametrize("log_std, direction", [(-0.3, -1), (-6.0, +1)])
def test_temperature_moves_right_way_in_update(sac, state, update_fn, log_std, direction):
    # log_std -0.3: squashed entropy ~1.3 nats > H_bar = 0.3 -> alpha must decrease;
    # log_std -6: entropy ~ -10 nats < H_bar -> alpha must increase.
    st = state.replace(actor_params=_with_log_std(state.actor_params, log_std))
    new, m = update_fn(st, _batch(jax.random.PRNGKey(11)), jax.random.PRNGKey(1))
    above = float(m["entropy"]) > sac.config.target_entropy
    assert above == (direction < 0)
    assert np.sign(float(new.log_alpha - st.log_alpha)) == direction
    assert float(m["temperature"]) == pytest.approx(sac.config.init_temperature)


# ---------------------------------------------------------------- clipping


def _applied_grad_norm(opt_state):
    """Norm of the gradient that reached Adam, recovered from its first moment.

    After the first Adam step ``mu = (1 - b1) * g_applied`` with ``b1 = 0.9``.
    """
    mu = optax.tree_utils.tree_get(opt_state, "mu")
    return float(optax.tree.norm(mu)) / (1.0 - 0.9)


@pytest.fixture(scope="module")
def squared_update():
    """A learner with the squared TD loss (``critic_loss="squared"``), whose critic gradient
    grows with the reward scale (the default Huber loss bounds each TD error's pull at 1)."""
    sq = S.make_sac(
        S.SACConfig(hidden=HIDDEN, batch_size=B, critic_loss="squared"), OBS_DIM, ACT_DIM
    )
    return sq, jax.jit(sq.init)(jax.random.PRNGKey(0)), jax.jit(sq.update)


@pytest.mark.parametrize("reward_scale", [1.0, 1e6])
def test_gradient_clipping_bounds_applied_gradient(
    sac, state, update_fn, squared_update, reward_scale
):
    if reward_scale > 1.0:  # only a squared loss drives the critic gradient past the clip
        sac, state, update_fn = squared_update
    clip = sac.config.grad_clip
    batch = _batch(jax.random.PRNGKey(13), reward_scale=reward_scale)
    new, m = update_fn(state, batch, jax.random.PRNGKey(14))
    for name in ("critic", "actor", "alpha"):
        raw = float(m[f"{name}_grad_norm"])
        applied = _applied_grad_norm(getattr(new, f"{name}_opt_state"))
        assert applied <= clip * (1 + 1e-4), name
        # clip_by_global_norm: g * min(1, clip / |g|); identity below the threshold
        assert applied == pytest.approx(min(raw, clip), rel=1e-3), name
    if reward_scale > 1.0:
        assert float(m["critic_grad_norm"]) > 1e3 * clip  # the clip is really active
    else:
        assert float(m["critic_grad_norm"]) < clip  # and really inactive here


# ---------------------------------------------------------------- divergent KL


def test_gaussian_kl_closed_form():
    rng = np.random.default_rng(1)
    mp, mq = rng.normal(size=(2, 10, 3))
    lp, lq = rng.uniform(-1.5, 1.0, size=(2, 10, 3))
    sp, sq = np.exp(lp), np.exp(lq)
    ref = np.log(sq / sp) + (sp**2 + (mp - mq) ** 2) / (2 * sq**2) - 0.5
    got = S.gaussian_kl(*(jnp.asarray(x, jnp.float32) for x in (mp, lp, mq, lq)))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    # Monte-Carlo sanity for one pair: E_p[log p - log q]
    x = rng.normal(mp[0, 0], sp[0, 0], size=400_000)
    mc = np.mean(
        stats.norm.logpdf(x, mp[0, 0], sp[0, 0]) - stats.norm.logpdf(x, mq[0, 0], sq[0, 0])
    )
    assert float(got[0, 0]) == pytest.approx(mc, abs=0.02)


def test_divergent_loss_formula_and_identical_policies():
    rng = np.random.default_rng(2)
    mi, li = (jnp.asarray(x, jnp.float32) for x in rng.normal(size=(2, 6, 3)))
    mj, lj = (jnp.asarray(x, jnp.float32) for x in rng.normal(size=(2, 2, 6, 3)))
    loss, pairs = S.divergent_kl_loss(mi, 0.3 * li, mj, 0.3 * lj, c_kl=1.0, weight=5.0)
    kl = np.asarray(S.gaussian_kl(mi[None], 0.3 * li[None], mj, 0.3 * lj)).mean(axis=(1, 2))
    np.testing.assert_allclose(pairs, kl, rtol=1e-6)
    assert float(loss) == pytest.approx(5.0 / 2 * np.sum((1.0 - kl) ** 2), rel=1e-5)
    # identical policies: KL = 0, loss = w * c^2
    same_m, same_l = jnp.stack([mi, mi]), jnp.stack([li, li])
    loss0, pairs0 = S.divergent_kl_loss(mi, li, same_m, same_l, c_kl=1.0, weight=7.0)
    np.testing.assert_allclose(pairs0, 0.0, atol=1e-6)
    assert float(loss0) == pytest.approx(7.0 * 1.0**2, rel=1e-6)


def test_no_gradient_reaches_other_policies(sac, state):
    # two other policies (n = 3), stacked on axis 0, distinct from pi_i
    other_i = jax.tree_util.tree_map(lambda x: jnp.stack([1.5 * x, 0.5 * x]), state.actor_params)
    obs = jax.random.normal(jax.random.PRNGKey(16), (8, OBS_DIM))
    key = jax.random.PRNGKey(17)

    @jax.jit
    def grads(actor_params, other):
        def loss(p, o, w):
            return sac.actor_loss(p, state.critic_params, state.log_alpha, obs, key, w, o)[0]

        g_self, g_other = jax.grad(loss, argnums=(0, 1))(actor_params, other, 100.0)
        g_plain = jax.grad(loss)(actor_params, other, 0.0)
        return g_self, g_other, g_plain

    g_self, g_other, g_plain = grads(state.actor_params, other_i)
    assert all(np.all(np.asarray(x) == 0.0) for x in jax.tree_util.tree_leaves(g_other))
    diff = jax.tree_util.tree_map(lambda a, b: a - b, g_self, g_plain)
    assert float(optax.tree.norm(diff)) > 1e-3  # while the KL term does push on pi_i


def test_kl_schedule_values():
    assert float(S.kl_schedule(0.0, 100.0, 0.0, 10e6)) == pytest.approx(100.0)
    assert float(S.kl_schedule(5e6, 100.0, 0.0, 10e6)) == pytest.approx(50.0)
    assert float(S.kl_schedule(10e6, 100.0, 0.0, 10e6)) == 0.0
    assert float(S.kl_schedule(3e7, 100.0, 0.0, 10e6)) == 0.0
    assert float(S.kl_schedule(1.0, 100.0, 2.0, 4.0)) == pytest.approx(100.0)
    assert float(S.kl_schedule(3.0, 100.0, 2.0, 4.0)) == pytest.approx(50.0)
    # defaults and jit
    assert float(jax.jit(S.kl_schedule)(2.5e6)) == pytest.approx(75.0)
    with pytest.raises(ValueError):
        S.kl_schedule(0.0, 1.0, 5.0, 1.0)


def test_stack_others():
    x = {"w": jnp.arange(3.0)}
    np.testing.assert_array_equal(S.stack_others(x)["w"], [[1, 2], [0, 2], [0, 1]])


# ---------------------------------------------------------------- update


def test_update_metrics_and_targets(sac, state, update_fn):
    new, m = update_fn(state, _batch(jax.random.PRNGKey(18)), jax.random.PRNGKey(19))
    for k in (
        "critic_loss", "actor_loss", "alpha_loss", "temperature", "entropy", "q_mean",
        "critic_grad_norm", "actor_grad_norm", "alpha_grad_norm",
    ):  # fmt: skip
        assert m[k].shape == () and np.isfinite(float(m[k])), k
    assert "kl_loss" not in m
    assert int(new.step) == 1
    tau = sac.config.tau
    expected = jax.tree_util.tree_map(
        lambda c, t: tau * c + (1 - tau) * t, new.critic_params, state.target_critic_params
    )
    for a, b in zip(
        jax.tree_util.tree_leaves(new.target_critic_params),
        jax.tree_util.tree_leaves(expected),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    changed = jax.tree_util.tree_map(lambda a, b: a - b, new.actor_params, state.actor_params)
    assert float(optax.tree.norm(changed)) > 0.0


def test_update_vmap_two_learners_reduces_critic_loss():
    n, steps = 2, 25
    cfg = S.SACConfig(hidden=HIDDEN, batch_size=B, critic_lr=3e-3, actor_lr=1e-3)
    sac = S.make_sac(cfg, OBS_DIM, ACT_DIM)
    states = jax.vmap(sac.init)(jax.random.split(jax.random.PRNGKey(20), n))
    # trivial problem: terminal transitions with reward 1 -> Q* = 1 everywhere
    batch = _batch(jax.random.PRNGKey(21), terminal=1.0)
    batch["reward"] = jnp.ones((B,))
    batches = jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), batch)

    @jax.jit
    def train(states, key):
        def body(states, k):
            others = S.stack_others(states.actor_params)
            keys = jax.random.split(k, n)
            w = jnp.full((n,), 10.0)
            return jax.vmap(sac.update)(states, batches, keys, w, others)

        return jax.lax.scan(body, states, jax.random.split(key, steps))

    final, metrics = train(states, jax.random.PRNGKey(22))
    closs = np.asarray(metrics["critic_loss"])  # [steps, n]
    assert closs.shape == (steps, n)
    assert np.all(closs[-1] < 0.2 * closs[0])
    assert metrics["kl_0"].shape == (steps, n) and "kl_1" not in metrics
    assert np.all(np.asarray(metrics["kl_loss"]) >= 0.0)
    assert np.all(np.asarray(final.step) == steps)
    # the two learners stay different (independent inits, own gradients)
    a0, a1 = (jax.tree_util.tree_map(lambda x, i=i: x[i], final.actor_params) for i in (0, 1))
    d = jax.tree_util.tree_map(lambda a, b: a - b, a0, a1)
    assert float(optax.tree.norm(d)) > 0.0
