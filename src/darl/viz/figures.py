"""The figures of the reproduction report (test protocol of docs/spec.md §5, methods of
docs/spec.md §9).

Every figure reads what it needs from a reproduction root and its plan (the ``plan.json`` dict of
:mod:`darl.reproduce`: ``{"methods": [...], "jobs": [{"id", "kind", "out", "deps", "inputs"},
...]}``, a job finished when ``<root>/<out>/done.json`` exists) or from the collected results of
:func:`darl.reproduce.tables.collect`, and is written atomically (temporary file, then rename)
with matplotlib's Agg backend:

* :func:`fig4`: Stage I training return and success (training episodes and the periodic
  deterministic evaluations), and the Stage II evader training return of DARL, MA, SA with the
  evader-update start ``t_update`` marked (mean over seeds, min-max band);
* :func:`fig5`: test-protocol success of the evader against the experts against the Stage II
  training step for DARL, MA, SA (the trainers' periodic evaluations);
* :func:`fig_stage2`: per Stage II method, the adversaries' training return, the KL between
  adversary policies and the evader's training success against the step;
* :func:`outcomes_png`: stacked failure / partial / success bars per method;
* :func:`crossplay_png`: success rate of every trained evader against every adversary set;
* :func:`render_examples`: one test episode of a couple of methods against the experts
  (:func:`darl.viz.render.render_episode`: ``episode.png`` and the ``episode.html`` replay).

The figure functions return notes on missing data instead of failing.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from darl.files import read_json, read_jsonl

OUTCOMES = ("failure", "partial", "success")
"""The episode outcomes, as :data:`darl.world.stage2.RESULT_NAMES` (not imported: that module
imports jax, which the report does not need)."""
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


# --------------------------------------------------------------------------------------
# the plan's jobs


def plan_jobs(plan: dict, kind: str) -> list[dict]:
    """The jobs of ``plan`` of one ``kind`` (``"stage1"``, ``"stage2"``, ``"eval"``, ...)."""
    return [j for j in plan["jobs"] if j["kind"] == kind]


def job_done(root: Path, job: dict) -> bool:
    """Whether ``job`` finished (its ``done.json`` exists under ``root``)."""
    return (root / job["out"] / "done.json").is_file()


def job_out(plan: dict, job_id: str) -> str:
    """The output directory (relative to the root) of the job ``job_id`` of ``plan``."""
    for j in plan["jobs"]:
        if j["id"] == job_id:
            return j["out"]
    return job_id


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
    for j in plan_jobs(plan, kind):
        if method is not None and j["inputs"].get("method") != method:
            continue
        if not job_done(root, j):  # as in the tables: finished jobs only
            continue
        d = root / j["out"]
        rows = read_jsonl(d / "metrics.jsonl")
        if rows:
            runs.append(rows)
            cfg = read_json(d / "config.json") or {}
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
"""As :data:`darl.reproduce.jobs.STAGE2_METHODS` (not imported: viz sits below reproduce)."""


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


def handover_png(rows: list[dict], path: Path) -> bool:
    """Test success against the experts (95% Wilson bars) over the handover win rate, one
    point per Stage II run (``rows`` of :func:`darl.reproduce.diagnostics.collect_diagnostics`:
    ``method``, ``handover_win_rate``, ``test_success``). False (no file) without points."""
    pts = [r for r in rows if r.get("handover_win_rate") is not None and r.get("test_success")]
    if not pts:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for m in sorted({r["method"] for r in pts}):
        mine = [r for r in pts if r["method"] == m]
        x = [100 * r["handover_win_rate"] for r in mine]
        y = [100 * r["test_success"]["rate"] for r in mine]
        lo = [y_ - 100 * r["test_success"]["ci95"][0] for y_, r in zip(y, mine, strict=True)]
        hi = [100 * r["test_success"]["ci95"][1] - y_ for y_, r in zip(y, mine, strict=True)]
        ax.errorbar(x, y, yerr=[lo, hi], fmt="o", capsize=3, label=m, color=_COLORS.get(m))
    ax.set_xlabel("BE's training win rate at the handover (%)")
    ax.set_ylabel("test success vs the experts (%)")
    ax.set_xlim(-2, 102)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)
    return True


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
    from darl.runfmt.config import load_config
    from darl.viz.render import render_episode

    made, notes = [], []
    for m in RENDER_METHODS:
        jobs = [
            j
            for j in plan_jobs(plan, "eval")
            if j["inputs"]["method"] == m
            and j["deps"]
            and all((root / job_out(plan, d) / "done.json").is_file() for d in j["deps"])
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


def seeds_png(collected: dict, path: str | os.PathLike, paper: dict | None = None) -> bool:
    """Success % against the experts per method: every training seed as a dot, the mean over
    seeds with its 95% percentile bootstrap interval (``seed_ci95``) as a bar, and beside it
    the paper's Table 1 value (``paper``: ``{method: (failure %, success %)}``, default
    :data:`darl.evaluate.protocol.PAPER_TABLE1`).

    ``collected``: :func:`darl.reproduce.tables.collect`'s dict (``methods[m]["success"]``:
    ``per_seed``, ``seed_mean``, ``seed_ci95``). Written atomically with the Agg backend.
    False (no file) when no method ran."""
    plt = _plt()
    if paper is None:
        from darl.evaluate.protocol import PAPER_TABLE1 as paper
    ms = [m for m, e in collected["methods"].items() if e.get("available")]
    if not ms:
        return False
    path = Path(path)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(ms) + 2), 4.2))
    shown_paper = False
    for i, m in enumerate(ms):
        s = collected["methods"][m]["success"]
        per = np.array([100 * float(v) for v in s["per_seed"].values()])
        jitter = np.linspace(-0.12, 0.12, per.size) if per.size > 1 else np.zeros(1)
        ax.scatter(
            i - 0.12 + jitter,
            per,
            s=18,
            color="tab:blue",
            alpha=0.7,
            zorder=3,
            label="seed" if i == 0 else None,
        )
        if s.get("seed_mean") is not None:
            mean = 100 * s["seed_mean"]
            ci = s.get("seed_ci95")
            yerr = None if ci is None else [[mean - 100 * ci[0]], [100 * ci[1] - mean]]
            ax.errorbar(
                i + 0.1,
                mean,
                yerr=yerr,
                fmt="s",
                color="k",
                capsize=4,
                ms=5,
                label="mean, 95% bootstrap CI" if i == 0 else None,
            )
        if m in paper:
            ax.scatter(
                i + 0.28,
                paper[m][1],
                marker="*",
                s=110,
                color="tab:red",
                zorder=4,
                label=None if shown_paper else "paper Table 1",
            )
            shown_paper = True
    ax.set_xticks(range(len(ms)), ms)
    ax.set(ylabel="success % vs the experts", ylim=(-3, 103), title="Success per training seed")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    _save(fig, path)
    return True
