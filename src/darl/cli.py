"""The ``darl`` command line.

Each command lives in its own module that exposes ``register(subparsers)``; the parser it adds
sets ``func=handler`` with ``handler(args) -> int | None``. ``darl bench`` targets register
themselves the same way on the bench sub-parsers with ``register_bench(subparsers)``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

# modules adding top-level commands, and modules adding ``darl bench`` targets
COMMAND_MODULES = (
    "darl.experiments.cli_train",
    "darl.experiments.cli_evaluate",
    "darl.experiments.cli_render",
    "darl.experiments.cli_reproduce",
    "darl.experiments.cli_report",
)
BENCH_MODULES = ("darl.experiments.bench_learner", "darl.experiments.bench_train")


def positive_int(name):
    """argparse type: an integer >= 1, with an error naming the option."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be an integer >= 1, got {text!r}"
            ) from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= 1, got {v}")
        return v

    return parse


def _demo(args):
    from darl.experiments.demo import run_demo

    run_demo(args.episodes, args.seed, args.out)


def _bench_envs(args):
    from darl.experiments.bench import bench_envs

    try:
        sizes = [int(s) for s in args.batch_sizes.split(",")]
    except ValueError:
        raise ValueError(
            f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}"
        ) from None
    bench_envs(sizes, args.steps, args.repeats, args.adapter_steps, args.out)


def _optional(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module:
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darl", description="darl: divergent adversarial RL")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="expert adversaries vs the scripted go-to-goal evader")
    d.add_argument("--episodes", type=positive_int("--episodes"), default=200)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", type=Path, default=Path("runs/demo"))
    d.set_defaults(func=_demo)

    b = sub.add_parser("bench", help="benchmarks (JSON on stdout)")
    bsub = b.add_subparsers(dest="target", required=True)
    be = bsub.add_parser("envs", help="vectorised env and adapter steps/s")
    be.add_argument("--batch-sizes", type=str, default="1,4,16,64,256,1024,4096")
    be.add_argument(
        "--steps",
        type=positive_int("--steps"),
        default=64,
        help="env steps per timed call and batch element",
    )
    be.add_argument("--repeats", type=positive_int("--repeats"), default=3)
    be.add_argument("--adapter-steps", type=positive_int("--adapter-steps"), default=2000)
    be.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    be.set_defaults(func=_bench_envs)
    for name in BENCH_MODULES:
        mod = _optional(name)
        if mod is not None:
            mod.register_bench(bsub)
    for name in COMMAND_MODULES:
        mod = _optional(name)
        if mod is not None:
            mod.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc = args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"darl: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("darl: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
