"""The reproduction report: Table 1, Fig. 4, Fig. 5, outcomes, cross-play, trajectories.

:func:`write_report` reads the job outputs of a reproduction root (see
:mod:`darl.reproduce.runner`) and writes ``<root>/report/``:

* ``table1.md``: per method, failure / partial / success % with the 95% Wilson interval of the
  episodes pooled across seeds, how the episodes ended (collision / timeout %) and the mean
  closest approach to an adversary, beside the paper's Table 1 (``PAPER_TABLE1``);
* ``fig4_training.png``: Stage I training return and success (training episodes and the
  periodic deterministic evaluations), and the Stage II evader training return of DARL, MA, SA
  with the evader-update start ``t_update`` marked (mean over seeds, min-max band);
* ``fig5_test_success.png``: test-protocol success of the evader against the experts against
  the Stage II training step for DARL, MA, SA (the trainers' periodic evaluations);
* ``stage2_learning.png``: per Stage II method, the adversaries' training return, the KL
  between adversary policies and the evader's training success against the step;
* ``outcomes.png``: stacked failure / partial / success bars per method (pooled, with the
  success interval);
* ``crossplay.png``: success rate of every trained evader (rows) against the experts and every
  learned adversary policy (columns), pooled across seeds;
* ``trajectories/<method>/episode.png`` (+ ``episode.html``): one test episode of a couple of
  methods against the experts (:func:`darl.viz.render.render_episode`);
* ``seeds.md``: per method and adversary set (the experts, each sensitivity set: ``zero``, ``lqr-experts@F``), success per
  training seed, the mean over seeds with a Student-t 95% interval, and the difference from
  BE paired by seed (:func:`seed_comparison`);
* ``report.md`` tying them together (relative links) and ``results.json`` (every number).

Missing inputs (a failed or skipped job) leave gaps that the report names; figures are written
atomically (temporary file, then rename), with matplotlib's Agg backend.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import key_order, paired_differences, t_interval, wilson_interval
from darl.files import atomic_write_text

OUTCOMES = ("failure", "partial", "success")
CURVE_METHODS = ("DARL", "MA", "SA")
"""Stage II methods shown in Fig. 4 and Fig. 5 (as in the paper)."""
RENDER_METHODS = ("DARL", "BE")
"""Methods whose example trajectory is rendered (the first available of each)."""
_COLORS = {
    "EVADE": "tab:gray",
    "BE": "tab:brown",
    "SA": "tab:orange",
    "MA": "tab:green",
    "DARL": "tab:blue",
    "NSA": "tab:purple",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Save a figure atomically as PNG."""
    plt = _plt()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _read_jsonl(path: Path) -> list[dict]:
    rows = []
    try:
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    except OSError:
        pass
    return rows


# --------------------------------------------------------------------------------------
# collecting results


def _jobs(plan: dict, kind: str) -> list[dict]:
    return [j for j in plan["jobs"] if j["kind"] == kind]


def _done(root: Path, job: dict) -> bool:
    return (root / job["out"] / "done.json").is_file()


