"""The test protocol's experts (docs/spec.md §5): held relative goals fed to the learned
controller."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.agents import experts
from darl.agents.control import TrackerConfig
from darl.agents.controller import shipped_controller
from darl.agents.policy import expert_adversaries, lqr_expert_adversaries
from darl.evaluate import players
from darl.world import stage2

T = stage2.TEST_PROTOCOL
ROLES = (experts.BLOCKER, experts.COLLIDER)


def make_state(evader_pos, evader_vel, adv_pos, adv_vel, goal=(40.0, 0.0, 0.0)):
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return stage2.Stage2State(
        evader_pos=f(evader_pos),
        evader_vel=f(evader_vel),
        adv_pos=f(adv_pos),
        adv_vel=f(adv_vel),
        adv_active=jnp.ones(2, bool),
        start=f([0.0, 0.0, 0.0]),
        first_goal=f(goal),
        goal_index=jnp.zeros((), jnp.int32),
        t=jnp.zeros((), jnp.int32),
    )


def test_relative_goals_both_roles_and_the_rescale():
    # near: the true offsets (norm <= 1.5); far: unit vectors along them
    near = make_state(
        [19.0, 0.0, 0.0], [0.01, 0.0, 0.0], [[20.0, 0.5, 0.0], [19.0, 1.0, 0.0]],
        [[0.0, 0.0, 0.0], [0.0, 0.002, 0.0]], goal=[21.0, 0.0, 0.0],
    )  # fmt: skip
    g = np.asarray(experts.relative_goals(near, jnp.asarray(ROLES)))
    mid = np.array([20.0, 0.0, 0.0])
    np.testing.assert_allclose(g[0], [*(mid - [20.0, 0.5, 0.0]), 0.005, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g[1], [0.0, -1.0, 0.0, 0.01, -0.002, 0.0], atol=1e-6)
    far = make_state(
        [0.0, 0.0, 0.0], [0.0] * 3, [[10.0, 3.0, 0.0], [0.0, 0.0, 1.6]], [[0.0] * 3] * 2
    )
    g = np.asarray(experts.relative_goals(far, jnp.asarray(ROLES)))
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), [1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(g[0, :3], np.array([10.0, -3.0, 0.0]) / np.hypot(10.0, 3.0))
    np.testing.assert_allclose(g[1], [0.0, 0.0, -1.0, 0.0, 0.0, 0.0], atol=1e-7)
    # just inside 1.5 is kept as it is
    edge = make_state([0.0] * 3, [0.0] * 3, [[0.0] * 3, [1.49, 0.0, 0.0]], [[0.0] * 3] * 2)
    g = np.asarray(experts.relative_goals(edge, jnp.asarray(ROLES)))
    np.testing.assert_allclose(g[1], [-1.49, 0.0, 0.0, 0.0, 0.0, 0.0], rtol=1e-6)


def test_goal_is_held_for_n_steps_whatever_the_adversary_does():
    pol = expert_adversaries(T, retarget_every=15)
    state, obs = stage2.reset(jax.random.key(4), T)
    carry = pol.init(jax.random.key(0), state)
    g0 = np.asarray(carry.goals)
    rng = np.random.default_rng(0)
    for t in range(15):
        _, carry = pol.act(jax.random.key(t), obs["adversary"], state, carry)
        np.testing.assert_array_equal(np.asarray(carry.goals), g0)  # held through step 14
        a = jnp.asarray(rng.uniform(-1, 1, (2, 3)), jnp.float32)  # not the experts' own action
        state, obs, *_ = stage2.step(
            jax.random.key(t), state, {"evader": jnp.ones(3), "adversary": a}, T
        )
    _, carry = pol.act(jax.random.key(99), obs["adversary"], state, carry)
    assert not np.allclose(np.asarray(carry.goals), g0)  # retargeted at step 15
    np.testing.assert_allclose(
        np.asarray(carry.goals), np.asarray(experts.relative_goals(state, jnp.asarray(ROLES)))
    )


def test_actions_are_the_controller_of_the_held_goal_sampled_or_mean():
    ctrl = shipped_controller()
    state, obs = stage2.reset(jax.random.key(8), T)
    key = jax.random.key(3)
    sampled, det = expert_adversaries(T), expert_adversaries(T, deterministic=True)
    assert (sampled.name, det.name) == ("experts", "experts,det")
    carry = sampled.init(key, state)
    a_s, _ = sampled.act(key, obs["adversary"], state, carry)
    a_m, _ = det.act(key, obs["adversary"], state, carry)
    np.testing.assert_allclose(np.asarray(a_m), np.asarray(ctrl.action(carry.goals, key, True)))
    np.testing.assert_allclose(np.asarray(a_s), np.asarray(ctrl.action(carry.goals, key, False)))
    assert not np.allclose(np.asarray(a_s), np.asarray(a_m))
    a_s2, _ = sampled.act(jax.random.key(4), obs["adversary"], state, carry)
    assert not np.allclose(np.asarray(a_s), np.asarray(a_s2))  # the key draws the sample
    a_m2, _ = det.act(jax.random.key(4), obs["adversary"], state, carry)
    np.testing.assert_array_equal(np.asarray(a_m), np.asarray(a_m2))
    assert np.all(np.abs(np.asarray(a_s)) <= 1.0)


@pytest.fixture(scope="module")
def games():
    from darl.agents.policy import scripted_evader
    from darl.world.rollout import jit_rollout_catmouse

    def play(seed, det):
        s = jit_rollout_catmouse(
            jax.random.key(seed), T, scripted_evader(T), expert_adversaries(T, deterministic=det),
            16, False,
        )  # fmt: skip
        return np.asarray(s.result), np.asarray(s.length)

    return play


def test_an_evaluation_is_the_same_for_the_same_seed(games):
    r1, l1 = games(7, False)
    r2, l2 = games(7, False)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(l1, l2)
    r3, l3 = games(8, False)
    assert not (np.array_equal(r1, r3) and np.array_equal(l1, l3))


def test_lqr_variant_equals_the_old_experts():
    """``lqr-experts`` (any @F, R, N) is the pre-2026-12-15 ``experts`` exactly."""
    for spec, tracker, n in (
        ("lqr-experts", TrackerConfig(), 15),
        ("lqr-experts@0.5,R=1000,N=30", TrackerConfig(cruise_fraction=0.5, thrust_weight=1e3), 30),
    ):
        pol = players.resolve_adversaries(spec, T)
        state, obs = stage2.reset(jax.random.key(1), T)
        mem_ref = experts.expert_init(state, ROLES)
        carry = pol.init(jax.random.key(0), state)
        for t in range(40):
            a, carry = pol.act(jax.random.key(t), obs["adversary"], state, carry)
            a_ref, mem_ref = experts.expert_actions(state, mem_ref, T, ROLES, n, tracker)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(a_ref))
            state, obs, *_ = stage2.step(
                jax.random.key(t), state, {"evader": jnp.zeros(3), "adversary": a}, T
            )
    assert lqr_expert_adversaries(T).name == "lqr-experts"


def test_spec_parsing_of_the_experts_family():
    assert players.resolve_adversaries("experts", T).name == "experts"
    assert players.resolve_adversaries("experts,det", T).name == "experts,det"
    assert players.resolve_adversaries("blocker, det ,N=30", T).name == "blocker,det,N=30"
    assert players.resolve_adversaries("collider,N=15", T).name == "collider"
    assert players.adversary_labels("experts,det", T) == ("blocker", "collider")
    assert players.adversary_labels("lqr-collider@0.5", T) == ("collider 0", "collider 1")
    with pytest.raises(ValueError) as e:
        players.resolve_adversaries("experts,R=5", T)
    for form in ("det", "N=S", "lqr-experts", "@F", "R=W"):
        assert form in str(e.value)


def test_a_user_controller_directory(tmp_path):
    import shutil

    from darl.agents.controller import load_controller, shipped_controller_dir

    d = tmp_path / "ctl"
    shutil.copytree(shipped_controller_dir(), d)
    pol = players.resolve_adversaries("experts,det", T, controller=d)
    state, obs = stage2.reset(jax.random.key(2), T)
    key = jax.random.key(0)
    a, _ = pol.act(key, obs["adversary"], state, pol.init(key, state))
    ref = players.resolve_adversaries("experts,det", T)
    a_ref, _ = ref.act(key, obs["adversary"], state, ref.init(key, state))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_ref))
    # corrupt data: the error names the file and both checksums
    data = d / "controller.msgpack"
    data.write_bytes(data.read_bytes()[:-8] + b"\x00" * 8)
    with pytest.raises(ValueError, match=r"controller\.msgpack.*corrupt: sha256 [0-9a-f]{64}"):
        load_controller(d)
    d2 = tmp_path / "ctl2"
    shutil.copytree(shipped_controller_dir(), d2)
    (d2 / "controller.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"controller\.json not found"):
        players.resolve_adversaries("experts", T, controller=d2)


def test_held_goal_blocker_overshoots_where_the_lqr_blocker_holds(games):
    """The blind go-to-goal flyer against a blocker pair: the held-goal blocker overshoots its
    stale target, so the flyer gets past it in a share of episodes (measured 2026-12-15, 500
    episodes: first goal reached in 32%), while the LQR blocker, with full state feedback,
    holds the midpoint. Against the full expert pair (the calibrated c(), docs/spec.md §5: 62.4%
    failure at the reference's strength) the flyer is caught in most episodes, and against
    the strong c() (97.8% failure measured 2026-12-17) in nearly all."""
    from darl.agents.policy import scripted_evader
    from darl.world.rollout import jit_rollout_catmouse

    def first_goal_rate(spec):
        adv = players.resolve_adversaries(spec, T)
        s = jit_rollout_catmouse(jax.random.key(21), T, scripted_evader(T), adv, 64, False)
        return float(np.mean(np.asarray(s.result) > stage2.FAILURE))

    held, lqr = first_goal_rate("blocker"), first_goal_rate("lqr-blocker")
    assert held >= 0.15 and held > lqr + 0.1, (held, lqr)
    r, _ = games(5, False)
    assert np.mean(r == stage2.FAILURE) >= 0.4
    strong = players.resolve_adversaries("experts,c=strong", T)
    s = jit_rollout_catmouse(jax.random.key(5), T, scripted_evader(T), strong, 16, False)
    assert np.mean(np.asarray(s.result) == stage2.FAILURE) >= 0.8


def test_reactive_evader_beats_the_held_goal_experts_not_the_lqr_ones():
    """The reactive rule (speed limit, sidestep within 9 m) is a probe of how beatable the
    experts are. Measured 2026-12-15 (500 episodes, plugin form): 39% success against the
    held-goal experts of the strong c(), 0% against the LQR experts, 100% against adversaries
    that never move; 81.6% against the calibrated experts (2026-12-17, seed 11)."""
    from darl.agents.policy import reactive_evader, zero_policy
    from darl.world.rollout import jit_rollout_catmouse

    ev = players.resolve_evader("reactive", T)
    assert ev.name == "reactive" and ev is players.resolve_evader("reactive", T)

    def success(adv):
        s = jit_rollout_catmouse(jax.random.key(31), T, ev, adv, 64, False)
        return float(np.mean(np.asarray(s.result) == stage2.SUCCESS))

    held, lqr = success(expert_adversaries(T)), success(lqr_expert_adversaries(T))
    assert held >= 0.15 and held > lqr + 0.1, (held, lqr)
    assert success(zero_policy((2, 3))) >= 0.95
    with pytest.raises(ValueError, match=r"radius must be a number > 0 \(m\)"):
        reactive_evader(T, radius=0)


def test_sensed_reactive_reads_only_the_observation_and_dodges():
    """The reactive rule from the evader's own observation (goal offset, velocity, newest
    histogram): it acts without the environment state, agrees with the privileged rule when no
    body is within range, and gets past the experts more often than the blind flyer. In the
    15 s world (2026-12-18, 500 episodes, `quick` world, seed 10000) it had 93.0% success
    against the calibrated experts; in the reference's 12 s world far less (14.8% in 500
    episodes at the paper's test world, 85% time-outs; here 11 of 64 against the blind
    flyer's 2, 2026-12-25)."""
    from darl.agents.policy import scripted_evader, sensed_reactive_evader
    from darl.world.rollout import jit_rollout_catmouse

    ev = players.resolve_evader("sensed-reactive", T)
    assert ev.name == "sensed-reactive"
    state, obs = stage2.reset(jax.random.key(5), T)
    far = state.replace(adv_pos=state.adv_pos + 100.0)
    far_obs = stage2.observe(far, T)["evader"]
    assert not bool(jnp.any(far_obs[6:] > 0))  # nothing in range: the go-to-goal part alone
    a, _ = ev.act(jax.random.key(0), far_obs, None, ())
    np.testing.assert_allclose(a, experts.reactive(far, T), atol=1e-5)
    a, _ = ev.act(jax.random.key(0), obs["evader"], None, ())  # no env state needed
    assert a.shape == (3,) and bool(jnp.all(jnp.abs(a) <= 1.0))

    def success(e):
        s = jit_rollout_catmouse(jax.random.key(31), T, e, expert_adversaries(T), 64, False)
        return float(np.mean(np.asarray(s.result) == stage2.SUCCESS))

    sensed, blind = success(ev), success(scripted_evader(T))
    assert sensed >= 0.1 and sensed > blind + 0.08, (sensed, blind)
    with pytest.raises(ValueError, match=r"radius must be a number > 0 \(m\)"):
        sensed_reactive_evader(T, radius=-1.0)


