"""Reader-page blocks written from the data file ``docs/data/results.json``, so that every
number of the README's Table 1 comes from one source.

:func:`readme_table1` renders the block between ``<!-- TABLE1 -->`` and ``<!-- /TABLE1 -->``
from the file's ``table1`` (and ``table1_paper_learner``, ``paper_table1``,
``rule_evaders``) entries: per method the mean success over the training seeds with a 95%
percentile bootstrap interval over the seeds (:func:`darl.evaluate.stats.bootstrap_interval`,
inside [0, 100]), and the difference from BE paired by seed with its bootstrap interval.
:func:`update_readme` rewrites the block in place; :func:`readme_block` reads it back (the
default suite checks that the two agree: tests/test_docs.py).

Run ``python -m darl.reproduce.pages`` from the repository root to rewrite the README block.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from darl.evaluate.stats import bootstrap_interval

BEGIN, END = "<!-- TABLE1 -->", "<!-- /TABLE1 -->"
METHODS = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")


def _minus(text: str) -> str:
    """The page's minus sign (U+2212) for ASCII hyphen-minus in numbers."""
    return text.replace("-", "\u2212")


def _mean_ci(values: list[float]) -> str:
    mean = sum(values) / len(values)
    ci = bootstrap_interval(values)
    return f"{mean:.1f}" if ci is None else f"{mean:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def _diff(values: list[float], base: list[float]) -> str:
    d = [a - b for a, b in zip(values, base, strict=True)]
    mean = sum(d) / len(d)
    ci = bootstrap_interval(d)
    if ci is None:
        return _minus(f"{mean:+.1f}")
    return _minus(f"{mean:+.1f} [{ci[0]:+.1f}, {ci[1]:+.1f}]")


def _paper(v: float) -> str:
    return f"{v:g}"


def readme_table1(data: dict) -> str:
    """The README's Table 1 block (without the markers) from the results data ``data``."""
    t, old = data["table1"], data.get("table1_paper_learner")
    n = len(t["seeds"])
    head = (
        f"| method | paper | ours: `quick` ({n} seeds, mean [95% bootstrap CI]) "
        "| ours − BE (pp, paired by seed) |"
    )
    rule = "|---|---|---|---|"
    if old is not None:
        head += " ours at the paper's evader learner (entropy 0.3, one-step targets) |"
        rule += "---|"
    lines = [head, rule]
    be = t["methods"]["BE"]["experts"]["success"]
    for m in METHODS:
        s = t["methods"][m]["experts"]["success"]
        row = f"| {m} | {_paper(data['paper_table1'][m]['success'])} | {_mean_ci(s)} | "
        row += ("—" if m == "BE" else _diff(s, be)) + " |"
        if old is not None:
            row += f" {_mean_ci(old['methods'][m]['experts']['success'])} |"
        lines.append(row)
    rule_rate = data["rule_evaders"]["sensed-reactive"]["experts"]
    tail = f"| `sensed-reactive` rule (not in the paper) | — | {rule_rate:g} (one rule) | |"
    lines.append(tail + (" |" if old is not None else ""))
    return "\n".join(lines) + "\n"


def readme_block(text: str) -> str:
    """The text between the README's Table 1 markers (ValueError when they are missing)."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"the README has no {BEGIN} ... {END} block")
    return text.split(BEGIN, 1)[1].split(END, 1)[0].lstrip("\n")


def update_readme(readme: Path, results: Path) -> bool:
    """Rewrite the README's Table 1 block from ``results``; whether it changed."""
    text = readme.read_text(encoding="utf-8")
    block = readme_table1(json.loads(results.read_text(encoding="utf-8")))
    if readme_block(text) == block:
        return False
    before, rest = text.split(BEGIN, 1)
    after = rest.split(END, 1)[1]
    readme.write_text(f"{before}{BEGIN}\n{block}{END}{after}", encoding="utf-8")
    return True


def main(argv: list[str] | None = None) -> int:
    root = Path(argv[0]) if argv else Path(".")
    changed = update_readme(root / "README.md", root / "docs" / "data" / "results.json")
    print("README Table 1 " + ("rewritten" if changed else "already up to date"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