def pool(results: list[dict]) -> dict:
    """Pool test-protocol results (one per training seed).

    ``causes``: how the episodes ended, summed (``{"goal", "collision", "timeout", ...:
    count}``, from the results' ``causes``; empty if they have none). Per outcome: the
    summed ``count``, the pooled ``rate`` and its 95% Wilson interval
    ``ci95`` over all episodes (episode noise only), and across the seeds: ``per_seed``
    (``{seed: rate}``), ``seed_mean``, ``seed_std`` (sample standard deviation, ddof 1) and
    ``seed_ci95``, the Student-t 95% interval of the mean over seeds
    (:func:`~darl.evaluate.stats.t_interval`, clipped to [0, 1]), which also covers the
    training variance between seeds; ``seed_std`` and ``seed_ci95`` are ``None`` below two
    seeds.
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
        ci = t_interval(per_seed)
        out[o] = {
            "rate": k / n if n else float("nan"),
            "ci95": [lo, hi],
            "count": k,
            "per_seed": {str(s): v for s, v in zip(seeds, per_seed, strict=True)},
            "seed_mean": float(np.mean(per_seed)) if per_seed else None,
            "seed_std": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None,
            "seed_ci95": [max(0.0, ci[0]), min(1.0, ci[1])] if ci is not None else None,
        }
    return out


def seed_comparison(collected: dict, baseline: str = "BE") -> dict:
    """Each method's success rate across training seeds, and its difference from
    ``baseline`` paired by seed, against the experts and every slower variant.

    Seed ``s`` of every learned method starts from the same Stage I evader (seed ``s``'s BE)
    and meets the same evaluation episodes, so the per-seed difference removes the Stage I
    variance and the episode draw; its mean gets a Student-t 95% interval over the seeds
    (:func:`~darl.evaluate.stats.paired_differences`, clipped to [-1, 1]; ``None`` below
    two seeds). Returns
    ``{adversaries: {method: {"seeds", "success_per_seed", "mean", "ci95",
    "vs_baseline"}}}`` with ``adversaries`` = ``"experts"`` and each sensitivity spec; rates and
    differences as fractions (not %)."""
    sets = {"experts": {m: e for m, e in collected["methods"].items() if e.get("available")}}
    sets |= collected.get("sensitivity", {})
    out: dict[str, dict] = {}
    for spec, by_m in sets.items():
        base = by_m.get(baseline)
        rows = {}
        for m, e in by_m.items():
            per = e["success"]["per_seed"]
            vs = None
            if base is not None and m != baseline:
                vs = paired_differences(per, base["success"]["per_seed"])
                if vs["ci95"] is not None:  # a difference of two rates lies in [-1, 1]
                    vs["ci95"] = [max(-1.0, vs["ci95"][0]), min(1.0, vs["ci95"][1])]
            rows[m] = {
                "seeds": sorted(per, key=key_order),
                "success_per_seed": per,
                "mean": e["success"]["seed_mean"],
                "ci95": e["success"]["seed_ci95"],
                "vs_baseline": vs,
            }
        out[spec] = rows
    return out


def collect(root: Path, plan: dict) -> dict:
    """Every number of the report from the job outputs under ``root``."""
    methods: dict[str, dict] = {}
    for m in plan["methods"]:
        res = []
        for j in _jobs(plan, "eval"):
            if j["inputs"]["method"] == m and _done(root, j):
                r = _read_json(root / j["out"] / "result.json")
                if r is not None:
                    res.append(r)
        entry: dict[str, Any] = {"available": bool(res)}
        if res:
            entry |= pool(res)
            entry["mean_length"] = float(np.mean([r["mean_length"] for r in res]))
            ca = [r["closest_approach_m"]["mean"] for r in res if r.get("closest_approach_m")]
            entry["closest_approach_m"] = float(np.mean(ca)) if len(ca) == len(res) else None
        paper = PAPER_TABLE1.get(m)
        if paper:
            entry["paper"] = {"failure_pct": paper[0], "success_pct": paper[1]}
        methods[m] = entry
    # cross-play: rows = trained evaders, columns = experts + every learned adversary policy
    cells: dict[tuple[str, str], list[dict]] = {}
    for j in _jobs(plan, "crossplay"):
        if not _done(root, j):
            continue
        r = _read_json(root / j["out"] / "result.json")
        for x in (r or {}).get("results", []):
            x.setdefault("training_seed", r.get("training_seed"))
            cells.setdefault((r["evader"], x["adversaries"]), []).append(x)
    rows = [m for m in plan["methods"] if m != "EVADE"]
    cols = ["experts"] + sorted({c for _, c in cells}, key=_col_order)
    for m in rows:
        for j in _jobs(plan, "eval"):
            if j["inputs"]["method"] == m and _done(root, j):
                r = _read_json(root / j["out"] / "result.json")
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
    for j in _jobs(plan, "sensitivity"):
        if not _done(root, j):
            continue
        r = _read_json(root / j["out"] / "result.json")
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


def table1_markdown(collected: dict) -> str:
    """Table 1 (ours beside the paper's) as Markdown, with how the episodes ended (a failure
    or partial ends by collision or by the 1024-step timeout; a success by the goal) and the
    mean closest approach of the evader's centre to an adversary's body point (m; the mean
    over seeds of each evaluation's episode mean)."""
    head = (
        "| method | episodes (seeds) | failure % [95% CI] | partial % [95% CI] "
        "| success % [95% CI] | ended by collision % | ended by timeout % "
        "| closest approach (m) | paper failure % | paper success % |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for m, e in collected["methods"].items():
        paper = e.get("paper", {})
        eps = f"{e['episodes']} ({len(e['seeds'])})" if e["available"] else "— (job missing)"
        rows.append(
            f"| {m} | {eps} | {_pct(e.get('failure'))} | {_pct(e.get('partial'))} | "
            f"{_pct(e.get('success'))} | {_cause_pct(e, 'collision')} | "
            f"{_cause_pct(e, 'timeout')} | {_metres(e.get('closest_approach_m'))} | "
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


def _pp(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:+.1f}"


def _ci_pct(ci: list | None, signed: bool = False) -> str:
    if ci is None:
        return "—"
    f = (lambda x: f"{100 * x:+.1f}") if signed else (lambda x: f"{100 * x:.1f}")
    return f"[{f(ci[0])}, {f(ci[1])}]"


def seeds_markdown(collected: dict, baseline: str = "BE") -> str:
    """The across-seed table of :func:`seed_comparison`: success % per training seed, the
    mean over seeds with its Student-t 95% interval (clipped to [0, 100] %), and the
    difference from ``baseline`` paired by seed (percentage points, t interval clipped to
    [-100, 100])."""
    comp = seed_comparison(collected, baseline)
    head = (
        "| adversaries | method | seeds | success % per seed | mean % [95% t CI] "
        f"| − {baseline} (pp), mean [95% t CI] |\n|---|---|---|---|---|---|\n"
    )
    lines = []
    for spec, rows in comp.items():
        for m, r in rows.items():
            per = ", ".join(f"{100 * r['success_per_seed'][s]:.1f}" for s in r["seeds"])
            mean = "—" if r["mean"] is None else f"{100 * r['mean']:.1f}"
            vs = r["vs_baseline"]
            diff = "—" if vs is None else f"{_pp(vs['mean'])} {_ci_pct(vs['ci95'], True)}"
            lines.append(
                f"| {spec} | {m} | {len(r['seeds'])} | {per} | {mean} {_ci_pct(r['ci95'])} "
                f"| {diff} |"
            )
    return head + "\n".join(lines) + "\n"


def crossplay_markdown(cp: dict) -> str:
    """The cross-play success rates (%) as a Markdown table."""
    head = "| evader \\ adversaries | " + " | ".join(cp["columns"]) + " |\n"
    head += "|---" * (len(cp["columns"]) + 1) + "|\n"
    lines = []
    for i, e in enumerate(cp["rows"]):
        vals = ["—" if v is None else f"{100 * v:.1f}" for v in cp["success_rate"][i]]
        lines.append(f"| {e} | " + " | ".join(vals) + " |")
    return head + "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# figures


def _curve(rows: list[dict], tag: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(r["step"], r[tag]) for r in rows if r.get(tag) is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts, dtype=np.float64)
    return a[:, 0], a[:, 1]


def _plot_seeds(ax, runs: list[list[dict]], tag: str, label: str, color) -> bool:
    """Mean over seeds (on the common steps) with a min-max band; False if no data."""
    curves = [c for c in (_curve(r, tag) for r in runs) if len(c[0])]
    if not curves:
        return False
    common = sorted(set.intersection(*[set(c[0].tolist()) for c in curves]))
    if not common:
        x, y = curves[0]
        ax.plot(x, y, color=color, label=label)
        return True
    ys = np.stack([np.interp(common, c[0], c[1]) for c in curves])
    ax.plot(common, ys.mean(0), color=color, label=label, marker="." if len(common) < 30 else None)
    if len(curves) > 1:
        ax.fill_between(common, ys.min(0), ys.max(0), color=color, alpha=0.2)
    return True


def _stage_runs(root: Path, plan: dict, kind: str, method: str | None = None):
    runs, t_update = [], None
    for j in _jobs(plan, kind):
        if method is not None and j["inputs"].get("method") != method:
            continue
        if not _done(root, j):  # as in the tables: finished jobs only
            continue
        d = root / j["out"]
        rows = _read_jsonl(d / "metrics.jsonl")
        if rows:
            runs.append(rows)
            cfg = _read_json(d / "config.json") or {}
            t_update = cfg.get("stage2", {}).get("t_update", t_update)
    return runs, t_update


def fig4(root: Path, plan: dict, path: Path) -> list[str]:
    """Fig. 4: Stage I return / success; Stage II evader return with ``t_update`` marked.
    Returns notes on missing data."""
    plt = _plt()
    notes = []
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    s1, _ = _stage_runs(root, plan, "stage1")
    ax = axes[0]
    ok = _plot_seeds(ax, s1, "train/return_mean", "training episodes", "tab:blue")
    ok |= _plot_seeds(ax, s1, "eval/return_mean", "evaluation (deterministic)", "tab:red")
    if not ok:
        notes.append("Fig. 4: no Stage I metrics")
    ax.set(title="Stage I return", xlabel="env steps", ylabel="episode return")
    ax = axes[1]
    _plot_seeds(ax, s1, "train/goal_rate", "training episodes", "tab:blue")
    _plot_seeds(ax, s1, "eval/success_rate", "evaluation (deterministic)", "tab:red")
    ax.set(
        title="Stage I success (goal reached)",
        xlabel="env steps",
        ylabel="rate",
        ylim=(-0.02, 1.02),
    )
    ax = axes[2]
    _stage2_curves(
        ax,
        root,
        plan,
        "train/evader_return_mean",
        "t_update (evader learns)",
        notes,
        "Fig. 4: no Stage II metrics for",
    )
    ax.set(title="Stage II evader return (training)", xlabel="env steps", ylabel="episode return")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    _save(fig, path)
    return notes


def _stage2_curves(ax, root, plan, tag, t_update_label, notes, missing) -> None:
    """One curve of ``tag`` per :data:`CURVE_METHODS` Stage II run and the t_update line;
    ``missing + " <method>"`` goes to ``notes`` for a planned method without the metric."""
    t_upd = None
    for m in CURVE_METHODS:
        runs, tu = _stage_runs(root, plan, "stage2", m)
        t_upd = tu if tu is not None else t_upd
        if not _plot_seeds(ax, runs, tag, m, _COLORS[m]) and m in plan["methods"]:
            notes.append(f"{missing} {m}")
    if t_upd is not None:
        ax.axvline(t_upd, color="k", ls="--", lw=1, label=t_update_label)


def fig5(root: Path, plan: dict, path: Path) -> list[str]:
    """Fig. 5: test success vs the experts against the Stage II step (DARL, MA, SA)."""
    plt = _plt()
    notes = []
    fig, ax = plt.subplots(figsize=(7, 4.2))
    _stage2_curves(
        ax,
        root,
        plan,
        "eval/success_rate",
        "t_update",
        notes,
        "Fig. 5: no Stage II evaluations for",
    )
    ax.set(
        title="Test success against the experts during Stage II",
        xlabel="env steps",
        ylabel="success rate",
        ylim=(-0.02, 1.02),
    )
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    _save(fig, path)
    return notes


STAGE2_METHODS = ("SA", "MA", "DARL", "NSA")
"""As :data:`darl.reproduce.runner.STAGE2_METHODS` (not imported: that module imports jax,
which the report does not need)."""


def _per_policy_mean(rows: list[dict], metric: str, out_tag: str) -> list[dict]:
    """Rows with ``out_tag`` = the mean of ``adversary_<i>/<metric>`` over the policies that
    logged a finite value in that row (rows without any are left out)."""
    out = []
    for r in rows:
        vals = [
            v
            for k, v in r.items()
            if k.startswith("adversary_")
            and k.endswith("/" + metric)
            and isinstance(v, int | float)
            and math.isfinite(v)
        ]
        if vals:
            out.append({"step": r["step"], out_tag: float(np.mean(vals))})
    return out


def fig_stage2(root: Path, plan: dict, path: Path) -> list[str]:
    """Stage II learning of every method: the adversaries' training return (mean over their
    policies), the KL between adversary policies (the divergent loss's target ``c_KL`` is
    1 nat; SA has one policy, so no KL) and the evader's training success, each against the
    Stage II step with ``t_update`` marked (mean over seeds, min-max band)."""
    plt = _plt()
    notes: list[str] = []
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    t_upd = None
    for m in STAGE2_METHODS:
        runs, tu = _stage_runs(root, plan, "stage2", m)
        t_upd = tu if tu is not None else t_upd
        if not runs:
            if m in plan["methods"]:
                notes.append(f"Stage II figure: no metrics for {m}")
            continue
        c = _COLORS[m]
        _plot_seeds(axes[0], [_per_policy_mean(r, "return_mean", "ret") for r in runs], "ret", m, c)
        if m != "SA":
            _plot_seeds(axes[1], [_per_policy_mean(r, "kl_mean", "kl") for r in runs], "kl", m, c)
        _plot_seeds(axes[2], runs, "train/success_rate", m, c)
    axes[0].set(title="Stage II adversaries: training return", xlabel="env steps", ylabel="return")
    axes[1].set(
        title="KL between adversary policies (target 1)",
        xlabel="env steps",
        ylabel="KL (nats per action dim.)",
        yscale="log",
    )
    axes[1].axhline(1.0, color="k", ls=":", lw=1)
    axes[2].set(
        title="Stage II evader: training success",
        xlabel="env steps",
        ylabel="rate",
        ylim=(-0.02, 1.02),
    )
    for ax in axes:
        if t_upd is not None:
            ax.axvline(t_upd, color="k", ls="--", lw=1, label="t_update")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    _save(fig, path)
    return notes


def outcomes_png(collected: dict, path: Path) -> None:
    """Stacked failure / partial / success bars (%) per method, success interval as error bar."""
    plt = _plt()
    ms = [m for m, e in collected["methods"].items() if e["available"]]
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(ms) + 2), 4.2))
    bottom = np.zeros(len(ms))
    colors = {"failure": "tab:red", "partial": "tab:olive", "success": "tab:green"}
    for o in OUTCOMES:
        v = np.array([100 * collected["methods"][m][o]["rate"] for m in ms])
        ax.bar(ms, v, bottom=bottom, color=colors[o], label=o)
        if o == "success" and len(ms):
            lo = np.array([100 * collected["methods"][m][o]["ci95"][0] for m in ms])
            hi = np.array([100 * collected["methods"][m][o]["ci95"][1] for m in ms])
            ax.errorbar(
                ms,
                bottom + v,
                yerr=[np.maximum(v - lo, 0), np.maximum(hi - v, 0)],
                fmt="none",
                ecolor="k",
                capsize=3,
            )
        bottom += v
    for i, m in enumerate(ms):
        paper = collected["methods"][m].get("paper")
        if paper:  # the paper's failure | partial and partial | success boundaries
            ax.plot([i, i], [paper["failure_pct"], 100 - paper["success_pct"]], "k_", ms=18, mew=2)
    ax.set(ylabel="% of test episodes", ylim=(0, 100), title="Outcomes vs the experts")
    ax.plot([], [], "k_", ms=12, mew=2, label="paper Table 1 boundaries")
    ax.legend(fontsize=8, loc="lower right")
    _save(fig, path)


def crossplay_png(cp: dict, path: Path) -> None:
    """Heat map of cross-play success rates (rows: evaders; columns: adversaries)."""
    plt = _plt()
    data = np.array(
        [[np.nan if v is None else v for v in row] for row in cp["success_rate"]], dtype=float
    ).reshape(len(cp["rows"]), len(cp["columns"]))
    fig, ax = plt.subplots(figsize=(1.1 * len(cp["columns"]) + 3, 0.7 * len(cp["rows"]) + 2))
    im = ax.imshow(np.ma.masked_invalid(data), vmin=0, vmax=1, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(cp["columns"])), cp["columns"], rotation=45, ha="right")
    ax.set_yticks(range(len(cp["rows"])), cp["rows"])
    for i in range(data.shape[0]):
        for k in range(data.shape[1]):
            txt = "—" if np.isnan(data[i, k]) else f"{100 * data[i, k]:.0f}"
            val = 0.0 if np.isnan(data[i, k]) else data[i, k]
            ax.text(k, i, txt, ha="center", va="center", color="w" if val < 0.6 else "k")
    ax.set(xlabel="adversaries (learned policy: method/index)", ylabel="evader")
    ax.set_title("Cross-play: evader success rate (%)")
    fig.colorbar(im, ax=ax, label="success rate")
    _save(fig, path)


