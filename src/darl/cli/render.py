"""``darl render``: one episode as a static PNG and an offline interactive HTML replay.

Usage::

    darl render [--evader SPEC] [--adversaries SPEC] [--seed S] [--out DIR]
                [--protocol test|train] [--preset P] [--stride N]

See :mod:`darl.evaluate.players` for the specs, :mod:`darl.evaluate.plugins` for the
``module:callable`` plugin protocol and :mod:`darl.viz.render` for what is drawn.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# kept in sync with darl.evaluate.players / render (tested); not imported here so that
# building the ``darl`` parser stays cheap (no jax import)
EVADER_SPECS = ("scripted", "evade", "reactive", "sensed-reactive")
ADVERSARY_SPECS = (
    "experts",
    "blocker",
    "collider",
    "lqr-experts",
    "lqr-blocker",
    "lqr-collider",
    "zero",
    "random",
)
EVADER_ACTIONS = ("sample", "mean")
PROTOCOLS = ("test", "train")
MAX_FRAMES = 300


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``render`` command to the ``darl`` sub-parsers."""
    from darl.cli.args import positive_int

    r = subparsers.add_parser(
        "render",
        help="play one episode; write episode.png and an offline interactive episode.html",
        description="Play one Stage II episode and write episode.png (static 3D) and "
        "episode.html (self-contained interactive replay with the evader's histogram).",
    )
    r.add_argument(
        "--evader",
        default="scripted",
        metavar="SPEC",
        help=f"{' | '.join(EVADER_SPECS)} | CHECKPOINT_DIR | module:callable (default: scripted)",
    )
    r.add_argument(
        "--adversaries",
        default="experts",
        metavar="SPEC",
        help=f"{' | '.join(ADVERSARY_SPECS)} | experts[,det][,N=S] | "
        "lqr-experts[@F][,R=W][,N=S] | RUN_DIR#k (learned policy k of a Stage II run) | "
        "module:callable (default: experts)",
    )
    add_player_options(r)
    r.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    r.add_argument("--out", type=Path, default=Path("runs/render"), help="output directory")
    r.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="test",
        help="test: 1 m collision, no cut-off (default); train: 3 m collision, 60 m cut-off",
    )
    r.add_argument(
        "--preset",
        default=None,
        help="play in this config's world (smoke, quick, paper or a TOML file); default: the "
        "evader run's world if --evader is a run directory, else the paper's",
    )
    r.add_argument(
        "--stride",
        type=positive_int("--stride"),
        default=None,
        metavar="N",
        help=f"steps per replay frame (default: smallest giving <= {MAX_FRAMES} frames)",
    )
    r.add_argument("--json", action="store_true", help="print the outcome as JSON")
    r.set_defaults(func=_render)
    return r


def add_player_options(p) -> None:
    """``--evader-actions`` and ``--controller`` (shared by render, evaluate, reproduce)."""
    p.add_argument(
        "--evader-actions",
        choices=EVADER_ACTIONS,
        default="sample",
        help="how a learned evader acts: a sample of its policy (the paper's test, default) "
        "or its mean action",
    )
    p.add_argument(
        "--controller",
        type=Path,
        default=None,
        metavar="DIR|NAME",
        help="the experts' controller c(): a `darl train controller` run directory, or a "
        "shipped one by name: calibrated (the default, the paper's strength) or strong",
    )


def _render(args) -> int:
    from darl.viz.render import render_episode

    out = render_episode(
        args.evader,
        args.adversaries,
        seed=args.seed,
        out_dir=args.out,
        protocol=args.protocol,
        stride=args.stride,
        preset=args.preset,
        evader_actions=args.evader_actions,
        controller=args.controller,
    )
    if args.json:
        print(json.dumps({k: str(v) if isinstance(v, Path) else v for k, v in out.items()}))
    else:
        print(
            f"{out['evader']}"
            + (
                ""
                if out.get("evader_actions", "-") == "-"
                else f" ({out['evader_actions']} actions)"
            )
            + f" vs {out['adversaries']}, seed {out['seed']}, {out['protocol']} "
            f"protocol: {out['result']} ({out['cause']}) after {out['length']} steps "
            f"({out['duration_s'] / 60:.1f} min), closest approach "
            f"{out['closest_approach']:.2f} m"
        )
        print(
            f"wrote {out['png']} and {out['html']} ({out['frames']} frames, stride {out['stride']})"
        )
    return 0
