"""The reproduction report: ``<root>/report/`` from the finished jobs of a reproduction root.

:func:`write_report` reads the job outputs (:mod:`darl.reproduce.runner`), pools them and writes
the tables (:mod:`darl.reproduce.tables`), draws the figures (:mod:`darl.viz.figures`) and ties
everything together in ``report.md``; the comparison is Table 1 of the paper (the test protocol,
docs/spec.md §5) for the methods of docs/spec.md §9. It writes

* ``table1.md``: per method, failure / partial / success % with the 95% Wilson interval of the
  episodes pooled across seeds, how the episodes ended (collision / timeout %) and the mean
  closest approach to an adversary, beside the paper's Table 1 (``PAPER_TABLE1``);
* ``sensitivity.md`` (when sensitivity jobs ran): success and failure against weaker experts;
* ``seeds.md``: per method and adversary set (the experts, each sensitivity set: ``zero``,
  ``lqr-experts@F``), success per training seed, the mean over seeds with a 95% percentile
  bootstrap interval (B = 10000; the Student-t one beside it), and the difference from BE
  paired by seed (:func:`darl.reproduce.tables.seed_comparison`); then the method pairs
  (DARL − MA, DARL − NSA, DARL − SA, MA − SA, NSA − MA, each − BE) paired by seed with their
  bootstrap intervals and P(X > Y) (:func:`darl.reproduce.pairs.pairs_markdown`), and
  ``seeds.png``, every seed's success beside the paper's value
  (:func:`darl.viz.figures.seeds_png`);
* the figures ``fig4_training.png`` (Stage I and the Stage II evader's training curves),
  ``fig5_test_success.png`` (test success during Stage II), ``stage2_learning.png``,
  ``outcomes.png``, ``crossplay.png`` and ``trajectories/<method>/episode.png`` (+
  ``episode.html``, the interactive replay);
* ``report.md`` tying them together (relative links) and ``results.json`` (every number).

Missing inputs (a failed or skipped job) leave gaps that the report names.
"""

from __future__ import annotations

import json
from pathlib import Path

from darl.files import atomic_write_text
from darl.reproduce.diagnostics import collect_diagnostics, diagnostics_markdown
from darl.reproduce.pairs import PAIRS_NOTE, pairs_markdown
from darl.reproduce.tables import (
    collect,
    crossplay_markdown,
    seeds_markdown,
    sensitivity_markdown,
    table1_markdown,
)
from darl.viz.figures import (
    crossplay_png,
    fig4,
    fig5,
    fig_stage2,
    handover_png,
    outcomes_png,
    render_examples,
    seeds_png,
)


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
        "c() (docs/spec.md §5).\n\n" + table,
    )
    sens = sensitivity_markdown(collected)
    if sens:
        atomic_write_text(
            out / "sensitivity.md", "# Sensitivity to the experts' strength\n\n" + sens
        )
    pairs = pairs_markdown(collected)
    has_seeds_png = seeds_png(collected, out / "seeds.png")
    atomic_write_text(
        out / "seeds.md",
        "# Across training seeds\n\n"
        + ("![success per seed](seeds.png)\n\n" if has_seeds_png else "")
        + seeds_markdown(collected)
        + (f"\n## Method pairs, paired by seed\n\n{PAIRS_NOTE}\n\n{pairs}" if pairs else ""),
    )
    notes += fig4(root, plan, out / "fig4_training.png")
    notes += fig5(root, plan, out / "fig5_test_success.png")
    notes += fig_stage2(root, plan, out / "stage2_learning.png")
    diagnostics = collect_diagnostics(root, plan)
    atomic_write_text(
        out / "diagnostics.md",
        "# Stage II diagnostics\n\n" + diagnostics_markdown(diagnostics),
    )
    handover_png(diagnostics, out / "handover.png")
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
        "diagnostics": diagnostics,
        "trajectories": trajectories,
        "jobs": status,
        "notes": notes,
    }
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=str))
    atomic_write_text(
        out / "report.md",
        _report_md(plan, collected, table, trajectories, status, notes, diagnostics),
    )
    return out


def _controller_section(directory: str | None) -> str:
    try:
        from darl.controller.report import controller_report

        return controller_report(directory, episodes=200)
    except (OSError, ValueError) as e:
        return f"(controller unavailable: {e})\n"


def _report_md(plan, collected, table, trajectories, status, notes, diagnostics) -> str:
    """``report.md``: the sections in order, from the collected results and the figures."""
    sizes = plan.get("sizes", {})
    lines = _intro_lines(plan)
    lines += _table1_lines(table, sizes)
    lines += _stage2_lines(diagnostics)
    lines += _outcome_lines(collected, sizes)
    lines += _sensitivity_lines(collected)
    lines += _seeds_lines(collected)
    lines += _trajectory_lines(trajectories)
    lines += _jobs_lines(status, notes)
    return "\n".join(lines) + "\n"


