"""Figure of docs/results.md from the recorded numbers in docs/data/results.json.

    .venv/bin/python scripts/results_figures.py [--data docs/data/results.json] [--out docs/images]

Writes ``table1.png``: Table 1's success % per method, the paper's beside ours (`quick`, the
mean over the training seeds with its 95% Student-t interval, clipped to [0, 100]; where
the seeds are all equal, the Wilson interval over the pooled episodes). The run
directories that produced the numbers are not in the repository, so the figure is drawn from
the JSON, which copies them from docs/notebook.md.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from scipy.stats import t as student_t  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")


def mean_ci(values: list[float]) -> tuple[float, float, float]:
    """Mean of per-seed values and its 95% t-interval, clipped to [0, 100]."""
    k = len(values)
    m = sum(values) / k
    if k < 2:
        return m, m, m
    s = math.sqrt(sum((v - m) ** 2 for v in values) / (k - 1))
    half = float(student_t.ppf(0.975, k - 1)) * s / math.sqrt(k)
    return m, max(0.0, m - half), min(100.0, m + half)


def table1(data: dict, out: Path) -> Path:
    paper = data["paper_table1"]
    ours = data["table1"]["methods"]
    seeds = data["table1"]["seeds"]
    stats = []
    for m in ORDER:
        mean, lo, hi = mean_ci(ours[m]["experts"]["success"])
        if hi == lo:  # equal seeds: no spread to estimate; the pooled episodes' Wilson interval
            lo, hi = ours[m]["pooled"]["success_wilson95"]
        stats.append((mean, lo, hi))
    x = range(len(ORDER))
    w = 0.38
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=150)
    ax.bar(
        [i - w / 2 for i in x],
        [paper[m]["success"] for m in ORDER],
        w,
        color="#bbbbbb",
        label="paper (Table 1)",
    )
    ax.bar(
        [i + w / 2 for i in x],
        [s[0] for s in stats],
        w,
        yerr=[[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]],
        capsize=3,
        color="#1f77b4",
        label=f"ours, quick, {len(seeds)} seeds (mean, 95% t-interval)",
    )
    for i, s in zip(x, stats, strict=True):
        ax.annotate(
            f"{s[0]:.1f}",
            (i + w / 2, s[2]),
            ha="center",
            va="bottom",
            fontsize=7,
            xytext=(0, 2),
            textcoords="offset points",
        )
    for i, m in zip(x, ORDER, strict=True):
        v = paper[m]["success"]
        ax.annotate(
            f"{v:g}",
            (i - w / 2, v),
            ha="center",
            va="bottom",
            fontsize=7,
            xytext=(0, 2),
            textcoords="offset points",
            color="#555555",
        )
    ax.set_xticks(list(x), ORDER)
    ax.set_ylabel("success % vs the test experts")
    ax.set_ylim(0, 55)
    ax.spines[["top", "right"]].set_visible(False)
    ax.legend(frameon=False, fontsize=8, loc="upper left")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "table1.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=ROOT / "docs" / "data" / "results.json")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    args = p.parse_args()
    data = json.loads(args.data.read_text())
    print(table1(data, args.out))


if __name__ == "__main__":
    main()
