"""Stage II diagnostics of the report on hand-made run files (no training)."""

import json

import pytest

from darl.reproduce.diagnostics import collect_diagnostics, diagnostics_markdown, run_diagnostics
from darl.viz.figures import handover_png


def _write(path, rows):
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")


ROWS = [
    {"step": 0, "eval/success_rate": 0.5},
    {"step": 100, "train/phase_evader": 0.0, "train/episodes": 10, "train/success_rate": 0.8},
    {"step": 200, "train/phase_evader": 0.0, "train/episodes": 10, "train/success_rate": 0.3},
    {
        "step": 300,
        "train/phase_evader": 1.0,
        "train/episodes": 10,
        "train/success_rate": 0.1,
        "train/timeout_rate": 0.9,
    },
    {
        "step": 400,
        "train/phase_evader": 1.0,
        "train/episodes": 30,
        "train/success_rate": 0.5,
        "train/timeout_rate": 0.1,
    },
]


def test_run_diagnostics_measured_and_fallback(tmp_path):
    _write(tmp_path / "old", ROWS)
    d = run_diagnostics(tmp_path / "old")
    assert d["handover_source"] == "last adversary chunk"
    assert d["handover_win_rate"] == pytest.approx(0.3) and d["t_switch"] == 200
    assert d["evader_phase_timeout_share"] == pytest.approx((0.9 * 10 + 0.1 * 30) / 40)
    assert d["evader_phase_success"] == pytest.approx((0.1 * 10 + 0.5 * 30) / 40)
    rows = ROWS[:3] + [{"step": 200, "handover/win_rate": 0.42, "handover/t_switch": 200}]
    _write(tmp_path / "new", rows)
    d = run_diagnostics(tmp_path / "new")
    assert d["handover_source"] == "measured" and d["handover_win_rate"] == pytest.approx(0.42)
    assert d["evader_phase_timeout_share"] is None  # no evader-phase chunk
    _write(tmp_path / "empty", [])
    assert run_diagnostics(tmp_path / "empty")["handover_win_rate"] is None


def _result(path, success, episodes):
    path.mkdir(parents=True, exist_ok=True)
    (path / "result.json").write_text(
        json.dumps(
            {"episodes": episodes, "success": {"count": success, "rate": success / episodes}}
        )
    )
    (path / "done.json").write_text("{}")


def test_collect_diagnostics_pairs_each_run_with_its_evaluations(tmp_path):
    _write(tmp_path / "seed0/stage2_darl", ROWS)
    (tmp_path / "seed0/stage2_darl/done.json").write_text("{}")
    _result(tmp_path / "eval/DARL/seed0", 30, 100)
    _result(tmp_path / "sens/DARL-zero/seed0", 60, 100)
    _result(tmp_path / "sens/BE-zero/seed0", 80, 100)
    plan = {
        "jobs": [
            {
                "id": "s2",
                "kind": "stage2",
                "out": "seed0/stage2_darl",
                "inputs": {"method": "DARL", "seed": 0},
            },
            {
                "id": "s2b",
                "kind": "stage2",
                "out": "seed1/stage2_darl",  # not done
                "inputs": {"method": "DARL", "seed": 1},
            },
            {
                "id": "e",
                "kind": "eval",
                "out": "eval/DARL/seed0",
                "inputs": {"method": "DARL", "seed": 0},
            },
            {
                "id": "z",
                "kind": "sensitivity",
                "out": "sens/DARL-zero/seed0",
                "inputs": {"method": "DARL", "seed": 0, "adversaries": "zero"},
            },
            {
                "id": "zb",
                "kind": "sensitivity",
                "out": "sens/BE-zero/seed0",
                "inputs": {"method": "BE", "seed": 0, "adversaries": "zero"},
            },
        ]
    }
    rows = collect_diagnostics(tmp_path, plan)
    assert len(rows) == 1
    r = rows[0]
    assert (r["method"], r["seed"]) == ("DARL", 0)
    assert r["test_success"]["rate"] == pytest.approx(0.3)
    lo, hi = r["test_success"]["ci95"]
    assert lo < 0.3 < hi
    assert r["zero_success"]["rate"] == pytest.approx(0.6)
    assert r["be_zero_success"]["rate"] == pytest.approx(0.8)
    assert r["zero_kept"] == pytest.approx(0.75)
    md = diagnostics_markdown(rows)
    assert "| DARL | 0 | 30.0 (last adversary chunk) | 200 |" in md and "| 75.0 |" in md
    assert handover_png(rows, tmp_path / "h.png") and (tmp_path / "h.png").stat().st_size > 0
    assert not handover_png([], tmp_path / "none.png") and not (tmp_path / "none.png").exists()
    assert diagnostics_markdown([]).startswith("(no finished")
