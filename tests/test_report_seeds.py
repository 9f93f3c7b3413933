"""The report across training seeds: per-seed rates, percentile bootstrap (and t) intervals,
differences paired by seed with P(X > Y), the pair table and the per-seed figure, from job
outputs on disk (a synthetic reproduction root: three seeds, three methods, the experts and
one slower variant; no training) and from pooled synthetic results (ten seeds, six methods)."""

import json

import numpy as np
import pytest
from scipy import stats

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import bootstrap_interval, probability_of_improvement
from darl.reproduce import pairs as P
from darl.reproduce import report as R
from darl.reproduce import tables as T
from darl.viz import figures as F
from darl.viz import figures as V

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


def test_pool_per_seed_bootstrap_and_t_interval(root):
    c = T.collect(*root)
    darl = c["methods"]["DARL"]["success"]
    rates = [k / N for k in SUCCESS[("experts", "DARL")]]
    assert darl["per_seed"] == pytest.approx({"0": rates[0], "1": rates[1], "2": rates[2]})
    assert darl["rate"] == pytest.approx(sum(SUCCESS[("experts", "DARL")]) / (3 * N))
    assert darl["seed_std"] == pytest.approx(np.std(rates, ddof=1))
    ref = stats.t.interval(0.95, 2, loc=np.mean(rates), scale=stats.sem(rates))
    assert darl["seed_t_ci95"] == pytest.approx([max(0, ref[0]), min(1, ref[1])])
    assert darl["seed_ci95"] == pytest.approx(list(bootstrap_interval(rates)))
    assert min(rates) <= darl["seed_ci95"][0] <= darl["seed_mean"] <= darl["seed_ci95"][1]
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
            assert row["vs_baseline"]["t_ci95"] == pytest.approx(list(ref))
            assert row["vs_baseline"]["ci95"] == pytest.approx(list(bootstrap_interval(d)))
            x = np.array(SUCCESS[(spec, m)]) / N
            y = np.array(SUCCESS[(spec, "BE")]) / N
            assert row["vs_baseline"]["p_improvement"] == pytest.approx(
                probability_of_improvement(x, y)
            )
        assert c["seeds"][spec]["BE"]["vs_baseline"] is None
    # DARL beats BE by 15 +- 5 pp per seed against the experts: the paired interval excludes 0,
    # although the unpaired per-method t intervals overlap; every DARL seed beats every BE seed
    darl = c["seeds"]["experts"]["DARL"]
    assert darl["vs_baseline"]["ci95"][0] > 0 and darl["vs_baseline"]["t_ci95"][0] > 0
    be = c["seeds"]["experts"]["BE"]
    assert be["t_ci95"][1] > darl["t_ci95"][0]
    assert darl["vs_baseline"]["p_improvement"] == 1.0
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
    """The ordering question: DARL - MA per seed, its mean with the bootstrap and t intervals
    and P(DARL > MA), in seeds.md and report.md; methods that did not run (SA, NSA) are left
    out."""
    c = T.collect(*root)
    md = T.method_pairs_markdown(c)
    x = np.array(SUCCESS[("experts", "DARL")]) / N
    y = np.array(SUCCESS[("experts", "MA")]) / N
    d = x - y
    ref = stats.t.interval(0.95, 2, loc=d.mean(), scale=stats.sem(d))
    lo, hi = bootstrap_interval(d)
    row = next(r for r in md.splitlines() if r.startswith("| experts | DARL − MA |"))
    per = ", ".join(f"{100 * v:+.1f}" for v in d)
    assert (
        f"| 3 | {per} | {100 * d.mean():+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] "
        f"| [{100 * ref[0]:+.1f}, {100 * ref[1]:+.1f}] | {probability_of_improvement(x, y):.2f}"
    ) in row
    assert "DARL − SA" not in md and "DARL − NSA" not in md
    assert "| lqr-experts@0.3 | DARL − MA |" in md
    assert "95% percentile bootstrap over seeds, B = 10000" in md.splitlines()[0]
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
    lo, hi = bootstrap_interval([0.2, 0.25, 0.3])
    assert cells[9] == f"25.0 [{100 * lo:.1f}, {100 * hi:.1f}]"  # success over seeds
    assert "percentile bootstrap over seeds, B = 10000" in T.table1_markdown(c).splitlines()[0]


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
    [-1, 1], the range of a difference of two rates; the bootstrap interval stays inside the
    range of the differences without clipping."""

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
    assert row["vs_baseline"]["t_ci95"] == [-1.0, 1.0]
    assert row["vs_baseline"]["ci95"] == pytest.approx([-0.9, 0.9])
    assert T.pool([res(0, 190), res(1, 0)])["success"]["seed_t_ci95"] == [0.0, 1.0]
    assert T.pool([res(0, 190), res(1, 0)])["success"]["seed_ci95"] == pytest.approx([0.0, 0.95])


# ---------------------------------------------------------------------------------------
# ten seeds, six methods (pooled synthetic results)

TEN = tuple(range(10))
METHODS = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")


def _ten_seeds(rng_seed=0, n=100):
    """Pooled results of ten seeds per method: EVADE never succeeds; DARL is BE + 40 pp per
    seed (always ahead); NSA is MA plus a noise of mean 0 (+-3 pp, half the seeds each
    way); SA sits near 0 and 100."""
    rng = np.random.default_rng(rng_seed)
    be = rng.integers(0, 20, size=10)
    ma = be + 10 + rng.integers(-5, 6, size=10)
    ks = {
        "EVADE": np.zeros(10, int),
        "BE": be,
        "SA": np.array([0, 100, 0, 100, 0, 100, 0, 100, 0, 3]),
        "MA": ma,
        "DARL": be + 40,
        "NSA": ma + rng.permutation(np.array([3, -3] * 5)),
    }
    methods = {}
    for m in METHODS:
        res = [_result(m, "experts", s, 0) for s in TEN]
        for r, k in zip(res, ks[m], strict=True):
            r["episodes"] = n
            fail = n - int(k)
            for o, c in (("failure", fail), ("partial", 0), ("success", int(k))):
                r[o] = {"count": c, "rate": c / n}
        e = {"available": True, **T.pool(res)}
        e["paper"] = {"failure_pct": PAPER_TABLE1[m][0], "success_pct": PAPER_TABLE1[m][1]}
        methods[m] = e
    return {"methods": methods, "sensitivity": {}}, {m: ks[m] / n for m in METHODS}


def test_ten_seed_intervals_stay_inside_what_is_possible():
    c, rates = _ten_seeds()
    for m in METHODS:
        s = c["methods"][m]["success"]
        lo, hi = s["seed_ci95"]
        assert 0.0 <= lo <= s["seed_mean"] <= hi <= 1.0
        assert s["seed_mean"] == pytest.approx(rates[m].mean())
    # SA (0 / 100 alternating): the t interval is clipped, the bootstrap one needs no clipping
    sa = c["methods"]["SA"]["success"]
    assert 0.0 < sa["seed_ci95"][0] and sa["seed_ci95"][1] < 1.0
    comp = P.pair_comparison(c)["experts"]
    assert list(comp) == [f"{x} − {y}" for x, y in P.PAIRS]
    for name, r in comp.items():
        assert r["keys"] == [str(s) for s in TEN]
        d = rates[r["x"]] - rates[r["y"]]
        assert [r["differences"][k] for k in r["keys"]] == pytest.approx(d)
        assert -1.0 <= r["ci95"][0] <= r["mean"] <= r["ci95"][1] <= 1.0, name
        assert r["p_improvement"] == pytest.approx(
            stats.mannwhitneyu(rates[r["x"]], rates[r["y"]]).statistic / 100
        )
        assert 0.0 <= r["p_improvement_ci95"][0] <= r["p_improvement_ci95"][1] <= 1.0
    assert comp["DARL − BE"]["p_improvement"] > 0.9 and comp["DARL − BE"]["ci95"][0] > 0
    assert comp["DARL − MA"]["ci95"][0] > 0  # DARL is 30 +- 5 pp above MA on every seed
    # deterministic: the same data give the same table
    assert P.pairs_markdown(c) == P.pairs_markdown(_ten_seeds()[0])


def test_pairs_markdown_rows_and_the_largest_possible_difference():
    c, rates = _ten_seeds()
    md = P.pairs_markdown(c)
    head = md.splitlines()[0]
    assert "mean (pp) [95% percentile bootstrap over seeds, B = 10000]" in head
    assert "P(X > Y)" in head and "largest difference possible (pp)" in head
    rows = {r.split("|")[2].strip(): r for r in md.splitlines()[2:]}
    assert list(rows) == [f"{x} − {y}" for x, y in P.PAIRS]
    comp = P.pair_comparison(c)["experts"]
    for name, r in comp.items():
        cells = [x.strip() for x in rows[name].split("|")]
        lo, hi = r["ci95"]
        assert cells[3] == "10"
        assert cells[5] == f"{100 * r['mean']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
        assert cells[7].startswith(f"{r['p_improvement']:.2f} [")
        if lo > 0 or hi < 0:
            assert cells[8] == "—"
        else:  # not separated: the end farthest from 0
            far = hi if abs(hi) >= abs(lo) else lo
            assert cells[8] == f"{100 * far:+.1f}"
            assert f"{100 * far:+.1f} pp" in P.pair_statement(name, r)
            assert "not separated" in P.pair_statement(name, r)
    # NSA and MA differ by noise only: not separated
    nsa = comp["NSA − MA"]
    assert nsa["ci95"][0] < 0 < nsa["ci95"][1]
    assert "separated from 0 (above" in P.pair_statement("DARL − BE", comp["DARL − BE"])
    # the seeds table reports the bootstrap interval and P(method > BE)
    seeds = T.seeds_markdown(c)
    assert "mean % [95% percentile bootstrap over seeds, B = 10000]" in seeds.splitlines()[0]
    darl = next(r for r in seeds.splitlines() if r.startswith("| experts | DARL | 10 |"))
    assert darl.rstrip(" |").endswith("1.00")


def test_seeds_png_writes_a_png(tmp_path):
    c, _ = _ten_seeds()
    path = tmp_path / "fig" / "seeds.png"
    assert V.seeds_png(c, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    assert not list(path.parent.glob(".*.tmp"))
    # two seeds, the paper's values passed in, a method with no paper value
    small = {"methods": {m: c["methods"][m] for m in ("BE", "DARL")}}
    assert V.seeds_png(small, tmp_path / "small.png", paper={"DARL": (29.0, 48.5)})
    assert (tmp_path / "small.png").stat().st_size > 0
    assert not V.seeds_png({"methods": {"BE": {"available": False}}}, tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()


def test_report_writes_the_seed_figure_and_pair_table(root):
    out = R.write_report(*root)
    assert (out / "seeds.png").read_bytes()[:4] == b"\x89PNG"
    seeds_md = (out / "seeds.md").read_text()
    report_md = (out / "report.md").read_text()
    for md in (seeds_md, report_md):
        assert "(seeds.png)" in md
        assert "| experts | DARL − BE | 3 |" in md and "| experts | MA − BE | 3 |" in md
        assert "| experts | DARL − MA | 3 |" in md
        assert "95% percentile bootstrap over seeds, B = 10000" in md
    res = json.loads((out / "results.json").read_text())
    vs = res["seeds"]["experts"]["DARL"]["vs_baseline"]
    assert vs["ci95_kind"] == "95% percentile bootstrap over seeds, B = 10000"
    assert vs["t_ci95"] is not None and vs["p_improvement"] == 1.0
