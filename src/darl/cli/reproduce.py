"""``darl reproduce``: the whole comparison (Stage I, Stage II x 4, evaluations, cross-play,
report) as resumable jobs (:mod:`darl.reproduce.jobs`, :mod:`darl.reproduce.runner`).

Usage::

    darl reproduce --preset quick --seeds 1 --out runs/repro
    darl reproduce --preset smoke --seeds 1 --out runs/smoke --episodes 8 --set run.num_envs=4
    darl reproduce --preset paper --seeds 3 --out runs/paper --list        # print the jobs
    darl reproduce --preset paper --seeds 3 --out runs/paper --job stage1/seed0  # one job
    darl reproduce --preset paper --seeds 3 --out /shared/paper --executor ray --ray-address auto

Rerunning the same command skips finished jobs and resumes killed training runs. The exit
status is 0 when every job is done, 1 when a job failed (the summary names it, why, and its
traceback file) or was skipped because a dependency failed, 2 for a usage error.

The evaluation sizes default to the preset's ``[eval]`` section (a preset file gets its own;
the help text quotes the packaged presets' values); the options replace them.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from darl.cli.args import (
    PRESET_COSTS,
    PRESETS,
    DarlParser,
    check_controller,
    command,
    int_at_least,
)
from darl.cli.args import positive_int as _positive
from darl.cli.render import add_player_options

SIZE_OPTIONS = (
    "episodes",
    "evade_episodes",
    "crossplay_episodes",
    "batch",
    "expert_speeds",
    "expert_trackers",
    "evader_actions",
)
"""The ``[eval]`` keys the command's options of the same name (``--evade-episodes``, ...)
replace."""


def _fmt(value) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" for v in value) if value else "none"
    return str(value)


def preset_defaults(key: str) -> str:
    """``"smoke 8, quick/paper 1000"``: the packaged presets' ``[eval]`` value of ``key``
    (presets with equal values joined by ``/``), read from the preset files."""
    from darl.runfmt.sections import preset_eval

    groups: dict[str, list[str]] = {}
    for name in PRESETS:  # smallest first (darl.cli.args)
        groups.setdefault(_fmt(getattr(preset_eval(name), key)), []).append(name)
    return ", ".join(f"{'/'.join(names)} {v}" for v, names in groups.items())


_LAZY = re.compile(r"@@eval:(\w+)@@")


def _default(key: str) -> str:
    """A stand-in for the preset defaults of ``[eval] key`` in a help text, filled in by
    :func:`_fill_defaults` when the help is shown (reading the presets imports JAX)."""
    return f"@@eval:{key}@@"


def _fill_defaults(parser) -> None:
    """Replace the stand-ins of :func:`_default` in ``parser``'s help texts."""
    for action in parser._actions:
        if action.help and "@@eval:" in action.help:
            action.help = _LAZY.sub(
                lambda m: f"default: the preset's [eval] {m[1]}: {preset_defaults(m[1])}",
                action.help,
            )


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``darl reproduce`` to the top-level sub-parsers."""
    r = command(
        subparsers,
        "reproduce",
        help="the paper's comparison: Stage I, Stage II (SA, MA, DARL, NSA), evaluation, "
        "cross-play and report, as resumable jobs",
        description="Run the whole comparison of the paper as a plan of resumable jobs: per "
        "seed, Stage I (method BE), Stage II for SA, MA, DARL and NSA, the test-protocol "
        "evaluation of all six methods (with EVADE), cross-play and sensitivity jobs, then "
        "the report (ROOT/report/report.md). Rerunning the same command skips finished jobs "
        "and resumes killed training runs. Exit status: 0 when every job is done, 1 when a "
        "job failed or was skipped because a dependency failed, 2 for a usage error.\n\n"
        "--preset (required) sets the scale and cost:\n" + PRESET_COSTS,
        examples="  darl reproduce --preset smoke --seeds 1 --out runs/smoke      # minutes\n"
        "  darl reproduce --preset quick --seeds 1 --out runs/quick\n"
        "  darl reproduce --preset quick --seeds 3 --out runs/quick --methods BE,DARL\n"
        "  darl reproduce --preset paper --seeds 3 --out runs/paper --list    # the jobs\n"
        "  darl reproduce --preset paper --seeds 3 --out runs/paper --job stage1/seed0\n"
        "  darl reproduce --preset paper --seeds 3 --out /shared/paper --executor ray "
        "--ray-address auto",
    )
    r.missing_hints = {
        "--preset": "--preset chooses the scale and cost of the run:\n" + PRESET_COSTS
    }
    _add_plan_options(r)
    _add_eval_size_options(r)
    _add_eval_player_options(r)
    _add_run_options(r)
    _add_ray_options(r)
    r.set_defaults(func=run)
    if isinstance(r, DarlParser):
        r.before_help = _fill_defaults
    else:
        _fill_defaults(r)
    return r


def _add_plan_options(parser) -> None:
    """Add the options that choose the plan: preset, seeds, output root, overrides, methods."""
    parser.add_argument(
        "--preset",
        required=True,
        metavar="NAME|FILE",
        help="required: smoke (minutes, a check), quick (about 45 minutes per seed on a 2-core "
        "CPU), paper (full scale, a GPU job), paper-nstep (paper with quick's evader "
        "settings) or a preset TOML file",
    )
    parser.add_argument(
        "--seeds",
        type=_positive("--seeds"),
        default=1,
        metavar="K",
        help="number of seeds (0, 1, ..., K-1); every method trains and is evaluated once per seed",
    )
    parser.add_argument(
        "--batch-seeds",
        choices=("auto", "on", "off"),
        default="auto",
        help="on: the seeds of each training job train together in one compiled program (the "
        "jobs stay one per seed); off: one after the other; auto (default): on when JAX runs "
        "on a GPU/TPU, off on a CPU (no faster there, docs/benchmarks.md)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="ROOT",
        help="reproduction root directory (the plan, every job's output, the report)",
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override a config value (TOML literal) for every run, repeatable; eval.KEY "
        "sets an evaluation size of the preset's [eval] (as the options below do)",
    )
    parser.add_argument(
        "--methods",
        default=None,
        metavar="M,M,...",
        help="comma-separated subset of EVADE,BE,SA,MA,DARL,NSA, any case (default: all six)",
    )


def _add_eval_size_options(parser) -> None:
    """Add the evaluation-size options that replace the preset's ``[eval]`` values."""
    parser.add_argument(
        "--episodes",
        type=_positive("--episodes"),
        default=None,
        help=f"test episodes per method and seed ({_default('episodes')})",
    )
    parser.add_argument(
        "--evade-episodes",
        type=_positive("--evade-episodes"),
        default=None,
        help=f"test episodes for EVADE ({_default('evade_episodes')}; capped at --episodes "
        "when that is given)",
    )
    parser.add_argument(
        "--crossplay-episodes",
        type=_positive("--crossplay-episodes"),
        default=None,
        help="episodes per cross-play pair and seed "
        f"({_default('crossplay_episodes')}; capped at --episodes when that is given)",
    )
    parser.add_argument(
        "--batch",
        type=_positive("--batch"),
        default=None,
        help=f"episodes per compiled call ({_default('batch')})",
    )
    parser.add_argument(
        "--expert-speeds",
        type=_speeds,
        default=None,
        metavar="F,F,...",
        help="cruise fractions in (0, 1] of slower LQR expert variants lqr-experts@F every "
        f"method also meets (sensitivity table; {_default('expert_speeds')}; 'none': no such "
        "jobs)",
    )
    parser.add_argument(
        "--expert-trackers",
        type=_trackers,
        default=None,
        metavar="W,W,...",
        help="LQR thrust weights W > 0 of slower-settling LQR expert variants lqr-experts,R=W "
        "every method also meets (sensitivity table; the test protocol's W is 1; "
        f"{_default('expert_trackers')}; 'none': no such jobs)",
    )


