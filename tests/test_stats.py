import numpy as np
import pytest
from scipy import stats
from scipy.stats import binomtest

from darl.evaluate.stats import (
    bootstrap_interval,
    largest_possible_difference,
    probability_of_improvement,
    probability_of_improvement_interval,
    separated,
    t_interval,
    wilson_interval,
)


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
    from darl.evaluate.stats import paired_differences

    a = {"0": 0.5, "1": 0.2, "2": 0.4, "10": 0.9}
    b = {"0": 0.3, "1": 0.25, "10": 0.5, "7": 0.0}
    d = paired_differences(a, b)
    assert d["keys"] == ["0", "1", "10"]  # common keys, numeric order
    assert d["differences"] == pytest.approx({"0": 0.2, "1": -0.05, "10": 0.4})
    assert d["mean"] == pytest.approx((0.2 - 0.05 + 0.4) / 3)
    assert d["t_ci95"] == pytest.approx(list(t_interval([0.2, -0.05, 0.4])))
    assert d["ci95"] == pytest.approx(list(bootstrap_interval([0.2, -0.05, 0.4])))
    assert d["ci95_kind"] == "95% percentile bootstrap over seeds, B = 10000"
    assert d["p_improvement"] == pytest.approx(
        probability_of_improvement([0.5, 0.2, 0.9], [0.3, 0.25, 0.5])
    )
    assert d["p_improvement_ci95"] == pytest.approx(
        list(probability_of_improvement_interval([0.5, 0.2, 0.9], [0.3, 0.25, 0.5]))
    )
    one = paired_differences({"0": 0.5}, {"0": 0.1})
    assert one["mean"] == pytest.approx(0.4) and one["ci95"] is None and one["t_ci95"] is None
    assert one["p_improvement"] == 1.0 and one["p_improvement_ci95"] is None
    none = paired_differences({}, {"0": 1.0})
    assert none["mean"] is None and none["ci95"] is None and none["p_improvement"] is None


# ---------------------------------------------------------------------------------------
# percentile bootstrap over seeds, probability of improvement


def test_bootstrap_interval_stays_in_the_range_and_holds_the_mean():
    """[0, 0, 100]: resampled means are 0, 33.3, 66.7 or 100 with probabilities 8/27, 12/27,
    6/27, 1/27, so the 2.5% quantile is 0 and the 97.5% one is 100 (P(100) = 3.7% > 2.5%):
    inside [0, 100] where the t interval runs to [-110, 177]."""
    x = [0.0, 0.0, 100.0]
    lo, hi = bootstrap_interval(x)
    assert 0.0 <= lo <= np.mean(x) <= hi <= 100.0
    assert (lo, hi) == (0.0, 100.0)
    tlo, thi = t_interval(x)
    assert tlo < -100 and thi > 150
    # ten seeds of rates near the edges: still inside [0, 1] and around the mean
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = np.clip(rng.normal(rng.uniform(0, 1), 0.3, size=10), 0, 1)
        lo, hi = bootstrap_interval(r)
        assert 0.0 <= r.min() <= lo <= r.mean() <= hi <= r.max() <= 1.0


def test_bootstrap_interval_is_the_percentile_bootstrap_of_the_mean():
    """Matches scipy.stats.bootstrap's percentile method (other RNG, so to Monte Carlo
    precision) and a hand-written resampling with the same RNG exactly."""
    x = np.array([0.31, 0.12, 0.55, 0.47, 0.05, 0.38, 0.29, 0.61, 0.22, 0.4])
    lo, hi = bootstrap_interval(x)
    ref = stats.bootstrap(
        (x,), np.mean, n_resamples=10000, method="percentile", rng=np.random.default_rng(1)
    ).confidence_interval
    assert lo == pytest.approx(ref.low, abs=0.01) and hi == pytest.approx(ref.high, abs=0.01)
    idx = np.random.default_rng(0).integers(0, 10, size=(10000, 10))
    assert (lo, hi) == tuple(np.quantile(x[idx].mean(axis=1), [0.025, 0.975]))
    assert bootstrap_interval([0.2, 0.2, 0.2]) == (0.2, 0.2)
    assert bootstrap_interval([0.3]) is None
    # a wider level gives a wider interval
    lo99, hi99 = bootstrap_interval(x, level=0.99)
    assert lo99 <= lo and hi99 >= hi


