"""Figure of docs/results.md from the recorded numbers in docs/data/results.json.

    .venv/bin/python scripts/results_figures.py [--data docs/data/results.json] [--out docs/images]

Writes ``table1.png``: Table 1's success % per method, the paper's beside ours (`quick`, the
mean over the training seeds with its 95% Student-t interval, clipped to [0, 100]; where
the seeds are all equal, the Wilson interval over the pooled episodes): the `quick` preset as
it is (``table1``) and, where the JSON holds it, the earlier root trained with the paper's
evader learner settings (``table1_paper_learner``: target entropy 0.3, one-step targets). The run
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


def _stats(table: dict) -> list[tuple[float, float, float]]:
    out = []
    for m in ORDER:
        mean, lo, hi = mean_ci(table["methods"][m]["experts"]["success"])
        if hi == lo:  # equal seeds: no spread to estimate; the pooled episodes' Wilson interval
            lo, hi = table["methods"][m]["pooled"]["success_wilson95"]
        out.append((mean, lo, hi))
    return out


def table1(data: dict, out: Path) -> Path:
    paper = data["paper_table1"]
    bars = [("paper (Table 1)", [(paper[m]["success"],) * 3 for m in ORDER], "#bbbbbb", False)]
    if "table1_paper_learner" in data:
        t = data["table1_paper_learner"]
        label = f"ours, paper's evader learner (entropy 0.3, 1-step), {len(t['seeds'])} seeds"
        bars.append((label, _stats(t), "#9ecae1", True))
    t = data["table1"]
    bars.append((f"ours, quick preset, {len(t['seeds'])} seeds", _stats(t), "#1f77b4", True))
    x = list(range(len(ORDER)))
    w = 0.8 / len(bars)
    fig, ax = plt.subplots(figsize=(7.2, 3.6), dpi=150)
    for b, (label, stats, color, errors) in enumerate(bars):
        pos = [i + (b - (len(bars) - 1) / 2) * w for i in x]
        yerr = [[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]] if errors else None
        ax.bar(pos, [s[0] for s in stats], w, yerr=yerr, capsize=2, color=color, label=label)
        for p, s in zip(pos, stats, strict=True):
            ax.annotate(
                f"{s[0]:.1f}" if errors else f"{s[0]:g}",
                (p, s[2]),
                ha="center",
                va="bottom",
                fontsize=6,
                xytext=(0, 2),
                textcoords="offset points",
                color="#222222" if errors else "#555555",
            )
    ax.set_xticks(x, ORDER)
    ax.set_ylabel("success % vs the test experts")
    top = max(s[2] for _, stats, _, _ in bars for s in stats)
    ax.set_ylim(0, max(55.0, 10 * math.ceil(top / 10) + 5))
    ax.spines[["top", "right"]].set_visible(False)
    ax.legend(frameon=False, fontsize=7, loc="upper left")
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
