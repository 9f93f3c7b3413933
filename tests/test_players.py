"""Resolving who plays (darl.evaluate.players): named specs, plugins, clear errors."""

import textwrap

import jax
import jax.numpy as jnp
import pytest

from darl.agents.policy import Policy
from darl.evaluate import players
from darl.world.stage2 import TEST_PROTOCOL

PARAMS = TEST_PROTOCOL
K = PARAMS.num_adversaries

PLUGIN_SOURCE = textwrap.dedent(
    """
    import jax.numpy as jnp
    from darl.agents.policy import Policy

    def make_adversary(params):
        def act(key, obs, state):  # chase the evader, m -> normalised thrust
            return jnp.clip((state.evader_pos - state.adv_pos) / 10.0, -1.0, 1.0)
        return act

    def make_evader_policy(params):
        def init(key, state):
            return jnp.zeros((), jnp.int32)
        def act(key, obs, state, carry):
            return jnp.clip(obs[:3], -1.0, 1.0), carry + 1
        return Policy(init, act, "plugin-evader")

    def wrong_shape(params):
        return lambda key, obs, state: jnp.zeros(3)

    def raises_inside(params):
        def act(key, obs, state):
            raise RuntimeError("boom inside act")
        return act

    def factory_raises(params):
        raise KeyError("no such setting")

    def returns_number(params):
        return 42

    def bad_carry(params):
        def init(key, state):
            return jnp.zeros(2)
        def act(key, obs, state, carry):
            return jnp.zeros(3), jnp.zeros(5)
        return Policy(init, act, "bad-carry")

    NOT_CALLABLE = 3
    """
)


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """A plugin module ``darl_test_plugin`` on sys.path."""
    (tmp_path / "darl_test_plugin.py").write_text(PLUGIN_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "darl_test_plugin"


def _act_shape(policy, role):
    from darl.world import stage2

    def probe(key):
        state, obs = stage2.reset(key, PARAMS)
        carry = policy.init(key, state)
        a, _ = policy.act(key, obs["evader" if role == "evader" else "adversary"], state, carry)
        return a

    return jax.eval_shape(probe, jax.random.key(0)).shape


@pytest.mark.parametrize("spec", players.ADVERSARY_SPECS)
def test_named_adversaries(spec):
    pol = players.resolve_adversaries(spec, PARAMS)
    assert isinstance(pol, Policy)
    assert _act_shape(pol, "adversaries") == (K, 3)
    # cached: the same hashable object, so jit reuses the compiled rollout
    assert players.resolve_adversaries(spec, PARAMS) is pol


def test_named_evader_and_roles():
    pol = players.resolve_evader("scripted", PARAMS)
    assert _act_shape(pol, "evader") == (3,)
    assert players.resolve_evader(" scripted ", PARAMS) is pol
    assert players.adversary_labels("experts", PARAMS) == ("blocker", "collider")
    assert players.adversary_labels("collider", PARAMS) == ("collider 0", "collider 1")
    assert players.adversary_labels("zero", PARAMS) == ("adversary 0", "adversary 1")


def test_blocker_slots_share_the_role():
    from darl.world import stage2

    blk = players.resolve_adversaries("blocker", PARAMS)
    lqr = players.resolve_adversaries("lqr-blocker", PARAMS)

    @jax.jit
    def targets_and_mid(key):
        state, _ = stage2.reset(key, PARAMS)
        mid = 0.5 * (state.evader_pos + state.goal)
        return lqr.init(key, state).targets, blk.init(key, state).goals, mid, state.adv_pos

    targets, goals, mid, adv = targets_and_mid(jax.random.key(3))
    assert jnp.allclose(targets, jnp.broadcast_to(mid, (K, 3)))
    # the held relative goals point every blocker at the midpoint (unit vectors: far away)
    d = mid[None] - adv
    assert jnp.allclose(goals[:, :3], d / jnp.linalg.norm(d, axis=-1, keepdims=True), atol=1e-3)


def test_plugin_function_and_policy(plugin):
    adv = players.resolve_adversaries(f"{plugin}:make_adversary", PARAMS)
    assert isinstance(adv, Policy) and adv.name == "make_adversary"
    assert _act_shape(adv, "adversaries") == (K, 3)
    ev = players.resolve_evader(f"{plugin}:make_evader_policy", PARAMS)
    assert ev.name == "plugin-evader"
    assert _act_shape(ev, "evader") == (3,)


def test_plugin_from_file_path(tmp_path):
    f = tmp_path / "my_adv.py"
    f.write_text(PLUGIN_SOURCE)
    adv = players.resolve_adversaries(f"{f}:make_adversary", PARAMS)
    assert _act_shape(adv, "adversaries") == (K, 3)


def test_plugin_wrong_shape(plugin):
    spec = f"{plugin}:wrong_shape"
    with pytest.raises(ValueError) as e:
        players.resolve_adversaries(spec, PARAMS)
    msg = str(e.value)
    assert spec in msg and "(2, 3)" in msg and "got shape (3,)" in msg
    # an adversary plugin used as the evader: (K, 3) instead of (3,)
    with pytest.raises(ValueError, match=r"expected evader actions of shape \(3,\).*\(2, 3\)"):
        players.resolve_evader(f"{plugin}:make_adversary", PARAMS)


def test_plugin_raising(plugin):
    with pytest.raises(ValueError, match=r"raises_inside.*RuntimeError: boom inside act"):
        players.resolve_evader(f"{plugin}:raises_inside", PARAMS)
    with pytest.raises(ValueError, match=r"factory_raises.*factory raised KeyError"):
        players.resolve_adversaries(f"{plugin}:factory_raises", PARAMS)


def test_plugin_bad_return_values(plugin):
    with pytest.raises(ValueError, match=r"must return a darl.agents.policy.Policy.*got int"):
        players.resolve_evader(f"{plugin}:returns_number", PARAMS)
    with pytest.raises(ValueError, match=r"carry returned by act must match"):
        players.resolve_evader(f"{plugin}:bad_carry", PARAMS)
    with pytest.raises(ValueError, match=r"not a callable"):
        players.resolve_evader(f"{plugin}:NOT_CALLABLE", PARAMS)
    with pytest.raises(ValueError, match=r"has no attribute 'missing'"):
        players.resolve_evader(f"{plugin}:missing", PARAMS)
    with pytest.raises(ValueError, match=r"cannot import module 'no_such_module_xyz'"):
        players.resolve_adversaries("no_such_module_xyz:make", PARAMS)
    with pytest.raises(FileNotFoundError, match=r"nowhere\.py"):
        players.resolve_adversaries("/nowhere.py:make", PARAMS)


@pytest.mark.parametrize("spec", ["experts", "scriptd", "", "zero"])
def test_unknown_evader_lists_allowed(spec):
    with pytest.raises(ValueError) as e:
        players.resolve_evader(spec, PARAMS)
    assert "scripted" in str(e.value) and "module:callable" in str(e.value)


@pytest.mark.parametrize("spec", ["scripted", "expert", "  "])
def test_unknown_adversaries_lists_allowed(spec):
    with pytest.raises(ValueError) as e:
        players.resolve_adversaries(spec, PARAMS)
    for name in players.ADVERSARY_SPECS:
        assert name in str(e.value)


def test_checkpoint_paths(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        players.resolve_evader(str(tmp_path / "no_run"), PARAMS)
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        players.resolve_evader(str(f), PARAMS)


def test_checkpoint_hook_delegates(tmp_path, monkeypatch):
    from darl.evaluate import loaders

    calls = []

    def fake_loader(path, params, actions="sample"):
        calls.append((path, actions))
        return players.resolve_evader("scripted", params)

    monkeypatch.setattr(loaders, "load_evader_policy", fake_loader)
    pol = players.resolve_evader(str(tmp_path), PARAMS)
    assert calls == [(tmp_path, "sample")] and isinstance(pol, Policy)
    players.resolve_evader(str(tmp_path), PARAMS, "mean")
    assert calls[-1] == (tmp_path, "mean")
    with pytest.raises(ValueError, match=r"evader actions must be one of \('sample', 'mean'\)"):
        players.resolve_evader(str(tmp_path), PARAMS, "greedy")
    # an empty directory is not a run: the real loader names what is missing
    monkeypatch.undo()
    with pytest.raises((ValueError, FileNotFoundError), match=str(tmp_path.name)):
        players.resolve_evader(str(tmp_path), PARAMS)


def test_evade_spec():
    try:
        import darl.agents.evade  # noqa: F401
    except ModuleNotFoundError:
        with pytest.raises(ValueError, match="darl.agents.evade"):
            players.resolve_evader("evade", PARAMS)
        return
    pol = players.resolve_evader("evade", PARAMS)
    assert _act_shape(pol, "evader") == (3,)


def test_slower_expert_variant_cruises_slower():
    """``lqr-experts@F``: the same roles with the controller's cruise speed at F × v_max."""
    import numpy as np

    from darl.world import stage2

    slow = players.resolve_adversaries("lqr-experts@0.3", PARAMS)
    assert slow.name == "lqr-experts@0.3"
    assert players.resolve_adversaries("lqr-experts@0.3", PARAMS) is slow
    assert players.adversary_labels("lqr-experts@0.3", PARAMS) == ("blocker", "collider")
    assert players.resolve_adversaries("lqr-collider@0.5", PARAMS).name == "lqr-collider@0.5"
    fast = players.resolve_adversaries("lqr-experts", PARAMS)

    def top_speed(pol):  # fly 40 steps from rest; the adversaries start >= 4 m from targets
        state, obs = stage2.reset(jax.random.key(3), PARAMS)
        carry = pol.init(jax.random.key(0), state)
        zero = jnp.zeros(3)
        speeds = []
        for t in range(40):
            a, carry = pol.act(jax.random.key(t), obs["adversary"], state, carry)
            state, obs, *_ = stage2.step(
                jax.random.key(t), state, {"evader": zero, "adversary": a}, PARAMS
            )
            speeds.append(np.linalg.norm(np.asarray(state.adv_vel), axis=-1))
        return np.max(speeds, axis=0)

    v_fast, v_slow = top_speed(fast), top_speed(slow)
    v_max = PARAMS.max_speed
    assert np.all(v_slow <= 0.3 * v_max * 1.05 + 1e-6)
    assert np.all(v_fast > 0.5 * v_max)


@pytest.mark.parametrize(
    "spec", ["lqr-experts@0", "lqr-experts@1.5", "lqr-blocker@x", "lqr-collider@"]
)
def test_expert_variant_bad_fraction(spec):
    with pytest.raises(ValueError, match=r"cruise fraction .* \(0, 1\]"):
        players.resolve_adversaries(spec, PARAMS)


def test_expert_variant_tracker_settings():
    """``lqr-experts[@F],R=W,N=S``: the tracker's thrust weight and the retarget interval."""
    import numpy as np

    from darl.agents import experts
    from darl.agents.control import TrackerConfig
    from darl.world import stage2

    slow = players.resolve_adversaries("lqr-experts,R=1000", PARAMS)
    assert slow.name == "lqr-experts@0.9,R=1000"
    assert players.resolve_adversaries("lqr-experts,R=1000", PARAMS) is slow
    assert players.adversary_labels("lqr-experts,R=1000", PARAMS) == ("blocker", "collider")
    both = players.resolve_adversaries("lqr-blocker@0.5, R=10 ,N=30", PARAMS)
    assert both.name == "lqr-blocker@0.5,R=10,N=30"
    assert players.resolve_adversaries("lqr-experts@0.9,R=1,N=15", PARAMS).name == "lqr-experts"

    state, obs = stage2.reset(jax.random.key(5), PARAMS)
    key = jax.random.key(0)
    a_slow, _ = slow.act(key, obs["adversary"], state, slow.init(key, state))
    roles = (experts.BLOCKER, experts.COLLIDER)
    a_ref, _ = experts.expert_actions(
        state,
        experts.expert_init(state, roles),
        PARAMS,
        roles,
        15,
        TrackerConfig(thrust_weight=1000.0),
    )
    default = players.resolve_adversaries("lqr-experts", PARAMS)
    a_default, _ = default.act(key, obs["adversary"], state, default.init(key, state))
    np.testing.assert_array_equal(np.asarray(a_slow), np.asarray(a_ref))
    assert not np.allclose(np.asarray(a_slow), np.asarray(a_default))

    def ages(pol, steps=20):  # steps since each policy's last retarget
        s, o = state, obs
        carry = pol.init(key, s)
        zero = jnp.zeros(3)
        for t in range(steps):
            a, carry = pol.act(jax.random.key(t), o["adversary"], s, carry)
            s, o, *_ = stage2.step(jax.random.key(t), s, {"evader": zero, "adversary": a}, PARAMS)
        return int(carry.age)

    assert ages(players.resolve_adversaries("lqr-experts,N=30", PARAMS)) == 20
    assert ages(default) < 15


@pytest.mark.parametrize(
    "spec, message",
    [
        ("lqr-experts,R=0", r"R \(the tracker thrust weight\) must be > 0, got '0'"),
        ("lqr-experts,R=-1", r"must be > 0"),
        ("lqr-experts,R=x", r"must be > 0, got 'x'"),
        ("lqr-experts,R=inf", r"must be > 0"),
        ("lqr-experts,N=0", r"N \(the retarget interval\) must be an integer >= 1"),
        ("lqr-blocker,N=1.5", r"must be an integer >= 1 \(steps\), got '1.5'"),
        ("lqr-experts,Q=3", r"must be R=W .* or N=S .*, got 'Q=3'"),
        ("lqr-experts,", r"must be R=W"),
        ("lqr-collider@0.5,N", r"got 'N'"),
        ("lqr-experts,R=1,R=2", r"R is given twice"),
        ("lqr-experts@2,R=1", r"cruise fraction .* \(0, 1\]"),
        ("lqr-experts,det", r"must be R=W"),
        ("experts,R=1000", r"must be det, c=NAME or N=S .*got 'R=1000'.*allowed: .*lqr-experts"),
        ("experts@0.5", r"'@F' \(cruise fraction\) applies to the LQR experts only"),
        ("blocker,det,det", r"det is given twice"),
        ("experts,N=0", r"N \(the retarget interval\) must be an integer >= 1"),
        ("collider,fast", r"must be det, c=NAME or N=S .*got 'fast'"),
        # after a valid R=W the message still lists every adversary spec
        ("lqr-experts,R=5,Q=3", r"got 'Q=3'; allowed: .*lqr-experts"),
    ],
)
def test_expert_variant_bad_settings(spec, message):
    with pytest.raises(ValueError, match=message):
        players.resolve_adversaries(spec, PARAMS)
