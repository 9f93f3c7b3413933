"""The pages' data file from a reproduction root (darl.reproduce.datafile, `darl report ROOT
--pages`): a synthetic root of six methods, three seeds, the experts (with the kept score) and
two validation sets, no training; the entry's numbers against hand-computed ones, and the
README's and results page's blocks rewritten from it in a copy of the checkout."""

import json
import shutil
from pathlib import Path

import pytest

from darl.evaluate.stats import probability_of_improvement
from darl.reproduce import datafile as D
from darl.reproduce import pages
from darl.runfmt.config import load_config

REPO = Path(__file__).resolve().parent.parent
N = 100
SEEDS = (0, 1, 2)
SUCCESS = {  # success count of N per (adversaries, method) and seed
    "experts": {
        "EVADE": (0, 0, 0),
        "BE": (10, 30, 20),
        "SA": (15, 25, 20),
        "MA": (40, 35, 45),
        "DARL": (50, 55, 40),
        "NSA": (30, 45, 35),
    },
    "zero": {m: (90, 95, 92) for m in ("EVADE", "BE", "SA", "MA", "DARL", "NSA")},
    "lqr-experts,R=1000": {m: (70, 80, 75) for m in ("EVADE", "BE", "SA", "MA", "DARL", "NSA")},
}
STEADY = {"BE": (0.12, 0.28, 0.22), "SA": (0.2, 0.2, 0.2), "MA": (0.4, 0.4, 0.5)}
STEADY |= {"DARL": (0.5, 0.5, 0.45), "NSA": (0.33, 0.4, 0.35)}


def _result(method, spec, seed, k):
    out = {"episodes": N, "training_seed": seed, "method": method, "adversaries": spec}
    for o, c in (("failure", N - k - 5 if k <= N - 5 else 0), ("success", k)):
        out[o] = {"count": c, "rate": c / N}
    out["partial"] = {"count": N - k - out["failure"]["count"]}
    out["partial"]["rate"] = out["partial"]["count"] / N
    out["causes"] = {
        "goal": k,
        "collision": out["failure"]["count"],
        "timeout": N - k - out["failure"]["count"],
    }
    out["mean_length"] = 400.0
    if spec == "experts" and method in STEADY:
        out["steady"] = {"window": 5, "mean": STEADY[method][seed]}
    return out


def _root(tmp_path, methods=tuple(SUCCESS["experts"])):
    root = tmp_path / "root"
    jobs = []
    for spec, by_m in SUCCESS.items():
        for m in methods:
            for s, k in zip(SEEDS, by_m[m], strict=True):
                kind = "eval" if spec == "experts" else "sensitivity"
                out = f"seed{s}/{kind}/{spec}/{m}"
                inputs = {"method": m, "seed": s} | (
                    {} if kind == "eval" else {"adversaries": spec}
                )
                jobs.append(
                    {
                        "id": f"{kind}/{m}@{spec}/seed{s}",
                        "kind": kind,
                        "out": out,
                        "deps": [],
                        "inputs": inputs,
                    }
                )
                (root / out).mkdir(parents=True)
                (root / out / "result.json").write_text(json.dumps(_result(m, spec, s, k)))
                (root / out / "done.json").write_text("{}")
    if "DARL" in methods and "SA" in methods:  # cross-play: DARL's evader against SA's policy
        for s, k in zip(SEEDS, (60, 70, 80), strict=True):
            out = f"seed{s}/crossplay/DARL-vs-SA"
            inputs = {"seed": s, "evader_method": "DARL", "adversary_method": "SA"}
            jobs.append(
                {"id": f"crossplay/DARL-vs-SA/seed{s}", "kind": "crossplay", "out": out}
                | {"deps": [], "inputs": inputs}
            )
            x = _result("DARL", "SA/0", s, k)
            r = {"evader": "DARL", "adversary_method": "SA", "training_seed": s, "results": [x]}
            (root / out).mkdir(parents=True)
            (root / out / "result.json").write_text(json.dumps(r))
            (root / out / "done.json").write_text("{}")
    stage1 = {"id": "stage1/seed0", "kind": "stage1", "out": "seed0/stage1", "deps": []}
    (root / "seed0" / "stage1").mkdir(parents=True)
    (root / "seed0" / "stage1" / "config.json").write_text(load_config("smoke").to_json())
    (root / "seed0" / "stage1" / "done.json").write_text(
        json.dumps({"finished_utc": "2026-12-25T10:06:24+00:00"})
    )
    (root / "seed0" / "stage1" / "versions.json").write_text(json.dumps({"jax": "0.10.2"}))
    jobs.append(stage1 | {"inputs": {"seed": 0}})
    plan = {"preset": "quick", "seeds": 3, "methods": list(methods), "jobs": jobs}
    (root / "plan.json").write_text(json.dumps(plan))
    return root


