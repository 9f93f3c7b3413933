"""Static figures (matplotlib, Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _sphere(ax, centre, radius, color, alpha=0.15, n=12):
    u, v = np.mgrid[0 : 2 * np.pi : complex(0, 2 * n), 0 : np.pi : complex(0, n)]
    ax.plot_wireframe(
        centre[0] + radius * np.cos(u) * np.sin(v),
        centre[1] + radius * np.sin(u) * np.sin(v),
        centre[2] + radius * np.cos(v),
        color=color,
        alpha=alpha,
        linewidth=0.5,
    )


def trajectory_png(
    path: str | os.PathLike,
    evader_pos: np.ndarray,
    adversary_pos: np.ndarray,
    first_goal: np.ndarray,
    start: np.ndarray,
    collision_radius: float,
    sensor_range: float,
    body_radius: float = 1.0,
    title: str = "",
    roles: tuple[str, ...] | None = None,
) -> Path:
    """A 3D PNG of one episode: evader and adversary trails (m), start, goal, the collision
    spheres (body radius + collision radius) and the sensing sphere at the final evader position.

    evader_pos: (T, 3); adversary_pos: (T, K, 3), only the steps actually played.
    The file is written atomically (temporary file, then rename).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*evader_pos.T, color="tab:blue", lw=2, label="evader")
    colors = ["tab:red", "tab:orange", "tab:purple", "tab:brown"]
    for k in range(adversary_pos.shape[1]):
        name = roles[k] if roles else f"adversary_{k}"
        c = colors[k % len(colors)]
        ax.plot(*adversary_pos[:, k].T, color=c, lw=1.5, label=name)
        ax.scatter(*adversary_pos[0, k], color=c, marker="^", s=30)
        _sphere(ax, adversary_pos[-1, k], body_radius + collision_radius, c)
    ax.scatter(*start, color="k", marker="o", s=50, label="start")
    ax.scatter(*first_goal, color="tab:green", marker="*", s=150, label="goal")
    _sphere(ax, evader_pos[-1], sensor_range, "tab:blue", alpha=0.06)
    allp = np.concatenate([evader_pos, adversary_pos.reshape(-1, 3), first_goal[None], start[None]])
    lo, hi = allp.min(0), allp.max(0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, sensor_range)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x radial (m)")
    ax.set_ylabel("y along-track (m)")
    ax.set_zlabel("z cross-track (m)")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def seeds_png(collected: dict, path: str | os.PathLike, paper: dict | None = None) -> bool:
    """Success % against the experts per method: every training seed as a dot, the mean over
    seeds with its 95% percentile bootstrap interval (``seed_ci95``) as a bar, and beside it
    the paper's Table 1 value (``paper``: ``{method: (failure %, success %)}``, default
    :data:`darl.evaluate.protocol.PAPER_TABLE1`).

    ``collected``: :func:`darl.reproduce.tables.collect`'s dict (``methods[m]["success"]``:
    ``per_seed``, ``seed_mean``, ``seed_ci95``). Written atomically with the Agg backend.
    False (no file) when no method ran."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if paper is None:
        from darl.evaluate.protocol import PAPER_TABLE1 as paper
    ms = [m for m, e in collected["methods"].items() if e.get("available")]
    if not ms:
        return False
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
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
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return True
