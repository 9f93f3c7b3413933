"""Clohessy-Wiltshire relative dynamics with an exact zero-order-hold discretisation.

Frame: Hill / LVLH frame of a reference point on a circular orbit; x radial, y along-track,
z cross-track. Units: metres, seconds, kilograms, newtons. (docs/spec.md §1.)

Continuous model (paper eqs. 5-7), acceleration input ``a = T / m`` (m/s²)::

    x'' = 3 n² x + 2 n y' + a_x
    y'' =     - 2 n x'     + a_y
    z'' =  - n² z          + a_z

For thrust held constant over an interval ``t`` the exact solution is
``X(t) = Φ(t) X(0) + Γ(t) a`` with ``X = [x, y, z, vx, vy, vz]``. Φ is the classical CW state
transition matrix and ``Γ(t) = ∫₀ᵗ Φ(s) B ds``, ``B = [0; I]``. Every entry is written in terms
of three cancellation-free auxiliaries of θ = n·t:

* ``S1 = sin θ / n = t · sinc θ``
* ``C1 = (1 - cos θ) / n² = t²/2 · sinc²(θ/2)``
* ``D3 = (θ - sin θ) / n³ = t³ · f(θ)``, ``f`` evaluated by its Taylor series for small θ.

So the matrices are accurate to machine precision for any n·t, including n = 0 (the double
integrator). They are computed once in float64 NumPy (n and t are configuration constants) and
applied in JAX.

One environment step is ``substeps`` (default 4) substeps of ``substep_dt`` (default 3 s), the
thrust held over the whole step: the bodies move for 12 s per step, as in the reference, whose
``forward_step`` integrates over ``t, t+3, …, t+12`` and keeps the last sample while its clock
advances 15 s (docs/spec.md §1 [ref]). Two speed governors (``±max_speed`` per component;
``max_speed=None`` is pure CW):

* ``"reference"`` (default, the reference's ``compute_derivatives`` / ``forward_step``): inside
  the step the *position rate* is clipped, ``ṙ = clip(v, ±v_max)``, while the velocity itself
  follows CW and the thrust unclipped; the velocity is clipped once, at the end of the step.
  Within each substep the exact unclipped ZOH solution is corrected by the integral of the
  velocity's excess over the bound, ``∫ max(|v| - v_max, 0)``, with the velocity taken as linear
  in time between the substep's ends (exact for the double integrator; the CW curvature over a
  3 s substep is of order n·Δv·dt ≈ 1e-7 m). Tested against an ODE solve of the reference's
  equations.
* ``"substep"`` (darl's earlier reading): every velocity component is clipped after every
  substep.
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

MU_EARTH = 3.986004418e14
"""Earth's gravitational parameter μ (m³/s²)."""


def mean_motion(semi_major_axis: float) -> float:
    """Mean motion ``n = sqrt(μ / a³)`` (rad/s) of a circular orbit of semi-major axis ``a`` (m)."""
    a = float(semi_major_axis)
    if not math.isfinite(a) or a <= 0:
        raise ValueError(f"semi_major_axis must be a finite value > 0 m, got {semi_major_axis!r}")
    return math.sqrt(MU_EARTH / a**3)


def _f_theta(theta: float) -> float:
    """``(θ - sin θ) / θ³``, by Taylor series for |θ| < 0.1 (error < 1e-17), directly above."""
    if abs(theta) < 0.1:
        t2 = theta * theta
        # 1/3! - θ²/5! + θ⁴/7! - θ⁶/9! + θ⁸/11!
        return 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880 + t2**4 / 39916800
    return (theta - math.sin(theta)) / theta**3


def _sinc(x: float) -> float:
    """``sin x / x`` with its series for small x."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


@functools.lru_cache(maxsize=256)
def cw_zoh_matrices(n: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the CW system over ``t`` seconds at mean motion ``n`` (rad/s).

    Returns ``(Phi, Gamma)`` as float64 arrays of shapes (6, 6) and (6, 3), with
    ``X(t) = Phi @ X(0) + Gamma @ a`` for state ``X = [r (m), v (m/s)]`` and constant
    acceleration ``a`` (m/s²). Read-only (cached).
    """
    n = float(n)
    t = float(t)
    if not (math.isfinite(n) and n >= 0):
        raise ValueError(f"mean motion n must be finite and >= 0 rad/s, got {n!r}")
    if not (math.isfinite(t) and t >= 0):
        raise ValueError(f"time step must be finite and >= 0 s, got {t!r}")
    th = n * t
    c = math.cos(th)
    s1 = t * _sinc(th)  # sin θ / n
    c1 = 0.5 * t * t * _sinc(0.5 * th) ** 2  # (1 - cos θ) / n²
    d3 = t**3 * _f_theta(th)  # (θ - sin θ) / n³
    n2 = n * n

    phi = np.zeros((6, 6))
    # positions
    phi[0, 0] = 1.0 + 3.0 * n2 * c1  # 4 - 3 cos θ
    phi[0, 3] = s1
    phi[0, 4] = 2.0 * n * c1  # 2 (1 - cos θ) / n
    phi[1, 0] = -6.0 * n2 * n * d3  # 6 (sin θ - θ)
    phi[1, 1] = 1.0
    phi[1, 3] = -2.0 * n * c1
    phi[1, 4] = 4.0 * s1 - 3.0 * t  # (4 sin θ - 3 θ) / n
    phi[2, 2] = 1.0 - n2 * c1  # cos θ
    phi[2, 5] = s1
    # velocities
    phi[3, 0] = 3.0 * n2 * s1  # 3 n sin θ
    phi[3, 3] = c
    phi[3, 4] = 2.0 * n * s1  # 2 sin θ
    phi[4, 0] = -6.0 * n2 * n * c1  # -6 n (1 - cos θ)
    phi[4, 3] = -2.0 * n * s1
    phi[4, 4] = 1.0 - 4.0 * n2 * c1  # 4 cos θ - 3
    phi[5, 2] = -n2 * s1  # -n sin θ
    phi[5, 5] = c

    gam = np.zeros((6, 3))
    # Γ = ∫₀ᵗ Φ(s)[:, 3:6] ds
    gam[0, 0] = c1
    gam[0, 1] = 2.0 * n * d3
    gam[1, 0] = -2.0 * n * d3
    gam[1, 1] = 4.0 * c1 - 1.5 * t * t
    gam[2, 2] = c1
    gam[3, 0] = s1
    gam[3, 1] = 2.0 * n * c1
    gam[4, 0] = -2.0 * n * c1
    gam[4, 1] = 4.0 * s1 - 3.0 * t
    gam[5, 2] = s1
    phi.setflags(write=False)
    gam.setflags(write=False)
    return phi, gam


