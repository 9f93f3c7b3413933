import numpy as np
import pytest
from scipy.stats import binomtest

from darl.evaluate.stats import wilson_interval


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (487, 1000), (1, 1)])
def test_wilson_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)


def test_wilson_bad_input():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 3)


@pytest.mark.parametrize("n", [1, 7, 200, 1000, 12345])
def test_wilson_contains_the_rate_exactly_at_the_ends(n):
    """k = 0 gives lo == 0.0 and k = n gives hi == 1.0 exactly (error bars never negative)."""
    for k in (0, 1, n // 2, n - 1, n):
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


# ---------------------------------------------------------------------------------------
# across-seed intervals


def test_t_interval_matches_scipy_and_needs_two_values():
    from scipy import stats

    from darl.evaluate.stats import t_interval

    x = [0.468, 0.052, 0.152, 0.31]
    ref = stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=stats.sem(x))
    lo, hi = t_interval(x)
    assert lo == pytest.approx(ref[0], abs=1e-12) and hi == pytest.approx(ref[1], abs=1e-12)
    assert t_interval([0.3]) is None and t_interval([]) is None
    assert t_interval([0.2, 0.2, 0.2]) == pytest.approx((0.2, 0.2))
    with pytest.raises(ValueError, match="level"):
        t_interval(x, level=1.0)
    with pytest.raises(ValueError, match="finite"):
        t_interval([0.1, float("nan")])


def test_t_interval_coverage():
    """Over many draws of 3 normal values, the 95% interval holds the true mean ~95% of the
    time (binomial tolerance at 4000 draws: +-1.7 points at 5 sigma)."""
    from darl.evaluate.stats import t_interval

    rng = np.random.default_rng(0)
    draws = rng.normal(0.4, 0.2, size=(4000, 3))
    hits = 0
    for row in draws:
        lo, hi = t_interval(row)
        hits += lo <= 0.4 <= hi
    assert abs(hits / 4000 - 0.95) < 0.017


def test_paired_differences_pairs_by_key():
    from darl.evaluate.stats import paired_differences, t_interval

    a = {"0": 0.5, "1": 0.2, "2": 0.4, "10": 0.9}
    b = {"0": 0.3, "1": 0.25, "10": 0.5, "7": 0.0}
    d = paired_differences(a, b)
    assert d["keys"] == ["0", "1", "10"]  # common keys, numeric order
    assert d["differences"] == pytest.approx({"0": 0.2, "1": -0.05, "10": 0.4})
    assert d["mean"] == pytest.approx((0.2 - 0.05 + 0.4) / 3)
    assert d["ci95"] == pytest.approx(list(t_interval([0.2, -0.05, 0.4])))
    one = paired_differences({"0": 0.5}, {"0": 0.1})
    assert one["mean"] == pytest.approx(0.4) and one["ci95"] is None
    assert paired_differences({}, {"0": 1.0})["mean"] is None
