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


def test_substep_governor_clips_every_substep():
    """darl's earlier reading (``governor="substep"``): the velocity clipped after every substep."""
    params = WorldParams()
    p = jnp.zeros((1, 3))
    v = jnp.array([[0.0149, -0.0149, 0.0]])
    acc = dynamics.thrust_acceleration(jnp.array([[1.0, -1.0, 1.0]]), 0.15, 2000.0)
    p1, v1 = dynamics.propagate(p, v, acc, params.mean_motion, 3.0, 5, 0.015, "substep")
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


def reference_step(x, a, n, vmax, t_move=12.0):
    """The reference's ``forward_step`` in float64: an ODE solve over 12 s with the position rate
    clipped to ±vmax inside the right-hand side, then the velocity clipped once at the end."""

    def f(t, s):
        d = cw_rhs(n, a)(t, s)
        d[:3] = np.clip(d[:3], -vmax, vmax)
        return d

    # the clipped rate has kinks: small steps keep the solver honest across them
    sol = solve_ivp(f, (0, t_move), x, method="DOP853", rtol=1e-11, atol=1e-13, max_step=0.05)
    y = sol.y[:, -1].copy()
    y[3:] = np.clip(y[3:], -vmax, vmax)
    return y


@pytest.mark.parametrize("seed", range(4))
def test_reference_governor_matches_the_references_ode(seed):
    """``governor="reference"`` (the default) against an ODE solve of the reference's equations,
    over 30 steps of random thrust from velocities near the bound, so that the velocity crosses
    ±v_max inside steps. Error bound 1e-7 m per step-sequence in position, 1e-10 m/s in velocity
    (float64 NumPy mirror of the module's arithmetic)."""
    rng = np.random.default_rng(100 + seed)
    n, vmax = 7.29e-5, 0.015
    x = np.concatenate([rng.uniform(-30, 30, 3), rng.uniform(-vmax, vmax, 3)])
    acts = np.sign(rng.uniform(-1, 1, (30, 3))) * rng.uniform(0.3, 1.0, (30, 3))
    ref, ours = x.copy(), x.copy()
    phi, gam = dynamics.cw_zoh_matrices(n, 3.0)

    def excess(v0, v1, b):  # the module's formula, evaluated in float64 NumPy
        a0, a1 = v0 - b, v1 - b
        hi, lo = np.maximum(a0, a1), np.minimum(a0, a1)
        cross = hi * hi / (2.0 * np.maximum(hi - lo, 1e-300))
        return np.where(lo >= 0.0, 0.5 * (a0 + a1), np.where(hi > 0.0, cross, 0.0))

    for a in acts * 0.15 / 2000.0:
        ref = reference_step(ref, a, n, vmax)
        for _ in range(4):
            new = phi @ ours + gam @ a
            v0, v1 = ours[3:], new[3:]
            new[:3] -= 3.0 * (excess(v0, v1, vmax) - excess(-v0, -v1, vmax))
            ours = new
        ours[3:] = np.clip(ours[3:], -vmax, vmax)
    np.testing.assert_allclose(ours[:3], ref[:3], atol=1e-7)
    np.testing.assert_allclose(ours[3:], ref[3:], atol=1e-10)
    # and the float32 JAX step agrees with that mirror
    p, v = jnp.asarray(x[None, :3], jnp.float32), jnp.asarray(x[None, 3:], jnp.float32)
    for a in acts:
        acc = dynamics.thrust_acceleration(jnp.asarray(a[None]), 0.15, 2000.0)
        p, v = dynamics.propagate(p, v, acc, n, 3.0, 4, vmax)
    # float32 rounding at ~30 m (ulp 2e-6 m) over 120 substeps
    np.testing.assert_allclose(np.asarray(p[0]), ref[:3], atol=5e-4)
    np.testing.assert_allclose(np.asarray(v[0]), ref[3:], atol=1e-7)


def test_one_full_thrust_step_from_rest_is_the_references_arithmetic():
    """One step of the default world at full thrust from rest: the bodies move 12 s, so
    Δv = 0.15 N / 2000 kg × 12 s = 9.0e-4 m/s and Δr = ½ a t² = 5.4e-3 m per axis (CW terms are
    O(n t) ≈ 1e-3 relative)."""
    params = WorldParams()
    assert params.dt == 12.0 and params.substeps == 4 and params.governor == "reference"
    acc = dynamics.thrust_acceleration(jnp.ones((1, 3)), params.max_thrust, params.mass)
    p1, v1 = dynamics.propagate(
        jnp.zeros((1, 3)),
        jnp.zeros((1, 3)),
        acc,
        params.mean_motion,
        params.substep_dt,
        params.substeps,
        params.max_speed,
        params.governor,
    )
    np.testing.assert_allclose(np.asarray(v1[0]), 9.0e-4, rtol=2e-3)
    np.testing.assert_allclose(np.asarray(p1[0]), 5.4e-3, rtol=2e-3)
    ref = reference_step(np.zeros(6), np.full(3, 0.15 / 2000.0), params.mean_motion, 0.015)
    np.testing.assert_allclose(np.asarray(v1[0]), ref[3:], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(p1[0]), ref[:3], rtol=1e-5)


def test_reference_governor_holds_the_position_rate_at_the_bound():
    """At the bound with thrust pushing on, the position advances exactly v_max × 12 s per step
    while the velocity is clipped back to v_max at each step's end."""
    n, vmax = 7.29e-5, 0.015
    acc = dynamics.thrust_acceleration(jnp.array([[1.0, 0.0, 0.0]]), 0.15, 2000.0)
    p, v = dynamics.propagate(
        jnp.zeros((1, 3)), jnp.array([[vmax, 0.0, 0.0]]), acc, 0.0, 3.0, 4, vmax
    )
    assert float(v[0, 0]) == pytest.approx(vmax, abs=1e-9)
    assert float(p[0, 0]) == pytest.approx(vmax * 12.0, rel=1e-5)
    ref = reference_step(
        np.array([0, 0, 0, vmax, 0, 0.0]), np.array([0.15 / 2000, 0, 0]), 0.0, vmax
    )
    assert float(p[0, 0]) == pytest.approx(ref[0], rel=1e-6)
    with pytest.raises(ValueError, match="governor"):
        dynamics.propagate(p, v, acc, n, 3.0, 4, vmax, "bogus")
