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


EVADER_HELP = (
    "who plays the evader: scripted (flies straight to its goal, blind to the adversaries) | "
    "evade (the EVADE planner, docs/spec.md §6) | reactive (flies at the speed limit and "
    "sidesteps adversaries within 9 m) | sensed-reactive (the same rule from the evader's own "
    "observation) | RUN_DIR (the evader of a finished Stage I or Stage II run) | "
    "zoo:PRESET/METHOD/seedS (a shipped Table 1 evader; `darl evaluate --evader zoo:` lists "
    "them) | FILE.onnx "
    "(an evader written by `darl export`, or any ONNX evader whose layout is inferred or given "
    "in FILE.onnx.json; see examples/README.md; mean actions; needs the [export] extra) | "
    "module:callable (a plugin, see darl.evaluate.plugins)"
)
ADVERSARIES_HELP = (
    "who plays the adversaries. Named: experts (the test protocol's blocker and collider, "
    "flying with the controller c(), docs/spec.md §5.2) | blocker | collider (every "
    "adversary that role) | zero (no thrust) | random (uniform random thrust) | lqr-experts "
    "| lqr-blocker | lqr-collider (the earlier experts: target points tracked by an LQR). "
    "Options after commas for experts, blocker, collider: ,det (c()'s mean action instead "
    "of a sample), ,N=S (pick a new target every S >= 1 steps; 15 by default), ,c=strong "
    "(fly with the strong shipped controller instead of the calibrated one, for "
    "sensitivity studies). For the lqr- ones: @F (cruise at the fraction F in (0, 1] of "
    "the speed limit; 0.9 by default), ,R=W (LQR thrust weight W > 0; 1 by default, larger "
    "settles more slowly), ,N=S. Learned: RUN_DIR#k (adversary policy k of a finished "
    "Stage II run; RUN_DIR alone when it has one policy), zoo:PRESET/METHOD/seedS#k (a "
    "shipped one). Plugin: module:callable. "
    "Examples: experts, zero, experts,det,N=30, experts,c=strong, lqr-experts@0.6, "
    "lqr-experts,R=1000, runs/darl#1"
)


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``render`` command to the ``darl`` sub-parsers."""
    from darl.cli.args import command, positive_int

    r = command(
        subparsers,
        "render",
        help="play one episode; write episode.png and an offline interactive episode.html",
        description="Play one Stage II episode and write episode.png (a static 3D view) and "
        "episode.html (a self-contained interactive replay with the evader's proximity "
        "histogram) into --out; print the outcome.",
        examples="  darl render                                  # scripted vs experts\n"
        "  darl render --evader evade --adversaries experts,c=strong --seed 3\n"
        "  darl render --evader runs/darl --adversaries runs/darl#1 --out runs/render_darl\n"
        "  darl render --evader runs/s1 --protocol train --preset quick",
    )
    r.add_argument("--evader", default="scripted", metavar="SPEC", help=EVADER_HELP)
    r.add_argument("--adversaries", default="experts", metavar="SPEC", help=ADVERSARIES_HELP)
    add_player_options(r)
    r.add_argument("--seed", type=int, default=0, help="episode seed")
    r.add_argument(
        "--out", type=Path, default=Path("runs/render"), metavar="DIR", help="output directory"
    )
    r.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="test",
        help="test: the test protocol (1 m collision radius, no cut-off); train: the training "
        "world (3 m collision radius, 60 m cut-off)",
    )
    r.add_argument(
        "--preset",
        default=None,
        metavar="NAME|FILE",
        help="play in this config's world (smoke, quick, paper or a TOML file); default: the "
        "evader run's world if --evader is a run directory, else the paper's",
    )
    r.add_argument(
        "--stride",
        type=positive_int("--stride"),
        default=None,
        metavar="N",
        help=f"steps per replay frame (default: the smallest giving <= {MAX_FRAMES} frames)",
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
        help="how a learned evader acts: sample (a sample of its policy, the paper's test; "
        "the default) or mean (its mean action)",
    )
    p.add_argument(
        "--controller",
        type=Path,
        default=None,
        metavar="DIR|NAME",
        help="the controller c() the experts fly with: a controller directory (a `darl "
        "train controller` run's, or one of its candidates/step<N>), or a shipped one by "
        "name: calibrated (the default, the paper's strength) or strong",
    )


def _render(args) -> int:
    from darl.cli.args import check_controller

    check_controller("--controller", args.controller)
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
