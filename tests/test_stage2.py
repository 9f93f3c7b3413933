"""Stage II: every reward / termination row of docs/spec.md §4, resets, observations, experts,
rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from darl.agents.policy import (
    expert_adversaries,
    lqr_expert_adversaries,
    scripted_evader,
    zero_policy,
)
from darl.world import stage2
from darl.world.common import COLLISION, GOAL, LEASH, OUT_OF_BOUNDS, TIMEOUT
from darl.world.rollout import auto_reset, jit_rollout_catmouse

P = stage2.CatMouseParams()
T = stage2.TEST_PROTOCOL
step = jax.jit(stage2.step, static_argnums=3)
KEY = jax.random.key(0)
FAR = [[0.0, 25.0, 0.0], [0.0, -25.0, 0.0]]  # offsets from the evader


def make_state(pos, adv=None, goal_index=0, t=0, goal=(40.0, 0, 0), active=(True, True)):
    """Adversaries default to 25 m either side of the evader (in the game, out of sensing)."""
    if adv is None:
        adv = np.asarray(pos, np.float32) + np.asarray(FAR, np.float32)
    return stage2.Stage2State(
        evader_pos=jnp.asarray(pos, jnp.float32),
        evader_vel=jnp.zeros(3),
        adv_pos=jnp.asarray(adv, jnp.float32),
        adv_vel=jnp.zeros((2, 3)),
        adv_active=jnp.asarray(active),
        start=jnp.zeros(3),
        first_goal=jnp.asarray(goal, jnp.float32),
        goal_index=jnp.asarray(goal_index, jnp.int32),
        t=jnp.asarray(t, jnp.int32),
    )


def act(e=(0, 0, 0), a=((0, 0, 0), (0, 0, 0))):
    return {"evader": jnp.asarray(e, jnp.float32), "adversary": jnp.asarray(a, jnp.float32)}


def test_every_step_rewards():
    s, obs, r, term, trunc, info = step(KEY, make_state([0, 0, 0]), act(), P)
    d = float(info["distance"])
    assert float(r["evader"]) == pytest.approx(-d / 60, abs=1e-6)
    np.testing.assert_allclose(np.asarray(r["adversary"]), d / 60, atol=1e-6)
    assert not term["evader"] and not np.any(term["adversary"]) and not trunc


def test_first_goal_switches_to_start():
    s, obs, r, term, trunc, info = step(KEY, make_state([38.0, 0, 0]), act(), P)
    d = float(info["distance"])
    assert float(r["evader"]) == pytest.approx(1000 - d / 60, abs=1e-3)
    np.testing.assert_allclose(np.asarray(r["adversary"]), -1000 + d / 60, atol=1e-3)
    assert not term["evader"] and int(info["goal_index"]) == 1 and int(info["result"]) == 1
    np.testing.assert_allclose(np.asarray(info["goal"]), 0.0)
    # the evader's observation is now relative to the start
    np.testing.assert_allclose(
        np.asarray(obs["evader"][:3]), -np.asarray(s.evader_pos) / 40, atol=1e-6
    )


def test_second_goal_is_success():
    s, obs, r, term, trunc, info = step(KEY, make_state([2.0, 0, 0], goal_index=1), act(), P)
    assert term["evader"] and np.all(np.asarray(term["adversary"]))
    assert int(info["cause"]) == GOAL and int(info["result"]) == stage2.SUCCESS
    assert float(r["evader"]) > 999


@pytest.mark.parametrize("goal_index,result", [(0, stage2.FAILURE), (1, stage2.PARTIAL)])
def test_collision(goal_index, result):
    s, obs, r, term, trunc, info = step(
        KEY,
        make_state([10.0, 0, 0], adv=[[12.5, 0, 0], [10.0, -25, 0]], goal_index=goal_index),
        act(),
        P,
    )
    d = float(info["distance"])
    assert term["evader"] and int(info["cause"]) == COLLISION and int(info["result"]) == result
    assert float(r["evader"]) == pytest.approx(-1000 - d / 60, abs=1e-3)
    np.testing.assert_allclose(np.asarray(r["adversary"]), 500 + d / 60, atol=1e-3)


def test_collision_radius_test_protocol():
    s0 = make_state([10.0, 0, 0], adv=[[12.5, 0, 0], [10.0, -25, 0]])
    assert int(step(KEY, s0, act(), T)[5]["cause"]) == 0  # 1.5 m from the surface: no hit at 1 m
    s1 = make_state([10.0, 0, 0], adv=[[11.8, 0, 0], [10.0, -25, 0]])
    assert int(step(KEY, s1, act(), T)[5]["cause"]) == COLLISION


def test_out_of_bounds_training_only():
    s0 = make_state([-21.0, 0, 0])
    s, obs, r, term, trunc, info = step(KEY, s0, act(), P)
    assert term["evader"] and int(info["cause"]) == OUT_OF_BOUNDS
    assert float(r["evader"]) == pytest.approx(-1000 - float(info["distance"]) / 60, abs=1e-3)
    assert not step(KEY, s0, act(), T)[3]["evader"]  # no 60 m cut-off in the test protocol


def test_leash_removes_one_adversary():
    """``leash_ends_episode=False``: the adversary beyond the leash (40 m) leaves alone."""
    p_alone = P.replace(leash_ends_episode=False)
    s0 = make_state([0, 0, 0], adv=[[0, 41.0, 0], [0, -20.0, 0]])
    s, obs, r, term, trunc, info = step(KEY, s0, act(a=((0, 1, 0), (0, 0, 0))), p_alone)
    d = float(info["distance"])
    assert not term["evader"]
    assert list(np.asarray(term["adversary"])) == [True, False]
    assert float(r["adversary"][0]) == pytest.approx(d / 60 - 1000, abs=1e-3)
    assert float(r["adversary"][1]) == pytest.approx(d / 60, abs=1e-5)
    assert list(np.asarray(s.adv_active)) == [False, True]
    # afterwards: no reward, no thrust, not sensed, cannot collide
    pos0 = np.asarray(s.adv_pos[0])
    s2, obs2, r2, term2, _, info2 = step(
        KEY,
        s.replace(adv_pos=s.adv_pos.at[0].set([1.0, 0, 0])),
        act(a=((1, 1, 1), (0, 0, 0))),
        p_alone,
    )
    assert float(r2["adversary"][0]) == 0.0 and not term2["evader"]
    assert np.all(np.asarray(obs2["evader"][6:]) == 0)
    np.testing.assert_allclose(np.asarray(s2.adv_pos[0]), [1.0, 0, 0])
    assert pos0[1] > 40
    assert not step(KEY, make_state([0, 0, 0], adv=[[0, 41.0, 0], [0, -25.0, 0]]), act(), T)[3][
        "adversary"
    ][0]


def test_leash_ends_the_episode_as_the_reference():
    """The default [ref]: an adversary beyond 40 m gets -1000 and the whole episode ends (the
    reference's multi-agent wrapper ends every agent once one terminates); the evader's last
    step is terminal, with its step reward only; 39 m is inside the leash."""
    assert P.leash_distance == 40.0 and P.leash_ends_episode
    s0 = make_state([0, 0, 0], adv=[[0, 41.0, 0], [0, -20.0, 0]])
    s, obs, r, term, trunc, info = step(KEY, s0, act(a=((0, 1, 0), (0, 0, 0))), P)
    d = float(info["distance"])
    assert term["evader"] and not trunc and int(info["cause"]) == LEASH
    assert list(np.asarray(term["adversary"])) == [True, True]
    assert float(r["evader"]) == pytest.approx(-d / 60, abs=1e-5)
    assert float(r["adversary"][0]) == pytest.approx(d / 60 - 1000, abs=1e-3)
    assert float(r["adversary"][1]) == pytest.approx(d / 60, abs=1e-5)
    s0 = make_state([0, 0, 0], adv=[[0, 39.0, 0], [0, -20.0, 0]])
    assert not step(KEY, s0, act(), P)[3]["evader"]
    # on the last step the leash, not the clock, ends the episode
    s0 = make_state([0, 0, 0], adv=[[0, 41.0, 0], [0, -20.0, 0]], t=1023)
    _, _, _, term, trunc, info = step(KEY, s0, act(), P)
    assert term["evader"] and not trunc and int(info["cause"]) == LEASH
    with pytest.raises(ValueError, match="leash_ends_episode"):
        P.replace(leash_ends_episode=1)


def test_truncation():
    s, obs, r, term, trunc, info = step(KEY, make_state([0, 0, 0], t=1023), act(), P)
    assert trunc and not term["evader"] and int(info["cause"]) == TIMEOUT


def test_adversary_observation():
    s0 = make_state([1.0, 2.0, 3.0], adv=[[10.0, 0, 0], [0, 10.0, 0]])
    s0 = s0.replace(
        evader_vel=jnp.array([0.003, 0, 0]), adv_vel=jnp.array([[0, 0.0015, 0], [0, 0, 0]])
    )
    o = np.asarray(stage2.observe(s0, P)["adversary"])
    assert o.shape == (2, 18) == (2, P.adversary_obs_dim)
    np.testing.assert_allclose(o[0, 0:3], np.array([-9.0, 2, 3]) / 60, atol=1e-6)
    np.testing.assert_allclose(o[0, 3:6], np.array([0.2, -0.1, 0]), atol=1e-5)
    np.testing.assert_allclose(o[0, 6:9], np.array([30.0, 0, 0]) / 60, atol=1e-6)
    np.testing.assert_allclose(o[0, 9:12], [0, 0.1, 0], atol=1e-6)
    np.testing.assert_allclose(o[0, 12:15], np.array([-10.0, 10, 0]) / 60, atol=1e-6)
    np.testing.assert_allclose(o[0, 15:18], [0, -0.1, 0], atol=1e-5)
    np.testing.assert_allclose(o[1, 12:15], np.array([10.0, -10, 0]) / 60, atol=1e-6)
    assert stage2.CatMouseParams(num_adversaries=3).adversary_obs_dim == 24


def test_reset_distribution():
    states = jax.jit(jax.vmap(lambda k: stage2.reset(k, P)[0]))(jax.random.split(KEY, 512))
    goal = np.asarray(states.first_goal)
    adv = np.asarray(states.adv_pos)
    np.testing.assert_allclose(np.linalg.norm(goal, axis=1), 40.0, rtol=1e-5)
    u = goal / 40.0
    along = np.einsum("ekd,ed->ek", adv, u)
    perp = np.linalg.norm(adv - along[..., None] * u[:, None], axis=-1)
    assert np.all(perp <= 6.0 + 1e-4)
    assert np.all((along >= 4.0 - 1e-4) & (along <= 36.0 + 1e-4))
    assert np.all(np.linalg.norm(adv[:, 0] - adv[:, 1], axis=-1) <= 12.0 + 1e-4)  # shared distance
    assert along.min() < 8 and along.max() > 32  # range actually covered
    assert np.all(np.linalg.norm(adv, axis=-1) - 1.0 >= P.collision_radius)
    assert np.all(np.asarray(states.adv_vel) == 0) and np.all(np.asarray(states.evader_pos) == 0)


def test_reset_rejects_collision_starts():
    p = P.replace(collision_radius=8.0)
    states = jax.jit(jax.vmap(lambda k: stage2.reset(k, p)[0]))(jax.random.split(KEY, 256))
    d = np.linalg.norm(np.asarray(states.adv_pos), axis=-1) - 1.0
    assert d.min() > 7.9  # points are on the surface; the centre test is conservative


def test_wrong_action_shape():
    with pytest.raises(ValueError, match="adversary"):
        stage2.step(
            KEY, make_state([0, 0, 0]), {"evader": jnp.zeros(3), "adversary": jnp.zeros(3)}, P
        )
    with pytest.raises(ValueError, match="evader"):
        stage2.step(
            KEY, make_state([0, 0, 0]), {"evader": jnp.zeros(2), "adversary": jnp.zeros((2, 3))}, P
        )


step_auto = jax.jit(auto_reset(stage2.reset, stage2.step), static_argnums=3)


@settings(max_examples=20, deadline=None)
@given(
    st.lists(
        st.lists(
            st.one_of(
                st.floats(allow_nan=True, allow_infinity=True, width=32),
                st.sampled_from([1e30, -1e30, 1.0, -1.0]),
            ),
            min_size=9,
            max_size=9,
        ),
        min_size=1,
        max_size=12,
    ),
    st.integers(0, 2**31 - 1),
)
def test_observations_finite_and_in_space(actions, seed):
    s, obs = stage2.reset(jax.random.key(seed), P)
    for a in actions:
        a = np.asarray(a, np.float32)
        s, obs, r, term, trunc, info = step_auto(
            jax.random.key(seed), s, {"evader": a[:3], "adversary": a[3:].reshape(2, 3)}, P
        )
        ev, ad = np.asarray(obs["evader"]), np.asarray(obs["adversary"])
        assert np.all(np.isfinite(ev)) and np.all(np.isfinite(ad))
        assert np.all((ev[6:] >= 0) & (ev[6:] <= 1))
        assert np.all(np.abs(ev[3:6]) <= 1.0 + 1e-5)  # governor bounds velocities
        assert np.all(np.isfinite(np.asarray(s.evader_pos))) and np.isfinite(float(r["evader"]))


def test_auto_reset_restarts_finished_episodes():
    s0 = make_state([2.0, 0, 0], goal_index=1, t=7)
    s, obs, r, term, trunc, info = step_auto(KEY, s0, act(), P)
    assert bool(info["done"]) and int(s.t) == 0 and int(s.goal_index) == 0
    assert float(jnp.linalg.norm(s.first_goal)) == pytest.approx(40.0, rel=1e-5)
    assert float(info["final_obs"]["evader"][0]) != float(obs["evader"][0])


@pytest.fixture(scope="module")
def expert_games():
    ev, adv = scripted_evader(T), lqr_expert_adversaries(T)
    return jit_rollout_catmouse(jax.random.key(2024), T, ev, adv, 128, False)


def test_lqr_experts_stop_the_scripted_evader(expert_games):
    """Measured (seed 2024, 128 episodes): the LQR experts stop the go-to-goal evader in 100%
    of episodes, by collision within ~55 steps; the bound below leaves room for tuning."""
    res = np.asarray(expert_games.result)
    assert np.mean(res == stage2.FAILURE) >= 0.8
    assert np.mean(np.asarray(expert_games.cause) == COLLISION) >= 0.8
    assert np.all(np.asarray(expert_games.adversary_delta_v) > 0)


def test_scripted_evader_succeeds_alone():
    """Measured: 100% success with no adversaries (round trip in ~380 steps)."""
    p0 = T.replace(num_adversaries=0)
    out = jit_rollout_catmouse(
        jax.random.key(5), p0, scripted_evader(p0), zero_policy((0, 3)), 64, False
    )
    assert np.mean(np.asarray(out.result) == stage2.SUCCESS) >= 0.95
    assert np.all(np.asarray(out.length) < 600)
    dv = np.asarray(out.evader_delta_v)
    assert np.all((dv > 0.03) & (dv < 1.0))  # at least accelerate/brake twice to 0.0135 m/s


def test_rollout_is_deterministic_and_records():
    ev, adv = scripted_evader(T), expert_adversaries(T)
    a = jit_rollout_catmouse(jax.random.key(9), T, ev, adv, 2, True)
    b = jit_rollout_catmouse(jax.random.key(9), T, ev, adv, 2, True)
    np.testing.assert_array_equal(
        np.asarray(a.trajectory["evader_pos"]), np.asarray(b.trajectory["evader_pos"])
    )
    assert a.trajectory["evader_pos"].shape == (2, T.max_steps + 1, 3)
    assert a.trajectory["histogram"].shape == (2, T.max_steps + 1, 900)
    # an expert pair always has one blocker and one collider
    assert expert_adversaries(T).name == "experts"
    with pytest.raises(ValueError, match="roles"):
        expert_adversaries(T, roles=(0, 2))


def test_rollout_discounted_evader_return():
    """``gamma`` discounts the evader's return: an evader at rest at its start (the CW
    equilibrium) 40 m from its goal earns -40/60 every step, so over 50 steps its return is
    -50 * 2/3 undiscounted and -(2/3) (1 - 0.9^50) / 0.1 at gamma 0.9; gamma 1 is the default."""
    params = stage2.CatMouseParams(max_steps=50)
    ev, adv = zero_policy((3,)), zero_policy((params.num_adversaries, 3))
    key = jax.random.key(5)
    plain = jit_rollout_catmouse(key, params, ev, adv, 4, False)
    one = jit_rollout_catmouse(key, params, ev, adv, 4, False, 1.0)
    disc = jit_rollout_catmouse(key, params, ev, adv, 4, False, 0.9)
    np.testing.assert_array_equal(np.asarray(plain.evader_return), np.asarray(one.evader_return))
    assert np.all(np.asarray(plain.length) == 50)
    np.testing.assert_allclose(np.asarray(plain.evader_return), -50 * 40 / 60, rtol=1e-3)
    np.testing.assert_allclose(
        np.asarray(disc.evader_return), -(40 / 60) * (1 - 0.9**50) / 0.1, rtol=1e-3
    )
    np.testing.assert_array_equal(
        np.asarray(disc.adversary_return), np.asarray(plain.adversary_return)
    )
