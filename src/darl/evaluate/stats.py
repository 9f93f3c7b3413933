"""Small statistics helpers for evaluation reports.

Over episodes: :func:`wilson_interval`. Over training seeds (a handful of values, each one
seed's rate or difference of rates): :func:`bootstrap_interval` (percentile bootstrap of the
mean, deterministic), :func:`t_interval` (Student-t, which can run past the possible range),
:func:`probability_of_improvement` P(X > Y) (rliable's definition) with its bootstrap interval,
and :func:`paired_differences`, which gathers them for two methods paired by seed.
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default); (0, 1) when n = 0."""
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # exact end points at k = 0 and k = n (rounding would otherwise put p a hair outside)
    lo = 0.0 if successes == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if successes == n else max(p, min(1.0, centre + half))
    return (lo, hi)


def t_interval(values, level: float = 0.95) -> tuple[float, float] | None:
    """Student-t confidence interval of the mean of ``K`` independent values.

    For results over training seeds: each value is one seed's number (a rate, a difference of
    rates), so the interval covers the training variance between seeds, which an interval on
    the pooled episodes (:func:`wilson_interval`) does not. ``mean +- t_{K-1} * s / sqrt(K)``
    with ``s`` the sample standard deviation (ddof 1); ``None`` for ``K < 2`` (no spread to
    estimate). The interval is not clipped (callers clip rates to [0, 1] and say so).
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    x = [float(v) for v in values]
    if any(math.isnan(v) or math.isinf(v) for v in x):
        raise ValueError(f"values must be finite, got {x}")
    k = len(x)
    if k < 2:
        return None
    from scipy.stats import t as student_t

    mean = sum(x) / k
    s = math.sqrt(sum((v - mean) ** 2 for v in x) / (k - 1))
    half = float(student_t.ppf(0.5 + level / 2, k - 1)) * s / math.sqrt(k)
    return (mean - half, mean + half)


BOOTSTRAP_B = 10_000
"""Bootstrap resamples of the intervals over training seeds."""
BOOTSTRAP_SEED = 0
"""Seed of the bootstrap's RNG (``numpy.random.default_rng``): the intervals are deterministic."""
BOOTSTRAP_LABEL = f"95% percentile bootstrap over seeds, B = {BOOTSTRAP_B}"
"""How the report's tables name :func:`bootstrap_interval` (at the defaults)."""


def _sample(values, name: str) -> np.ndarray:
    """``values`` as a 1-D float array; ValueError naming ``name`` if empty or not finite."""
    x = np.asarray(values, dtype=float).reshape(-1)
    if x.size == 0:
        raise ValueError(f"{name} must hold at least one value, got none")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {x.tolist()}")
    return x


