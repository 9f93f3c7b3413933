"""Stage I: every reward and termination row of docs/spec.md §3, resets, curriculum,
determinism."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.world import stage1
from darl.world.common import COLLISION, GOAL, OUT_OF_BOUNDS, RUNNING, TIMEOUT

P = stage1.ObstacleAvoidanceParams()
step = jax.jit(stage1.step, static_argnums=3)
reset = jax.jit(stage1.reset, static_argnums=1)
KEY = jax.random.key(0)


def make_state(pos, goal=(40.0, 0, 0), obstacles=(), t=0, vel=(0, 0, 0)):
    obs = np.full((P.max_obstacles, 3), 1e4, np.float32)
    active = np.zeros(P.max_obstacles, bool)
    for i, c in enumerate(obstacles):
        obs[i], active[i] = c, True
    return stage1.Stage1State(
        pos=jnp.asarray(pos, jnp.float32),
        vel=jnp.asarray(vel, jnp.float32),
        goal=jnp.asarray(goal, jnp.float32),
        obstacles=jnp.asarray(obs),
        active=jnp.asarray(active),
        t=jnp.asarray(t, jnp.int32),
    )


ZERO = jnp.zeros(3)


def test_dense_reward():
    s, obs, r, term, trunc, info = step(KEY, make_state([0, 0, 0]), ZERO, P)
    d = float(info["distance"])
    assert d == pytest.approx(40.0, abs=1e-3)
    assert float(r) == pytest.approx(-d / 60, abs=1e-6)
    assert not term and not trunc and int(info["cause"]) == RUNNING


def test_goal_reached():
    s, obs, r, term, trunc, info = step(KEY, make_state([38.0, 0, 0]), ZERO, P)
    d = float(info["distance"])
    assert d < 3.0
    assert float(r) == pytest.approx(1000 - d / 60, abs=1e-3)
    assert term and not trunc and int(info["cause"]) == GOAL


@pytest.mark.parametrize("t", [0, 10, 999, 1000, 1010])
def test_collision_penalty_depends_on_step_index(t):
    s, obs, r, term, trunc, info = step(
        KEY, make_state([0, 0, 0], obstacles=[(3.5, 0, 0)], t=t), ZERO, P
    )
    d = float(info["distance"])
    assert term and int(info["cause"]) == COLLISION
    assert float(r) == pytest.approx(-(1000 - min(t, 1000)) - d / 60, abs=1e-3)


def test_out_of_bounds_and_its_switch():
    s, obs, r, term, trunc, info = step(KEY, make_state([-21.0, 0, 0], t=5), ZERO, P)
    d = float(info["distance"])
    assert d > 60 and term and int(info["cause"]) == OUT_OF_BOUNDS
    assert float(r) == pytest.approx(-(1000 - 5) - d / 60, abs=1e-3)
    p_off = P.replace(out_of_bounds=None)
    s, obs, r, term, trunc, info = jax.jit(stage1.step, static_argnums=3)(
        KEY, make_state([-21.0, 0, 0], t=5), ZERO, p_off
    )
    assert not term and float(r) == pytest.approx(-float(info["distance"]) / 60, abs=1e-5)


def test_truncation_at_step_limit():
    s, obs, r, term, trunc, info = step(KEY, make_state([0, 0, 0], t=1022), ZERO, P)
    assert not trunc
    s, obs, r, term, trunc, info = step(KEY, s, ZERO, P)
    assert trunc and not term and int(info["cause"]) == TIMEOUT and int(info["t"]) == 1024


def test_collision_takes_priority_over_goal():
    s, obs, r, term, trunc, info = step(
        KEY, make_state([38.0, 0, 0], obstacles=[(40.0, 2.0, 0)]), ZERO, P
    )
    assert int(info["cause"]) == COLLISION
    assert float(r) < -900


def test_observation_layout():
    s, obs, *_ = step(
        KEY, make_state([0, 0, 0], obstacles=[(5.0, 0, 0)], vel=(0.01, 0, 0)), ZERO, P
    )
    obs = np.asarray(obs)
    assert obs.shape == (906,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:3], (np.asarray(s.goal) - np.asarray(s.pos)) / 40, atol=1e-6)
    np.testing.assert_allclose(obs[3:6], np.asarray(s.vel) / 0.015, atol=1e-5)
    h = obs[6:]
    pts = np.asarray(stage1.sensing.body_points(s.obstacles[:1], 1.0, 50)[0])
    closest = np.linalg.norm(pts - np.asarray(s.pos), axis=1).min()
    assert h.max() == pytest.approx(1 - closest / 10, abs=1e-5)
    assert np.all((h >= 0) & (h <= 1))


@functools.lru_cache
def many_resets(k, n=256):
    return jax.jit(jax.vmap(lambda key: stage1.reset(key, P, k)[0]))(
        jax.random.split(jax.random.key(11), n)
    )


@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_reset_distribution(k):
    s = many_resets(k)
    goal = np.asarray(s.goal)
    np.testing.assert_allclose(np.linalg.norm(goal, axis=1), 40.0, rtol=1e-5)
    assert np.all(np.asarray(s.pos) == 0) and np.all(np.asarray(s.vel) == 0)
    active = np.asarray(s.active)
    assert np.all(active.sum(1) == k)
    c = np.asarray(s.obstacles)[active]
    g = np.repeat(goal, k, axis=0)
    if k:
        assert np.all(np.linalg.norm(c - g / 2, axis=1) <= 0.55 * 40 + 1e-4)  # 1.1 d/2 [ref]
        assert np.all(np.linalg.norm(c, axis=1) >= 5.0)
        assert np.all(np.linalg.norm(c - g, axis=1) >= 5.0)
    # directions of the goal are spread over the sphere
    assert np.abs(goal.mean(0)).max() < 6.0
    # never in collision at the start
    assert np.all(np.linalg.norm(c, axis=1) - 1.0 > P.collision_radius)


def test_obstacle_offsets_are_uniform_in_radius_as_the_reference():
    """The reference's prompter: midpoint + direction × U(0, 1) × 1.1 d/2 (uniform in radius,
    22 m for d = 40 m), rejected within 5 m of start or goal. The offsets' radii are then
    uniform on the allowed part of [0, 22] m (no r² volume weighting): the median radius is
    near 11 m, where uniform-in-volume ("volume") puts it near 22 · 0.5^(1/3) ≈ 17.5 m."""
    keys = jax.random.split(jax.random.PRNGKey(5), 2000)
    radii = {}
    for law in ("radius", "volume"):
        p = P.replace(obstacle_radial=law, num_obstacles=1)
        st = jax.jit(jax.vmap(lambda k, p=p: stage1.reset(k, p)[0]))(keys)
        c, g = np.asarray(st.obstacles)[:, 0], np.asarray(st.goal)
        radii[law] = np.linalg.norm(c - g / 2, axis=1)
        assert radii[law].max() <= 22.0 + 1e-4
    # the 5 m clearance cuts only radii > 15 m near the axis: the median stays near 11 m
    assert 9.5 < np.median(radii["radius"]) < 12.0
    assert np.median(radii["volume"]) > 15.5
    with pytest.raises(ValueError, match="obstacle_radial"):
        P.replace(obstacle_radial="cube")


def test_reset_traced_obstacle_count_is_one_program():
    f = jax.jit(lambda key, k: stage1.reset(key, P, k)[0].active.sum())
    assert [int(f(KEY, k)) for k in range(6)] == list(range(6))
    with pytest.raises(ValueError, match="num_obstacles"):
        stage1.reset(KEY, P, 6)


def test_curriculum():
    c = stage1.curriculum_obstacles
    assert [c(f) for f in (0.0, 0.05, 0.0999)] == [1, 1, 1]
    assert c(0.85) == 5 and c(0.9) == 5 and c(1.0) == 5
    vals = [c(f) for f in np.linspace(0.1, 0.85, 200)]
    assert vals == sorted(vals) and vals[0] == 1 and set(vals) == {1, 2, 3, 4, 5}
    assert c(0.475) == 3  # halfway up the ramp
    with pytest.raises(ValueError, match="fraction"):
        c(1.5)


def test_same_key_same_trajectory():
    def run(key):
        s, _ = stage1.reset(key, P)

        def body(s, k):
            a = jax.random.uniform(k, (3,), minval=-1, maxval=1)
            s, o, r, *_ = stage1.step(k, s, a, P)
            return s, (s.pos, r)

        return jax.lax.scan(body, s, jax.random.split(key, 50))[1]

    f = jax.jit(run)
    a, b, c = f(jax.random.key(3)), f(jax.random.key(3)), f(jax.random.key(4))
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert not np.array_equal(np.asarray(a[0]), np.asarray(c[0]))