def render_examples(root: Path, plan: dict, out: Path) -> tuple[list[dict], list[str]]:
    """One test episode (seed = the evaluation seed) of each of :data:`RENDER_METHODS`."""
    from darl.train.config import load_config
    from darl.viz.render import render_episode

    made, notes = [], []
    for m in RENDER_METHODS:
        jobs = [
            j
            for j in _jobs(plan, "eval")
            if j["inputs"]["method"] == m
            and j["deps"]
            and all((root / _dep_out(plan, d) / "done.json").is_file() for d in j["deps"])
        ]
        if not jobs:
            if m in plan["methods"]:
                notes.append(f"trajectory: no finished {m} run to render")
            continue
        inp = jobs[0]["inputs"]
        params = load_config(inp["preset"], inp["overrides"]).stage2_test_env()
        try:
            r = render_episode(
                str(root / inp["evader"]),
                "experts",
                seed=int(inp["eval_seed"]),
                out_dir=out / m,
                params=params,
                evader_actions=inp.get("evader_actions", "mean"),
                controller=inp.get("controller"),
            )
        except Exception as e:  # a figure must not sink the report
            notes.append(f"trajectory {m}: {type(e).__name__}: {e}")
            continue
        made.append(
            {
                "method": m,
                "png": str(Path(r["png"]).relative_to(out.parent)),
                "html": str(Path(r["html"]).relative_to(out.parent)),
                "result": r["result"],
                "cause": r["cause"],
                "length": r["length"],
                "seed": r["seed"],
            }
        )
    return made, notes