def sanitize_action(action: jnp.ndarray) -> jnp.ndarray:
    """The documented rule for actions: NaN → 0, ±inf → ±1, then clip to [-1, 1]."""
    action = jnp.asarray(action, dtype=jnp.float32)
    return jnp.clip(jnp.nan_to_num(action, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)


def thrust_acceleration(action: jnp.ndarray, max_thrust: float, mass) -> jnp.ndarray:
    """Acceleration (m/s²) from normalised actions in [-1, 1]³ (sanitised, see
    :func:`sanitize_action`) times ``max_thrust`` (N) per axis, divided by ``mass`` (kg; scalar
    or one per body, broadcast over the leading axes)."""
    mass = jnp.asarray(mass, dtype=jnp.float32)
    return sanitize_action(action) * max_thrust / mass[..., None]


GOVERNORS = ("reference", "substep")
"""Speed-governor semantics of :func:`propagate` (see the module docstring)."""


def propagate(
    pos: jnp.ndarray,
    vel: jnp.ndarray,
    accel: jnp.ndarray,
    n: float,
    substep_dt: float,
    substeps: int,
    max_speed: float | None,
    governor: str = "reference",
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Advance any number of bodies by one environment step (``substeps × substep_dt`` s).

    Args:
      pos, vel: (..., 3) positions (m) and velocities (m/s).
      accel: (..., 3) constant acceleration (m/s²) held over the whole step.
      n: mean motion (rad/s). substep_dt: substep length (s). substeps: substep count.
      max_speed: speed governor bound (m/s) per component, or None (pure CW).
      governor: ``"reference"`` (position rate clipped within the step, velocity clipped at its
        end) or ``"substep"`` (velocity clipped after every substep).

    Returns the new ``(pos, vel)``. Exact CW (ZOH) within each substep.
    """
    if governor not in GOVERNORS:
        raise ValueError(f"governor must be one of {GOVERNORS}, got {governor!r}")
    phi, gam = cw_zoh_matrices(n, substep_dt)
    # constant 3×3 blocks applied as fused multiply-adds (tiny batched matmuls are slow on CPU)
    dr = _matvec(gam[:3], accel)
    dv = _matvec(gam[3:], accel)
    for _ in range(substeps):
        new_pos = _matvec(phi[:3, :3], pos) + _matvec(phi[:3, 3:], vel) + dr
        new_vel = _matvec(phi[3:, :3], pos) + _matvec(phi[3:, 3:], vel) + dv
        if max_speed is not None and governor == "reference":
            # the position rate is clip(v): take away what the velocity spent beyond the bound
            new_pos = new_pos - substep_dt * (
                _excess(vel, new_vel, max_speed) - _excess(-vel, -new_vel, max_speed)
            )
        pos, vel = new_pos, new_vel
        if max_speed is not None and governor == "substep":
            vel = jnp.clip(vel, -max_speed, max_speed)
    if max_speed is not None and governor == "reference":
        vel = jnp.clip(vel, -max_speed, max_speed)
    return pos, vel


def _excess(v0: jnp.ndarray, v1: jnp.ndarray, bound: float) -> jnp.ndarray:
    """Mean over a substep of ``max(v(t) - bound, 0)`` for ``v`` linear from ``v0`` to ``v1``
    (m/s, elementwise): the excess rate that the reference's clipped position rate removes."""
    a0 = v0 - bound
    a1 = v1 - bound
    hi = jnp.maximum(a0, a1)
    lo = jnp.minimum(a0, a1)
    both = 0.5 * (a0 + a1)  # the whole substep above the bound
    # one end above: the triangle above the bound, hi² / (2 (hi - lo)) (hi - lo > 0 there)
    cross = hi * hi / (2.0 * jnp.maximum(hi - lo, jnp.finfo(jnp.asarray(v0).dtype).tiny))
    return jnp.where(lo >= 0.0, both, jnp.where(hi > 0.0, cross, 0.0))


def _matvec(m: np.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """``x @ m.T`` for a constant (3, 3) NumPy matrix, skipping its zero entries."""
    cols = []
    for i in range(m.shape[0]):
        terms = [x[..., j] * x.dtype.type(m[i, j]) for j in range(m.shape[1]) if m[i, j] != 0.0]
        cols.append(sum(terms[1:], terms[0]) if terms else jnp.zeros_like(x[..., 0]))
    return jnp.stack(cols, axis=-1)


def step_matrices(n: float, substep_dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-step (``substeps × substep_dt``) ZOH matrices without the governor (float64)."""
    return cw_zoh_matrices(n, substep_dt * substeps)
