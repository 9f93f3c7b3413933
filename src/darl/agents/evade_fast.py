"""The fast form of an EVADE plan's costly steps (:func:`darl.agents.evade.plan_path`) and of
its replan test (:func:`darl.agents.evade.evade_policy`'s ``act``).

Each computes what the plain program computes; where it cannot be sure to, it says so and
the plain computation decides (``plan_path`` makes such a plan the plain way, the replan test
asks the plain test). Units: m, rad.

* :func:`nearest_sq`: the squared distance (m²) from every bin centre to the nearest occupied
  bin's mean. The plain loop visits all N body points; a point out of sensor range adds +inf
  and the points of one bin share that bin's mean, so the minimum only needs one point per
  occupied bin (:func:`unique_means`). Each pair is the plain expression, so the result is
  the plain one bit for bit (a minimum does not depend on order).
* :func:`chain`: the greedy waypoint chain, shell by shell. The plain argmin evaluates two
  ``arccos`` per bin (m² per shell, the costliest part of a plan). Here a polynomial
  ``arccos`` (:func:`acos_fast`) of accurately computed cosines gives every bin an
  approximate cost with an error bound (:func:`approx_cost`): within 5e-7 rad of ``arccos``
  for the same cosine, plus the cosine's own error (``KC``) magnified near 0 and π, where
  ``arccos`` is ill-conditioned. Only the bins whose interval meets that of the approximately
  cheapest bin can be the plain argmin; there is almost always one, that bin, which is then
  the plain argmin. A second one sets ``overflow`` (about one plan in 300), and the plain
  program decides that near-tie.
* :func:`path_unsafe`: the replan test from squared distances summed elementwise; a distance
  within 1e-5 (relative) of the replan clearance or the sensor range leaves it to the plain
  norms.

With the due plans ordered by their points in range (:func:`points_in_range`, so that plans
of a similar cost share a call) these make EVADE 13-15x faster than the plain program per
test-protocol episode on the shared 2-core machine pinned to one core, 9-11x not pinned
(docs/benchmarks.md, "EVADE planning when due").

Measured (2026-12-25): 4096 plans from test-protocol episodes against the experts, each equal
to the plain plan bit for bit (15 of them left to the plain program); 128 test-protocol
episodes (evaluation key 11) and 32 Stage I episodes equal to the plain program's in every
field; of the 64 of ``darl bench evade`` (key 3) every result, cause and length equal, one
return 1.2% off: there two mirror-image bins' plain costs differ by 3 ulp, and the plain
program itself, compiled for one plan instead of a batch, picks the bin this one picks.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from darl.sparse_cond import sparse_cond

#: bound on the error of our cosine against the plain program's (measured at most 1e-6,
#: about 17 ulp of 1: both round at a few places, and XLA's fused dot products differ)
KC = 4e-6
#: rad, bound on |acos_fast - jnp.arccos| for the same input (measured 4.8e-7) plus the
#: rounding of the cost's sum
E0 = 2e-6
#: points of one step of the nearest-mean loop
BLOCK = 1


def angle(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Angle (rad) between vectors a and b (broadcast over leading axes); π/2 if one is zero."""
    na = jnp.linalg.norm(a, axis=-1)
    nb = jnp.linalg.norm(b, axis=-1)
    cos = jnp.sum(a * b, axis=-1) / jnp.maximum(na * nb, 1e-12)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def shell_cost(to_goal, prev_seg, to_c, turn_weight: float):
    """A shell's plain cost (rad) of the candidates ``to_c`` (..., 3): angle to ``to_goal``, plus
    ``turn_weight`` × the angle to ``prev_seg`` unless that is None (shell 1)."""
    cost = angle(to_goal, to_c)
    if prev_seg is not None:
        cost = cost + turn_weight * angle(prev_seg, to_c)
    return cost


