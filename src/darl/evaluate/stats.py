"""Small statistics helpers for evaluation reports."""

from __future__ import annotations

import math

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


def paired_differences(a: dict, b: dict) -> dict:
    """Per-key differences ``a[k] - b[k]`` over the keys both hold (e.g. training seeds: the
    same Stage I evader and evaluation episodes under both methods), their mean and the
    :func:`t_interval` of the mean (``None`` below two common keys)."""
    keys = sorted(set(a) & set(b), key=key_order)
    d = {k: float(a[k]) - float(b[k]) for k in keys}
    vals = list(d.values())
    ci = t_interval(vals)
    return {
        "keys": keys,
        "differences": d,
        "mean": sum(vals) / len(vals) if vals else None,
        "ci95": list(ci) if ci is not None else None,
    }


def key_order(k) -> tuple:
    """Integers (and integer strings such as JSON's seed keys) numerically, then the rest."""
    t = str(k)
    return (0, int(t), "") if t.lstrip("-").isdigit() else (1, 0, t)
