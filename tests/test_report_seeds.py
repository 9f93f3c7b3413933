"""The report across training seeds: per-seed rates, t intervals, differences paired by seed,
from job outputs on disk (a synthetic reproduction root: three seeds, three methods, the
experts and one slower variant; no training)."""

import json

import numpy as np
import pytest
from scipy import stats

from darl.reproduce import report as R
from darl.reproduce import tables as T
from darl.viz import figures as F

SEEDS = (0, 1, 2)
# success counts out of N episodes, per (adversaries, method, seed)
N = 200
SUCCESS = {
    ("experts", "BE"): (10, 30, 20),
    ("experts", "DARL"): (40, 50, 60),
    ("experts", "MA"): (10, 36, 14),
    ("lqr-experts@0.3", "BE"): (100, 120, 110),
    ("lqr-experts@0.3", "DARL"): (150, 130, 170),
    ("lqr-experts@0.3", "MA"): (90, 130, 110),
}


def _result(method, adversaries, seed, k):
    fail = (N - k) // 2
    part = N - k - fail
    out = {"episodes": N, "training_seed": seed, "method": method, "mean_length": 500.0}
    for o, c in (("failure", fail), ("partial", part), ("success", k)):
        out[o] = {"count": c, "rate": c / N}
    out["adversaries"] = adversaries
    out["causes"] = {"goal": k, "collision": seed, "timeout": N - k - seed}
    out["closest_approach_m"] = {"mean": 2.0 + seed, "min": 0.5}
    return out


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("seeds")
    jobs = []
    for (spec, m), ks in SUCCESS.items():
        for s, k in zip(SEEDS, ks, strict=True):
            kind = "eval" if spec == "experts" else "sensitivity"
            out = f"seed{s}/{kind}/{spec}/{m}"
            jobs.append(
                {
                    "id": f"{kind}/{m}@{spec}/seed{s}",
                    "kind": kind,
                    "out": out,
                    "deps": [f"missing/seed{s}"],
                    "inputs": {"method": m, "adversaries": spec, "seed": s},
                }
            )
            d = root / out
            d.mkdir(parents=True)
            (d / "result.json").write_text(json.dumps(_result(m, spec, s, k)))
            (d / "done.json").write_text("{}")
    plan = {"preset": "quick", "seeds": 3, "methods": ["BE", "MA", "DARL"], "jobs": jobs}
    return root, plan


def test_pool_per_seed_and_t_interval(root):
    c = T.collect(*root)
    darl = c["methods"]["DARL"]["success"]
    rates = [k / N for k in SUCCESS[("experts", "DARL")]]
    assert darl["per_seed"] == pytest.approx({"0": rates[0], "1": rates[1], "2": rates[2]})
    assert darl["rate"] == pytest.approx(sum(SUCCESS[("experts", "DARL")]) / (3 * N))
    assert darl["seed_std"] == pytest.approx(np.std(rates, ddof=1))
    ref = stats.t.interval(0.95, 2, loc=np.mean(rates), scale=stats.sem(rates))
    assert darl["seed_ci95"] == pytest.approx([max(0, ref[0]), min(1, ref[1])])
    # the seed interval is wider than the pooled-episode Wilson interval here
    assert darl["seed_ci95"][1] - darl["seed_ci95"][0] > darl["ci95"][1] - darl["ci95"][0]


def test_paired_differences_vs_be(root):
    c = T.collect(*root)
    for spec in ("experts", "lqr-experts@0.3"):
        for m in ("DARL", "MA"):
            row = c["seeds"][spec][m]
            d = np.subtract(SUCCESS[(spec, m)], SUCCESS[(spec, "BE")]) / N
            assert row["seeds"] == ["0", "1", "2"]
            assert row["vs_baseline"]["mean"] == pytest.approx(d.mean())
            ref = stats.t.interval(0.95, 2, loc=d.mean(), scale=stats.sem(d))
            assert row["vs_baseline"]["ci95"] == pytest.approx(list(ref))
        assert c["seeds"][spec]["BE"]["vs_baseline"] is None
    # DARL beats BE by 15 +- 5 pp per seed against the experts: the paired interval excludes 0,
    # although the unpaired per-method intervals overlap
    darl = c["seeds"]["experts"]["DARL"]
    assert darl["vs_baseline"]["ci95"][0] > 0
    be = c["seeds"]["experts"]["BE"]
    assert be["ci95"][1] > darl["ci95"][0]
    # MA's paired interval contains 0
    ma = c["seeds"]["experts"]["MA"]["vs_baseline"]["ci95"]
    assert ma[0] < 0 < ma[1]