def _checkout(tmp_path):
    repo = tmp_path / "repo"
    (repo / "docs" / "data").mkdir(parents=True)
    shutil.copyfile(REPO / "README.md", repo / "README.md")
    shutil.copyfile(REPO / "docs" / "results.md", repo / "docs" / "results.md")
    shutil.copyfile(
        REPO / "docs" / "data" / "results.json", repo / "docs" / "data" / "results.json"
    )
    return repo


def test_entry_holds_every_seed_the_kept_score_and_the_pairs(tmp_path):
    e = D.table1_entry(_root(tmp_path))
    assert e["preset"] == "quick" and e["seeds"] == [0, 1, 2]
    assert e["world"] == "12 s world"  # the Stage I config's step: 4 substeps of 3 s
    cp = e["crossplay"]
    assert cp["columns"] == ["experts", "SA/0"] and "DARL" in cp["rows"]
    darl = cp["rows"].index("DARL")
    assert cp["success"][darl] == [round(100 * 145 / 300, 1), 70.0]  # pooled over the seeds
    assert cp["episodes"][darl] == [300, 300]
    assert cp["success"][cp["rows"].index("BE")][1] is None  # no such job
    darl, be = e["methods"]["DARL"], e["methods"]["BE"]
    assert darl["experts"]["success"] == [50.0, 55.0, 40.0]
    assert darl["experts"]["steady"] == [50.0, 50.0, 45.0] and darl["steady_window"] == 5
    assert "steady" not in e["methods"]["EVADE"]["experts"]
    assert darl["pooled"]["success"] == round(100 * 145 / 300, 1)
    assert darl["zero_success"] == [90.0, 95.0, 92.0] and darl["lqr_experts_R1000_success"] == [
        70.0,
        80.0,
        75.0,
    ]
    assert "experts_strong_success" not in darl  # no such jobs in this root
    d = e["paired_minus_BE_experts_pp"]["DARL"]
    assert d["per_seed"] == [40.0, 25.0, 20.0] and d["mean"] == pytest.approx(28.3, abs=0.05)
    assert 20.0 <= d["ci95"][0] <= d["mean"] <= d["ci95"][1] <= 40.0  # inside the seeds' range
    assert d["p_improvement"] == 1.0
    p = e["paired_stage2_experts_pp"]["DARL-MA"]
    assert p["per_seed"] == [10.0, 20.0, -5.0]
    a = {str(s): v / N for s, v in zip(SEEDS, SUCCESS["experts"]["DARL"], strict=True)}
    b = {str(s): v / N for s, v in zip(SEEDS, SUCCESS["experts"]["MA"], strict=True)}
    assert p["p_improvement"] == round(
        probability_of_improvement(list(a.values()), list(b.values())), 3
    )
    assert set(e["paired_stage2_experts_pp"]) == {f"{x}-{y}" for x, y in pages.PAIRS}
    assert e["paired_minus_BE_steady_pp"]["DARL"]["per_seed"] == [38.0, 22.0, 23.0]
    assert e["paired_minus_BE_zero_pp"]["DARL"]["per_seed"] == [0.0, 0.0, 0.0]
    assert be["experts"]["timeout"] == [5.0, 5.0, 5.0] and be["pooled"]["collision"] == 75.0


