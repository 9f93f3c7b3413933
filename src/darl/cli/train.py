"""``darl train``: Stage I and Stage II training commands.

Usage::

    darl train stage1 --preset quick --out runs/stage1 [--set sac.batch_size=512 ...] [--resume]
    darl train stage2 --method DARL --stage1 runs/stage1 --out runs/darl \
        [--preset quick] [--set k=v ...] [--resume]
    darl train controller --preset quick --out runs/controller [--resume]
    darl controller [--controller DIR]   # c()'s response to held commands (docs/spec.md §5.3)
    darl controller calibrate [--controller DIR|RUN]   # the calibration of docs/spec.md §5.4

``--set`` takes ``section.key=value`` (value a TOML literal), repeatable; ``--preset`` a
packaged preset name (paper, quick, smoke) or a TOML file. Logs (TensorBoard + JSONL),
``config.json``, ``versions.json`` and checkpoints go to ``--out``. ``--seeds K`` (or
``--set run.seeds=[0,3]``) trains K seeds at once in one compiled program, each into
``--out/seed<s>`` (:mod:`darl.train.seeds`); Stage II then starts seed ``s`` from
``--stage1 DIR/seed<s>`` when that exists (``--evader`` is a deprecated spelling of
``--stage1``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from darl.cli.args import (
    PRESET_COSTS,
    STAGE2_METHODS,
    DeprecatedAlias,
    check_controller,
    check_dir,
    check_stage2_method,
    command,
    positive_int,
)


def _summary(result: dict) -> str:
    """The run's summary as JSON (a batched run's ``runs``: one per seed), without states."""

    def plain(d: dict) -> dict:
        out = {k: v for k, v in d.items() if k != "final_state"}
        if "runs" in out:
            out["runs"] = [plain(r) for r in out["runs"]]
        return out

    return json.dumps(plain(result), indent=1, default=float)


def _config(args, extra=()):
    from darl.runfmt.config import load_config

    overrides = list(args.set or []) + list(extra)
    if args.seeds is not None:
        overrides.append(f"run.seeds={args.seeds}")
    if args.no_progress:
        overrides.append("run.progress=false")
    return load_config(args.preset, overrides)


def _stage1(args) -> int:
    from darl.train.stage1 import train_stage1

    print(_summary(train_stage1(_config(args), args.out, resume=args.resume)))
    return 0


def _stage2(args) -> int:
    from darl.train.stage2 import train_stage2

    method = check_stage2_method("--method", args.method).lower()
    if args.stage1 is None and not args.resume:
        raise ValueError(
            "darl train stage2 needs --stage1 RUN (the directory of a finished Stage I run, "
            "`darl train stage1 --out RUN`)"
        )
    check_dir("--stage1", args.stage1, "the directory of a finished Stage I run")
    config = _config(args, [f'stage2.method="{method}"'])
    result = train_stage2(config, args.out, evader_dir=args.stage1, resume=args.resume)
    print(_summary(result))
    return 0


def _controller(args) -> int:
    from darl.controller.train import train_controller

    print(_summary(train_controller(_config(args), args.out, resume=args.resume)))
    return 0


def _controller_table(args) -> int:
    check_controller("--controller", args.controller)
    from darl.controller.report import controller_report

    print(controller_report(None if args.controller is None else str(args.controller)))
    return 0


def _calibrate(args) -> int:
    check_controller("--controller", args.controller)
    from darl.controller import calibrate as cal
    from darl.evaluate.players import world_params
    from darl.files import atomic_write_text

    world = world_params((), "test", args.preset)
    found = cal.controllers_of(args.controller)
    print(f"calibrating {len(found)} controller(s): {args.episodes} episodes, seed {args.seed}")
    records = cal.calibrate_many(found, episodes=args.episodes, seed=args.seed, world=world,
                                 batch=args.batch)  # fmt: skip
    doc = {
        "targets_pct": cal.SPEC_TARGETS,
        "tolerance_pp": {f"{e}/{f}": t for (e, f), t in cal.TOLERANCE_PP.items()},
        "go_to_goal_min": cal.GO_TO_GOAL_MIN,
        "go_to_goal_radius_m": cal.GO_TO_GOAL_RADIUS_M,
        "ranked": records,
    }
    md = cal.markdown(records)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "calibration.json", json.dumps(doc, indent=1) + "\n")
    atomic_write_text(args.out / "calibration.md", md)
    print(md)
    print(f"wrote {args.out / 'calibration.json'} and {args.out / 'calibration.md'}")
    return 0


_SET_HELP = (
    "override one config value: SECTION.KEY=VALUE, VALUE a TOML literal (e.g. "
    "sac.batch_size=512, 'run.seeds=[0,3]'); repeatable; the keys are those of the preset "
    "files (src/darl/runfmt/presets/*.toml)"
)
_PRESET_HELP = "size of the run: smoke, quick, paper, or a preset TOML file (docs/spec.md §10)"


def _common(p) -> None:
    """The options every training command shares."""
    p.add_argument("--preset", default="quick", metavar="NAME|FILE", help=_PRESET_HELP)
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="run directory: config, logs (TensorBoard, JSONL), checkpoints",
    )
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help=_SET_HELP)
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (same preset and --set)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--seeds",
        type=positive_int("--seeds"),
        default=None,
        metavar="K",
        help="number of seeds to train at once in one compiled program (run.seed, "
        "run.seed + 1, ...), each into --out/seed<s> (default: one seed, into --out)",
    )


def register(subparsers) -> None:
    """Add ``darl train {stage1,stage2,controller}`` and ``darl controller``."""
    _add_train(subparsers)
    _add_controller(subparsers)


def _add_train(subparsers) -> None:
    """Add ``darl train`` and its three stages."""
    t = command(
        subparsers,
        "train",
        help="train one run: Stage I evader, Stage II method, or the experts' controller",
        description="Train one run into --out: the Stage I evader (method BE), a Stage II "
        "method on top of a finished Stage I run, or the go-to-goal controller c() the expert "
        "adversaries use. `darl reproduce` runs all of them for you; use these to train one "
        "piece by hand.",
        examples="  darl train stage1 --preset quick --out runs/s1\n"
        "  darl train stage2 --method DARL --stage1 runs/s1 --out runs/darl\n"
        "  darl train controller --preset quick --out runs/controller",
    )
    tsub = t.add_subparsers(dest="stage", required=True, metavar="STAGE")
    _add_train_stage1(tsub)
    _add_train_stage2(tsub)
    _add_train_controller(tsub)


def _add_train_stage1(tsub) -> None:
    """Add ``darl train stage1``."""
    s1 = command(
        tsub,
        "stage1",
        help="Stage I: the SAC evader with the obstacle curriculum (method BE)",
        description="Stage I: train the evader with SAC to reach its goal past obstacles, "
        "with the obstacle curriculum (docs/spec.md §3). The finished run is method BE and "
        "the starting point of every Stage II method (`darl train stage2 --stage1 DIR`).\n\n"
        + "presets:\n"
        + PRESET_COSTS,
        examples="  darl train stage1 --preset smoke --out runs/s1_smoke      # seconds\n"
        "  darl train stage1 --preset quick --out runs/s1\n"
        "  darl train stage1 --preset quick --seeds 3 --out runs/s1x3   # runs/s1x3/seed<s>\n"
        "  darl train stage1 --preset quick --out runs/s1 --resume      # after a kill",
    )
    _common(s1)
    s1.set_defaults(func=_stage1)


def _add_train_stage2(tsub) -> None:
    """Add ``darl train stage2``."""
    s2 = command(
        tsub,
        "stage2",
        help="Stage II: adversaries (SA, MA, DARL, NSA) trained against a Stage I evader, "
        "then the evader against them",
        description="Stage II (docs/spec.md §8, §9): start from the evader of a finished "
        "Stage I run, train the adversary policies of --method against it, then train the "
        "evader against them.\n\n"
        "methods (any case):\n"
        "  SA    one adversary policy, no divergence loss\n"
        "  MA    two adversary policies, no divergence loss\n"
        "  DARL  two adversary policies, divergence loss, sine actor output\n"
        "  NSA   two adversary policies, divergence loss, linear actor output",
        examples="  darl train stage2 --method DARL --stage1 runs/s1 --out runs/darl\n"
        "  darl train stage2 --method SA --stage1 runs/s1 --out runs/sa --preset quick\n"
        "  darl train stage2 --method DARL --seeds 3 --stage1 runs/s1x3 --out runs/darlx3\n"
        "      # seed s starts from runs/s1x3/seed<s>",
    )
    _common(s2)
    _add_stage2_options(s2)
    s2.set_defaults(func=_stage2)


def _add_stage2_options(s2) -> None:
    """Add the options only Stage II takes: the method and the Stage I run to start from."""
    s2.add_argument(
        "--method",
        required=True,
        metavar="{" + ",".join(STAGE2_METHODS) + "}",
        help="the Stage II method (any case; see above)",
    )
    s2.add_argument(
        "--stage1",
        type=Path,
        default=None,
        metavar="RUN",
        help="the finished Stage I run directory to start from (`darl train stage1 --out "
        "RUN`); with --seeds, seed s starts from RUN/seed<s> when that exists; not needed "
        "with --resume",
    )
    # the old spelling, kept for existing scripts (hidden from the help)
    s2.add_argument(
        "--evader",
        dest="stage1",
        type=Path,
        action=DeprecatedAlias,
        use="--stage1 RUN",
        help=argparse.SUPPRESS,
    )


def _add_train_controller(tsub) -> None:
    """Add ``darl train controller``."""
    c = command(
        tsub,
        "controller",
        help="the experts' go-to-goal controller c() (docs/spec.md §5.3)",
        description="Train the go-to-goal controller c() that the expert adversaries fly "
        "with (docs/spec.md §5.3). The package ships a calibrated one; train your own to "
        "study the protocol, then rank its candidates with `darl controller calibrate "
        "--controller RUN` and use it with `--controller DIR` in evaluate, render and "
        "reproduce.",
        examples="  darl train controller --preset quick --out runs/controller\n"
        "  darl controller calibrate --controller runs/controller",
    )
    _common(c)
    c.set_defaults(func=_controller)


def _add_controller(subparsers) -> None:
    """Add ``darl controller`` (c()'s response table) and ``darl controller calibrate``."""
    r = command(
        subparsers,
        "controller",
        help="inspect the experts' controller c(): its response table, or `darl controller "
        "calibrate`",
        description="Print a controller's response to held commands beside the reference's "
        "(docs/spec.md §5.3), its bias and closed-loop rates. `darl controller calibrate` "
        "checks the experts it makes against the calibration targets (docs/spec.md §5.4). "
        "--controller may be given before or after `calibrate`.",
        examples="  darl controller                                   # the shipped controller\n"
        "  darl controller --controller strong\n"
        "  darl controller --controller runs/controller/candidates/step256\n"
        "  darl controller calibrate --controller runs/controller   # every candidate",
    )
    r.add_argument(
        "--controller",
        default=None,
        metavar="DIR|NAME",
        help="a controller directory (controller.json + controller.msgpack), or a shipped "
        "one by name: calibrated or strong (default: the shipped calibrated one)",
    )
    r.set_defaults(func=_controller_table)
    rsub = r.add_subparsers(dest="controller_command", metavar="{calibrate}")
    _add_calibrate(rsub)


def _add_calibrate(rsub) -> None:
    """Add ``darl controller calibrate``."""
    cal = command(
        rsub,
        "calibrate",
        help="scripted and reactive evaders vs the experts of a controller, beside the "
        "calibration targets, with pass/fail",
        description="Play the scripted and reactive evaders against the experts driven by a "
        "controller (or by each candidate of a `darl train controller` run), and rank them "
        "against the calibration targets of docs/spec.md §5.4 with pass/fail. Writes "
        "calibration.json and calibration.md into --out. About 3 minutes per controller at "
        "the defaults on a 2-core CPU.",
        examples="  darl controller calibrate                          # the shipped controller\n"
        "  darl controller calibrate --controller runs/controller\n"
        "  darl controller --controller strong calibrate --episodes 200",
    )
    cal.add_argument(
        "--controller",
        # SUPPRESS: when omitted here, the value given before `calibrate` stands
        default=argparse.SUPPRESS,
        metavar="DIR|RUN|NAME",
        help="a controller directory, a `darl train controller` run (ranks its candidates/ "
        "and its final controller) or a shipped name: calibrated or strong (default: the "
        "shipped calibrated one)",
    )
    cal.add_argument(
        "--episodes",
        type=positive_int("--episodes"),
        default=500,
        help="episodes per evader and controller",
    )
    cal.add_argument(
        "--seed",
        type=int,
        default=11,
        help="evaluation seed (11: that of the targets, docs/spec.md §5.4)",
    )
    cal.add_argument(
        "--batch", type=positive_int("--batch"), default=500, help="episodes per compiled call"
    )
    cal.add_argument(
        "--preset",
        default=None,
        metavar="NAME|FILE",
        help="play in this config's test world (default: the paper's test protocol)",
    )
    cal.add_argument(
        "--out",
        type=Path,
        default=Path("runs/calibrate"),
        metavar="DIR",
        help="where calibration.json and calibration.md go",
    )
    cal.set_defaults(func=_calibrate)
