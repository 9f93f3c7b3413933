"""The ``darl`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _positive_int(name):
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="darl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="expert adversaries vs the scripted go-to-goal evader")
    d.add_argument("--episodes", type=_positive_int("--episodes"), default=200)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", type=Path, default=Path("runs/demo"))

    b = sub.add_parser("bench", help="benchmarks (JSON on stdout)")
    bsub = b.add_subparsers(dest="target", required=True)
    be = bsub.add_parser("envs", help="vectorised env and adapter steps/s")
    be.add_argument("--batch-sizes", type=str, default="1,4,16,64,256,1024,4096")
    be.add_argument(
        "--steps",
        type=_positive_int("--steps"),
        default=64,
        help="env steps per timed call and batch element",
    )
    be.add_argument("--repeats", type=_positive_int("--repeats"), default=3)
    be.add_argument("--adapter-steps", type=_positive_int("--adapter-steps"), default=2000)
    be.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "demo":
            from darl.experiments.demo import run_demo

            run_demo(args.episodes, args.seed, args.out)
        elif args.command == "bench" and args.target == "envs":
            from darl.experiments.bench import bench_envs

            try:
                sizes = [int(s) for s in args.batch_sizes.split(",")]
            except ValueError:
                raise ValueError(  # noqa: B904
                    f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}"
                )
            bench_envs(sizes, args.steps, args.repeats, args.adapter_steps, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"darl: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("darl: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