def test_bootstrap_is_deterministic_and_follows_its_seed():
    x = [0.1, 0.4, 0.35, 0.8, 0.2]
    assert bootstrap_interval(x) == bootstrap_interval(list(x))
    assert bootstrap_interval(x, seed=1) == bootstrap_interval(x, seed=1)
    assert bootstrap_interval(x, seed=1) != bootstrap_interval(x, seed=2)
    y = [0.3, 0.1, 0.5, 0.2]
    assert probability_of_improvement_interval(x, y) == probability_of_improvement_interval(x, y)


def test_probability_of_improvement_by_hand_and_against_mann_whitney():
    assert probability_of_improvement([5, 6, 7], [1, 2, 3, 4]) == 1.0
    assert probability_of_improvement([1, 2, 3, 4], [5, 6, 7]) == 0.0
    assert probability_of_improvement([0.2, 0.5, 0.5], [0.2, 0.5, 0.5]) == 0.5
    # x = (3, 1, 2), y = (2, 2): 3 beats both (2); 1 loses both (0); 2 ties both (2 * 0.5 = 1)
    assert probability_of_improvement([3, 1, 2], [2, 2]) == pytest.approx(3 / 6)
    # x = (0.4, 0.1), y = (0.3, 0.1, 0.0): 0.4 beats 3; 0.1 ties 1, beats 1 -> 3 + 1.5 = 4.5
    assert probability_of_improvement([0.4, 0.1], [0.3, 0.1, 0.0]) == pytest.approx(4.5 / 6)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.integers(0, 6, size=10) / 5  # ties on purpose
        y = rng.integers(0, 6, size=7) / 5
        u = stats.mannwhitneyu(x, y, alternative="two-sided").statistic
        assert probability_of_improvement(x, y) == pytest.approx(u / (10 * 7))


def test_probability_of_improvement_interval():
    x, y = [0.5, 0.6, 0.7, 0.4], [0.1, 0.2, 0.3]
    assert probability_of_improvement_interval(x, y) == (1.0, 1.0)  # every resample: x wins
    lo, hi = probability_of_improvement_interval([0.1, 0.5, 0.3, 0.2], [0.25, 0.4, 0.15])
    p = probability_of_improvement([0.1, 0.5, 0.3, 0.2], [0.25, 0.4, 0.15])
    assert 0.0 <= lo <= p <= hi <= 1.0 and lo < hi
    assert probability_of_improvement_interval([0.3], [0.1, 0.2]) is None


def test_largest_possible_difference_and_separated():
    assert largest_possible_difference([-3.0, 12.5]) == 12.5
    assert largest_possible_difference([-20.0, 4.0]) == -20.0
    assert largest_possible_difference((-5.0, 5.0)) == 5.0
    assert largest_possible_difference(None) is None
    assert not separated([-3.0, 12.5]) and separated([1.0, 2.0]) and separated([-2.0, -1.0])
    assert not separated(None) and not separated([0.0, 3.0])
    with pytest.raises(ValueError, match="ci"):
        largest_possible_difference([2.0, 1.0])
    with pytest.raises(ValueError, match="ci"):
        largest_possible_difference([float("nan"), 1.0])


@pytest.mark.parametrize(
    "call,name",
    [
        (lambda: bootstrap_interval([]), "values"),
        (lambda: bootstrap_interval([0.1, float("nan")]), "values"),
        (lambda: bootstrap_interval([0.1, float("inf")]), "values"),
        (lambda: bootstrap_interval([0.1, 0.2], level=0.0), "level"),
        (lambda: bootstrap_interval([0.1, 0.2], resamples=0), "resamples"),
        (lambda: probability_of_improvement([], [0.1]), "x"),
        (lambda: probability_of_improvement([0.1], []), "y"),
        (lambda: probability_of_improvement([0.1, float("nan")], [0.1]), "x"),
        (lambda: probability_of_improvement([0.1], [float("-inf")]), "y"),
        (lambda: probability_of_improvement_interval([], [0.1, 0.2]), "x"),
        (lambda: probability_of_improvement_interval([0.1, 0.2], [0.1, float("nan")]), "y"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        call()
