"""Evaluations of several evaders side by side, paired by training seed, from `darl evaluate`.

    python scripts/paired_evals.py 'BE=runs/h3/eval_be/seed{s}' \\
        'ramp=runs/h3/eval_darl_ramp/seed{s}' 'DARL=runs/h3/eval_darl/seed{s}' \\
        --pair ramp:BE --pair DARL:BE --pair ramp:DARL

Each column is ``NAME=PATTERN``, ``PATTERN`` a `darl evaluate --out` directory with ``{s}``
for the training seed (one evader per directory, or ``NAME=PATTERN@K`` for its K-th evader,
0-based, when the evaluation played several). For every adversary set prints, per seed, success
% (failure %, time-out %) of each column, then each ``--pair A:B`` as the per-seed success
differences A - B (pp), how many lie above 0 and their mean with its 95% t-interval over the
seeds both hold (:func:`darl.evaluate.stats.paired_differences`), and A's success against
``zero`` as a share of B's. Reads only the evaluation files.
"""

from __future__ import annotations

import argparse
import glob
import json
import os

from darl.evaluate.stats import paired_differences


def load(pattern: str) -> dict:
    """{adversaries: {seed: (success %, failure %, time-out %)}} of one column."""
    pattern, _, k = pattern.partition("@")
    index = int(k) if k else None
    head, _, tail = pattern.partition("{s}")
    out: dict = {}
    for d in sorted(glob.glob(head + "*" + tail)):
        seed = d[len(head) : len(d) - len(tail)]
        f = os.path.join(d, "evaluation.json")
        if not seed.isdigit() or not os.path.isfile(f):
            continue
        rows = json.load(open(f))
        evaders = list(dict.fromkeys(r["evader"] for r in rows))
        want = evaders[index or 0]
        for r in rows:
            if r["evader"] != want:
                continue
            n = r["episodes"]
            out.setdefault(r["adversaries"], {})[int(seed)] = (
                100 * r["success"]["rate"],
                100 * r["failure"]["rate"],
                100 * r["causes"]["timeout"] / n,
            )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("columns", nargs="+", help="NAME=PATTERN with {s} for the seed")
    ap.add_argument("--pair", action="append", default=[], help="A:B, repeatable")
    a = ap.parse_args(argv)
    cols = dict(c.split("=", 1) for c in a.columns)
    data = {name: load(p) for name, p in cols.items()}
    advs = sorted({adv for d in data.values() for adv in d}, key=lambda s: (s != "experts", s))
    for adv in advs:
        seeds = sorted({s for d in data.values() for s in d.get(adv, {})})
        print(f"\n### {adv}\n")
        print("| seed | " + " | ".join(cols) + " |")
        print("|---|" + "---|" * len(cols))
        for s in seeds:
            cells = []
            for name in cols:
                v = data[name].get(adv, {}).get(s)
                cells.append(f"{v[0]:.1f} ({v[1]:.1f}, {v[2]:.1f})" if v else "-")
            print(f"| {s} | " + " | ".join(cells) + " |")
        for pair in a.pair:
            x, y = pair.split(":")
            ax, by = data[x].get(adv, {}), data[y].get(adv, {})
            r = paired_differences(
                {s: v[0] for s, v in ax.items()}, {s: v[0] for s, v in by.items()}
            )
            d = list(r["differences"].values())
            if not d:
                continue
            ci = f" [{r['ci95'][0]:+.1f}, {r['ci95'][1]:+.1f}]" if r["ci95"] else ""
            above = sum(v > 0 for v in d)
            per = ", ".join(f"{v:+.1f}" for v in d)
            line = f"- {x} − {y}: {per}; {above} of {len(d)} above 0; mean {r['mean']:+.1f}{ci}"
            if adv == "zero":
                share = [100 * ax[s][0] / by[s][0] for s in sorted(set(ax) & set(by)) if by[s][0]]
                line += f"; {x} as % of {y}: " + ", ".join(f"{v:.0f}" for v in share)
            print(line)


if __name__ == "__main__":
    main()