def acos_fast(c: jnp.ndarray) -> jnp.ndarray:
    """arccos (rad) of ``c`` in [-1, 1] from one square root and a polynomial (Cephes asinf:
    arccos c = π/2 - asin c, or 2 asin √((1 - |c|) / 2) for |c| > 1/2); within 5e-7 rad of
    ``jnp.arccos`` (measured), several times cheaper on a CPU."""
    a = jnp.abs(c)
    big = a > 0.5
    z = jnp.where(big, 0.5 * (1.0 - a), a * a)
    x = jnp.where(big, jnp.sqrt(z), a)
    p = 4.2163199048e-2 * z + 2.4181311049e-2
    p = ((p * z + 4.5470025998e-2) * z + 7.4953002686e-2) * z + 1.6666752422e-1
    p = p * z * x + x  # asin(x)
    small = (math.pi / 2) - jnp.where(c < 0, -p, p)
    large = jnp.where(c < 0, math.pi - 2.0 * p, 2.0 * p)
    return jnp.where(big, large, small)


def _unit(a: jnp.ndarray) -> jnp.ndarray:
    """``a`` (3,) scaled to length 1 (0 for a zero vector)."""
    return a / jnp.sqrt(jnp.maximum(a[0] * a[0] + a[1] * a[1] + a[2] * a[2], 1e-24))


def approx_cost(to_goal, prev_seg, centres, prev, turn_weight: float):
    """``(approx, err)`` (m²,) rad: the cost of every bin ``centres`` (m², 3) m seen from
    ``prev`` (3,) m (as :func:`shell_cost` of ``centres - prev``) and a bound on
    |approx - plain cost|: E0 + KC / sin θ per angle θ (sin clamped at √(KC/2), where the
    bound becomes √(2 KC), the error of arccos at 1 ± KC)."""
    to_c = centres - prev
    bx, by, bz = to_c[:, 0], to_c[:, 1], to_c[:, 2]
    nb = jnp.sqrt(jnp.maximum(bx * bx + by * by + bz * bz, 1e-24))

    def cos_err(u):  # a division per cosine: XLA then computes each once (~10% faster)
        c = jnp.clip((u[0] * bx + u[1] * by + u[2] * bz) / nb, -1.0, 1.0)
        return c, KC * jax.lax.rsqrt(jnp.maximum((1.0 - c) * (1.0 + c), KC / 2))

    cg, eg = cos_err(_unit(to_goal))
    approx, err = acos_fast(cg), E0 + eg
    if prev_seg is not None:
        ct, et = cos_err(_unit(prev_seg))
        approx = approx + turn_weight * acos_fast(ct)
        err = err + turn_weight * et
    return approx, err


def pick(to_goal, prev_seg, centres, prev, allowed, turn_weight: float):
    """``(best, ok, overflow)`` for one shell: the plain ``argmin(where(allowed, shell_cost(
    to_goal, prev_seg, centres - prev), inf))``, whether any bin is allowed, and whether that
    could not be decided (a second bin within the error bounds, or a NaN cost)."""
    n = centres.shape[0]
    iota = jnp.arange(n, dtype=jnp.int32)
    approx, err = approx_cost(to_goal, prev_seg, centres, prev, turn_weight)
    # approx >= 0 orders like its bits; with the low 10 bits replaced by the bin index, one
    # float minimum (several times faster than an int one on a CPU) gives a near-cheapest
    # bin i0 (a NaN stays NaN)
    key = jax.lax.bitcast_convert_type(approx, jnp.int32) & ~1023 | iota
    kmin = jnp.min(jnp.where(allowed, jax.lax.bitcast_convert_type(key, jnp.float32), jnp.inf))
    i0 = jnp.minimum(jax.lax.bitcast_convert_type(kmin, jnp.int32) & 1023, n - 1)
    # a bin whose plain cost can be at most i0's has an interval meeting i0's upper bound;
    # with none, i0 is the plain argmin
    rival = allowed & (approx - err <= approx[i0] + err[i0]) & (iota != i0)
    rivals = jnp.max(jnp.where(rival, 1.0, 0.0))
    return i0, kmin < jnp.inf, (rivals > 0) | jnp.isnan(kmin)


