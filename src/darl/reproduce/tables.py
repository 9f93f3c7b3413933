"""The reproduction's numbers: pooling the job results and the Markdown tables of the report.

:func:`collect` reads the finished evaluation, cross-play and sensitivity jobs of a reproduction
root (:mod:`darl.reproduce.runner`) and pools them per method across training seeds
(:func:`pool`: 95% Wilson intervals on the pooled episodes, percentile bootstrap intervals
across seeds); :func:`seed_comparison` pairs each method with BE seed by seed. The
``*_markdown`` functions turn the collected dict into the report's tables: Table 1 beside the
paper's (docs/spec.md §5), the sensitivity to the experts' strength, the across-seed table and
the cross-play table; the table of method pairs is :func:`darl.reproduce.pairs.pairs_markdown`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import (
    BOOTSTRAP_LABEL,
    bootstrap_interval,
    key_order,
    paired_differences,
    t_interval,
    wilson_interval,
)
from darl.files import read_json
from darl.reproduce.pairs import adversary_sets, ci_pct, pairs_markdown, pp
from darl.viz.figures import OUTCOMES, job_done, plan_jobs


def pool(results: list[dict]) -> dict:
    """Pool test-protocol results (one per training seed).

    ``causes``: how the episodes ended, summed (``{"goal", "collision", "timeout", ...:
    count}``, from the results' ``causes``; empty if they have none). Per outcome: the
    summed ``count``, the pooled ``rate`` and its 95% Wilson interval
    ``ci95`` over all episodes (episode noise only), and across the seeds: ``per_seed``
    (``{seed: rate}``), ``seed_mean``, ``seed_std`` (sample standard deviation, ddof 1),
    ``seed_ci95``, the 95% percentile bootstrap interval of the mean over seeds
    (:func:`~darl.evaluate.stats.bootstrap_interval`: B = 10000, fixed RNG seed, inside
    [0, 1]), which also covers the training variance between seeds, and ``seed_t_ci95``, the
    Student-t 95% interval (:func:`~darl.evaluate.stats.t_interval`, clipped to [0, 1]; the
    earlier interval, kept for continuity); ``seed_std`` and both intervals are ``None`` below
    two seeds.
    """
    n = sum(r["episodes"] for r in results)
    seeds = [r.get("training_seed") for r in results]
    out: dict[str, Any] = {"episodes": n, "seeds": seeds}
    causes: dict[str, int] = {}
    for r in results:
        for c, v in (r.get("causes") or {}).items():
            causes[c] = causes.get(c, 0) + int(v)
    out["causes"] = causes
    for o in OUTCOMES:
        k = sum(r[o]["count"] for r in results)
        lo, hi = wilson_interval(k, n) if n else (0.0, 1.0)
        per_seed = [float(r[o]["rate"]) for r in results]
        ci = bootstrap_interval(per_seed) if per_seed else None
        tci = t_interval(per_seed)
        out[o] = {
            "rate": k / n if n else float("nan"),
            "ci95": [lo, hi],
            "count": k,
            "per_seed": {str(s): v for s, v in zip(seeds, per_seed, strict=True)},
            "seed_mean": float(np.mean(per_seed)) if per_seed else None,
            "seed_std": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None,
            "seed_ci95": list(ci) if ci is not None else None,
            "seed_t_ci95": [max(0.0, tci[0]), min(1.0, tci[1])] if tci is not None else None,
        }
    return out


def pool_steady(results: list[dict]) -> dict:
    """The kept score (``result["steady"]``, :func:`darl.evaluate.steady.mean_last`) across
    training seeds: ``window``, ``per_seed`` (``{seed: mean success of the last snapshots}``),
    ``seed_mean`` and ``seed_ci95`` (percentile bootstrap over seeds, as :func:`pool`'s;
    ``None`` below two seeds)."""
    per = {str(r.get("training_seed")): float(r["steady"]["mean"]) for r in results}
    vals = list(per.values())
    ci = bootstrap_interval(vals)
    return {
        "window": results[0]["steady"]["window"],
        "per_seed": per,
        "seed_mean": float(np.mean(vals)),
        "seed_ci95": list(ci) if ci is not None else None,
    }


def seed_comparison(collected: dict, baseline: str = "BE") -> dict:
    """Each method's success rate across training seeds, and its difference from
    ``baseline`` paired by seed, against the experts and every slower variant.

    Seed ``s`` of every learned method starts from the same Stage I evader (seed ``s``'s BE)
    and meets the same evaluation episodes, so the per-seed difference removes the Stage I
    variance and the episode draw (:func:`~darl.evaluate.stats.paired_differences`: its mean
    with the 95% percentile bootstrap interval over the seeds ``ci95``, the Student-t
    ``t_ci95`` clipped to [-1, 1], P(method > baseline) ``p_improvement``; intervals ``None``
    below two seeds). Returns ``{adversaries: {method: {"seeds", "success_per_seed", "mean",
    "ci95", "t_ci95", "vs_baseline"}}}`` with ``adversaries`` = ``"experts"`` and each
    sensitivity spec, ``ci95`` / ``t_ci95`` the method's seed intervals of :func:`pool`; rates
    and differences as fractions (not %)."""
    out: dict[str, dict] = {}
    for spec, by_m in adversary_sets(collected).items():
        base = by_m.get(baseline)
        rows = {}
        for m, e in by_m.items():
            per = e["success"]["per_seed"]
            vs = None
            if base is not None and m != baseline:
                vs = paired_differences(per, base["success"]["per_seed"])
                if vs["t_ci95"] is not None:  # a difference of two rates lies in [-1, 1]
                    vs["t_ci95"] = [max(-1.0, vs["t_ci95"][0]), min(1.0, vs["t_ci95"][1])]
            rows[m] = {
                "seeds": sorted(per, key=key_order),
                "success_per_seed": per,
                "mean": e["success"]["seed_mean"],
                "ci95": e["success"]["seed_ci95"],
                "t_ci95": e["success"].get("seed_t_ci95"),
                "vs_baseline": vs,
            }
        out[spec] = rows
    return out


def collect(root: Path, plan: dict) -> dict:
    """Every number of the report from the job outputs under ``root``."""
    methods: dict[str, dict] = {}
    for m in plan["methods"]:
        res = []
        for j in plan_jobs(plan, "eval"):
            if j["inputs"]["method"] == m and job_done(root, j):
                r = read_json(root / j["out"] / "result.json")
                if r is not None:
                    res.append(r)
        entry: dict[str, Any] = {"available": bool(res)}
        if res:
            entry |= pool(res)
            entry["mean_length"] = float(np.mean([r["mean_length"] for r in res]))
            ca = [r["closest_approach_m"]["mean"] for r in res if r.get("closest_approach_m")]
            entry["closest_approach_m"] = float(np.mean(ca)) if len(ca) == len(res) else None
            if all("steady" in r for r in res):
                entry["steady"] = pool_steady(res)
        paper = PAPER_TABLE1.get(m)
        if paper:
            entry["paper"] = {"failure_pct": paper[0], "success_pct": paper[1]}
        methods[m] = entry
    # cross-play: rows = trained evaders, columns = experts + every learned adversary policy
    cells: dict[tuple[str, str], list[dict]] = {}
    for j in plan_jobs(plan, "crossplay"):
        if not job_done(root, j):
            continue
        r = read_json(root / j["out"] / "result.json")
        for x in (r or {}).get("results", []):
            x.setdefault("training_seed", r.get("training_seed"))
            cells.setdefault((r["evader"], x["adversaries"]), []).append(x)
    rows = [m for m in plan["methods"] if m != "EVADE"]
    cols = ["experts"] + sorted({c for _, c in cells}, key=_col_order)
    for m in rows:
        for j in plan_jobs(plan, "eval"):
            if j["inputs"]["method"] == m and job_done(root, j):
                r = read_json(root / j["out"] / "result.json")
                if r is not None:
                    cells.setdefault((m, "experts"), []).append(r)
    success = [[None] * len(cols) for _ in rows]
    episodes = [[0] * len(cols) for _ in rows]
    for i, e in enumerate(rows):
        for k, c in enumerate(cols):
            if (e, c) in cells:
                p = pool(cells[(e, c)])
                success[i][k] = p["success"]["rate"]
                episodes[i][k] = p["episodes"]
    crossplay = {"rows": rows, "columns": cols, "success_rate": success, "episodes": episodes}
    out = {"methods": methods, "crossplay": crossplay, "sensitivity": _sensitivity(root, plan)}
    out["seeds"] = seed_comparison(out)
    return out


def _sensitivity(root: Path, plan: dict) -> dict:
    """``{adversaries spec (zero, lqr-experts@F, lqr-experts,R=W): {method: pooled results}}`` of the
    sensitivity jobs, the cruise variants first (fastest first), then the tracker variants."""
    out: dict[str, dict] = {}
    for j in plan_jobs(plan, "sensitivity"):
        if not job_done(root, j):
            continue
        r = read_json(root / j["out"] / "result.json")
        if r is not None:
            spec = j["inputs"]["adversaries"]
            out.setdefault(spec, {}).setdefault(j["inputs"]["method"], []).append(r)
    return {
        spec: {m: pool(rs) for m, rs in by_m.items()}
        for spec, by_m in sorted(out.items(), key=lambda kv: -_speed(kv[0]))
    }


def _speed(spec: str) -> float:
    if spec == "zero":
        return math.inf
    try:
        return float(spec.partition("@")[2])
    except ValueError:
        return 0.0


def _col_order(c: str) -> tuple[int, str]:
    m, _, i = c.partition("/")
    order = {k: n for n, k in enumerate(("SA", "MA", "DARL", "NSA"))}
    return (order.get(m, 99), i)


# --------------------------------------------------------------------------------------
# tables


def _pct(v: dict | None) -> str:
    if not v or v.get("rate") is None or math.isnan(v["rate"]):
        return "—"
    return f"{100 * v['rate']:.1f} [{100 * v['ci95'][0]:.1f}, {100 * v['ci95'][1]:.1f}]"


def _metres(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f}"


def _cause_pct(e: dict, cause: str) -> str:
    causes, n = e.get("causes") or {}, e.get("episodes") or 0
    return f"{100 * causes.get(cause, 0) / n:.1f}" if causes and n else "—"


def _seed_pct(v: dict | None) -> str:
    if not v or v.get("seed_mean") is None:
        return "—"
    return f"{100 * v['seed_mean']:.1f} {ci_pct(v.get('seed_ci95'))}"


def table1_markdown(collected: dict) -> str:
    """Table 1 (ours beside the paper's) as Markdown, with how the episodes ended (a failure
    or partial ends by collision or by the 1024-step timeout; a success by the goal) and the
    mean closest approach of the evader's centre to an adversary's body point (m; the mean
    over seeds of each evaluation's episode mean), and the success rate's mean over the seeds
    with its 95% percentile bootstrap interval (B = 10000; inside [0, 100])."""
    head = (
        "| method | episodes (seeds) | failure % [95% CI] | partial % [95% CI] "
        "| success % [95% CI] | ended by collision % | ended by timeout % "
        f"| closest approach (m) | success % over seeds, mean [{BOOTSTRAP_LABEL}] "
        "| paper failure % | paper success % |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    windows = {e["steady"]["window"] for e in collected["methods"].values() if e.get("steady")}
    if windows:  # the kept score beside the final weights' (eval.steady_window)
        k = "/".join(str(w) for w in sorted(windows))
        cut = head.index("| paper failure %")
        head = (
            head[:cut]
            + f"| success % over seeds, mean of the last {k} snapshots [{BOOTSTRAP_LABEL}] "
            + head[cut:].replace("|---|\n", "|---|---|\n")
        )
    rows = []
    for m, e in collected["methods"].items():
        paper = e.get("paper", {})
        eps = f"{e['episodes']} ({len(e['seeds'])})" if e["available"] else "— (job missing)"
        steady = f"{_seed_pct(e.get('steady'))} | " if windows else ""
        rows.append(
            f"| {m} | {eps} | {_pct(e.get('failure'))} | {_pct(e.get('partial'))} | "
            f"{_pct(e.get('success'))} | {_cause_pct(e, 'collision')} | "
            f"{_cause_pct(e, 'timeout')} | {_metres(e.get('closest_approach_m'))} | "
            f"{_seed_pct(e.get('success'))} | {steady}"
            f"{paper.get('failure_pct', '—')} | "
            f"{paper.get('success_pct', '—')} |"
        )
    return head + "\n".join(rows) + "\n"


def sensitivity_markdown(collected: dict) -> str:
    """Success and failure (%) per method against the experts and each slower variant."""
    specs = list(collected.get("sensitivity", {}))
    if not specs:
        return ""
    head = "| method | experts success % | " + " | ".join(
        f"{s} success % [95% CI] | {s} failure %" for s in specs
    )
    head += " |\n" + "|---" * (2 + 2 * len(specs)) + "|\n"
    lines = []
    for m, e in collected["methods"].items():
        cells = [_pct(e.get("success")) if e.get("available") else "—"]
        for spec in specs:
            r = collected["sensitivity"][spec].get(m)
            cells += [_pct(r["success"]), f"{100 * r['failure']['rate']:.1f}"] if r else ["—"] * 2
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def seeds_markdown(collected: dict, baseline: str = "BE") -> str:
    """The across-seed table of :func:`seed_comparison`: success % per training seed, the
    mean over seeds with its 95% percentile bootstrap interval (B = 10000, fixed RNG seed;
    inside [0, 100] %) and its Student-t interval (clipped to [0, 100] %, for continuity), and
    the difference from ``baseline`` paired by seed (percentage points, bootstrap interval,
    inside [-100, 100]) with P(method > ``baseline``) over the seeds."""
    comp = seed_comparison(collected, baseline)
    head = (
        f"| adversaries | method | seeds | success % per seed | mean % [{BOOTSTRAP_LABEL}] "
        f"| [95% t CI] % | − {baseline} (pp), mean [{BOOTSTRAP_LABEL}] "
        f"| P(method > {baseline}) |\n|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for spec, rows in comp.items():
        for m, r in rows.items():
            per = ", ".join(f"{100 * r['success_per_seed'][s]:.1f}" for s in r["seeds"])
            mean = "—" if r["mean"] is None else f"{100 * r['mean']:.1f}"
            vs = r["vs_baseline"]
            diff = "—" if vs is None else f"{pp(vs['mean'])} {ci_pct(vs['ci95'], True)}"
            p = "—" if vs is None or vs["p_improvement"] is None else f"{vs['p_improvement']:.2f}"
            lines.append(
                f"| {spec} | {m} | {len(r['seeds'])} | {per} | {mean} {ci_pct(r['ci95'])} "
                f"| {ci_pct(r['t_ci95'])} | {diff} | {p} |"
            )
    return head + "\n".join(lines) + "\n"


def method_pairs_markdown(collected: dict, method: str = "DARL", others=("SA", "MA", "NSA")) -> str:
    """``method`` minus each of ``others``, paired by training seed, per adversary set: the
    paper's ordering question (does DARL beat MA, NSA and SA?), as rows of
    :func:`darl.reproduce.pairs.pairs_markdown` (per-seed differences, the mean with its
    bootstrap and t intervals, P(X > Y)). Empty when fewer than two of them ran."""
    return pairs_markdown(collected, [(method, o) for o in others])


def crossplay_markdown(cp: dict) -> str:
    """The cross-play success rates (%) as a Markdown table."""
    head = "| evader \\ adversaries | " + " | ".join(cp["columns"]) + " |\n"
    head += "|---" * (len(cp["columns"]) + 1) + "|\n"
    lines = []
    for i, e in enumerate(cp["rows"]):
        vals = ["—" if v is None else f"{100 * v:.1f}" for v in cp["success_rate"][i]]
        lines.append(f"| {e} | " + " | ".join(vals) + " |")
    return head + "\n".join(lines) + "\n"