def _add_eval_player_options(parser) -> None:
    """Add the evaluation's player options, the evader actions defaulting to the preset's."""
    add_player_options(parser)
    # the evader actions default to the preset's [eval] evader_actions, not the option's own
    parser.set_defaults(evader_actions=None)


def _add_run_options(parser) -> None:
    """Add the options that choose what runs and what is written: list, job, records, report."""
    parser.add_argument("--list", action="store_true", help="print the job plan (JSON) and exit")
    parser.add_argument(
        "--job",
        action="append",
        metavar="ID",
        help="run only this job id (repeatable; its dependencies must be done); no report",
    )
    parser.add_argument(
        "--validation-only",
        action="store_true",
        help="run every job but the test (the evaluations against the calibrated experts and "
        "their controller variants): training, cross-play, zero and the LQR experts, the "
        "validation suite every choice is made on; run again without it to read the test once",
    )
    parser.add_argument(
        "--records",
        type=Path,
        default=None,
        metavar="DIR",
        help="job records (small, meant to be committed: actor weights, metrics, results, "
        "config, sha256): a job whose record is in DIR with the same inputs counts as done, "
        "and every finished job writes its record there (docs/index.md, 'Records')",
    )
    parser.add_argument("--no-report", action="store_true", help="do not write the report")
    parser.add_argument("--progress", action="store_true", help="keep the trainers' progress bars")