def _dep_out(plan: dict, job_id: str) -> str:
    for j in plan["jobs"]:
        if j["id"] == job_id:
            return j["out"]
    return job_id


# --------------------------------------------------------------------------------------
# the report


def write_report(
    root: str | Path, plan: dict, status: dict | None = None, out: str | Path | None = None
) -> Path:
    """Write the report directory (default ``<root>/report``) from a reproduction root and its
    ``plan`` (the ``plan.json`` dict); ``status``: the runner's job status (for the job table).
    Returns the report directory."""
    root = Path(root)
    out = Path(out) if out is not None else root / "report"
    out.mkdir(parents=True, exist_ok=True)
    status = status or {}
    collected = collect(root, plan)
    notes: list[str] = []
    table = table1_markdown(collected)
    actions = plan.get("sizes", {}).get("evader_actions", "mean")
    atomic_write_text(
        out / "table1.md",
        "# Table 1 (test protocol vs the experts)\n\n"
        f"Learned evaders act with **{actions}** actions; the experts sample their controller "
        "c() (SPEC §5).\n\n" + table,
    )
    sens = sensitivity_markdown(collected)
    if sens:
        atomic_write_text(
            out / "sensitivity.md", "# Sensitivity to the experts' strength\n\n" + sens
        )
    atomic_write_text(out / "seeds.md", "# Across training seeds\n\n" + seeds_markdown(collected))
    notes += fig4(root, plan, out / "fig4_training.png")
    notes += fig5(root, plan, out / "fig5_test_success.png")
    notes += fig_stage2(root, plan, out / "stage2_learning.png")
    outcomes_png(collected, out / "outcomes.png")
    crossplay_png(collected["crossplay"], out / "crossplay.png")
    trajectories, tnotes = render_examples(root, plan, out / "trajectories")
    notes += tnotes
    sizes = plan.get("sizes", {})
    results = {
        "preset": plan.get("preset"),
        "seeds": plan.get("seeds"),
        "overrides": plan.get("overrides"),
        "sizes": sizes,
        "eval_seed_base": plan.get("eval_seed_base"),
        **collected,
        "trajectories": trajectories,
        "jobs": status,
        "notes": notes,
    }
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=str))
    atomic_write_text(
        out / "report.md", _report_md(plan, collected, table, trajectories, status, notes)
    )
    return out


