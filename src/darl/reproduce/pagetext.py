"""The reader pages' sentences that carry numbers, written from the data file
``docs/data/results.json`` like the tables (:mod:`darl.reproduce.pages` registers them as
blocks), so that the README's first screen and its findings say what the data say and a
changed digit fails the default suite.

:func:`claim` is the README's first-screen paragraph: the paper's ordering (its Table 1)
and darl's, by mean, with the pairs the seeds separate. :func:`findings` is the list under
the README's Table 1: each Stage II method's gain over BE beside the paper's, the pairs
ordered and not, the kept score's ordering, what the Stage II evaders keep of BE against
``zero`` (the acceptance line: at least 90% on every run), and how the learned evaders fail.
:func:`table1_note` is the paragraph under the README's Table 1: the protocol, the command,
the world, the dates, what the intervals are for this many seeds and what each column is.
Intervals are the 95% percentile bootstrap over the training seeds
(:mod:`darl.reproduce.pagefmt`).
"""

from __future__ import annotations

import textwrap

from darl.reproduce.pagefmt import METHODS, STAGE2, diff, minus, order_pairs, paper, same_world

KEEP = 90
"""The share of BE's success against ``zero`` (%) that every Stage II evader must keep."""
WIDTH = 95
"""The pages' source line width."""


def _wrap(text: str) -> str:
    """Lines of at most :data:`WIDTH` characters: a list item's continuation lines indented
    by two spaces, a paragraph's not. No line starts with ``>`` (Markdown would read a
    quote): the space before one is held fast while wrapping."""
    out = []
    for line in text.splitlines():
        indent = "  " if line.startswith("- ") else ""
        held = line.replace(" > ", "\u00a0> ")
        wrapped = textwrap.fill(held, WIDTH, subsequent_indent=indent, break_on_hyphens=False)
        out.append(wrapped.replace("\u00a0", " "))
    return "\n".join(out) + "\n"


def _n(t: dict) -> str:
    n = len(t["seeds"])
    return f"{n} training seed{'s' * (n != 1)}"


def _where(t: dict) -> str:
    """``` `quick` over N training seeds in the W world``` from the entry."""
    world = f" in the {t['world']}" if t.get("world") else ""
    return f"`{t.get('preset') or 'quick'}` over {_n(t)}{world}"


def _by_mean(rates: dict[str, float], unit: str = "%") -> str:
    order = sorted(rates, key=lambda m: -rates[m])
    first, *rest = order
    return " > ".join([f"{first} {rates[first]:.1f}{unit}", *(f"{m} {rates[m]:.1f}" for m in rest)])


def _names(pairs: list[str]) -> str:
    """The "X > Y" heads of :func:`~darl.reproduce.pagefmt.order_pairs`' ordered pairs."""
    return ", ".join(p.split(" (")[0] for p in pairs) or "none"


def claim(data: dict) -> str:
    """The README's first-screen paragraph (see the module)."""
    t, p = data["table1"], data["paper_table1"]
    paper_order = sorted(METHODS, key=lambda m: -p[m]["success"])
    theirs = " > ".join(
        f"{m} {paper(p[m]['success'])}{'%' * (i == 0)}" for i, m in enumerate(paper_order)
    )
    means = {
        m: sum(v["experts"]["success"]) / len(v["experts"]["success"])
        for m, v in t["methods"].items()
    }
    ordered, _ = order_pairs(t["methods"])
    return _wrap(
        "The paper's claim is an ordering of success rates against expert adversaries (its "
        f"Table 1): {theirs}. darl exists to test that claim end to end. Measured at "
        f"{_where(t)}, by mean: {_by_mean(means)}. The seeds separate {_names(ordered)}; the "
        "other pairs are not ordered ([Results](#results)).\n"
    )


def _gains(t: dict, p: dict) -> str:
    be = t["methods"]["BE"]["experts"]["success"]
    out = []
    for m in STAGE2:
        s = t["methods"][m]["experts"]["success"]
        theirs = minus(f"{p[m]['success'] - p['BE']['success']:+.1f}")
        out.append(f"{m} {diff(s, be)} (the paper {theirs})")
    darl = t["methods"]["DARL"]["experts"]["success"]
    above = sum(a > b for a, b in zip(darl, be, strict=True))
    return (
        "- **Each Stage II method against its BE, beside the paper's gain** (pp, paired by "
        f"seed): {'; '.join(out)}. DARL is above its BE on {above} of {len(be)} seeds.\n"
    )


def _kept(t: dict) -> str:
    zero = {m: t["methods"][m].get("zero_success") for m in ("BE", *STAGE2)}
    if any(v is None for v in zero.values()):
        return ""
    shares = []
    for m in STAGE2:
        for k, (a, b) in enumerate(zip(zero[m], zero["BE"], strict=True)):
            if a is not None and b:
                shares.append((100 * a / b, m, t["seeds"][k]))
    if not shares:
        return ""
    low = sorted(s for s in shares if s[0] < KEEP)
    tail = (
        "every one keeps at least 90% (the acceptance line)"
        if not low
        else f"{len(shares) - len(low)} of {len(shares)} keep at least 90% (the acceptance "
        "line); below it: " + ", ".join(f"{m} seed {s} ({v:.0f}%)" for v, m, s in low)
    )
    lo, hi = min(s[0] for s in shares), max(s[0] for s in shares)
    return (
        f"- **Stage II keeps what Stage I learned.** Against `zero`, the {len(shares)} Stage "
        f"II runs keep {lo:.0f}–{hi:.0f}% of their BE's success: {tail}.\n"
    )