def unique_means(means, q2, flat, inside, segments: int):
    """``(qs, qq, count)``: one row per occupied bin of ``means`` (N, 3) m and ``q2`` (N,) m²
    (``flat``: the points' bin indices in [0, segments), ``inside``: in sensor range), first,
    then padding with q2 = +inf (whose terms are +inf); ``count`` the occupied bins."""
    n = flat.shape[0]
    iota = jnp.arange(n, dtype=jnp.int32)
    first = jnp.full((segments,), n, jnp.int32).at[flat].min(iota)
    first = inside & (first[flat] == iota)  # the first point of each occupied bin
    cum = jnp.cumsum(first.astype(jnp.int32))
    # the k-th first point to row k (the others to a dropped row n)
    order = jnp.full((n + 1,), n, jnp.int32).at[jnp.where(first, cum - 1, n)].set(iota)[:n]
    qs = jnp.concatenate([means, jnp.zeros((1, 3), means.dtype)])[order]
    qq = jnp.concatenate([q2, jnp.full((1,), jnp.inf, q2.dtype)])[order]
    return qs, qq, cum[-1]


def nearest_sq(qs, qq, count, dirs, r_mid, block: int = BLOCK):
    """(S, m²) squared distance (m²) from each bin centre ``r_mid[s] · dirs[k]`` to the nearest
    of the first ``count`` rows of ``qs`` (:func:`unique_means`), +inf where there is none;
    the plain per-pair expression, ``block`` rows per loop step."""
    n_pad = -(-qs.shape[0] // block) * block
    qs = jnp.pad(qs, ((0, n_pad - qs.shape[0]), (0, 0)))
    qq = jnp.pad(qq, (0, n_pad - qq.shape[0]), constant_values=jnp.inf)
    r2 = (r_mid**2)[:, None]

    def visit(b, acc):
        q = jax.lax.dynamic_slice_in_dim(qs, b * block, block)
        q2 = jax.lax.dynamic_slice_in_dim(qq, b * block, block)
        for k in range(block):
            proj = dirs[:, 0] * q[k, 0] + dirs[:, 1] * q[k, 1] + dirs[:, 2] * q[k, 2]
            acc = jnp.minimum(acc, r2 + q2[k] - 2.0 * r_mid[:, None] * proj[None])
        return acc

    init = jnp.full((r_mid.shape[0], dirs.shape[0]), jnp.inf, qs.dtype)
    return jax.lax.fori_loop(0, -(-count // block), visit, init)


def chain(g, rg, goal_bin, allowed, free, d2, dirs, r_mid, r_out, turn_weight: float):
    """The plain greedy chain (:func:`darl.agents.evade.plan_path`) from the origin towards the
    goal ``g`` (3,) m (``rg`` its distance, ``goal_bin`` its angular bin), with :func:`pick`
    in each shell: ``(waypoints (S, 3) m relative to the origin, valid (S,), at_goal,
    overflow)``. ``allowed``, ``free``: (S, m²) bool; ``d2``: (S, m²) m², for the escape."""
    m2 = dirs.shape[0]
    dtype = dirs.dtype
    prev = jnp.zeros(3, dtype)
    prev_seg = g
    active = jnp.ones((), bool)
    at_goal = jnp.zeros((), bool)
    overflow = ~jnp.all(jnp.isfinite(g))  # the plain program's NaN handling, not ours
    waypoints, valid = [], []
    for s in range(r_mid.shape[0]):
        centres = r_mid[s] * dirs  # (m², 3)
        seg_s = prev_seg if s > 0 else None
        best, ok, over = pick(g - prev, seg_s, centres, prev, allowed[s], turn_weight)
        # only a shell the chain takes needs its argmin (an idle shell's may be anything)
        overflow = overflow | (over & active & ok)
        if s == 0:  # fallback: the free bin farthest from the occupied means (first on a tie)
            e0 = jnp.where(free[0], d2[0], -jnp.inf)
            far = jnp.max(e0)
            escape = jnp.min(jnp.where(e0 == far, jnp.arange(m2, dtype=jnp.float32), m2))
            best = jnp.where(ok, best, jnp.minimum(escape.astype(jnp.int32), m2 - 1))
            ok = far > -jnp.inf
        take = active & ok
        goal_in = (rg < r_out[s]) & (goal_bin == best)
        wp, prev, prev_seg, at_goal = chain_step(
            take, goal_in, g, centres[best], prev, prev_seg, at_goal
        )
        waypoints.append(wp)
        valid.append(take)
        active = take & ~goal_in
    return jnp.stack(waypoints), jnp.stack(valid), at_goal, overflow


def chain_step(take, goal_in, g, centre, prev, prev_seg, at_goal):
    """One link of a plan's waypoint chain, shared by the plain and the fast chain: the
    waypoint (the goal ``g`` where it lies in the chosen bin, else the bin's ``centre``, m) if
    the link is ``take``n, else the previous one held; returns ``(waypoint, prev, prev_seg,
    at_goal)`` for the next link."""
    point = jnp.where(goal_in, g, centre)
    waypoint = jnp.where(take, point, prev)
    prev_seg = jnp.where(take, point - prev, prev_seg)
    prev = jnp.where(take, point, prev)
    return waypoint, prev, prev_seg, at_goal | (take & goal_in)


#: relative band around the replan clearance and the sensor range where our squared distances
#: cannot tell a pair's side for sure (the plain norms and ours agree to a few ulp, ~1e-6)
DIST_BAND = 1e-5


def path_unsafe(path, index, pos, points, mask, clearance: float, sensor_range: float, plain):
    """``plain(path, index, pos, points, mask, clearance, sensor_range)`` (the replan test of
    :func:`darl.agents.evade.act`: a remaining path point within ``clearance`` m of a body point
    in sensor range), decided from squared distances summed elementwise, which XLA computes
    far faster than the plain norms' reductions over the 3 coordinates. Where a distance lies
    within ``DIST_BAND`` of either threshold and could decide, ``plain`` decides (only for
    those steps under vmap, :func:`darl.sparse_cond.sparse_cond`): the same answer always."""
    lo, hi = 1.0 - DIST_BAND, 1.0 + DIST_BAND
    rel = points - pos
    r2 = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1] + rel[:, 2] * rel[:, 2]
    maybe_in = mask & (r2 < (hi * sensor_range) ** 2)
    at_range = jnp.any(maybe_in & (r2 >= (lo * sensor_range) ** 2))  # a point at the range
    dp = path[:, None, :] - points[None]
    d2 = dp[..., 0] * dp[..., 0] + dp[..., 1] * dp[..., 1] + dp[..., 2] * dp[..., 2]  # (L, N)
    # one float minimum over the points (boolean reductions are slow on a CPU)
    nearest = jnp.min(jnp.where(maybe_in[None], d2, jnp.inf), axis=1)  # (L,) m²
    ahead = jnp.arange(path.shape[0]) >= index
    near_sure = jnp.any(ahead & (nearest < (lo * clearance) ** 2)) & ~at_range
    near_maybe = jnp.any(ahead & (nearest < (hi * clearance) ** 2))
    op = (path, index, pos, points, mask)
    return sparse_cond(
        near_maybe & ~near_sure,
        lambda o: plain(*o[0], clearance, sensor_range),
        lambda o: o[1],
        (op, near_sure),
    )


#: batch size / PLAN_CHUNK_DIVISOR (rounded up): due plans made together under vmap
PLAN_CHUNK_DIVISOR = 8


def plan_chunk(batch: int) -> int:
    """Due plans made in one call under ``vmap`` for a batch of ``batch`` episodes."""
    return max(1, -(-batch // PLAN_CHUNK_DIVISOR))


def points_in_range(sensor_range: float):
    """The replan operand's body points within ``sensor_range`` (m) of the evader (int32): a
    plan's cost grows with them (its occupied bins)."""

    def count(op):
        pos, _, points, mask = op[:4]
        rel = points - pos
        r2 = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1] + rel[:, 2] * rel[:, 2]
        return jnp.sum((mask & (r2 < sensor_range**2)).astype(jnp.int32))

    return count
