"""Point-cloud bodies, collision tests and the evader's polar proximity histogram
(docs/spec.md §2).

Bodies (obstacles, adversaries) are balls of radius ``body_radius`` (m) represented by
``points_per_body`` points spread evenly over the whole sphere surface (a Fibonacci lattice).

Histogram: the evader sees every body point within ``sensor_range`` R (m). A point at relative
position ``(x, y, z)`` and distance r falls into azimuth bin ``⌊(atan2(y, x) + π) / 2π · m⌋`` and
elevation bin ``⌊(asin(z / r) + π/2) / π · m⌋`` (both clamped to m - 1, so azimuth π and elevation
π/2 fall into the last bin). Each bin stores the proximity ``1 - d/R`` of its closest point, or 0
when empty. The flattened histogram index is ``azimuth_bin * m + elevation_bin``. A point exactly at
the evader's centre (r = 0) has elevation 0 by convention.

All functions are batched through leading axes via ``jax.vmap``; shapes below are for one evader.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np


@functools.lru_cache(maxsize=32)
def sphere_lattice(num_points: int) -> np.ndarray:
    """``num_points`` unit vectors spread evenly over the whole sphere (Fibonacci lattice).

    Returns a read-only float64 array of shape (num_points, 3).
    """
    if int(num_points) < 1:
        raise ValueError(f"points_per_body must be >= 1, got {num_points!r}")
    k = np.arange(num_points, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * k / num_points
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    out = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
    out.setflags(write=False)
    return out


POINT_LAYOUTS = ("sphere", "octant")
"""How a body's points lie on its surface: ``sphere``, darl's Fibonacci lattice over the
whole sphere (:func:`sphere_lattice`, the default); ``octant``, the reference's cloud
(:func:`octant_points`), every point in the positive octant (docs/spec.md §12: a defect of
the reference, offered to measure what it changes)."""
OCTANT_SEED = 0
"""Seed of :func:`octant_points`' draw (the same points for every body and run)."""


def octant_points(num_points: int) -> np.ndarray:
    """The reference's point layout: ``num_points`` unit vectors ``u / |u|`` with ``u`` uniform
    in [0, 1)³ (``np.random.random((3,))`` normalised in the reference's make_env), so every
    point lies in the positive octant. The reference draws them once per body when its
    environment is built; darl draws them once, with :data:`OCTANT_SEED`, for every body.

    Returns a read-only float64 array of shape (num_points, 3).
    """
    if int(num_points) < 1:
        raise ValueError(f"points_per_body must be >= 1, got {num_points!r}")
    u = np.random.default_rng(OCTANT_SEED).random((int(num_points), 3))
    out = u / np.linalg.norm(u, axis=-1, keepdims=True)
    out.setflags(write=False)
    return out


def body_points(
    centres: jnp.ndarray, radius: float, num_points: int, layout: str = "sphere"
) -> jnp.ndarray:
    """Point clouds of balls: centres (K, 3) m → points (K, P, 3) m on each ball's surface,
    laid out as ``layout`` (:data:`POINT_LAYOUTS`)."""
    if layout == "sphere":
        unit = sphere_lattice(num_points)
    elif layout == "octant":
        unit = octant_points(num_points)
    else:
        raise ValueError(f"point_layout must be one of {POINT_LAYOUTS}, got {layout!r}")
    return centres[..., :, None, :] + radius * jnp.asarray(unit, centres.dtype)


def min_distance(evader_pos: jnp.ndarray, points: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
    """Distance (m) from the evader centre (3,) to the closest point of the active bodies.

    points: (K, P, 3); mask: (K,) bool, inactive bodies ignored. Returns +inf if none is active.
    """
    d = jnp.linalg.norm(points - evader_pos, axis=-1)  # (K, P)
    d = jnp.where(mask[:, None], d, jnp.inf)
    return jnp.min(d, initial=jnp.inf)


def collides(
    evader_pos: jnp.ndarray, points: jnp.ndarray, mask: jnp.ndarray, collision_radius: float
) -> jnp.ndarray:
    """True when any point of an active body is closer than ``collision_radius`` (m)."""
    return min_distance(evader_pos, points, mask) < collision_radius


def proximity_histogram(
    evader_pos: jnp.ndarray,
    points: jnp.ndarray,
    mask: jnp.ndarray,
    bins: int,
    sensor_range: float,
) -> jnp.ndarray:
    """The flattened m × m polar proximity histogram (m² values in [0, 1]).

    Args:
      evader_pos: (3,) evader position (m).
      points: (K, P, 3) body points (m); mask: (K,) which bodies exist.
      bins: m, bins per angle. sensor_range: R (m).
    """
    rel = (points - evader_pos).reshape(-1, 3)
    valid = jnp.broadcast_to(mask[:, None], points.shape[:2]).reshape(-1)
    r = jnp.linalg.norm(rel, axis=-1)
    az = jnp.arctan2(rel[:, 1], rel[:, 0])
    el = jnp.arcsin(jnp.clip(rel[:, 2] / jnp.where(r > 0, r, 1.0), -1.0, 1.0))
    ia = jnp.clip(jnp.floor((az + jnp.pi) * (bins / (2 * jnp.pi))), 0, bins - 1).astype(jnp.int32)
    ie = jnp.clip(jnp.floor((el + jnp.pi / 2) * (bins / jnp.pi)), 0, bins - 1).astype(jnp.int32)
    inside = valid & (r < sensor_range)
    prox = jnp.where(inside, 1.0 - r / sensor_range, 0.0).astype(evader_pos.dtype)
    hist = jnp.zeros(bins * bins, dtype=evader_pos.dtype)
    return hist.at[ia * bins + ie].max(prox)


batched_histogram = jax.vmap(proximity_histogram, in_axes=(0, 0, 0, None, None))
""":func:`proximity_histogram` over a leading batch axis of evaders, points and masks."""
