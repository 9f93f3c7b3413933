"""The deterministic tracking controller c() of docs/spec.md §5 [decision].

Infinite-horizon discrete LQR on the exact one-step (12 s) ZOH model of the CW dynamics
(:func:`darl.world.dynamics.step_matrices`), with the normalised action u ∈ [-1, 1]³ as input
(acceleration = u · T_max / m). The feedback law is

    u = clip(u_ff(p*) - K [clip_r(p - p*); v], -1, 1)

* ``u_ff`` cancels the CW gravity-gradient acceleration at the target p* (so p* is an
  equilibrium: a_x = -3 n² x*, a_z = +n² z*);
* ``clip_r`` limits the position error to a norm of ``error_radius`` metres. Far from the target
  the law then commands the steady cruise speed ``|K_p| / |K_v| · error_radius``, which is set to
  ``cruise_fraction × max_speed``: the controller respects the speed governor instead of fighting
  it (with max_speed=None it uses velocity_scale);
* the result is saturated to the thrust limit per axis.

Gains are computed once in float64 with SciPy's discrete algebraic Riccati solver.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from darl.config import check_float
from darl.world.common import WorldParams
from darl.world.dynamics import step_matrices


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """LQR weights (position error in m, velocity in m/s, normalised thrust) and the cruise rule."""

    position_weight: float = 1.0
    velocity_weight: float = 2.0e4
    thrust_weight: float = 1.0
    cruise_fraction: float = 0.9

    def __post_init__(self):
        check_float("position_weight", self.position_weight, low=0.0, low_open=True)
        check_float("velocity_weight", self.velocity_weight, low=0.0)
        check_float("thrust_weight", self.thrust_weight, low=0.0, low_open=True)
        check_float("cruise_fraction", self.cruise_fraction, low=0.0, high=1.0, low_open=True)


@dataclasses.dataclass(frozen=True)
class TrackerGains:
    """Precomputed controller constants (read-only NumPy float64)."""

    k_pos: np.ndarray  # (3, 3)
    k_vel: np.ndarray  # (3, 3)
    ff: np.ndarray  # (3,), u_ff = ff * p*
    error_radius: float  # m

    def __hash__(self):
        return id(self)


@functools.lru_cache(maxsize=64)
def tracker_gains(world: WorldParams, config: TrackerConfig = TrackerConfig()) -> TrackerGains:
    """LQR gains for ``world``'s dynamics (mean motion, step length, mass and thrust limit)."""
    n = world.mean_motion
    phi, gam = step_matrices(n, world.substep_dt, world.substeps)
    b = gam * (world.max_thrust / world.mass)
    q = np.diag([config.position_weight] * 3 + [config.velocity_weight] * 3)
    r = np.eye(3) * config.thrust_weight
    p = scipy.linalg.solve_discrete_are(phi, b, q, r)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ phi)  # (3, 6)
    k_pos, k_vel = k[:, :3], k[:, 3:]
    accel_unit = world.max_thrust / world.mass  # m/s² per unit action
    ff = np.array([-3.0 * n * n, 0.0, n * n]) / accel_unit if accel_unit > 0 else np.zeros(3)
    v_lim = world.max_speed if world.max_speed is not None else world.velocity_scale
    # steady state: K_p e = -K_v v  →  |v| ≈ (k_p / k_v) |e| along an axis (diagonal dominance)
    ratio = float(np.mean(np.diag(k_pos)) / max(np.mean(np.diag(k_vel)), 1e-30))
    error_radius = config.cruise_fraction * v_lim / max(ratio, 1e-30)
    for a in (k_pos, k_vel, ff):
        a.setflags(write=False)
    return TrackerGains(k_pos=k_pos, k_vel=k_vel, ff=ff, error_radius=float(error_radius))


def track(pos: jnp.ndarray, vel: jnp.ndarray, target: jnp.ndarray, gains: TrackerGains):
    """Normalised thrust command in [-1, 1]³ steering ``pos`` (m) with ``vel`` (m/s) to the
    ``target`` (m) and stopping there. Batched over leading axes."""
    err = pos - target
    norm = jnp.linalg.norm(err, axis=-1, keepdims=True)
    err = err * jnp.minimum(1.0, gains.error_radius / jnp.maximum(norm, 1e-12))
    hi = jax.lax.Precision.HIGHEST  # true float32 on every backend (no TF32 on GPUs)
    u = (
        jnp.asarray(gains.ff, pos.dtype) * target
        - jnp.matmul(err, jnp.asarray(gains.k_pos.T, pos.dtype), precision=hi)
        - jnp.matmul(vel, jnp.asarray(gains.k_vel.T, pos.dtype), precision=hi)
    )
    return jnp.clip(u, -1.0, 1.0)
