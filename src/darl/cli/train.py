"""``darl train``: Stage I and Stage II training commands.

Usage::

    darl train stage1 --preset quick --out runs/stage1 [--set sac.batch_size=512 ...] [--resume]
    darl train stage2 --method darl --evader runs/stage1 --out runs/darl \
        [--preset quick] [--set k=v ...] [--resume]
    darl train controller --preset quick --out runs/controller [--resume]
    darl controller [--controller DIR]      # c()'s response to held commands (SPEC §5 table)

``--set`` takes ``section.key=value`` (value a TOML literal), repeatable; ``--preset`` a
packaged preset name (paper, quick, smoke) or a TOML file. Logs (TensorBoard + JSONL),
``config.json``, ``versions.json`` and checkpoints go to ``--out``. ``--seeds K`` (or
``--set run.seeds=[0,3]``) trains K seeds at once in one compiled program, each into
``--out/seed<s>`` (:mod:`darl.train.seeds`); Stage II then starts seed ``s`` from
``--evader DIR/seed<s>`` when that exists.
"""

from __future__ import annotations

import json
from pathlib import Path

from darl.cli.args import positive_int


def _summary(result: dict) -> str:
    """The run's summary as JSON (a batched run's ``runs``: one per seed), without states."""

    def plain(d: dict) -> dict:
        out = {k: v for k, v in d.items() if k != "final_state"}
        if "runs" in out:
            out["runs"] = [plain(r) for r in out["runs"]]
        return out

    return json.dumps(plain(result), indent=1, default=float)


def _config(args, extra=()):
    from darl.train.config import load_config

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

    config = _config(args, [f'stage2.method="{args.method}"'])
    if args.evader is None and not args.resume:
        raise ValueError("darl train stage2 needs --evader DIR (a finished Stage I run)")
    result = train_stage2(config, args.out, evader_dir=args.evader, resume=args.resume)
    print(_summary(result))
    return 0


def _controller(args) -> int:
    from darl.train.controller import train_controller

    print(_summary(train_controller(_config(args), args.out, resume=args.resume)))
    return 0


def _controller_table(args) -> int:
    from darl.evaluate.controller import controller_report

    print(controller_report(None if args.controller is None else str(args.controller)))
    return 0


def _calibrate(args) -> int:
    from darl.evaluate import calibrate as cal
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


def register(subparsers) -> None:
    """Add ``darl train {stage1,stage2,controller}`` and ``darl controller``."""
    t = subparsers.add_parser("train", help="train Stage I (obstacle avoidance) or Stage II")
    tsub = t.add_subparsers(dest="stage", required=True)

    def common(p):
        p.add_argument(
            "--preset", default="quick", help="paper, quick, smoke or a TOML file (default quick)"
        )
        p.add_argument("--out", type=Path, required=True, help="run directory")
        p.add_argument(
            "--set",
            action="append",
            metavar="SECTION.KEY=VALUE",
            help="override a config value (TOML literal), repeatable",
        )
        p.add_argument("--resume", action="store_true", help="continue the run in --out")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument(
            "--seeds",
            type=positive_int("--seeds"),
            default=None,
            help="train K seeds (run.seed, run.seed + 1, ...) at once into --out/seed<s>",
        )

    s1 = tsub.add_parser("stage1", help="Stage I: SAC evader with the obstacle curriculum")
    common(s1)
    s1.set_defaults(func=_stage1)

    s2 = tsub.add_parser("stage2", help="Stage II: adversaries (SA, MA, DARL, NSA) then evader")
    common(s2)
    s2.add_argument("--method", required=True, type=str.lower, help="sa, ma, darl or nsa (SPEC §9)")
    s2.add_argument("--evader", type=Path, default=None, help="finished Stage I run directory")
    s2.set_defaults(func=_stage2)

    c = tsub.add_parser("controller", help="the experts' go-to-goal controller c() (SPEC §5)")
    common(c)
    c.set_defaults(func=_controller)

    r = subparsers.add_parser(
        "controller",
        help="print a controller's response to held commands (SPEC §5 table); "
        "`darl controller calibrate`: the SPEC §5 calibration",
    )
    r.add_argument(
        "--controller",
        default=None,
        metavar="DIR|NAME",
        help="a controller run directory or a shipped name (calibrated, strong); default: "
        "the shipped calibrated one",
    )
    r.set_defaults(func=_controller_table)
    rsub = r.add_subparsers(dest="controller_command")
    cal = rsub.add_parser(
        "calibrate",
        help="scripted and reactive vs experts with a controller (or each candidate of a "
        "controller run), beside the SPEC §5 targets, with pass/fail",
    )
    cal.add_argument(
        "--controller",
        default=None,
        metavar="DIR|RUN|NAME",
        help="a controller directory, a `darl train controller` run (ranks its "
        "candidates/ and its final controller) or a shipped name (calibrated, strong); "
        "default: the shipped calibrated one",
    )
    cal.add_argument("--episodes", type=positive_int("--episodes"), default=500)
    cal.add_argument("--seed", type=int, default=11, help="evaluation seed (default 11, SPEC §5)")
    cal.add_argument(
        "--batch", type=positive_int("--batch"), default=500, help="episodes per compiled call"
    )
    cal.add_argument(
        "--preset",
        default=None,
        help="play in this config's test world (default: the paper's test protocol)",
    )
    cal.add_argument(
        "--out", type=Path, default=Path("runs/calibrate"), help="writes calibration.json/.md"
    )
    cal.set_defaults(func=_calibrate)