def _fails(t: dict) -> str:
    rows = [(m, t["methods"][m]["pooled"]) for m in STAGE2]
    col = [r["collision"] for _, r in rows]
    out = [r["timeout"] for _, r in rows]
    if min(col) > max(out):
        head = "mostly by collision, not by waiting"
    elif min(out) > max(col):
        head = "mostly by time-out"
    else:
        head = "by collision and by time-out"
    return (
        f"- **How the learned evaders fail against the experts: {head}.** Over every "
        f"episode of the seeds, collisions end {min(col):.1f}–{max(col):.1f}% of the Stage II "
        f"evaders' episodes and time-outs {min(out):.1f}–{max(out):.1f}%.\n"
    )


def findings(data: dict) -> str:
    """The list under the README's Table 1 (see the module)."""
    t, p = data["table1"], data["paper_table1"]
    ordered, open_ = order_pairs(t["methods"])
    lines = [
        _gains(t, p),
        f"- **Ordered at {_n(t)}** (the 95% interval of the paired difference excludes 0): "
        f"{', '.join(ordered) or 'none'}. **Not ordered**, each with the largest difference "
        f"the data leave possible (pp): {'; '.join(open_) or 'none'}.\n",
    ]
    steady = all("steady" in t["methods"][m]["experts"] for m in ("BE", *STAGE2))
    if steady:
        k_ordered, _ = order_pairs(t["methods"], "steady")
        w = t["methods"]["DARL"].get("steady_window", "the last")
        lines.append(
            f"- **The kept score** (each run's mean over its last {w} snapshots) orders "
            f"{_names(k_ordered)}; the final weights order {_names(ordered)}.\n"
        )
    lines += [_kept(t), _fails(t)]
    return _wrap("".join(lines))


STEADY_RULE = (
    "docs/notebook.md#a-steadier-score-per-run-0423-utc-rule-6-keeps-the-mean-of-the-last-5-"
    "snapshots-the-runs-own-noise-is-small"
)
"""The notebook section of the rule that chose the kept score (README-relative link)."""


def table1_note(data: dict) -> str:
    """The paragraph under the README's Table 1 (see the module)."""
    t, s = data["table1"], data["setup"]
    n = len(t["seeds"])
    words = t["command"].split()
    for k in range(len(words) - 1):  # the reader's own output folder
        if words[k] == "--out":
            words[k + 1] = "OUT"
    command = " ".join(words)
    run = t.get("jobs_run") or {}
    dates = run.get("finished_utc")
    when = f" ({' to '.join(dict.fromkeys(dates))})" if dates else ""
    few = f" but with {n} seeds it is close to the range of the seeds and under-covers" * (n <= 5)
    text = (
        "All numbers are success rates in % on the paper's test protocol: 1 m collision radius, "
        "3 m goal radius, 1024 steps, against the expert blocker and collider calibrated to the "
        "paper's strength ([docs/spec.md](docs/spec.md) §5). Each method and seed gets "
        f"{s['test_episodes_per_method_and_seed']} test episodes, and learned evaders "
        + (
            "sample their actions, as in the paper. "
            if s["evader_actions"] == "sample"
            else "play their mean actions. "
        )
        + f'"Ours: `{t.get("preset") or "quick"}`" is one command, `{command}`, trained and '
        f"tested in the {t.get('world', '15 s world')} on the 2-core CPU{when}. Each cell is the "
        f"mean of the {n} training seeds' rates with a 95% percentile bootstrap interval over "
        f"the seeds (10 000 resamples; it stays inside [0, 100]{few})."
    )
    w = t["methods"]["DARL"].get("steady_window")
    if w and "steady" in t["methods"]["DARL"]["experts"]:
        text += (
            f" The kept score is each run's mean success over the last {w} actor snapshots of "
            f"its training, each played on a {w}th of the same episodes (chosen before the runs "
            f"as the steadier score: [notebook]({STEADY_RULE})); the final weights' score is "
            "the paper's."
        )
    if same_world(data.get("table1_paper_learner"), t) is not None:
        text += (
            " The last column is the same command with the paper's evader learner settings, "
            "measured 2026-12-17/18."
        )
    if "sensed-reactive" in data.get("rule_evaders", {}).get(t.get("world", "15 s world"), {}):
        text += (
            " The rule's row is darl's `sensed-reactive` evader (nothing learned) on training "
            "seed 0's test episodes in the same world."
        )
    text += (
        " The table is written from [docs/data/results.json](docs/data/results.json) by "
        "`python -m darl.reproduce.pages`, and the test suite fails when the two disagree.\n"
    )
    return _wrap(text)