def _add_ray_options(parser) -> None:
    """Add the Ray executor's option group."""
    ray = parser.add_argument_group(
        "Ray", "run the jobs as Ray tasks (needs the cluster extra: pip install 'darl[cluster]')"
    )
    ray.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local: one job after the other in this process (default); ray: one Ray task per "
        "job, each started when its dependencies are done (--out must be on storage every "
        "worker shares)",
    )
    ray.add_argument(
        "--ray-address",
        type=_address,
        default=None,
        metavar="auto|HOST:PORT",
        help="the running Ray cluster to use (auto: the one `ray start` started on this "
        "machine, or RAY_ADDRESS); default: start a private Ray instance on this machine",
    )
    ray.add_argument(
        "--max-concurrent",
        type=_positive("--max-concurrent"),
        default=None,
        metavar="N",
        help="at most N jobs running at once (default: as many as the cluster's CPUs / GPUs allow)",
    )
    ray.add_argument(
        "--cpus-per-job",
        type=_positive("--cpus-per-job"),
        default=None,
        metavar="N",
        help="CPUs Ray reserves for each job (default 1)",
    )
    ray.add_argument(
        "--gpus-per-job",
        type=_gpus,
        default=None,
        metavar="X",
        help="GPUs for each job (default 0: JAX on the CPU; 1: one GPU per job, JAX CUDA build "
        "on the workers; a fraction such as 0.5 shares a GPU)",
    )
    ray.add_argument(
        "--max-retries",
        type=int_at_least("--max-retries", 0),
        default=None,
        metavar="N",
        help="Ray reruns a job whose worker died (killed, out of memory, node lost) at most N "
        "times, a training job from its last checkpoint (default 3; 0: never); status.json "
        "gives each job's attempts",
    )


def _number_list(flag: str, ok, allowed: str):
    """An argparse type for ``flag``: numbers separated by commas, each ``ok``, or ``none``."""

    def parse(text: str) -> tuple[float, ...]:
        if text.strip().lower() == "none":
            return ()
        out = []
        for part in text.split(","):
            try:
                v = float(part)
            except ValueError:
                v = float("nan")
            if not ok(v):
                raise argparse.ArgumentTypeError(
                    f"{flag} takes {allowed} separated by commas, or 'none'; got {part.strip()!r}"
                )
            out.append(v)
        return tuple(out)

    return parse


