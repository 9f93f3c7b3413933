import pytest
from scipy.stats import binomtest

from darl.experiments.stats import wilson_interval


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
