"""The evaluation protocol of SPEC §5 for any evader against any adversary set.

``evaluate(evader, adversary, params, episodes, seed)`` plays ``episodes`` test-protocol
episodes (vectorised, fixed seeds: episode i of seed s always gets the same start) and returns
failure / partial / success rates with 95% Wilson intervals, mean episode length, closest
approach and Δv used per agent. ``write_report`` writes the result as JSON and Markdown.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from darl.evaluate.stats import wilson_interval
from darl.files import atomic_write_text
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import jit_rollout_catmouse

PAPER_TABLE1 = {
    # method: (failure %, success %), paper Table 1 (SPEC §5)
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
    """Play ``episodes`` episodes in batches of ``batch`` (each batch one compiled call).

    Episode starts depend only on ``seed`` and the episode index, so every evader meets the
    same starts. Returns a JSON-ready dict.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.key(seed), -(-episodes // batch))
    parts = []
    for i, k in enumerate(keys):
        n = min(batch, episodes - i * batch)
        s = jit_rollout_catmouse(k, params, evader, adversary, n, False)
        parts.append(jax.tree.map(np.asarray, s._replace(trajectory=None)))
    out = summarize_episodes(parts, params, episodes, seed, name)
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarize_episodes(
    parts: list, params: stage2.CatMouseParams, episodes: int, seed: int, name: str = ""
) -> dict:
    """The JSON-ready statistics of batches of :class:`~darl.world.rollout.EpisodeSummary`
    (NumPy arrays; trajectories ignored): outcome rates with 95% Wilson intervals, end causes,
    mean length (steps), closest approach (m), mean Δv per agent (m/s), mean evader return."""
    cat = {
        f: np.concatenate([getattr(p, f) for p in parts])
        for f in parts[0]._fields
        if f != "trajectory"
    }
    res = cat["result"]
    out = {"name": name, "episodes": episodes, "seed": seed, "protocol": _protocol(params)}
    for code, label in enumerate(stage2.RESULT_NAMES):
        k = int(np.sum(res == code))
        lo, hi = wilson_interval(k, episodes)
        out[label] = {"rate": k / episodes, "ci95": [lo, hi], "count": k}
    out["causes"] = {
        CAUSE_NAMES[c]: int(np.sum(cat["cause"] == c)) for c in range(len(CAUSE_NAMES))
    }
    out["mean_length"] = float(np.mean(cat["length"]))
    closest = cat["closest_approach"]
    finite = np.isfinite(closest)
    out["closest_approach_m"] = {
        "mean": float(np.mean(closest[finite])) if finite.any() else None,
        "min": float(np.min(closest[finite])) if finite.any() else None,
    }
    out["delta_v_m_s"] = {
        "evader": float(np.mean(cat["evader_delta_v"])),
        **{
            f"adversary_{j}": float(np.mean(cat["adversary_delta_v"][:, j]))
            for j in range(cat["adversary_delta_v"].shape[1])
        },
    }
    out["mean_evader_return"] = float(np.mean(cat["evader_return"]))
    return out


def _protocol(params: stage2.CatMouseParams) -> dict:
    return {
        "collision_radius_m": params.collision_radius,
        "goal_radius_m": params.goal_radius,
        "max_steps": params.max_steps,
        "out_of_bounds_m": params.out_of_bounds,
        "num_adversaries": params.num_adversaries,
    }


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
    atomic_write_text(m, "# Evaluation (test protocol, SPEC §5)\n\n" + markdown_table(results))
    return j, m
