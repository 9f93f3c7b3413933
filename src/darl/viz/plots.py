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
