"""What the report's figure modules (:mod:`darl.viz.figures`, :mod:`darl.viz.curves`) share:
matplotlib with the Agg backend, the atomic PNG save (temporary file, then rename), one colour
per method, and the look-ups of a reproduction plan's jobs (``plan.json``: ``{"methods": [...],
"jobs": [{"id", "kind", "out", "deps", "inputs"}, ...]}``, a job finished when
``<root>/<out>/done.json`` exists).
"""

from __future__ import annotations

import os
from pathlib import Path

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
