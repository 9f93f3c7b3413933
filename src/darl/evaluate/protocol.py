"""The evaluation protocol of docs/spec.md §5 for any evader against any adversary set.

``evaluate(evader, adversary, params, episodes, seed)`` plays ``episodes`` test-protocol
episodes (vectorised, fixed seeds: episode i of seed s always gets the same start) and returns
failure / partial / success rates with 95% Wilson intervals, mean episode length, closest
approach and Δv used per agent, through the one batch loop of :mod:`darl.evaluate.engine`
(which ``darl reproduce``'s traced-parameter evaluation shares). ``write_report`` writes the
results as JSON and Markdown.
"""

from __future__ import annotations

import json
from pathlib import Path

from darl.evaluate.engine import play_batches
from darl.files import atomic_write_text
from darl.world import stage2
from darl.world.rollout import jit_rollout_catmouse

PAPER_TABLE1 = {
    # method: (failure %, success %), paper Table 1 (docs/spec.md §5)
    "EVADE": (100.0, 0.0),
    "BE": (58.7, 7.32),
    "SA": (40.0, 26.0),
    "MA": (35.5, 36.5),
    "DARL": (29.0, 48.5),
    "NSA": (32.0, 40.0),
}


def evaluate(
    evader,
    adversary,
    params: stage2.CatMouseParams = stage2.TEST_PROTOCOL,
    episodes: int = 1000,
    seed: int = 0,
    batch: int = 500,
    name: str = "",
) -> dict:
    """Play ``episodes`` episodes in batches of ``batch`` (each batch one compiled call of
    :func:`~darl.world.rollout.jit_rollout_catmouse`, through :func:`play_batches`).

    Episode starts depend only on ``seed`` and the episode index, so every evader meets the
    same starts. Returns a JSON-ready dict (:func:`~darl.evaluate.engine.summarize_episodes`).
    """

    def rollout(key, n):
        return jit_rollout_catmouse(key, params, evader, adversary, n, False)

    return play_batches(rollout, params, episodes, seed, batch, name)


def markdown_table(results: list[dict]) -> str:
    """One row per result: how a learned evader acted (``sample`` / ``mean``; ``-`` for
    rule-based evaders), outcome rates (%) with 95% Wilson intervals, how the episodes ended
    (collision / timeout %), length, closest approach (m), Δv (m/s)."""
    head = (
        "| evader | evader actions | adversaries | episodes | failure % | partial % | success % "
        "| ended by collision % | ended by timeout % | mean length "
        "| closest approach (m) | evader Δv (m/s) |\n" + "|---" * 12 + "|\n"
    )
    rows = []
    for r in results:
        cells = []
        for label in stage2.RESULT_NAMES:
            v = r[label]
            cells.append(
                f"{100 * v['rate']:.1f} [{100 * v['ci95'][0]:.1f}, {100 * v['ci95'][1]:.1f}]"
            )
        n = r["episodes"]
        for cause in ("collision", "timeout"):
            c = (r.get("causes") or {}).get(cause)
            cells.append("-" if c is None or not n else f"{100 * c / n:.1f}")
        ca = r["closest_approach_m"]["mean"]
        rows.append(
            f"| {r.get('evader', '')} | {r.get('evader_actions', '-')} | "
            f"{r.get('adversaries', '')} | {r['episodes']} | "
            + " | ".join(cells)
            + f" | {r['mean_length']:.1f} | {'-' if ca is None else f'{ca:.2f}'} | "
            f"{r['delta_v_m_s']['evader']:.3f} |"
        )
    return head + "\n".join(rows) + "\n"


def write_report(results: list[dict], out_dir: Path, stem: str = "evaluation") -> tuple[Path, Path]:
    """``<stem>.json`` and ``<stem>.md`` in ``out_dir``."""
    out_dir = Path(out_dir)
    j, m = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    atomic_write_text(j, json.dumps(results, indent=2))
    title = "# Evaluation (test protocol, docs/spec.md §5)\n\n"
    atomic_write_text(m, title + markdown_table(results))
    return j, m
