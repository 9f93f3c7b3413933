"""The ``darl`` command line (argparse only).

Each command lives in its own module of this package that exposes ``register(subparsers)``;
the parser it adds sets ``func=handler`` with ``handler(args) -> int | None``. Handlers import
the work they call when they run, so ``darl --help`` stays fast. Every parser is a
:class:`darl.cli.args.DarlParser` (help with descriptions, examples and defaults).
"""

from __future__ import annotations

import sys
from pathlib import Path

from darl.cli import bench, evaluate, export, render, report, reproduce, steady, train
from darl.cli.args import DarlParser, command, positive_int
from darl.errors import InsufficientMemory, TrainingDiverged

COMMANDS = (reproduce, report, train, evaluate, steady, render, export, bench)

DESCRIPTION = """\
darl reproduces "Satellite Chasers: Divergent Adversarial Reinforcement Learning to Engage
Intelligent Adversaries on Orbit" (Mehlman and Falco, arXiv 2409.17443) in JAX: an evader
spacecraft must fly to a goal 40 m away and back while two adversaries try to block or ram it.

  Stage I    the evader learns obstacle avoidance (SAC with a curriculum): method BE
  Stage II   adversary policies train against that evader, then the evader against them:
             SA (one adversary policy), MA (two, no divergence loss), DARL (two, pushed
             apart by a divergence loss, sine output), NSA (as DARL, linear output)
  EVADE      a planning baseline that needs no training

To start: `darl demo` shows the game; `darl reproduce --preset smoke` checks in minutes
that the whole pipeline runs; `darl reproduce --preset quick` (about 45 minutes per seed on a
2-core CPU) or `--preset paper` (a GPU job) gives numbers. The rules, test protocol and
methods are in docs/spec.md; `darl COMMAND --help` explains each command."""

EXAMPLES = """\
examples:
  darl demo                                                 # the game in a minute
  darl reproduce --preset smoke --seeds 1 --out runs/smoke  # every method, tiny budgets
  darl report runs/smoke                                    # rewrite its report
  darl train stage1 --preset quick --out runs/s1
  darl train stage2 --method DARL --stage1 runs/s1 --out runs/darl
  darl evaluate --evader runs/darl --evader evade --adversaries experts --out runs/eval
  darl render --evader runs/darl --adversaries experts,c=strong --out runs/render"""


def _version() -> str:
    """The installed distribution's version (the source tree's when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("darl")
    except PackageNotFoundError:
        import darl

        return darl.__version__


def _demo(args):
    from darl.viz.demo import run_demo

    run_demo(args.episodes, args.seed, args.out)


def _add_demo(sub) -> None:
    d = command(
        sub,
        "demo",
        help="expert adversaries vs the scripted go-to-goal evader (rates and a 3D PNG)",
        description="Play test-protocol episodes of the expert adversaries against the "
        "scripted evader, which flies straight to its goal and ignores them. Prints the "
        "outcome rates with 95% Wilson intervals and writes trajectory.png and demo.json "
        "into --out. Needs no training; takes about a minute.",
        examples="  darl demo\n  darl demo --episodes 1000 --seed 3 --out runs/demo3",
    )
    d.add_argument(
        "--episodes", type=positive_int("--episodes"), default=200, help="episodes to play"
    )
    d.add_argument("--seed", type=int, default=0, help="random seed of the episode starts")
    d.add_argument(
        "--out", type=Path, default=Path("runs/demo"), metavar="DIR", help="output directory"
    )
    d.set_defaults(func=_demo)


def build_parser() -> DarlParser:
    p = DarlParser(prog="darl", description=DESCRIPTION, epilog=EXAMPLES)
    p.add_argument("--version", action="version", version=f"darl {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")
    _add_demo(sub)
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
