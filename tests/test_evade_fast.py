"""The fast form of EVADE's plan and replan test (darl.agents.evade_fast) against the plain one.

The episode-level check (both programs end every episode alike) is in tests/test_evade.py;
here single plans and replan tests, bit for bit, and the error bounds the fast plan relies on.
Compiled functions are shared through module-scoped fixtures; batches are small.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.agents import evade_fast
from darl.agents.evade import EvadeConfig, _grid, _path_unsafe, plan_path
from darl.world import sensing

CFG = EvadeConfig()
GRID = _grid(CFG, 10.0)


def test_acos_fast_is_within_its_bound():
    c = np.concatenate(
        [
            np.linspace(-1.0, 1.0, 200_001),
            1.0 - np.geomspace(1e-12, 1e-2, 5000),
            -1.0 + np.geomspace(1e-12, 1e-2, 5000),
        ]
    ).astype(np.float32)
    fast = np.asarray(jax.jit(evade_fast.acos_fast)(c), np.float64)
    exact = np.asarray(jax.jit(jnp.arccos)(c), np.float64)
    assert np.max(np.abs(fast - exact)) < evade_fast.E0 / 2


def _cost_cases(n, seed):
    """Goals, previous waypoints and segments, some goals and segments aligned with a bin
    centre (where arccos is ill-conditioned), and shells (NumPy, float32)."""
    rng = np.random.default_rng(seed)
    s = rng.integers(0, GRID.shells, n)
    k = rng.integers(0, GRID.m**2, n)
    centre = GRID.r_mid[s, None] * GRID.dirs[k]
    prev = rng.normal(size=(n, 3)) * rng.uniform(0, 3, (n, 1))
    goal = rng.normal(size=(n, 3)) * rng.uniform(0.01, 40, (n, 1))
    seg = rng.normal(size=(n, 3))
    aligned = rng.uniform(size=n) < 0.3
    goal[aligned] = prev[aligned] + (centre - prev)[aligned] * rng.uniform(0.5, 10, (n, 1))[aligned]
    aligned = rng.uniform(size=n) < 0.3
    seg[aligned] = (centre - prev)[aligned]
    return [x.astype(np.float32) for x in (goal, prev, seg)] + [s]


def test_approx_cost_is_within_its_error_bound():
    """|approx - plain cost| / bound over every bin of 3000 random shells (measured: < 0.3)."""
    dirs = jnp.asarray(GRID.dirs)
    r_mid = jnp.asarray(GRID.r_mid)

    def ratio(goal, prev, seg, s, turn):
        centres = r_mid[s] * dirs
        seg = seg if turn else None
        approx, err = evade_fast.approx_cost(goal - prev, seg, centres, prev, CFG.turn_weight)
        exact = evade_fast.shell_cost(goal - prev, seg, centres - prev, CFG.turn_weight)
        return jnp.max(jnp.abs(approx - exact) / err)

    goal, prev, seg, s = _cost_cases(3000, seed=0)
    for turn in (False, True):
        worst = jax.jit(jax.vmap(functools.partial(ratio, turn=turn)))(goal, prev, seg, s)
        assert float(jnp.max(worst)) < 0.5, turn


def _scenes(n, seed):
    """``n`` plan inputs: origin at 0, two unit bodies 1.5-12 m away, goals near and far."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n, 2, 3))
    centres *= rng.uniform(1.5, 12.0, (n, 2, 1)) / np.linalg.norm(centres, axis=-1, keepdims=True)
    pts = sensing.body_points(jnp.asarray(centres.reshape(-1, 3), jnp.float32), 1.0, 50)
    pts = np.array(pts).reshape(n, 100, 3)
    mask = np.ones((n, 100), bool)
    mask[: n // 8, 50:] = False  # one body only
    mask[n // 8 : n // 6] = False  # an empty world
    goal = rng.normal(size=(n, 3))
    goal *= rng.choice([3.0, 7.0, 40.0], (n, 1)) / np.linalg.norm(goal, axis=-1, keepdims=True)
    goal[-4:] = [[0, 0, 40.0], [0, 40.0, 0], [40.0, 0, 0], [0, 0, -5.0]]  # axis-aligned goals
    # boxed in: bodies 4 m away on five sides (the escape of the first shell)
    box = [(-4.0, 0, 0), (0, 4.0, 0), (0, -4.0, 0), (0, 0, 4.0), (0, 0, -4.0)]
    box_pts = np.asarray(sensing.body_points(jnp.asarray(box, jnp.float32), 1.0, 20)).reshape(
        100, 3
    )
    pts[-5], mask[-5] = box_pts, True
    origin = np.zeros((n, 3), np.float32)
    return tuple(
        jnp.asarray(x, d)
        for x, d in zip((origin, goal, pts, mask), (jnp.float32,) * 3 + (bool,), strict=True)
    )


@pytest.fixture(scope="module")
def plans():
    """Compiled: a batch of plans made the fast way and the plain way."""
    return tuple(
        jax.jit(jax.vmap(functools.partial(plan_path, config=CFG, sensor_range=10.0, fast=f)))
        for f in (True, False)
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_plans_equal_plain_plans(plans, seed):
    fast, plain = plans
    scenes = _scenes(96, seed)
    for name, a, b in zip(
        ("path", "brake", "waypoints", "valid"), fast(*scenes), plain(*scenes), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_fast_replan_test_equals_plain():
    """The replan test on 2000 cases, many with a distance at (or within 1e-6 of) the replan
    clearance or the sensor range, where the plain test must decide."""
    rng = np.random.default_rng(3)
    n, clear, rng_m = 2000, 5.0, 10.0
    pos = rng.normal(size=(n, 3)).astype(np.float32)
    path = pos[:, None] + rng.normal(size=(n, 10, 3)).astype(np.float32) * 3
    pts = pos[:, None] + rng.normal(size=(n, 12, 3)).astype(np.float32) * 9
    # put a point at the clearance from a path point, or at the range from the evader
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    jitter = rng.choice([0.0, 1e-6, -1e-6, 1e-3], (n, 1))
    pts[:, 0] = (path[:, 4] + u * (clear + jitter)).astype(np.float32)
    pts[:, 1] = (pos + u * (rng_m + jitter)).astype(np.float32)
    mask = rng.uniform(size=(n, 12)) < 0.9
    index = rng.integers(0, 11, n).astype(np.int32)
    args = tuple(jnp.asarray(x) for x in (path, index, pos, pts, mask))
    plain = jax.vmap(lambda *a: _path_unsafe(*a, clear, rng_m))
    fast = jax.vmap(lambda *a: evade_fast.path_unsafe(*a, clear, rng_m, plain=_path_unsafe))
    want, got = np.asarray(jax.jit(plain)(*args)), np.asarray(jax.jit(fast)(*args))
    assert 0.2 < want.mean() < 0.8
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("priority", [None, lambda x: (x[1] * 7).astype(jnp.int32) % 5])
def test_sparse_cond_equals_the_select(priority):
    """darl.sparse_cond under vmap (due elements by index, or by a priority, 3 to a call) gives
    what the batched lax.cond (a select) gives."""
    from darl.sparse_cond import sparse_cond

    def true_fn(x):
        return x[0] * 2.0 + x[1], x[1] > 3

    def false_fn(x):
        return x[0] - 1.0, x[1] < 0

    rng = np.random.default_rng(5)
    pred = jnp.asarray(rng.uniform(size=20) < 0.6)
    x = (jnp.asarray(rng.normal(size=(20, 4)), jnp.float32), jnp.asarray(rng.uniform(0, 9, 20)))
    want = jax.vmap(lambda p, a, b: jax.lax.cond(p, true_fn, false_fn, (a, b)))(pred, *x)
    got = jax.vmap(
        lambda p, a, b: sparse_cond(
            p, true_fn, false_fn, (a, b), chunk=lambda n: 3, priority=priority
        )
    )(pred, *x)
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
