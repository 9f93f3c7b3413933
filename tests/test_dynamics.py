"""CW dynamics: exact ZOH matrices against a high-accuracy ODE solve, the closed form, the governor."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from darl.world import dynamics
from darl.world.common import WorldParams


def cw_rhs(n, accel):
    def f(t, x):
        r, v = x[:3], x[3:]
        return np.concatenate(
            [
                v,
                [
                    3 * n * n * r[0] + 2 * n * v[1] + accel[0],
                    -2 * n * v[0] + accel[1],
                    -n * n * r[2] + accel[2],
                ],
            ]
        )

    return f


def zoh_numpy(x, accels, n, dt, substeps, vmax=None):
    """float64 reference propagation with the module's matrices (steps × substeps)."""
    phi, gam = dynamics.cw_zoh_matrices(n, dt)
    for a in accels:
        for _ in range(substeps):
            x = phi @ x + gam @ a
            if vmax is not None:
                x[3:] = np.clip(x[3:], -vmax, vmax)
    return x


def test_mean_motion_geo():
    n = dynamics.mean_motion(42_164_000.0)
    assert abs(n - 7.2921e-5) < 1e-8  # sidereal rate
    with pytest.raises(ValueError, match="semi_major_axis"):
        dynamics.mean_motion(-1.0)


@pytest.mark.parametrize("seed", range(6))
def test_zoh_matches_ode_solution_over_many_steps(seed):
    """Governor off: 40 steps of 5 × 3 s with piecewise-constant random thrust.

    Error bound: |Δr| ≤ 1e-9 m + 1e-9·|r| and |Δv| ≤ 1e-12 m/s + 1e-9·|v|, against solve_ivp
    (DOP853, rtol 1e-12, atol 1e-14) integrating each substep from the exact previous state.
    """
    rng = np.random.default_rng(seed)
    n = [0.0, 1e-9, 7.29e-5, 9.57e-5, 1.1e-3, 2e-3][seed]
    x = np.concatenate([rng.uniform(-50, 50, 3), rng.uniform(-0.02, 0.02, 3)])
    accels = rng.uniform(-1, 1, (40, 3)) * 0.15 / 2000.0
    ref = x.copy()
    for a in accels:
        for _ in range(5):
            sol = solve_ivp(cw_rhs(n, a), (0, 3.0), ref, method="DOP853", rtol=1e-12, atol=1e-14)
            ref = sol.y[:, -1]
    ours = zoh_numpy(x.copy(), accels, n, 3.0, 5)
    assert np.all(np.abs(ours[:3] - ref[:3]) <= 1e-9 + 1e-9 * np.abs(ref[:3]))
    assert np.all(np.abs(ours[3:] - ref[3:]) <= 1e-12 + 1e-9 * np.abs(ref[3:]))


def test_jax_propagate_matches_float64_reference():
    """The float32 JAX step for many bodies at once agrees with float64 to float32 accuracy."""
    rng = np.random.default_rng(7)
    n = 7.29e-5
    pos = rng.uniform(-40, 40, (8, 3))
    vel = rng.uniform(-0.01, 0.01, (8, 3))
    acts = rng.uniform(-1, 1, (20, 8, 3))
    p, v = jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32)
    for a in acts:
        acc = dynamics.thrust_acceleration(jnp.asarray(a), 0.15, 2000.0)
        p, v = dynamics.propagate(p, v, acc, n, 3.0, 5, None)
    for b in range(8):
        ref = zoh_numpy(np.concatenate([pos[b], vel[b]]), acts[:, b] * 0.15 / 2000.0, n, 3.0, 5)
        np.testing.assert_allclose(np.asarray(p[b]), ref[:3], atol=2e-4)  # m
        np.testing.assert_allclose(np.asarray(v[b]), ref[3:], atol=1e-7)  # m/s


@pytest.mark.parametrize("n,t", [(7.29e-5, 15.0), (1.1e-3, 600.0), (2e-3, 3000.0)])
def test_unforced_closed_form(n, t):
    """Φ against the textbook CW solution (paper eqs. 5-7, no thrust)."""
    phi, _ = dynamics.cw_zoh_matrices(n, t)
    s, c = math.sin(n * t), math.cos(n * t)
    ref = np.array(
        [
            [4 - 3 * c, 0, 0, s / n, 2 * (1 - c) / n, 0],
            [6 * (s - n * t), 1, 0, -2 * (1 - c) / n, (4 * s - 3 * n * t) / n, 0],
            [0, 0, c, 0, 0, s / n],
            [3 * n * s, 0, 0, c, 2 * s, 0],
            [-6 * n * (1 - c), 0, 0, -2 * s, 4 * c - 3, 0],
            [0, 0, -n * s, 0, 0, c],
        ]
    )
    np.testing.assert_allclose(phi, ref, rtol=1e-9, atol=1e-12)


def test_small_n_is_double_integrator_without_cancellation():
    """For n·t → 0 the matrices tend to the double integrator and stay finite and smooth."""
    for n in [0.0, 1e-12, 1e-8]:
        phi, gam = dynamics.cw_zoh_matrices(n, 3.0)
        tol = 1e-9 + 20 * n  # the Coriolis coupling terms are O(n t²)
        np.testing.assert_allclose(phi[:3, 3:], 3.0 * np.eye(3), atol=tol)
        np.testing.assert_allclose(gam[:3], 4.5 * np.eye(3), atol=tol)
        np.testing.assert_allclose(gam[3:], 3.0 * np.eye(3), atol=tol)
    # Γ_xy = 2 n (θ - sin θ)/n³ ≈ n t³ / 3: the naive formula cancels catastrophically here
    n = 1e-7
    _, gam = dynamics.cw_zoh_matrices(n, 3.0)
    assert gam[0, 1] == pytest.approx(n * 27.0 / 3.0, rel=1e-9)


def test_governor_clips_every_substep():
    params = WorldParams()
    p = jnp.zeros((1, 3))
    v = jnp.array([[0.0149, -0.0149, 0.0]])
    acc = dynamics.thrust_acceleration(jnp.array([[1.0, -1.0, 1.0]]), 0.15, 2000.0)
    p1, v1 = dynamics.propagate(p, v, acc, params.mean_motion, 3.0, 5, 0.015)
    assert np.all(np.abs(np.asarray(v1)) <= 0.015 + 1e-9)
    ref = zoh_numpy(
        np.array([0, 0, 0, 0.0149, -0.0149, 0.0]),
        [np.array([1.0, -1.0, 1.0]) * 0.15 / 2000.0],
        params.mean_motion,
        3.0,
        5,
        vmax=0.015,
    )
    np.testing.assert_allclose(np.asarray(v1[0]), ref[3:], atol=1e-8)
    np.testing.assert_allclose(np.asarray(p1[0]), ref[:3], atol=1e-5)
    # clipping happened inside the step (x speed saturated, hence less distance than free flight)
    _, v_free = dynamics.propagate(p, v, acc, params.mean_motion, 3.0, 5, None)
    assert float(v_free[0, 0]) > 0.015


def test_thrust_scaling_and_sanitising():
    acc = dynamics.thrust_acceleration(jnp.array([2.0, -0.5, jnp.nan]), 0.15, 2000.0)
    np.testing.assert_allclose(np.asarray(acc), [0.15 / 2000, -0.5 * 0.15 / 2000, 0.0], rtol=1e-6)
    acc = dynamics.thrust_acceleration(jnp.array([jnp.inf, -jnp.inf, 0.0]), 0.15, 2000.0)
    np.testing.assert_allclose(np.asarray(acc), [0.15 / 2000, -0.15 / 2000, 0.0], rtol=1e-6)
