"""How the reader pages write the data file's numbers: the method and pair lists, the page's
minus sign, a mean with its bootstrap interval, a paired difference, and which pairs the
seeds order. Shared by the table blocks (:mod:`darl.reproduce.pages`) and the sentence blocks
(:mod:`darl.reproduce.pagetext`); every interval is the 95% percentile bootstrap over the
training seeds (:func:`darl.evaluate.stats.bootstrap_interval`)."""

from __future__ import annotations

from darl.evaluate.stats import bootstrap_interval, largest_possible_difference, separated

METHODS = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")
STAGE2 = ("SA", "MA", "DARL", "NSA")
PAIRS = (("DARL", "SA"), ("DARL", "MA"), ("DARL", "NSA"), ("MA", "SA"), ("NSA", "MA"))
"""The Stage II pairs X − Y of the results page's pair table."""
RULES = ("EVADE",)
"""Methods with no snapshots (nothing learned): no kept score."""


def minus(text: str) -> str:
    """The page's minus sign (U+2212) for ASCII hyphen-minus in numbers."""
    return text.replace("-", "\u2212")


def mean_ci(values: list[float]) -> str:
    mean = sum(values) / len(values)
    ci = bootstrap_interval(values)
    return f"{mean:.1f}" if ci is None else f"{mean:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def diff(values: list[float], base: list[float]) -> str:
    d = [a - b for a, b in zip(values, base, strict=True)]
    mean = sum(d) / len(d)
    ci = bootstrap_interval(d)
    if ci is None:
        return minus(f"{mean:+.1f}")
    return minus(f"{mean:+.1f} [{ci[0]:+.1f}, {ci[1]:+.1f}]")


def paper(v: float) -> str:
    return f"{v:g}"


def seeds(values: list[float] | None) -> str:
    if values is None:
        return "—"
    return " / ".join("–" if v is None else f"{v:.1f}" for v in values)


def ci_cell(d: dict) -> str:
    """A paired difference of the data file (``mean``, ``ci95``) as ``+m [lo, hi]``, bold
    when the interval excludes 0."""
    lo, hi = d["ci95"]
    cell = minus(f"{d['mean']:+.1f} [{lo:+.1f}, {hi:+.1f}]")
    return f"**{cell}**" if lo > 0 or hi < 0 else cell


def order_pairs(t: dict, score: str = "success") -> tuple[list[str], list[str]]:
    """(ordered, not ordered) among :data:`PAIRS` and each Stage II method − BE, against the
    experts, by the per-seed ``score`` (``success``: the final weights; ``steady``: the kept
    score) of the Table 1 methods ``t``. A pair is *ordered* when the bootstrap interval of
    its paired difference excludes 0 (``"DARL > SA (DARL − SA +m [lo, hi] pp)"``); every other
    pair comes with the largest difference its interval leaves possible
    (:func:`darl.evaluate.stats.largest_possible_difference`)."""
    ordered, open_ = [], []
    for x, y in (*PAIRS, *((m, "BE") for m in STAGE2)):
        a, b = t[x]["experts"][score], t[y]["experts"][score]
        d = [u - v for u, v in zip(a, b, strict=True)]
        ci = bootstrap_interval(d)
        cell = diff(a, b)
        if separated(ci):
            hi, lo = (x, y) if ci[0] > 0 else (y, x)
            ordered.append(f"{hi} > {lo} ({x} − {y} {cell} pp)")
        else:
            most = largest_possible_difference(ci)
            tail = "" if most is None else minus(f" (possibly {most:+.1f})")
            open_.append(f"{x} − {y} {cell}{tail}")
    return ordered, open_


def same_world(entry: dict | None, table: dict) -> dict | None:
    """``entry`` (another Table 1 entry of the data file) when it was measured in ``table``'s
    world (an entry without ``world`` is the 15 s world's), else ``None``: a column or row
    sits beside a table of the same world only."""
    if entry is None:
        return None
    world = table.get("world", "15 s world")
    return entry if entry.get("world", "15 s world") == world else None
