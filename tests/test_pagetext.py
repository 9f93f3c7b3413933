"""The README's sentences with numbers (darl.reproduce.pagetext) on a small hand-made data
file: the claim orders by mean and names only separated pairs, the findings name every run
below the acceptance line and say how the evaders fail, and no wrapped line starts a
Markdown quote."""

from darl.reproduce import pagetext as T

PAPER = {"EVADE": 0, "BE": 7.32, "SA": 26, "MA": 36.5, "DARL": 48.5, "NSA": 40}


def _data(zero_sa=(90.0, 91.0, 92.0), collision=40.0, timeout=5.0):
    success = {
        "EVADE": (0.0, 0.0, 0.0),
        "BE": (10.0, 20.0, 30.0),
        "SA": (12.0, 18.0, 33.0),
        "MA": (40.0, 50.0, 60.0),
        "DARL": (41.0, 52.0, 58.0),
        "NSA": (20.0, 30.0, 45.0),
    }
    methods = {}
    for m, s in success.items():
        methods[m] = {
            "experts": {"success": list(s)},
            "pooled": {"collision": collision, "timeout": timeout},
            "zero_success": list(zero_sa) if m == "SA" else [100.0, 100.0, 100.0],
        }
    return {
        "paper_table1": {m: {"success": v} for m, v in PAPER.items()},
        "table1": {
            "preset": "quick",
            "seeds": [0, 1, 2],
            "world": "12 s world",
            "methods": methods,
        },
    }


def _words(text):
    return " ".join(text.split())


def test_the_claim_orders_by_mean_and_names_the_separated_pairs():
    text = T.claim(_data())
    words = _words(text)
    assert "DARL 48.5% > NSA 40 > MA 36.5 > SA 26 > BE 7.32 > EVADE 0." in words
    assert "by mean: DARL 50.3% > MA 50.0 > NSA 31.7 > SA 21.0 > BE 20.0 > EVADE 0.0." in words
    # every seed of MA and DARL is above BE: separated; DARL − MA (+1, +2, −2) is not
    assert "The seeds separate" in words and "MA > BE" in words and "DARL > BE" in words
    assert "DARL > MA" not in words and "MA > DARL" not in words
    assert all(len(line) <= T.WIDTH for line in text.splitlines())
    assert not any(line.lstrip().startswith(">") for line in text.splitlines())


def test_findings_name_every_run_below_the_acceptance_line():
    words = _words(T.findings(_data(zero_sa=(95.0, 80.0, 89.0))))
    assert "the 12 Stage II runs keep 80–100% of their BE's success" in words
    below = "10 of 12 keep at least 90% (the acceptance line); below it: SA seed 1 (80%)"
    assert below + ", SA seed 2 (89%)" in words
    assert "DARL +30.3 [" in words and "(the paper +41.2)" in words
    assert "DARL is above its BE on 3 of 3 seeds" in words
    assert "kept score" not in words  # no snapshots' score in this file


def test_findings_say_how_the_evaders_fail():
    assert "mostly by collision, not by waiting" in T.findings(_data())
    assert "mostly by time-out" in T.findings(_data(collision=3.0, timeout=30.0))
    both = T.findings(_data(collision=10.0, timeout=10.0))
    assert "by collision and by time-out." in _words(both)
    ok = _words(T.findings(_data()))
    assert "every one keeps at least 90% (the acceptance line)" in ok