def _gpus(text: str) -> float:
    """argparse type of ``--gpus-per-job``: 0, a fraction in (0, 1] or a whole number."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v >= 0 and (v <= 1 or v.is_integer())):
        raise argparse.ArgumentTypeError(
            f"--gpus-per-job takes 0, a fraction in (0, 1] or a whole number of GPUs; got {text!r}"
        )
    return v


def _address(text: str) -> str:
    """argparse type of ``--ray-address``: ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``."""
    if text != "auto" and ":" not in text:
        raise argparse.ArgumentTypeError(
            f"--ray-address takes auto, HOST:PORT or ray://HOST:PORT; got {text!r}"
        )
    return text


RAY_OPTIONS = ("ray_address", "max_concurrent", "cpus_per_job", "gpus_per_job", "max_retries")


def _executor_options(args) -> dict:
    """The ``reproduce()`` keywords of the executor options; ``ValueError`` for Ray options
    without ``--executor ray`` or ``--executor ray`` with ``--job``."""
    given = [k for k in RAY_OPTIONS if getattr(args, k) is not None]
    if args.executor != "ray":
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise ValueError(f"{flags}: only with --executor ray")
        return {}
    if args.job:
        raise ValueError(
            "--job runs its job(s) in this process; it does not take --executor ray "
            "(run the whole plan on Ray without --job)"
        )
    opts = {"executor": "ray"} | {k: getattr(args, k) for k in given}
    if "gpus_per_job" in opts and opts["gpus_per_job"].is_integer():
        opts["gpus_per_job"] = int(opts["gpus_per_job"])
    return opts


_speeds = _number_list("--expert-speeds", lambda f: 0.0 < f <= 1.0, "cruise fractions in (0, 1]")
_trackers = _number_list(
    "--expert-trackers", lambda w: w > 0 and math.isfinite(w), "LQR thrust weights > 0"
)


def eval_sizes_from_args(args):
    """The :class:`~darl.reproduce.jobs.EvalSizes` of the command: the preset's ``[eval]``
    (with the ``--set`` overrides) and the size options given."""
    from darl.reproduce.jobs import eval_sizes

    given = {k: getattr(args, k) for k in SIZE_OPTIONS}
    return eval_sizes(args.preset, **given, controller=args.controller, overrides=args.set or [])


def run(args) -> int:
    from darl.reproduce import runner as rp
    from darl.reproduce.ray_executor import RayNotInstalled, require_ray

    check_controller("--controller", args.controller)
    overrides = list(args.set or [])
    executor = _executor_options(args)
    if executor and not args.list:
        try:
            require_ray()
        except RayNotInstalled as e:
            print(f"darl: error: {e}", file=sys.stderr)
            return 2
    sizes = eval_sizes_from_args(args)
    if args.validation_only and args.job:
        print("darl: error: --validation-only and --job exclude each other", file=sys.stderr)
        return 2
    if args.list:
        jobs = rp.plan_jobs(args.preset, args.seeds, overrides, args.methods, sizes, args.progress)
        print(json.dumps([j.to_dict() for j in jobs], indent=1))
        return 0
    result = rp.reproduce(
        args.out,
        preset=args.preset,
        seeds=args.seeds,
        overrides=overrides,
        methods=args.methods,
        sizes=sizes,
        only=args.job,
        validation_only=args.validation_only,
        report=not (args.no_report or args.job),
        progress=args.progress,
        batch_seeds={"auto": None, "on": True, "off": False}[args.batch_seeds],
        records=args.records,
        **executor,
    )
    print(rp.summary_text(result.status))
    if result.report_error:
        print(f"report FAILED: {result.report_error}")
    elif result.report_dir is not None:
        print(f"report: {result.report_dir / 'report.md'}")
    print(f"wall time {result.wall_s:.1f} s; exit status {result.exit_code}")
    return result.exit_code
