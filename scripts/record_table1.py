"""Copy a reproduction's Table 1 into the record behind docs/results.md (docs/data/results.json).

    .venv/bin/python scripts/record_table1.py runs/t1 --key table1 [--markdown]

The entry is :func:`darl.reproduce.datafile.table1_entry` (what ``darl report ROOT --pages``
writes for the key ``table1``, the pages' blocks rewritten with it); this script stores it under
any key and, with ``--markdown``, prints the notebook's tables made from it.

Reads the finished jobs of the reproduction root ``ROOT`` (its ``plan.json`` and each
evaluation's ``result.json``, through :func:`darl.reproduce.tables.collect`) and writes, under
``KEY`` of the JSON file, per method: success / failure / time-out % per training seed against
the experts, the pooled rates, success per seed against ``zero``, ``lqr-experts,R=1000`` and
``experts,c=strong``; then every method's success minus BE's and DARL's minus SA's, MA's and
NSA's, paired by seed, each with its 95% t-interval (pp), and the same pairs against ``zero``
and ``lqr-experts,R=1000``. ``--command`` and ``--source`` are stored beside them. Prints the
entry, or with ``--markdown`` the tables of docs/results.md made from it (Table 1, the other
adversary sets, DARL against the other methods). Only the numbers the jobs wrote are used; a
method without results is left out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import bootstrap_interval
from darl.reproduce.datafile import table1_entry, write_pages
from darl.reproduce.jobs import METHODS

ROOT = Path(__file__).resolve().parent.parent


def _mci(values: list) -> str:
    v = [x for x in values if x is not None]
    m = sum(v) / len(v)
    ci = bootstrap_interval(v)
    if ci is None:
        return f"{m:.1f}"
    return f"{m:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def _pp(p: dict | None) -> str:
    if not p:
        return "—"
    s = f"{p['mean']:+.1f}"
    if p["ci95"]:
        s += f" [{p['ci95'][0]:+.1f}, {p['ci95'][1]:+.1f}]"
    above = sum(1 for d in p["per_seed"] if d > 0)
    return s + f", {above} of {len(p['per_seed'])} above"


def _seeds(values: list) -> str:
    return " / ".join("–" if v is None else f"{v:.1f}" for v in values)


def markdown(e: dict) -> str:
    ms = [m for m in METHODS if m in e["methods"]]
    out = [
        "| method | paper failure | paper success | ours failure | ours success | success "
        "per seed | − BE (pp) | time-out / collision % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in ms:
        r = e["methods"][m]
        pf, ps = PAPER_TABLE1[m]
        pb = e.get("paired_minus_BE_experts_pp", {}).get(m)
        po = r["pooled"]
        out.append(
            f"| {m} | {pf:g} | {ps:g} | {_mci(r['experts']['failure'])} | "
            f"{_mci(r['experts']['success'])} | {_seeds(r['experts']['success'])} | "
            f"{_pp(pb)} | {po['timeout']:.1f} / {po['collision']:.1f} |"
        )
    out += [
        "",
        "| method | `zero` | % of BE's | `lqr-experts,R=1000` | − BE (pp) | `experts,c=strong` |",
        "|---|---|---|---|---|---|",
    ]
    be = e["methods"].get("BE", {})
    for m in ms:
        r = e["methods"][m]
        z, bz = r.get("zero_success"), be.get("zero_success")
        share = "—"
        if z and bz and m not in ("BE", "EVADE"):
            share = " / ".join(
                "–" if a is None or not b else f"{100 * a / b:.0f}"
                for a, b in zip(z, bz, strict=True)
            )
        lq = r.get("lqr_experts_R1000_success")
        pl = e.get("paired_minus_BE_lqr-experts,R=1000_pp", {}).get(m)
        st = r.get("experts_strong_success")
        out.append(
            f"| {m} | {_seeds(z) if z else '—'} | {share} | "
            f"{_seeds(lq) if lq else '—'} | {_pp(pl) if m != 'BE' else '—'} | "
            f"{_seeds(st) if st else '—'} |"
        )
    out += [
        "",
        "| DARL − | `experts` (pp) | `zero` (pp) | `lqr-experts,R=1000` (pp) |",
        "|---|---|---|---|",
    ]
    for m in ("SA", "MA", "NSA"):
        cols = [
            e.get(f"paired_stage2_{s}_pp", {}).get(f"DARL-{m}")
            for s in ("experts", "zero", "lqr-experts,R=1000")
        ]
        out.append(f"| {m} | " + " | ".join(_pp(c) for c in cols) + " |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=Path)
    p.add_argument("--key", required=True)
    p.add_argument("--repo", type=Path, default=ROOT)
    p.add_argument("--command", default=None)
    p.add_argument("--source", default=None)
    p.add_argument("--markdown", action="store_true", help="print the tables, write nothing")
    args = p.parse_args()
    if args.markdown:
        print(markdown(table1_entry(args.root)))
        return
    for line in write_pages(args.root, args.repo, args.key, args.command, args.source):
        print(line)


if __name__ == "__main__":
    main()
