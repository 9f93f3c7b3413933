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

The figure functions return notes on missing data instead of failing. The training curves
(:func:`fig4`, :func:`fig5`, :func:`fig_stage2`) are drawn in :mod:`darl.viz.curves`, and what
the figures share (matplotlib, the atomic save, the method colours, :func:`plan_jobs`,
:func:`job_done`, :func:`job_out`) is :mod:`darl.viz.figkit`; both are re-exported here.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from darl.viz.curves import (  # noqa: F401  (re-exported: this module's old names)
    CURVE_METHODS,
    STAGE2_METHODS,
    _curve,
    _per_policy_mean,
    _plot_seeds,
    _stage2_curves,
    _stage_runs,
    fig4,
    fig5,
    fig_stage2,
)
from darl.viz.figkit import _COLORS, _plt, _save, job_done, job_out, plan_jobs  # noqa: F401

OUTCOMES = ("failure", "partial", "success")
"""The episode outcomes, as :data:`darl.world.stage2.RESULT_NAMES` (not imported: that module
imports jax, which the report does not need)."""
RENDER_METHODS = ("DARL", "BE")
"""Methods whose example trajectory is rendered (the first available of each)."""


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


def seeds_png(
    collected: dict,
    path: str | os.PathLike,
    paper: dict | None = None,
    title: str = "Success per training seed",
) -> bool:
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
    ax.set(ylabel="success % vs the experts", ylim=(-3, 103), title=title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    _save(fig, path)
    return True
