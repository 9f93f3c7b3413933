"""``darl report``: (re)write the report of a reproduction root from its job outputs.

Usage::

    darl report runs/quick            # writes runs/quick/report/
    darl report runs/quick --out DIR  # elsewhere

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
    r = subparsers.add_parser(
        "report",
        help="(re)write the report of a reproduction root from its finished jobs; runs nothing",
    )
    r.add_argument("root", type=Path, help="a `darl reproduce --out` directory")
    r.add_argument("--out", type=Path, default=None, help="report directory (default: ROOT/report)")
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
    from darl.reproduce.report import write_report

    out = write_report(root, plan, status=status, out=args.out)
    done = sum(v.get("state") in ("done", "ran") for v in status.values())
    print(f"report: {out / 'report.md'} ({done} of {len(plan.get('jobs', []))} jobs done)")
    return 0
