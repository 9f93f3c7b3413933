"""``darl report``: (re)write the report of a reproduction root from its job outputs.

Usage::

    darl report runs/quick            # writes runs/quick/report/
    darl report runs/quick --out DIR  # elsewhere
    darl report runs/quick --pages    # also docs/data/results.json's Table 1 and the pages

It runs no job: it reads ``plan.json`` and ``status.json`` of a ``darl reproduce`` root and
whatever finished job outputs are there (:func:`darl.reproduce.report.write_report`), so it
works on a reproduction still in progress (the missing jobs are named in the report) and
after an update of the report code. Exit status 0, or 2 when the root has no plan.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``darl report`` to the top-level sub-parsers."""
    from darl.cli.args import command

    r = command(
        subparsers,
        "report",
        help="(re)write the report of a reproduction root from its finished jobs; runs nothing",
        description="Rewrite the report (report.md, tables and figures) of a `darl "
        "reproduce` root from its plan, status and whatever job outputs have finished. "
        "Runs no job, so it works on a reproduction still in progress (the missing jobs are "
        "named in the report). Exit status 0, or 2 when ROOT has no plan.",
        examples="  darl report runs/quick                  # writes runs/quick/report/\n"
        "  darl report runs/quick --out runs/quick_report\n"
        "  darl report runs/t1 --pages            # also results.json, README, results page",
    )
    r.add_argument(
        "root", type=Path, metavar="ROOT", help="a `darl reproduce --out ROOT` directory"
    )
    r.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="report directory (default: ROOT/report)",
    )
    r.add_argument(
        "--pages",
        action="store_true",
        help="also store the root's Table 1 in the checkout's docs/data/results.json (key "
        "--key) and rewrite the README's and docs/results.md's generated blocks from it",
    )
    r.add_argument(
        "--repo",
        type=Path,
        default=Path("."),
        metavar="DIR",
        help="the darl checkout whose pages --pages writes (default: the current directory)",
    )
    r.add_argument(
        "--key",
        default="table1",
        metavar="NAME",
        help="the results.json entry --pages writes (default table1, the one the pages show; "
        "another key writes the data file only)",
    )
    r.add_argument(
        "--command",
        default=None,
        metavar="TEXT",
        help="with --pages: the command that made the root, stored beside the entry",
    )
    r.set_defaults(func=run)
    return r


def _read(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); is {what} complete?") from None


def run(args) -> int:
    root = args.root
    plan_path = root / "plan.json"
    if not plan_path.is_file():
        raise FileNotFoundError(
            f"{plan_path} not found: ROOT must be a directory written by `darl reproduce --out`"
        )
    plan = _read(plan_path, "the plan")
    status_path = root / "status.json"
    status = _read(status_path, "the status") if status_path.is_file() else {}
    from darl.reproduce.jobdirs import job_states
    from darl.reproduce.report import write_report

    status = job_states(root, plan, status)
    out = write_report(root, plan, status=status, out=args.out)
    done = sum(v.get("state") in ("done", "ran") for v in status.values())
    print(f"report: {out / 'report.md'} ({done} of {len(plan.get('jobs', []))} jobs done)")
    if args.pages:
        from darl.reproduce.datafile import write_pages

        for line in write_pages(root, args.repo, key=args.key, command=args.command):
            print(line)
    return 0
