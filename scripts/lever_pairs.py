"""Paired comparison of two `darl reproduce` roots (a lever against its baseline), by seed.

    python scripts/lever_pairs.py BASE_ROOT LEVER_ROOT [--methods BE,DARL]
    python scripts/lever_pairs.py BASE_ROOT 'runs/lever_set/eval_seed{s}' --method DARL

The lever is a reproduction root, or (second form) `darl evaluate --out` directories of a
Stage II lever run per seed (``{s}``: the seed), standing for method ``--method``.

For every adversary set (the test `experts` and each sensitivity variant) and method, prints the
success % (failure %, time-out %) of each seed in both roots, and the paired difference
lever - base with its 95% t-interval over the seeds that finished in both; then, inside each
root, DARL - BE paired by seed. Reads the evaluation jobs' result.json only.
"""

from __future__ import annotations

import argparse
import glob
import json
import os

from darl.evaluate.stats import paired_differences


def rates(r: dict) -> tuple[float, float, float]:
    """(success %, failure %, time-out %) of one evaluation result."""
    n = r["episodes"]
    return 100 * r["success"]["rate"], 100 * r["failure"]["rate"], 100 * r["causes"]["timeout"] / n


def load(root: str) -> dict:
    """{(adversaries, method): {seed: (success %, failure %, time-out %)}}"""
    out: dict = {}
    pats = ("seed*/eval/*/result.json", "seed*/sensitivity/*/*/result.json")
    for pat in pats:
        for f in glob.glob(os.path.join(root, pat)):
            r = json.load(open(f))
            seed = int(f[len(root) :].strip("/").split("/")[0][4:])
            out.setdefault((r["adversaries"], r["method"]), {})[seed] = rates(r)
    return out


def load_evaluations(pattern: str, method: str) -> dict:
    """The same cells from `darl evaluate` outputs: ``pattern`` with ``{s}`` for the seed."""
    out: dict = {}
    head, _, tail = pattern.partition("{s}")
    for d in glob.glob(head + "*" + tail):
        seed = d[len(head) : len(d) - len(tail)]
        f = os.path.join(d, "evaluation.json")
        if not seed.isdigit() or not os.path.isfile(f):
            continue
        for r in json.load(open(f)):
            out.setdefault((r["adversaries"], method), {})[int(seed)] = rates(r)
    return out


def paired(a: dict, b: dict) -> tuple[list[float], str]:
    """Success differences a - b (pp) over the seeds both hold, and their mean with its 95%
    t-interval (darl.evaluate.stats.paired_differences)."""
    r = paired_differences({s: v[0] for s, v in a.items()}, {s: v[0] for s, v in b.items()})
    d = list(r["differences"].values())
    if not d:
        return d, "-"
    ci = f" [{r['ci95'][0]:+.1f}, {r['ci95'][1]:+.1f}]" if r["ci95"] else ""
    return d, f"{r['mean']:+.1f}{ci} ({len(d)} seed{'s' if len(d) > 1 else ''})"


def cell(v) -> str:
    return f"{v[0]:.1f} ({v[1]:.1f}, {v[2]:.1f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("base")
    ap.add_argument("lever")
    ap.add_argument("--methods", default="BE,DARL")
    ap.add_argument("--method", default="DARL", help="the method a {s} lever pattern stands for")
    a = ap.parse_args()
    base = load(a.base)
    if "{s}" in a.lever:
        lever = load_evaluations(a.lever, a.method)
        # the lever's method against the base's BE, paired by seed, under the lever's name
        for (adv, m), v in list(base.items()):
            if m == "BE":
                lever.setdefault((adv, "BE"), v)
    else:
        lever = load(a.lever)
    methods = a.methods.split(",")
    advs = sorted({k[0] for k in base} | {k[0] for k in lever}, key=lambda s: (s != "experts", s))
    for adv in advs:
        print(f"\n### {adv}\n")
        print("| method | seed | base | lever | lever - base |")
        print("|---|---|---|---|---|")
        for m in methods:
            b, v = base.get((adv, m), {}), lever.get((adv, m), {})
            for s in sorted(set(b) | set(v)):
                d = f"{v[s][0] - b[s][0]:+.1f}" if s in b and s in v else "-"
                print(
                    f"| {m} | {s} | {cell(b[s]) if s in b else '-'} | "
                    f"{cell(v[s]) if s in v else '-'} | {d} |"
                )
            print(f"| {m} | paired mean | | | {paired(v, b)[1]} |")
        for name, root in (("base", base), ("lever", lever)):
            d, summary = paired(root.get((adv, "DARL"), {}), root.get((adv, "BE"), {}))
            if d:
                print(f"\nDARL - BE in {name}: {', '.join(f'{x:+.1f}' for x in d)}; mean {summary}")


if __name__ == "__main__":
    main()