def _intro_lines(plan) -> list[str]:
    """The title and the paragraph on the preset, the overrides and the evaluation."""
    sizes = plan.get("sizes", {})
    return [
        "# DARL reproduction report",
        "",
        f"Preset `{plan.get('preset')}`, {plan.get('seeds')} training seed(s), overrides "
        f"`{' '.join(plan.get('overrides') or []) or 'none'}`.",
        "",
        "Evaluation: test protocol (docs/spec.md §5: 1 m collision, 3 m goal, no 60 m cut-off) "
        "against the expert blocker + collider (held relative goals, the learned controller c(), "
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
    ]


def _table1_lines(table: str, sizes: dict) -> list[str]:
    """Table 1, the experts' controller c() and the Fig. 4 and Fig. 5 sections."""
    return [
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
    ]


def _stage2_lines(diagnostics) -> list[str]:
    """The Stage II learning figure and the Stage II diagnostics section."""
    return [
        "## Stage II learning",
        "",
        "The adversaries' training return (mean over their policies), the KL between "
        "adversary policies (the divergent loss pushes it towards 1 while its weight "
        "decays), and the evader's training success; before t_update only the adversaries "
        "learn, after it only the evader.",
        "",
        "![Stage II learning](stage2_learning.png)",
        "",
        "## Stage II diagnostics",
        "",
        "Per Stage II run: BE's training win rate against the frozen adversaries when the "
        "evader starts learning (the handover balance), the share of the evader phase's "
        "training episodes that end in a time-out (stalling), and the evader's test success "
        "against the experts and against adversaries that never move (`zero`), beside its "
        "own seed's BE (forgetting). Intervals: 95% Wilson over the test episodes.",
        "",
        diagnostics_markdown(diagnostics),
        "![test success over the handover win rate](handover.png)",
        "",
    ]


def _outcome_lines(collected, sizes: dict) -> list[str]:
    """The outcomes figure and the cross-play section."""
    return [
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


def _sensitivity_lines(collected) -> list[str]:
    """The sensitivity section, when sensitivity jobs ran (else nothing)."""
    sens = sensitivity_markdown(collected)
    if not sens:
        return []
    return [
        "## Sensitivity to the experts' strength",
        "",
        "The same episode starts against other adversaries. `zero`: adversaries that "
        "never move, so the column says whether an evader still flies to its goal at all. "
        "`lqr-experts@F` / `lqr-experts,R=W`: the earlier experts, which steer to their "
        "target point with an LQR and full state feedback (cruising at F × v_max, default "
        "0.9; LQR thrust weight W, default 1, larger settles more slowly). The test "
        "protocol's experts instead hold a relative goal and feed it to a learned "
        "controller (docs/spec.md §5).",
        "",
        sens,
    ]


def _seeds_lines(collected) -> list[str]:
    """The across-seeds section: per-seed success, its figure and the method pairs."""
    lines = [
        "## Across training seeds",
        "",
        "Success per training seed, the mean over seeds with a 95% percentile bootstrap "
        "interval (B = 10000 resamples of the seeds, fixed RNG seed; inside [0, 100] %; the "
        "Student-t interval, clipped, beside it for continuity), the difference from BE "
        "paired by seed (percentage points, bootstrap interval, inside [-100, 100]) and "
        "P(method > BE) over the seeds: seed s of every "
        "learned method starts from seed s's Stage I evader (BE) and meets the same "
        "evaluation episodes. With one seed there is no interval (run `--seeds K`, K ≥ 2); "
        "a paired interval that excludes 0 says the method differs from BE beyond seed noise.",
        "",
    ]
    if any(e.get("available") for e in collected["methods"].values()):  # seeds_png drew it
        lines += ["![success per seed beside the paper's Table 1](seeds.png)", ""]
    lines += [
        seeds_markdown(collected),
    ]
    pairs = pairs_markdown(collected)
    if pairs:
        lines += [
            "Method pairs (the paper's ordering: DARL > NSA > MA > SA, and each against BE). "
            + PAIRS_NOTE,
            "",
            pairs,
        ]
    return lines


def _trajectory_lines(trajectories) -> list[str]:
    """The example trajectories section: each one's result, replay link and picture."""
    lines = [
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
    return lines


def _jobs_lines(status: dict, notes: list[str]) -> list[str]:
    """The jobs section (counts per state, every job not done and why) and the notes."""
    bad = {k: v for k, v in status.items() if v.get("state") not in ("done", "ran")}
    lines = ["## Jobs", ""]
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
    return lines
