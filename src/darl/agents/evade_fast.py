"""Exact shortcuts for the two costly parts of an EVADE plan (:func:`darl.agents.evade.plan_path`).

Both compute what the plain computation does, from fewer operations, with the same
expressions; they are exact up to float rounding (XLA may fuse the same expression
differently in another program, so a near-tie of two bins, or a distance at the clearance,
can come out the other way). Measured against the plain program: in 64 test-protocol
episodes against the experts every result, cause and length was the same, and one episode's
return differed by 0.3% (tests/test_evade.py checks 16):

* :func:`nearest_sq`: the squared distance (m²) from every bin centre to the nearest occupied
  bin's mean. The plain loop visits all N body points; a point out of sensor range adds +inf
  and the points of one bin share that bin's mean, so the minimum only needs the first point of
  each occupied bin. Those are gathered to the front and visited in blocks of ``block`` (the
  same per-pair expression; a minimum does not depend on order or grouping).
* :func:`best_bin`: the cheapest allowed bin of a shell, cost = angle to the goal direction
  (+ ``turn_weight`` × turn angle). The plain argmin evaluates two ``arccos`` per bin (m²);
  here the cosines (cheap) pick a reference bin i₀ (the allowed bin closest to the goal
  direction) and its exact cost f₀, and since the cost is at least the goal angle, only the
  allowed bins within f₀ + ``margin`` rad of the goal direction can be cheapest. Their costs
  are computed with the plain expression and the first minimum (lowest bin index, as
  ``argmin``) wins. More than ``size`` candidates, or a non-finite input, sets ``overflow``:
  the caller must then use the plain computation (``plan_path`` does, per plan).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

#: rad added to f₀ when selecting candidates: five times the approximate cost's error bound
MARGIN = 2e-2
#: candidates per shell evaluated exactly (bins are 12° × 6° apart, so a typical shell has one
#: or two within MARGIN of the cheapest; 32 also holds a whole elevation ring, 30 near-ties)
CANDIDATES = 32
#: body points per step of the nearest-mean loop
BLOCK = 8


def angle(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Angle (rad) between vectors a and b (broadcast over leading axes); π/2 if one is zero."""
    na = jnp.linalg.norm(a, axis=-1)
    nb = jnp.linalg.norm(b, axis=-1)
    cos = jnp.sum(a * b, axis=-1) / jnp.maximum(na * nb, 1e-12)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def nearest_term(q: jnp.ndarray, q2: jnp.ndarray, dirs: jnp.ndarray, r_mid: jnp.ndarray):
    """|c - q|² (m²) for every bin centre c = r_mid[s] · dirs[k], from mean(s) q (..., 3) with
    |q|² = q2 (...,): shape (..., S, m²). The one expression both loops use."""
    proj = dirs[:, 0] * q[..., 0:1] + dirs[:, 1] * q[..., 1:2] + dirs[:, 2] * q[..., 2:3]
    r2 = (r_mid**2)[:, None]
    return r2 + q2[..., None, None] - 2.0 * r_mid[:, None] * proj[..., None, :]


