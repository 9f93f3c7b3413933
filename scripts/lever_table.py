"""Several Stage II lever runs side by side, each paired by seed with a reproduction's BE.

    python scripts/lever_table.py runs/repro_quick \\
        'DARL+levers=runs/lever_set/eval_seed{s}' 'MA+levers=runs/lever_set_ma/eval_seed{s}' \\
        --pair DARL+levers:MA+levers [--root-methods DARL,MA]

Each lever is ``NAME=PATTERN``, ``PATTERN`` the `darl evaluate --out` directory of seed
``{s}``. ``--root-methods`` adds the reproduction's own methods (by their names) as columns.
For every adversary set prints, per seed, success % (failure %, time-out %) of BE and of each
column; then each column minus BE paired by seed (the per-seed differences, how many seeds lie
above 0, the mean with its 95% t-interval) and the same for every ``--pair A:B``; and each
column's success against `zero` as a share of its seed's BE (stalling). Reads only the
evaluation files; pairs only the seeds both sides hold.

``--summary`` prints instead one row per column: its seeds, − BE against the experts (seeds
above 0, mean and 95% t-interval), its lowest `zero` success as a share of BE's, − BE against
`lqr-experts,R=1000`, and its mean time-out % against the experts.
"""

from __future__ import annotations

import argparse

from lever_pairs import cell, load, load_evaluations, paired


def of_method(cells: dict, method: str | None = None) -> dict:
    """{adversaries: {seed: rates}} of one method (any method when ``None``) of a loaded set."""
    return {adv: v for (adv, m), v in cells.items() if method is None or m == method}


def diff_line(name: str, a: dict, b: dict) -> str:
    d, summary = paired(a, b)
    if not d:
        return f"- {name}: no common seeds"
    above = sum(x > 0 for x in d)
    per = ", ".join(f"{x:+.1f}" for x in d)
    return f"- {name}: {per}; above 0 on {above} of {len(d)}; mean {summary}"


def zero_kept(c: dict, be: dict) -> list[float]:
    """A column's success against `zero` as a % of its seed's BE, per seed (seed order)."""
    v, b = c.get("zero", {}), be.get("zero", {})
    return [100 * v[s][0] / b[s][0] for s in sorted(v) if s in b and b[s][0] > 0]


def summary_row(name: str, c: dict, be: dict) -> str:
    """One ``--summary`` row (see the module docstring)."""
    ex, lqr = c.get("experts", {}), c.get("lqr-experts,R=1000", {})
    d, mean = paired(ex, be.get("experts", {}))
    above = f"{sum(x > 0 for x in d)} of {len(d)}" if d else "-"
    kept = zero_kept(c, be)
    _, lqr_mean = paired(lqr, be.get("lqr-experts,R=1000", {}))
    tout = f"{sum(v[2] for v in ex.values()) / len(ex):.0f}" if ex else "-"
    zero_min = f"{min(kept):.0f}" if kept else "-"
    seeds = ",".join(str(s) for s in sorted(ex))
    return f"| {name} | {seeds} | {above} | {mean} | {zero_min} | {lqr_mean} | {tout} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("base", help="a `darl reproduce` root (its BE is the baseline)")
    ap.add_argument("levers", nargs="*", help="NAME=PATTERN, PATTERN with {s} for the seed")
    ap.add_argument("--root-methods", default="", help="the root's methods to show, e.g. DARL,MA")
    ap.add_argument("--pair", action="append", default=[], help="A:B, two column names")
    ap.add_argument("--summary", action="store_true", help="one row per column (see above)")
    a = ap.parse_args()
    base = load(a.base)
    cols: dict[str, dict] = {}
    for m in filter(None, a.root_methods.split(",")):
        cols[m] = of_method(base, m)
    for spec in a.levers:
        name, sep, pattern = spec.partition("=")
        if not sep or "{s}" not in pattern:
            ap.error(f"lever {spec!r}: expected NAME=PATTERN with {{s}} in PATTERN")
        cols[name] = of_method(load_evaluations(pattern, name))
    pairs = [p.partition(":")[::2] for p in a.pair]
    for p, (x, y) in zip(a.pair, pairs, strict=True):
        if x not in cols or y not in cols:
            ap.error(f"--pair {p!r}: both names must be columns ({', '.join(cols)})")
    be = of_method(base, "BE")
    if a.summary:
        print(
            "| column | seeds | above BE (experts) | − BE, experts (pp) | `zero`, min % of BE "
            "| − BE, lqr-experts,R=1000 (pp) | time-out % (experts) |"
        )
        print("|---" * 7 + "|")
        for name, c in cols.items():
            print(summary_row(name, c, be))
        return
    advs = set(be) | {adv for c in cols.values() for adv in c}
    advs = sorted(advs, key=lambda s: (s != "experts", s))
    for adv in advs:
        print(f"\n### {adv}\n")
        names = ["BE", *cols]
        print("| seed | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        series = [be.get(adv, {})] + [c.get(adv, {}) for c in cols.values()]
        for s in sorted({s for v in series for s in v}):
            row = [cell(v[s]) if s in v else "-" for v in series]
            print(f"| {s} | " + " | ".join(row) + " |")
        print()
        for name, c in cols.items():
            print(diff_line(f"{name} - BE", c.get(adv, {}), be.get(adv, {})))
        for x, y in pairs:
            print(diff_line(f"{x} - {y}", cols[x].get(adv, {}), cols[y].get(adv, {})))
        if adv == "zero":
            for name, c in cols.items():
                kept = zero_kept(c, be)
                if kept:
                    print(
                        f"- {name}: % of BE's `zero` success per seed: "
                        + ", ".join(f"{k:.0f}" for k in kept)
                        + f" (min {min(kept):.0f})"
                    )


if __name__ == "__main__":
    main()
