"""Copy a reproduction's Table 1 into the record behind docs/results.md (docs/data/results.json).

    .venv/bin/python scripts/record_table1.py runs/t1 --key table1 [--data docs/data/results.json]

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
import json
from pathlib import Path

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import paired_differences, t_interval
from darl.files import read_json
from darl.reproduce.jobs import METHODS
from darl.reproduce.tables import collect
from darl.viz.figures import job_done, plan_jobs

ROOT = Path(__file__).resolve().parent.parent
SETS = {
    "zero": "zero_success",
    "lqr-experts,R=1000": "lqr_experts_R1000_success",
    "experts,c=strong": "experts_strong_success",
}


def pct(x: float | None) -> float | None:
    return None if x is None else round(100.0 * x, 1)


def per_seed_causes(root: Path, plan: dict, method: str) -> dict[str, dict[str, float]]:
    """{seed: {cause: %}} of ``method``'s evaluations against the experts."""
    out = {}
    for j in plan_jobs(plan, "eval"):
        if j["inputs"]["method"] == method and job_done(root, j):
            r = read_json(root / j["out"] / "result.json")
            n = r["episodes"]
            out[str(r["training_seed"])] = {c: 100.0 * v / n for c, v in r["causes"].items()}
    return out


def pairs(by_m: dict, a: str, b: str) -> dict | None:
    if a not in by_m or b not in by_m:
        return None
    d = paired_differences(by_m[a]["success"]["per_seed"], by_m[b]["success"]["per_seed"])
    ci = d["ci95"]
    return {
        "per_seed": [pct(d["differences"][k]) for k in d["keys"]],
        "mean": pct(d["mean"]),
        "ci95": None if ci is None else [pct(ci[0]), pct(ci[1])],
    }


def entry(root: Path) -> dict:
    plan = json.loads((root / "plan.json").read_text())
    col = collect(root, plan)
    methods = {m: e for m, e in col["methods"].items() if e.get("available")}
    sens = col.get("sensitivity", {})
    seeds = sorted({int(s) for e in methods.values() for s in e["success"]["per_seed"]})
    out: dict = {"seeds": seeds, "methods": {}}
    for m, e in methods.items():
        order = [str(s) for s in seeds]
        causes = per_seed_causes(root, plan, m)
        row = {
            "experts": {
                "success": [pct(e["success"]["per_seed"].get(s)) for s in order],
                "failure": [pct(e["failure"]["per_seed"].get(s)) for s in order],
                "timeout": [
                    round(causes[s].get("timeout", 0.0), 1) if s in causes else None for s in order
                ],
            },
            "pooled": {
                "success": pct(e["success"]["rate"]),
                "success_wilson95": [pct(v) for v in e["success"]["ci95"]],
                "failure": pct(e["failure"]["rate"]),
                "collision": pct(e["causes"].get("collision", 0) / e["episodes"]),
                "timeout": pct(e["causes"].get("timeout", 0) / e["episodes"]),
            },
        }
        for spec, key in SETS.items():
            if m in sens.get(spec, {}):
                row[key] = [pct(sens[spec][m]["success"]["per_seed"].get(s)) for s in order]
        out["methods"][m] = row
    sets = {"experts": methods, **{s: sens[s] for s in ("zero", "lqr-experts,R=1000") if s in sens}}
    for spec, by_m in sets.items():
        key = f"_{spec}"
        out[f"paired_minus_BE{key}_pp"] = {
            m: p for m in by_m if m != "BE" and (p := pairs(by_m, m, "BE")) is not None
        }
        out[f"paired_DARL_minus{key}_pp"] = {
            m: p for m in ("SA", "MA", "NSA") if (p := pairs(by_m, "DARL", m)) is not None
        }
    return out


def _mci(values: list) -> str:
    v = [x for x in values if x is not None]
    m = sum(v) / len(v)
    ci = t_interval(v)
    if ci is None:
        return f"{m:.1f}"
    return f"{m:.1f} [{max(0.0, ci[0]):.1f}, {min(100.0, ci[1]):.1f}]"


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
        pb = e["paired_minus_BE_experts_pp"].get(m)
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
                "–" if a is None or b is None else f"{100 * a / b:.0f}"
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
            e.get(f"paired_DARL_minus_{s}_pp", {}).get(m)
            for s in ("experts", "zero", "lqr-experts,R=1000")
        ]
        out.append(f"| {m} | " + " | ".join(_pp(c) for c in cols) + " |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=Path)
    p.add_argument("--key", required=True)
    p.add_argument("--data", type=Path, default=ROOT / "docs" / "data" / "results.json")
    p.add_argument("--command", default=None)
    p.add_argument("--source", default=None)
    p.add_argument("--markdown", action="store_true", help="print the tables, write nothing")
    args = p.parse_args()
    if args.markdown:
        print(markdown(entry(args.root)))
        return
    data = json.loads(args.data.read_text())
    e = entry(args.root)
    if args.command:
        e = {"command": args.command, **e}
    if args.source:
        e = {"source": args.source, **e}
    data[args.key] = e
    args.data.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
    print(json.dumps(e, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