def test_pages_command_rewrites_the_data_and_both_pages(tmp_path, capsys):
    from darl import cli

    root, repo = _root(tmp_path), _checkout(tmp_path)
    assert (
        cli.main(
            ["report", str(root), "--pages", "--repo", str(repo), "--command", "darl reproduce X"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "README.md: rewritten" in out and "results.md: rewritten" in out
    assert "table1.png: drawn" in out
    png = (repo / D.FIGURE).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    data = json.loads((repo / "docs" / "data" / "results.json").read_text())
    assert data["table1"]["command"] == "darl reproduce X" and data["table1"]["seeds"] == [0, 1, 2]
    readme = (repo / "README.md").read_text()
    assert pages.readme_block(readme) == pages.readme_table1(data)
    assert "kept score (mean of the last 5 snapshots)" in readme
    assert "| DARL | 48.5 | 48.3 [" in readme  # mean of 50, 55, 40
    assert pages.page_blocks(readme) == ["TABLE1", "CLAIM", "FINDINGS", "NOTE"]
    for name in pages.page_blocks(readme):
        assert pages.block(readme, name) == pages.BLOCKS[name](data), name
    # the shipped data file's rule was played in the 15 s world: no row beside a 12 s table
    assert "`sensed-reactive` rule" not in pages.readme_block(readme)
    ruled = data | {"rule_evaders": {"12 s world": {"sensed-reactive": {"experts": 35.8}}}}
    assert "| `sensed-reactive` rule (not in the paper) | — | 35.8 (one rule) |" in (
        pages.readme_table1(ruled)
    )
    words = " ".join(readme.split())  # the sentences are wrapped
    assert "Measured at `quick` over 3 training seeds in the 12 s world" in words
    assert "DARL is above its BE on 3 of 3 seeds" in words  # 50-10, 55-30, 40-20
    assert "the 12 Stage II runs keep 100–100% of their BE's success" in words  # all 90/95/92
    assert "**The kept score** (each run's mean over its last 5 snapshots) orders" in words
    note = " ".join(pages.block(readme, "NOTE").split())
    assert "`darl reproduce X`, trained and tested in the 12 s world" in note
    assert "mean of the 3 training seeds' rates" in note and "under-covers" in note
    assert "The kept score is each run's mean success over the last 5 actor snapshots" in note
    assert "paper's evader learner" not in note  # the shipped data file's is the 15 s world's
    assert "paper's evader learner" not in pages.readme_block(readme)
    results = (repo / "docs" / "results.md").read_text()
    assert pages.page_blocks(results) == [
        "TABLE1",
        "SEEDS",
        "PAIRS",
        "BEYOND",
        "CROSSPLAY",
        "SETUP",
        "FINDINGS",
    ]
    for name in pages.page_blocks(results):
        assert pages.block(results, name) == pages.BLOCKS[name](data), name
    setup = pages.block(results, "SETUP")
    assert "| training seeds | 0, 1, 2 |" in setup and "| world | the 12 s world: " in setup
    assert data["table1"]["jobs_run"] == {"finished_utc": ["2026-12-25"] * 2, "jax": ["0.10.2"]}
    assert "finished 2026-12-25, on" in setup and "JAX 0.10.2." in setup
    assert "the code of a commit not recorded" in setup  # a root does not hold its commit
    found = " ".join(pages.block(results, "FINDINGS").split())
    ordered = found.split("**Ordered at 3 training seeds**", 1)[1].split("**Not ordered**")[0]
    unordered = found.split("**Not ordered**", 1)[1].split("- **")[0]
    assert "DARL > BE (DARL − BE +28.3 [" in ordered and "MA > BE" in ordered  # every seed above
    assert "DARL − MA +8.3 [−5.0, +20.0] (possibly +20.0)" in unordered
    assert "DARL > MA" not in ordered and "NSA − MA" in unordered
    crossplay = pages.block(results, "CROSSPLAY")
    assert "| evader \\ adversaries | `experts` | `SA/0` |" in crossplay
    assert "| DARL | 48.3 | 70.0 |" in crossplay and "| BE | 20.0 | — |" in crossplay
    # a second run changes nothing
    assert D.write_pages(root, repo) == [
        f"{repo / 'docs' / 'data' / 'results.json'}: table1 already up to date",
        f"{repo / D.FIGURE}: already up to date",
        f"{repo / 'README.md'}: already up to date",
        f"{repo / 'docs' / 'results.md'}: already up to date",
    ]


def test_a_partial_root_is_refused_for_the_pages_but_kept_under_another_key(tmp_path, capsys):
    from darl import cli

    root, repo = _root(tmp_path, methods=("BE", "DARL")), _checkout(tmp_path)
    before = (repo / "README.md").read_text()
    assert cli.main(["report", str(root), "--pages", "--repo", str(repo)]) == 2
    assert "missing EVADE, SA, MA, NSA" in capsys.readouterr().err
    assert (repo / "README.md").read_text() == before
    assert cli.main(["report", str(root), "--pages", "--repo", str(repo), "--key", "part"]) == 0
    data = json.loads((repo / "docs" / "data" / "results.json").read_text())
    assert set(data["part"]["methods"]) == {"BE", "DARL"}
    assert (repo / "README.md").read_text() == before