def _controller_section(directory: str | None) -> str:
    try:
        from darl.evaluate.controller import controller_report

        return controller_report(directory, episodes=200)
    except (OSError, ValueError) as e:
        return f"(controller unavailable: {e})\n"


def _report_md(plan, collected, table, trajectories, status, notes) -> str:
    sizes = plan.get("sizes", {})
    lines = [
        "# DARL reproduction report",
        "",
        f"Preset `{plan.get('preset')}`, {plan.get('seeds')} training seed(s), overrides "
        f"`{' '.join(plan.get('overrides') or []) or 'none'}`.",
        "",
        "Evaluation: test protocol (SPEC §5: 1 m collision, 3 m goal, no 60 m cut-off) against "
        "the expert blocker + collider (held relative goals, the learned controller c(), "
        "sampled actions), learned evaders acting with "
        f"**{sizes.get('evader_actions', 'mean')}** actions, "
        f"{sizes.get('episodes')} episodes per method and seed"
        + (
            f" (EVADE: {sizes.get('evade_episodes')})"
            if sizes.get("evade_episodes") != sizes.get("episodes")
            else ""
        )
        + ", fixed "
        f"evaluation seeds {plan.get('eval_seed_base')} + training seed. Intervals: 95% Wilson "
        "on the episodes pooled across seeds; they cover the episode draw only, not the "
        "training variance between seeds (see *Across training seeds*).",
        "",
        "## Table 1",
        "",
        table,
        "## The experts' controller c()",
        "",
        _controller_section(sizes.get("controller")),
        "## Training curves (Fig. 4)",
        "",
        "![Fig. 4](fig4_training.png)",
        "",
        "## Test success during Stage II (Fig. 5)",
        "",
        "![Fig. 5](fig5_test_success.png)",
        "",
        "## Stage II learning",
        "",
        "The adversaries' training return (mean over their policies), the KL between "
        "adversary policies (the divergent loss pushes it towards 1 while its weight "
        "decays), and the evader's training success; before t_update only the adversaries "
        "learn, after it only the evader.",
        "",
        "![Stage II learning](stage2_learning.png)",
        "",
        "## Outcomes per method",
        "",
        "![outcomes](outcomes.png)",
        "",
        "## Cross-play (success %)",
        "",
        f"{sizes.get('crossplay_episodes')} episodes per learned-adversary pair and seed; the "
        "experts column is the Table 1 evaluation.",
        "",
        "![cross-play](crossplay.png)",
        "",
        crossplay_markdown(collected["crossplay"]),
    ]
    sens = sensitivity_markdown(collected)
    if sens:
        lines += [
            "## Sensitivity to the experts' strength",
            "",
            "The same episode starts against other adversaries. `zero`: adversaries that "
            "never move, so the column says whether an evader still flies to its goal at all. "
            "`lqr-experts@F` / `lqr-experts,R=W`: the earlier experts, which steer to their "
            "target point with an LQR and full state feedback (cruising at F × v_max, default "
            "0.9; LQR thrust weight W, default 1, larger settles more slowly). The test "
            "protocol's experts instead hold a relative goal and feed it to a learned "
            "controller (SPEC §5).",
            "",
            sens,
        ]
    lines += [
        "## Across training seeds",
        "",
        "Success per training seed, the mean over seeds with a Student-t 95% interval "
        "(clipped to [0, 100] %), and the difference from BE paired by seed (percentage "
        "points, its interval clipped to [-100, 100]): seed s of every "
        "learned method starts from seed s's Stage I evader (BE) and meets the same "
        "evaluation episodes. With one seed there is no interval (run `--seeds K`, K ≥ 2); "
        "a paired interval that excludes 0 says the method differs from BE beyond seed noise.",
        "",
        seeds_markdown(collected),
        "## Example trajectories (vs the experts)",
        "",
    ]
    for t in trajectories:
        lines += [
            f"**{t['method']}** (seed {t['seed']}): {t['result']} ({t['cause']}, "
            f"{t['length']} steps), [interactive replay]({t['html']})",
            "",
            f"![{t['method']} trajectory]({t['png']})",
            "",
        ]
    if not trajectories:
        lines += ["(none available)", ""]
    bad = {k: v for k, v in status.items() if v.get("state") not in ("done", "ran")}
    lines += ["## Jobs", ""]
    counts: dict[str, int] = {}
    for v in status.values():
        counts[v["state"]] = counts.get(v["state"], 0) + 1
    lines.append(", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "(no status)")
    lines.append("")
    for k, v in bad.items():
        why = v.get("error") or v.get("reason") or ""
        tb = f" (traceback: `{v['traceback']}`)" if v.get("traceback") else ""
        lines.append(f"- `{k}`: {v['state']}: {why}{tb}")
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"
