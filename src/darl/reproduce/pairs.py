"""Methods against each other across training seeds: the report's pair table.

Seed ``s`` of every Stage II method starts from seed ``s``'s Stage I evader (BE) and meets the
same evaluation episodes, so two methods are compared seed by seed
(:func:`darl.evaluate.stats.paired_differences`): the difference of their success rates per
seed, its mean with a 95% percentile bootstrap interval over the seeds (inside [-100, 100] pp),
the Student-t interval for continuity, and the probability of improvement P(X > Y) over the
seeds (rliable's definition) with its bootstrap interval. :data:`PAIRS` are the paper's
ordering questions (DARL > NSA > MA > SA) and each Stage II method against BE.
"""

from __future__ import annotations

from darl.evaluate.stats import (
    BOOTSTRAP_LABEL,
    largest_possible_difference,
    paired_differences,
    separated,
)

PAIRS = (
    ("DARL", "MA"),
    ("DARL", "NSA"),
    ("DARL", "SA"),
    ("MA", "SA"),
    ("NSA", "MA"),
    ("SA", "BE"),
    ("MA", "BE"),
    ("DARL", "BE"),
    ("NSA", "BE"),
)
"""(X, Y) pairs of :func:`pairs_markdown`, each reported as X − Y. The "− BE" pairs are the
Stage II methods only: they share BE's Stage I evader seed by seed (EVADE does not; its
difference from BE is in the across-seed table)."""


def adversary_sets(collected: dict) -> dict[str, dict]:
    """``{adversaries: {method: pooled results}}`` of :func:`darl.reproduce.tables.collect`'s
    dict: ``"experts"`` (the available methods of Table 1), then each sensitivity set."""
    sets = {"experts": {m: e for m, e in collected["methods"].items() if e.get("available")}}
    return sets | collected.get("sensitivity", {})


def pair_comparison(collected: dict, pairs=PAIRS) -> dict[str, dict[str, dict]]:
    """``{adversaries: {"X − Y": paired_differences(X's, Y's success per seed) | {"x", "y"}}}``
    for the ``pairs`` (X, Y) where both methods ran against that adversary set (fractions,
    not %; see :func:`darl.evaluate.stats.paired_differences` for the keys)."""
    out: dict[str, dict[str, dict]] = {}
    for spec, by_m in adversary_sets(collected).items():
        rows = {}
        for x, y in pairs:
            if x in by_m and y in by_m:
                d = paired_differences(
                    by_m[x]["success"]["per_seed"], by_m[y]["success"]["per_seed"]
                )
                rows[f"{x} − {y}"] = {"x": x, "y": y, **d}
        if rows:
            out[spec] = rows
    return out


def pp(v: float | None) -> str:
    """A difference of two rates in signed percentage points (``—`` for ``None``)."""
    return "—" if v is None else f"{100 * v:+.1f}"


def ci_pct(ci: list | None, signed: bool = False) -> str:
    """An interval of rates (or differences, ``signed``) in % as ``[lo, hi]``."""
    if ci is None:
        return "—"
    f = (lambda x: f"{100 * x:+.1f}") if signed else (lambda x: f"{100 * x:.1f}")
    return f"[{f(ci[0])}, {f(ci[1])}]"


def _p(row: dict) -> str:
    p, ci = row.get("p_improvement"), row.get("p_improvement_ci95")
    if p is None:
        return "—"
    return f"{p:.2f}" + ("" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]")


def pair_statement(name: str, row: dict) -> str:
    """One sentence on a pair row of :func:`pair_comparison`: which way its interval separates
    it from 0, or, when it does not, the largest difference the data leave possible (the
    interval end farthest from 0, in pp)."""
    ci = row.get("ci95")
    if ci is None:
        return f"{name}: no interval (fewer than two common seeds)."
    if separated(ci):
        side = "above" if ci[0] > 0 else "below"
        return f"{name}: separated from 0 ({side}; {ci_pct(ci, True)} pp)."
    big = largest_possible_difference(ci)
    return (
        f"{name}: not separated from 0 ({ci_pct(ci, True)} pp); the largest difference the "
        f"data leave possible is {pp(big)} pp."
    )


def pairs_markdown(collected: dict, pairs=PAIRS) -> str:
    """The pair table of :func:`pair_comparison`: per adversary set and pair X − Y, the seeds,
    the difference per seed (pp), its mean with the 95% percentile bootstrap interval over the
    seeds (B = 10000, fixed RNG seed) and the Student-t interval (clipped to [-100, 100]), P(X >
    Y) over the seeds with its bootstrap interval, and for a pair whose bootstrap interval holds
    0 the largest difference the data leave possible. Empty when no pair ran."""
    lines = []
    for spec, rows in pair_comparison(collected, pairs).items():
        for name, r in rows.items():
            per = ", ".join(pp(r["differences"][k]) for k in r["keys"])
            t = r["t_ci95"]
            t = None if t is None else [max(-1.0, t[0]), min(1.0, t[1])]
            big = "—" if separated(r["ci95"]) else pp(largest_possible_difference(r["ci95"]))
            lines.append(
                f"| {spec} | {name} | {len(r['keys'])} | {per} | {pp(r['mean'])} "
                f"{ci_pct(r['ci95'], True)} | {ci_pct(t, True)} | {_p(r)} | {big} |"
            )
    if not lines:
        return ""
    head = (
        "| adversaries | X − Y | seeds | per seed (pp) "
        f"| mean (pp) [{BOOTSTRAP_LABEL}] | [95% t CI] (pp) "
        f"| P(X > Y) [{BOOTSTRAP_LABEL}] | largest difference possible (pp) |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )
    return head + "\n".join(lines) + "\n"


PAIRS_NOTE = (
    "Differences of success rates paired by training seed (seed s of every Stage II method "
    "starts from seed s's BE and meets the same evaluation episodes), in percentage points. "
    f"Mean: {BOOTSTRAP_LABEL} (resampling the seeds with replacement, fixed RNG seed; it "
    "stays inside [-100, 100] pp but under-covers with few seeds); the Student-t interval "
    "(clipped to [-100, 100]) is shown for continuity. P(X > Y): the probability of "
    "improvement over seeds as rliable defines it (the share of all pairs of seeds (i, j) "
    "with X's seed i above Y's seed j, ties counting one half), with a percentile bootstrap "
    "interval resampling each method's seeds. A pair whose interval holds 0 is not separated; "
    "the last column then gives the interval end farthest from 0, the largest difference the "
    "data leave possible."
)
"""The paragraph the report puts above :func:`pairs_markdown`."""
