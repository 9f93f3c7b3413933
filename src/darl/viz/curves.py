"""The report's training-curve figures, read from the ``metrics.jsonl`` of a reproduction's
finished Stage I and Stage II jobs (mean over seeds, min-max band; the plan as in
:mod:`darl.viz.figkit`):

* :func:`fig4`: Stage I training return and success (training episodes and the periodic
  deterministic evaluations), and the Stage II evader training return of DARL, MA, SA with the
  evader-update start ``t_update`` marked;
* :func:`fig5`: test-protocol success of the evader against the experts against the Stage II
  training step for DARL, MA, SA (the trainers' periodic evaluations);
* :func:`fig_stage2`: per Stage II method, the adversaries' training return, the KL between
  adversary policies and the evader's training success against the step.

Each returns notes on missing data instead of failing; :mod:`darl.viz.figures` re-exports them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from darl.files import read_json, read_jsonl
from darl.viz.figkit import _COLORS, _plt, _save, job_done, plan_jobs

CURVE_METHODS = ("DARL", "MA", "SA")
"""Stage II methods shown in Fig. 4 and Fig. 5 (as in the paper)."""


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
