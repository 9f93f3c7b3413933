"""Why a Stage II evader wins or stalls: per method and training seed.

For each Stage II run, from its ``metrics.jsonl`` and the reproduction's evaluations:

- **handover balance**: the evader's (BE's) win rate against the frozen adversary policies when
  the evader starts learning (``handover/win_rate``, measured by the run at the switch; runs
  from before that measurement: the training success rate of the last adversary-phase chunk);
- **stall**: the share of the evader phase's training episodes that end in a time-out, and
  its training success there;
- **forgetting**: the evader's test success against adversaries that never thrust (``zero``),
  beside its own seed's BE (the ratio: how much of BE's goal-seeking it kept);
- the test success against the experts (Table 1), with its 95% Wilson interval.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from darl.evaluate.stats import wilson_interval
from darl.files import read_json, read_jsonl
from darl.viz.figures import job_done, plan_jobs


def run_diagnostics(run_dir: str | Path) -> dict[str, Any]:
    """The training-side diagnostics of one Stage II run directory (see the module docstring):
    ``handover_win_rate``, ``handover_source`` (``"measured"`` / ``"last adversary chunk"`` /
    ``None``), ``t_switch`` (env steps), ``evader_phase_timeout_share``,
    ``evader_phase_success`` (episode-weighted over the evader phase's chunks; ``None`` when
    the run has no evader-phase chunk)."""
    rows = read_jsonl(Path(run_dir) / "metrics.jsonl")
    out: dict[str, Any] = {"handover_win_rate": None, "handover_source": None, "t_switch": None}
    measured = [r for r in rows if "handover/win_rate" in r]
    if measured:
        out["handover_win_rate"] = float(measured[-1]["handover/win_rate"])
        out["handover_source"] = "measured"
        out["t_switch"] = int(measured[-1].get("handover/t_switch", measured[-1]["step"]))
    adv = [r for r in rows if r.get("train/phase_evader") == 0.0 and "train/success_rate" in r]
    if out["handover_win_rate"] is None and adv:
        out["handover_win_rate"] = float(adv[-1]["train/success_rate"])
        out["handover_source"] = "last adversary chunk"
        out["t_switch"] = int(adv[-1]["step"])
    ev = [r for r in rows if r.get("train/phase_evader") == 1.0 and r.get("train/episodes")]
    n = sum(r["train/episodes"] for r in ev)
    for key, tag in (
        ("evader_phase_timeout_share", "train/timeout_rate"),
        ("evader_phase_success", "train/success_rate"),
    ):
        out[key] = sum(r.get(tag, 0.0) * r["train/episodes"] for r in ev) / n if n else None
    return out


def _results(root: Path, plan: dict, kind: str, adversaries: str | None = None) -> dict:
    """``{(method, training seed): result.json}`` of the finished jobs of ``kind``."""
    out = {}
    for j in plan_jobs(plan, kind):
        inp = j["inputs"]
        if adversaries is not None and inp.get("adversaries") != adversaries:
            continue
        if job_done(root, j):
            r = read_json(root / j["out"] / "result.json")
            if r is not None:
                out[(inp["method"], int(inp["seed"]))] = r
    return out


def _success(r: dict | None) -> dict | None:
    if r is None:
        return None
    k, n = int(r["success"]["count"]), int(r["episodes"])
    return {"rate": k / n, "ci95": list(wilson_interval(k, n)), "count": k, "episodes": n}


def collect_diagnostics(root: str | Path, plan: dict) -> list[dict]:
    """One row per finished Stage II job of the reproduction in ``root``: ``method``, ``seed``,
    :func:`run_diagnostics`, ``test_success`` and ``zero_success`` (``{rate, ci95, count,
    episodes}`` or ``None``), ``be_zero_success`` (BE of the same seed against ``zero``) and
    ``zero_kept`` (the ratio of the two)."""
    root = Path(root)
    tests = _results(root, plan, "eval")
    zero = _results(root, plan, "sensitivity", adversaries="zero")
    rows = []
    for j in plan_jobs(plan, "stage2"):
        if not job_done(root, j):
            continue
        m, s = j["inputs"]["method"], int(j["inputs"]["seed"])
        row: dict[str, Any] = {"method": m, "seed": s, **run_diagnostics(root / j["out"])}
        row["test_success"] = _success(tests.get((m, s)))
        row["zero_success"] = _success(zero.get((m, s)))
        be = _success(zero.get(("BE", s)))
        row["be_zero_success"] = be
        z = row["zero_success"]
        row["zero_kept"] = z["rate"] / be["rate"] if z and be and be["rate"] > 0 else None
        rows.append(row)
    return rows


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def _rate(v: dict | None) -> str:
    if v is None:
        return "—"
    lo, hi = v["ci95"]
    return f"{100 * v['rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def diagnostics_markdown(rows: list[dict]) -> str:
    """The diagnostics table (percentages; intervals: 95% Wilson over the test episodes)."""
    if not rows:
        return "(no finished Stage II run)\n"
    lines = [
        "| method | seed | handover win rate % | switch (env steps) | evader-phase time-outs % "
        "| evader-phase training success % | test success vs experts % | vs zero % "
        "| BE vs zero % | kept of BE's zero success % |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        src = " (last adversary chunk)" if r["handover_source"] == "last adversary chunk" else ""
        lines.append(
            f"| {r['method']} | {r['seed']} | {_pct(r['handover_win_rate'])}{src} "
            f"| {r['t_switch'] if r['t_switch'] is not None else '—'} "
            f"| {_pct(r['evader_phase_timeout_share'])} | {_pct(r['evader_phase_success'])} "
            f"| {_rate(r['test_success'])} | {_rate(r['zero_success'])} "
            f"| {_rate(r['be_zero_success'])} | {_pct(r['zero_kept'])} |"
        )
    return "\n".join(lines) + "\n"
