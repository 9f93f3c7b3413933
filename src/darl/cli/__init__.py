"""The ``darl`` command line (argparse only).

Each command lives in its own module of this package that exposes ``register(subparsers)``;
the parser it adds sets ``func=handler`` with ``handler(args) -> int | None``. Handlers import
the work they call when they run, so ``darl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from darl.cli import bench, evaluate, export, render, report, reproduce, train
from darl.cli.args import positive_int
from darl.errors import InsufficientMemory, TrainingDiverged

COMMANDS = (train, evaluate, render, reproduce, report, bench, export)


def _demo(args):
    from darl.viz.demo import run_demo

    run_demo(args.episodes, args.seed, args.out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darl", description="darl: divergent adversarial RL")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="expert adversaries vs the scripted go-to-goal evader")
    d.add_argument("--episodes", type=positive_int("--episodes"), default=200)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", type=Path, default=Path("runs/demo"))
    d.set_defaults(func=_demo)
    for module in COMMANDS:
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc = args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"darl: error: {e}", file=sys.stderr)
        return 2
    except (TrainingDiverged, InsufficientMemory) as e:
        print(f"darl: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("darl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `darl reproduce --list | head`
        sys.stderr.close()
        return 0
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