def test_report_files(root):
    out = R.write_report(*root)
    md = (out / "seeds.md").read_text()
    assert "| experts | DARL | 3 | 20.0, 25.0, 30.0 | 25.0 [" in md
    assert "| lqr-experts@0.3 | MA | 3 |" in md
    assert "+15.0 [" in md  # DARL - BE vs the experts, in percentage points
    assert "Across training seeds" in (out / "report.md").read_text()
    res = json.loads((out / "results.json").read_text())
    assert res["seeds"]["experts"]["DARL"]["vs_baseline"]["mean"] == pytest.approx(0.15)


def test_darl_against_each_other_method_paired_by_seed(root):
    """The ordering question: DARL - MA per seed, its mean and t interval, in seeds.md and
    report.md; methods that did not run (SA, NSA) are left out."""
    c = T.collect(*root)
    md = T.method_pairs_markdown(c)
    d = np.subtract(SUCCESS[("experts", "DARL")], SUCCESS[("experts", "MA")]) / N
    ref = stats.t.interval(0.95, 2, loc=d.mean(), scale=stats.sem(d))
    row = next(r for r in md.splitlines() if r.startswith("| experts | DARL − MA |"))
    per = ", ".join(f"{100 * x:+.1f}" for x in d)
    assert f"| {per} | {100 * d.mean():+.1f} [{100 * ref[0]:+.1f}, {100 * ref[1]:+.1f}] |" in row
    assert "DARL − SA" not in md and "DARL − NSA" not in md
    assert "| lqr-experts@0.3 | DARL − MA |" in md
    out = R.write_report(*root)
    assert row in (out / "seeds.md").read_text() and row in (out / "report.md").read_text()
    assert T.method_pairs_markdown(c, others=("SA",)) == ""


def test_table1_says_how_episodes_ended(root):
    c = T.collect(*root)
    darl = c["methods"]["DARL"]
    assert darl["causes"] == {"goal": 150, "collision": 3, "timeout": 3 * N - 150 - 3}
    row = next(r for r in T.table1_markdown(c).splitlines() if r.startswith("| DARL |"))
    cells = [x.strip() for x in row.split("|")]
    assert cells[6] == f"{100 * 3 / (3 * N):.1f}" and cells[7] == f"{100 * 447 / 600:.1f}"
    assert cells[8] == "3.00"  # mean over the seeds' 2, 3, 4 m


def test_per_policy_mean_skips_missing_and_non_finite():
    rows = [
        {"step": 0, "eval/success_rate": 0.0},
        {"step": 1, "adversary_0/kl_mean": 1.0, "adversary_1/kl_mean": 3.0},
        {"step": 2, "adversary_0/kl_mean": None, "adversary_1/kl_mean": 2.0},
        {"step": 3, "adversary_0/kl_mean": float("inf"), "adversary_0/kl_to_1": 5.0},
    ]
    got = F._per_policy_mean(rows, "kl_mean", "kl")
    assert got == [{"step": 1, "kl": 2.0}, {"step": 2, "kl": 2.0}]


def test_paired_interval_is_clipped_to_possible_differences():
    """Two seeds with differences -0.9 and +0.9: the raw t interval (+-11.4) is clipped to
    [-1, 1], the range of a difference of two rates."""

    def res(seed, k):
        return _result("X", "experts", seed, k)

    collected = {
        "methods": {
            "BE": {"available": True, **T.pool([res(0, 190), res(1, 0)])},
            "DARL": {"available": True, **T.pool([res(0, 10), res(1, 180)])},
        }
    }
    row = T.seed_comparison(collected)["experts"]["DARL"]
    assert row["vs_baseline"]["mean"] == pytest.approx(0.0)
    assert row["vs_baseline"]["ci95"] == [-1.0, 1.0]
    assert T.pool([res(0, 190), res(1, 0)])["success"]["seed_ci95"] == [0.0, 1.0]