def test_sensed_reactive_time_constant():
    """``tau`` closes the velocity error over tau steps of full thrust: tau = 1 is the rule
    as it is; where neither command saturates, tau = 4 gives a quarter of its action; tau < 1
    is refused by the policy (steps)."""
    from darl.agents.policy import sensed_reactive_evader

    state, obs = stage2.reset(jax.random.key(7), T)
    far = state.replace(adv_pos=state.adv_pos + 100.0)
    dv = T.max_thrust / T.mass * T.dt  # m/s per step at full thrust
    v_max = T.max_speed if T.max_speed is not None else T.velocity_scale
    to_goal = far.goal - far.evader_pos
    v_des = to_goal / jnp.linalg.norm(to_goal) * jnp.minimum(v_max, 0.02 * jnp.linalg.norm(to_goal))
    near_cmd = far.replace(evader_vel=v_des - 0.3 * dv)  # an error of 0.3 dv on every axis
    o = stage2.observe(near_cmd, T)["evader"]
    a1 = np.asarray(experts.sensed_reactive(o, T))
    a4 = np.asarray(experts.sensed_reactive(o, T, tau=4.0))
    np.testing.assert_allclose(a1, experts.sensed_reactive(o, T, tau=1.0))
    assert np.all(np.abs(a1) < 0.99), a1
    np.testing.assert_allclose(a4, a1 / 4.0, atol=1e-4)
    ev = sensed_reactive_evader(T, tau=4.0)
    np.testing.assert_allclose(ev.act(jax.random.key(0), o, None, ())[0], a4)
    with pytest.raises(ValueError, match=r"tau must be a number >= 1 \(steps\)"):
        sensed_reactive_evader(T, tau=0.5)