def nearest_sq(means, q2, flat, inside, dirs, r_mid, block: int = BLOCK):
    """(S, m²) squared distance (m²) from each bin centre to the nearest of ``means`` (N, 3) m
    whose point is ``inside`` (N,) the sensor range, visiting one point per bin (``flat`` (N,):
    the points' flat bin indices); +inf where there is none."""
    n = means.shape[0]
    earlier = (flat[:, None] == flat[None, :]) & jnp.tri(n, k=-1, dtype=bool)
    first = inside & ~jnp.any(earlier, axis=1)
    count = jnp.sum(first.astype(jnp.int32))
    blocks = -(-n // block)
    # padding points at a sentinel mean with |q|² = +inf, whose terms are +inf
    (order,) = jnp.nonzero(first, size=blocks * block, fill_value=n)
    means_x = jnp.concatenate([means, jnp.zeros((1, 3), means.dtype)])
    q2_x = jnp.concatenate([q2, jnp.full((1,), jnp.inf, q2.dtype)])

    def visit(b, acc):
        idx = jax.lax.dynamic_slice_in_dim(order, b * block, block)
        q, qq = means_x[idx], q2_x[idx]
        for k in range(block):  # one fused elementwise pass over the (S, m²) accumulator
            acc = jnp.minimum(acc, nearest_term(q[k], qq[k], dirs, r_mid))
        return acc

    init = jnp.full((r_mid.shape[0], dirs.shape[0]), jnp.inf, means.dtype)
    return jax.lax.fori_loop(0, -(-count // block), visit, init)


def shell_cost(to_goal, prev_seg, to_c, turn_weight: float):
    """A shell's plain cost (rad) of the candidates ``to_c`` (..., 3): angle to ``to_goal``, plus
    ``turn_weight`` × the angle to ``prev_seg`` unless that is None (shell 1)."""
    cost = angle(to_goal, to_c)
    if prev_seg is not None:
        cost = cost + turn_weight * angle(prev_seg, to_c)
    return cost


def first_true(mask: jnp.ndarray, size: int):
    """``(flat, count)``: the flat indices (ascending) of the first ``size`` True entries of
    ``mask`` (R, C) (0 past ``count``) and the number of True entries. Prefix sums of the rows
    and of the row totals, then a rank search: no scatter, no length-R·C scan (both are slow on
    a CPU)."""
    rows, cols = mask.shape
    tri = jnp.triu(jnp.ones((cols, cols), jnp.float32))
    within = (mask.astype(jnp.float32) @ tri).astype(jnp.int32)  # inclusive, exact (< 2^24)
    total = within[:, -1]
    tri_r = jnp.triu(jnp.ones((rows, rows), jnp.float32))
    ends = (total.astype(jnp.float32) @ tri_r).astype(jnp.int32)  # (R,) inclusive
    k = jnp.arange(size, dtype=jnp.int32)
    row = jnp.minimum(jnp.sum((ends[None, :] <= k[:, None]).astype(jnp.int32), axis=1), rows - 1)
    rank = k - (ends[row] - total[row])  # rank of the k-th True entry inside its row
    col = jnp.sum((within[row] <= rank[:, None]).astype(jnp.int32), axis=1)
    count = ends[-1]
    return jnp.where(k < count, row * cols + jnp.minimum(col, cols - 1), 0), count


def _acos_approx(x: jnp.ndarray) -> jnp.ndarray:
    """arccos (rad) within 1e-4 of the exact value on [-1, 1] (Abramowitz & Stegun 4.4.45,
    error ≤ 5e-5), from a square root and a cubic: cheap and vectorised, unlike ``arccos``."""
    ax = jnp.minimum(jnp.abs(x), 1.0)
    p = jnp.sqrt(1.0 - ax) * (1.5707288 + ax * (-0.2121144 + ax * (0.0742610 - 0.0187293 * ax)))
    return jnp.where(x >= 0, p, math.pi - p)


def _cos_approx(a, tx, ty, tz):
    """cos of the angle between ``a`` (3,) and the vectors (tx, ty, tz) (each (K,)), within
    ~1e-6: components and one rsqrt (0 where a vector is zero, as :func:`angle`)."""
    dot = a[0] * tx + a[1] * ty + a[2] * tz
    norms = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) * (tx * tx + ty * ty + tz * tz)
    return jnp.clip(dot * jax.lax.rsqrt(jnp.maximum(norms, 1e-24)), -1.0, 1.0)


def best_bin(to_goal, prev_seg, to_c, allowed, turn_weight: float, m: int, size: int = CANDIDATES):
    """``(argmin(where(allowed, shell_cost(...), inf)), overflow)`` for the bin vectors ``to_c``
    (m², 3), flat index ``azimuth_bin * m + elevation_bin``, from at most ``size`` exact costs;
    ``overflow`` (bool): the result is not valid, use the plain argmin.

    An approximate cost (error below ~4e-3 rad: cosines within ~1e-6, each within ~1.5e-3 rad
    as an angle, and :func:`_acos_approx`) picks the reference bin i₀; a bin whose approximate
    cost exceeds i₀'s exact cost f₀ by more than ``MARGIN`` cannot be cheapest.
    """
    tx, ty, tz = to_c[:, 0], to_c[:, 1], to_c[:, 2]
    approx = _acos_approx(_cos_approx(to_goal, tx, ty, tz))
    if prev_seg is not None:
        approx = approx + turn_weight * _acos_approx(_cos_approx(prev_seg, tx, ty, tz))
    i0 = jnp.argmin(jnp.where(allowed, approx, jnp.inf))
    f0 = shell_cost(to_goal, prev_seg, to_c[i0], turn_weight)
    idx, count = first_true((allowed & (approx <= f0 + MARGIN)).reshape(m, m), size)
    cost = shell_cost(to_goal, prev_seg, to_c[idx], turn_weight)
    k = jnp.argmin(jnp.where(jnp.arange(size) < count, cost, jnp.inf))
    # a vector shorter than 1 mm, or not finite: leave it to the plain argmin
    sane = jnp.sum(to_goal * to_goal) > 1e-6
    if prev_seg is not None:
        sane = sane & (jnp.sum(prev_seg * prev_seg) > 1e-6)
    sane = sane & jnp.isfinite(f0) & jnp.all(jnp.isfinite(to_c))
    return idx[k], (count > size) | ~sane
