"""The training games of Stage II runs, per seed: a selection signal that is not the test set.

    python scripts/training_games.py 'DARL=runs/s2_darl/seed{s}' \\
        'MA=runs/s2_ma/seed{s}' [--seeds 0-4] [--last 10]

Each ``NAME=PATTERN`` names a `darl train stage2 --out` directory of seed ``{s}``. From its
``metrics.jsonl`` prints, per seed: the handover step and the evader's (BE's) win rate there
(``handover/*``), the evader's training success % over the first 5 and the last ``--last``
evader-phase chunks (``train/success_rate``, every training episode that ended in the chunk,
the unopposed ones of ``stage2.unopposed_fraction`` included) with the time-out % of the
last. A seed whose run has no final ``evader.msgpack`` is skipped. Reads nothing of the test
protocol, so it may choose between levers (the selection rule: never choose on the test experts).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if key in r]
    return sum(vals) / len(vals) if vals else float("nan")


def summary(run: Path, last: int) -> dict | None:
    if not (run / "evader.msgpack").exists():
        return None
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    chunks = [r for r in rows if "train/success_rate" in r]
    evader = [r for r in chunks if r.get("train/phase_evader", 0.0) > 0.5]
    hand = next((r for r in rows if "handover/t_switch" in r), {})
    return {
        "t_switch": hand.get("handover/t_switch", float("nan")),
        "handover_win": 100 * hand.get("handover/win_rate", float("nan")),
        "first": 100 * mean(evader[:5], "train/success_rate"),
        "last": 100 * mean(evader[-last:], "train/success_rate"),
        "timeout": 100 * mean(evader[-last:], "train/timeout_rate"),
    }


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="NAME=PATTERN, PATTERN with {s} for the seed")
    ap.add_argument("--seeds", default="0-4", help="a seed or a range, e.g. 0-4 (default)")
    ap.add_argument("--last", type=int, default=10, help="evader-phase chunks at the end")
    args = ap.parse_args()
    if args.last < 1:
        ap.error(f"--last must be >= 1, got {args.last}")
    print(
        "| run | seed | handover step | BE's win % at the handover | training success % "
        f"(first 5 evader chunks) | (last {args.last}) | time-out % (last) |"
    )
    print("|---|---|---|---|---|---|---|")
    for spec in args.runs:
        name, sep, pattern = spec.partition("=")
        if not sep or "{s}" not in pattern:
            ap.error(f"each run must be NAME=PATTERN with {{s}}, got {spec!r}")
        got = []
        for s in seeds_of(args.seeds):
            row = summary(Path(pattern.format(s=s)), args.last)
            if row is None:
                continue
            got.append(row)
            print(
                f"| {name} | {s} | {row['t_switch']:.0f} | {row['handover_win']:.0f} | "
                f"{row['first']:.1f} | {row['last']:.1f} | {row['timeout']:.1f} |"
            )
        if got:
            m = {k: sum(r[k] for r in got) / len(got) for k in got[0]}
            print(
                f"| {name} | mean of {len(got)} | | {m['handover_win']:.0f} | {m['first']:.1f} | "
                f"{m['last']:.1f} | {m['timeout']:.1f} |"
            )


if __name__ == "__main__":
    main()
