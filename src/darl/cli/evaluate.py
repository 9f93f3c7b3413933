"""``darl evaluate``: the test protocol (docs/spec.md §5) for evaders against adversary sets.

Usage::

    darl evaluate --evader scripted --evader evade --evader runs/stage2_darl \\
                  --adversaries experts --episodes 1000 --seed 0 --out runs/eval

Every evader meets every adversary set on the same fixed episode starts, in the test world of
``--preset`` if given, else of the evader run directories given (a ``quick`` run's 16 x 16
histogram), else the paper's (:data:`darl.world.stage2.TEST_PROTOCOL`). Writes
``evaluation.json`` and ``evaluation.md`` into ``--out`` and prints the table. Specs: see
:mod:`darl.evaluate.players` (``scripted``, ``evade``, a checkpoint directory, or a
``module:callable`` plugin; adversaries ``experts``, ``blocker``, ``collider``, ``zero``,
``random``, ``experts,det,N=S``, ``lqr-experts@F,R=W,N=S``, ``RUN_DIR#k`` (learned adversary policy k of
a Stage II run), a plugin).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from darl.cli.args import check_controller, command, positive_int
from darl.cli.render import ADVERSARIES_HELP, EVADER_HELP, add_player_options


def register(subparsers) -> argparse.ArgumentParser:
    e = command(
        subparsers,
        "evaluate",
        help="test-protocol evaluation with 95%% Wilson intervals (JSON + Markdown)",
        description="Play every --evader against every --adversaries set on the same fixed "
        "episode starts of the test protocol (docs/spec.md §5) and report success, partial "
        "and failure rates with 95% Wilson intervals. The world is --preset's test world if "
        "given, else that of the evader run directories given, else the paper's. Writes "
        "evaluation.json and evaluation.md into --out and prints the table.",
        examples="  darl evaluate                                      # scripted vs experts\n"
        "  darl evaluate --evader scripted --evader evade --evader runs/darl \\\n"
        "                --adversaries experts --adversaries experts,c=strong --out runs/eval\n"
        "  darl evaluate --evader runs/darl --adversaries runs/darl#0 --adversaries "
        "runs/darl#1\n"
        "  darl evaluate --evader darl_evader.onnx --preset quick --episodes 200",
    )
    e.add_argument(
        "--evader",
        action="append",
        metavar="SPEC",
        help=EVADER_HELP + "; repeatable (default: scripted)",
    )
    e.add_argument(
        "--adversaries",
        action="append",
        metavar="SPEC",
        help=ADVERSARIES_HELP + "; repeatable (default: experts)",
    )
    e.add_argument(
        "--preset",
        default=None,
        metavar="NAME|FILE",
        help="play in this config's test world (smoke, quick, paper or a TOML file); default: "
        "the world of the evader run directories given, else the paper's test protocol",
    )
    e.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a --preset value (e.g. env.histogram_bins=16), repeatable",
    )
    e.add_argument(
        "--episodes",
        type=positive_int("--episodes"),
        default=1000,
        help="episodes per evader and adversary set",
    )
    e.add_argument("--seed", type=int, default=0, help="seed of the episode starts")
    e.add_argument(
        "--batch", type=positive_int("--batch"), default=500, help="episodes per compiled call"
    )
    e.add_argument(
        "--out", type=Path, default=Path("runs/evaluate"), metavar="DIR", help="output directory"
    )
    add_player_options(e)
    e.set_defaults(func=run)
    return e


def run(args) -> int:
    check_controller("--controller", args.controller)
    from rich.console import Console

    from darl.evaluate.players import (
        actions_label,
        adversary_controller,
        resolve_adversaries,
        resolve_evader,
        world_params,
    )
    from darl.evaluate.protocol import evaluate, markdown_table, write_report

    evaders = args.evader or ["scripted"]
    if "zoo:" in [e.strip() for e in evaders]:  # list the shipped evaders
        from darl.evaluate.zoo import listing_markdown

        print(listing_markdown(), end="")
        return 0
    adversaries = args.adversaries or ["experts"]
    params = world_params(evaders, "test", args.preset, args.overrides)
    # resolve everything first, so a bad spec fails before any long run
    ev = {s: resolve_evader(s, params, args.evader_actions) for s in evaders}
    ad = {s: resolve_adversaries(s, params, args.controller) for s in adversaries}
    console = Console()
    results = []
    for es, ep in ev.items():
        for as_, ap in ad.items():
            console.print(f"evaluating evader {es!r} against {as_!r} ({args.episodes} episodes)")
            r = evaluate(
                ep, ap, params, args.episodes, args.seed, args.batch, name=f"{es} vs {as_}"
            )
            r["evader"], r["adversaries"] = es, as_
            r["evader_actions"] = actions_label(es, args.evader_actions)
            r |= adversary_controller(as_, args.controller) or {}
            results.append(r)
    j, m = write_report(results, args.out)
    console.print(markdown_table(results))
    console.print(f"wrote {j} and {m}")
    return 0
