"""``darl steady``: a run's evader scored at several endpoints from its actor snapshots
(:mod:`darl.evaluate.steady`): final weights, the mean of the last snapshots, and an EMA of
the actor's weights, each with its within-run spread.

Usage::

    darl steady runs/darl/seed0 runs/darl/seed1 --adversaries zero --adversaries lqr-experts@0.6 \\
                --episodes 200 --out runs/steady.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from darl.cli.args import check_controller, command, positive_int
from darl.cli.render import ADVERSARIES_HELP, add_player_options


def _decay(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--decay must be a number in [0, 1), got {text!r}"
        ) from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"--decay must be in [0, 1), got {v}")
    return v


def register(subparsers) -> argparse.ArgumentParser:
    s = command(
        subparsers,
        "steady",
        help="score runs at their last snapshots: final, mean of the last K, weight EMA",
        description="Read each run's evader at its last --endpoints actor snapshots (a run "
        "trained with --set run.snapshot_interval=STEPS) three ways: the snapshot itself "
        "(final weights), the mean success of the --window snapshots ending there, and an "
        "exponential moving average of the actor's weights over the snapshots (--decay per "
        "snapshot). Every player meets the same fixed episode starts of the run's test "
        "world. Prints each score's mean and within-run standard deviation per adversary set "
        "and writes them all to --out (JSON).",
        examples="  darl steady runs/darl/seed0 --adversaries zero --adversaries lqr-experts@0.6\n"
        "  darl steady runs/darl/seed* --endpoints 5 --window 5 --decay 0.8 --out steady.json",
    )
    s.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run directories")
    s.add_argument(
        "--adversaries",
        action="append",
        metavar="SPEC",
        help=ADVERSARIES_HELP + "; repeatable (default: zero, lqr-experts@0.6, "
        "lqr-experts,R=1000: the validation suite)",
    )
    s.add_argument(
        "--endpoints",
        type=positive_int("--endpoints"),
        default=5,
        help="the last snapshots each score is read at (its spread is over these)",
    )
    s.add_argument(
        "--window",
        type=positive_int("--window"),
        default=5,
        help="snapshots averaged by the mean_last score",
    )
    s.add_argument("--decay", type=_decay, default=0.8, help="EMA decay per snapshot")
    s.add_argument(
        "--episodes", type=positive_int("--episodes"), default=200, help="per player and set"
    )
    s.add_argument("--seed", type=int, default=7, help="seed of the episode starts")
    s.add_argument(
        "--batch", type=positive_int("--batch"), default=500, help="episodes per compiled call"
    )
    s.add_argument("--out", type=Path, default=None, metavar="FILE", help="JSON output")
    add_player_options(s)
    s.set_defaults(func=run)
    return s


def run(args) -> int:
    check_controller("--controller", args.controller)
    from rich.console import Console
    from rich.table import Table

    from darl.evaluate.steady import SCORES, VALIDATION_SUITE, steady_scores

    sets = args.adversaries or list(VALIDATION_SUITE)
    results = []
    table = Table("run", "adversaries", *(f"{k} mean / sd %" for k in SCORES))
    for r in args.runs:
        res = steady_scores(
            r,
            sets,
            endpoints=args.endpoints,
            window=args.window,
            decay=args.decay,
            episodes=args.episodes,
            seed=args.seed,
            batch=args.batch,
            actions=args.evader_actions,
            controller=None if args.controller is None else str(args.controller),
        )
        results.append(res)
        for spec, v in res["sets"].items():
            cells = [f"{100 * v[k]['mean']:.1f} / {100 * v[k]['sd']:.1f}" for k in SCORES]
            table.add_row(str(r), spec, *cells)
    Console().print(table)
    if args.out is not None:
        from darl.files import atomic_write_text

        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, json.dumps(results, indent=1))
        print(f"wrote {args.out}")
    return 0