def _check_bootstrap(level: float, resamples: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    if int(resamples) != resamples or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")


def bootstrap_interval(
    values,
    level: float = 0.95,
    resamples: int = BOOTSTRAP_B,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of ``K`` values (e.g. one rate per seed).

    ``resamples`` times, draw ``K`` of the values with replacement (``default_rng(seed)``,
    so the interval is deterministic) and take their mean; the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of those means (numpy's linear
    quantile). Every resampled mean lies between the smallest and the largest value, so the
    interval does too (it is clipped to that range against rounding): rates stay in [0, 1],
    differences of rates in [-1, 1]. ``None`` for ``K < 2`` (no spread to resample). With
    few values it is narrow (at ``K = 3`` close to the range of the values: it under-covers).
    Raises ValueError for no values or non-finite ones.
    """
    _check_bootstrap(level, resamples)
    x = _sample(values, "values")
    k = x.size
    if k < 2:
        return None
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, k, size=(int(resamples), k))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return (float(np.clip(lo, x.min(), x.max())), float(np.clip(hi, x.min(), x.max())))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) over the last axis of ``x`` (..., n) and ``y`` (..., m): the share of the
    ``n * m`` pairs where x wins, ties counting one half."""
    dx = x[..., :, None] - y[..., None, :]
    return ((dx > 0) + 0.5 * (dx == 0)).mean(axis=(-2, -1))


def probability_of_improvement(x, y) -> float:
    """P(X > Y): the probability that a run of X beats a run of Y, as rliable defines it for
    one task: the Mann-Whitney U statistic over all ``n * m`` pairs of runs divided by
    ``n * m``, i.e. the mean over (i, j) of ``[x_i > y_j] + 0.5 [x_i == y_j]``. 1 when every
    x beats every y, 0.5 for identical samples. The pairing by seed is not used. Raises
    ValueError (naming ``x`` or ``y``) for no values or non-finite ones."""
    return float(_improvement(_sample(x, "x"), _sample(y, "y")))


def probability_of_improvement_interval(
    x,
    y,
    level: float = 0.95,
    resamples: int = BOOTSTRAP_B,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float] | None:
    """Percentile bootstrap interval of :func:`probability_of_improvement`: ``resamples``
    times, resample the runs of X and, independently, those of Y with replacement
    (``default_rng(seed)``, deterministic), recompute P(X > Y), and take the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles; inside [0, 1]. ``None`` unless
    both hold two values."""
    _check_bootstrap(level, resamples)
    xs, ys = _sample(x, "x"), _sample(y, "y")
    if xs.size < 2 or ys.size < 2:
        return None
    rng = np.random.default_rng(seed)
    xb = xs[rng.integers(0, xs.size, size=(int(resamples), xs.size))]
    yb = ys[rng.integers(0, ys.size, size=(int(resamples), ys.size))]
    lo, hi = np.quantile(_improvement(xb, yb), [(1 - level) / 2, (1 + level) / 2])
    return (float(np.clip(lo, 0.0, 1.0)), float(np.clip(hi, 0.0, 1.0)))


def separated(ci) -> bool:
    """Whether the interval ``ci`` (lo, hi) of a difference excludes 0 (False for ``None``)."""
    return ci is not None and (ci[0] > 0 or ci[1] < 0)


def largest_possible_difference(ci) -> float | None:
    """The largest difference the data leave possible: the end of the interval ``ci`` of a
    difference that lies farthest from 0, signed, in the interval's unit (the positive end on a
    tie). Meant for a pair that is not :func:`separated`: "X - Y is not separated from 0; the
    data allow a difference as large as this". ``None`` for ``None``."""
    if ci is None:
        return None
    lo, hi = float(ci[0]), float(ci[1])
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"ci must be a finite (lo, hi) with lo <= hi, got {ci!r}")
    return hi if abs(hi) >= abs(lo) else lo


def paired_differences(a: dict, b: dict) -> dict:
    """Per-key differences ``a[k] - b[k]`` over the keys both hold (e.g. training seeds: the
    same Stage I evader and evaluation episodes under both methods), and over those keys:

    * ``mean`` of the differences (``None`` without common keys);
    * ``ci95``: the :func:`bootstrap_interval` of the mean difference (percentile bootstrap
      over the keys, :data:`BOOTSTRAP_B` resamples, fixed seed; inside the range of the
      differences, so inside [-1, 1] for rates);
    * ``t_ci95``: the Student-t interval of the mean (:func:`t_interval`, not clipped; the
      interval the report used before, kept for continuity);
    * ``p_improvement``: P(a > b), :func:`probability_of_improvement` of ``a``'s values over
      ``b``'s at those keys, and ``p_improvement_ci95``, its bootstrap interval
      (:func:`probability_of_improvement_interval`);
    * ``ci95_kind``: what ``ci95`` is (:data:`BOOTSTRAP_LABEL`).

    The intervals are ``None`` below two common keys.
    """
    keys = sorted(set(a) & set(b), key=key_order)
    d = {k: float(a[k]) - float(b[k]) for k in keys}
    vals = list(d.values())
    xa = [float(a[k]) for k in keys]
    xb = [float(b[k]) for k in keys]
    ci = bootstrap_interval(vals) if vals else None
    tci = t_interval(vals)
    pci = probability_of_improvement_interval(xa, xb) if vals else None
    return {
        "keys": keys,
        "differences": d,
        "mean": sum(vals) / len(vals) if vals else None,
        "ci95": list(ci) if ci is not None else None,
        "ci95_kind": BOOTSTRAP_LABEL,
        "t_ci95": list(tci) if tci is not None else None,
        "p_improvement": probability_of_improvement(xa, xb) if vals else None,
        "p_improvement_ci95": list(pci) if pci is not None else None,
    }


def key_order(k) -> tuple:
    """Integers (and integer strings such as JSON's seed keys) numerically, then the rest."""
    t = str(k)
    return (0, int(t), "") if t.lstrip("-").isdigit() else (1, 0, t)
