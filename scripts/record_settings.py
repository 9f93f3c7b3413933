"""Record the three settings of the ``quick`` preset beyond the paper, as measured in the 12 s
world, into the data file behind docs/results.md (``docs/data/results.json``, key
``settings_beyond_paper``), and check each row's commands against the runs that made it.

    .venv/bin/python scripts/record_settings.py [--runs runs] [--check-only]

The numbers come from the committed study files (``docs/data/stage2_study_2026-12-25*.json``:
500 validation episodes per cell in the 12 s test world, evaluation seed 7, sampled evader
actions, seeds 0 / 1 / 2), so the entry is rebuilt from the repository alone. Per setting: the
success per seed with and without it on ``zero``, ``lqr-experts@0.6`` and
``lqr-experts,R=1000``, each difference paired by seed with its 95% percentile bootstrap
interval over the seeds (:func:`darl.reproduce.datafile.pair`), and the run with the setting
against ``zero`` as a share of BE's.

The check (when the run directories are on this machine, under ``--runs``): each row's two
commands, as ``darl train`` would build them at today's preset
(:func:`darl.runfmt.config.load_config` with the row's ``--set`` values), must give the
config that the run recorded (its ``seed0/config.json``) field for field. A difference is
printed and the script exits 1 without writing; the entry records which runs were checked.
The docs/results.md block ``<!-- BEYOND -->`` is rendered from the entry by
:func:`darl.reproduce.pages.results_settings` (``python -m darl.reproduce.pages``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from darl.reproduce.datafile import pair
from darl.runfmt.config import config_from_json, load_config

SETS = ("zero", "lqr-experts@0.6", "lqr-experts,R=1000")
SEEDS = ("seed0", "seed1", "seed2")
EQ18 = ["sac.alpha_loss=alpha", "adversary_sac.alpha_loss=alpha"]
"""Runs made before rule 11 trained the temperature with SAC eq. 18's loss; today's preset
takes the reference's (log alpha), so their commands restore eq. 18's."""

ROWS = [
    {
        "setting": "evader's target entropy, both stages",
        "option": "sac.target_entropy",
        "paper": "0.3",
        "quick": "−3",
        "rule": 2,
        "evader": "BE",
        "notebook": "notebook.md#the-study-be-with-quicks-learner-0151-utc-it-learns-and-3-stays-rule-2-passes",
        "data": ("stage2_study_2026-12-25.json", "be_quick", "be_ref"),
        "runs": ("s45/be_quick", "s45/be_ref"),
        "stage": "stage1",
        "with": EQ18,
        "without": [*EQ18, "sac.target_entropy=0.3"],
        "be": ("stage2_study_2026-12-25.json", "be_quick"),
    },
    {
        "setting": "the Stage II evader's TD target",
        "option": "stage2.evader_n_step",
        "paper": "one step",
        "quick": "10 steps",
        "rule": 14,
        "evader": "DARL",
        "notebook": "notebook.md#the-10-step-targets-in-the-12-s-world-0851-utc-still-needed-rule-14",
        "data": ("stage2_study_2026-12-25.json", "darl_quick", None),
        "data_without": ("stage2_study_2026-12-25_second.json", "darl_n1"),
        "runs": ("s45/darl_quick", "s47/darl_n1"),
        "stage": "stage2",
        "with": EQ18,
        "without": [*EQ18, "stage2.evader_n_step=1"],
        "be": ("stage2_study_2026-12-25.json", "be_quick"),
    },
    {
        "setting": "unopposed evader episodes in Stage II",
        "option": "stage2.unopposed_fraction",
        "paper": "none",
        "quick": "a quarter",
        "rule": 16,
        "evader": "DARL",
        "notebook": "notebook.md#rule-16-1205-utc-the-12-s-world-needs-the-unopposed-episodes-by-both-clauses",
        "data": ("stage2_study_2026-12-25_third.json", "rule16_unopposed", None),
        "runs": ("t1/root/seed0/stage2_darl", "t1_u0/seed0"),
        "stage": "stage2",
        "with": [],
        "without": ["stage2.unopposed_fraction=0"],
    },
]
"""One row per setting: where its numbers are, which runs made them, and the ``--set`` values
that turn today's ``quick`` into each arm (``with``: the setting as in ``quick``)."""

IGNORED = {
    ("run", "seed"),
    ("run", "snapshot_interval"),
    ("run", "progress"),
    ("eval", "steady_window"),
}
"""Config fields that do not change what a run learns (the seed is the row's S; snapshots are
written beside training; a progress bar; how many snapshots the report's kept score averages)
and so may differ between a run and its command."""


def _cells(data_dir: Path, row: dict) -> tuple[dict, dict, dict | None]:
    """({set: {seed: %}} with the setting, the same without, BE's) from the study files."""
    name, run, other = row["data"]
    doc = json.loads((data_dir / name).read_text())["runs"][run]

    def by_set(runs: dict, pick) -> dict:
        return {s: {k: pick(runs[k], s) for k in SEEDS} for s in SETS}

    def plain(cells, s):
        return next(v["success"] for k, v in cells.items() if k.split(" (")[0] == s)

    if row["rule"] == 16:
        with_ = by_set(doc, lambda c, s: c["table1_darl"][s]["success"])
        without = by_set(doc, lambda c, s: c["darl_no_unopposed"][s]["success"])
        be = by_set(doc, lambda c, s: c["table1_be"][s]["success"])
        return with_, without, be
    with_ = by_set(doc, plain)
    if other is not None:
        without = by_set(json.loads((data_dir / name).read_text())["runs"][other], plain)
    else:
        n2, r2 = row["data_without"]
        without = by_set(json.loads((data_dir / n2).read_text())["runs"][r2], plain)
    n3, r3 = row["be"]
    be = by_set(json.loads((data_dir / n3).read_text())["runs"][r3], plain)
    return with_, without, be


def _diff_fields(a: dict, b: dict) -> list[str]:
    out = []
    for section in sorted(set(a) | set(b)):
        sa, sb = a.get(section, {}), b.get(section, {})
        if not isinstance(sa, dict) or not isinstance(sb, dict):
            if sa != sb and section != "preset":
                out.append(f"{section}: {sa!r} != {sb!r}")
            continue
        for key in sorted(set(sa) | set(sb)):
            if (section, key) not in IGNORED and sa.get(key) != sb.get(key):
                out.append(f"{section}.{key}: command {sa.get(key)!r}, run {sb.get(key)!r}")
    return out


def check(row: dict, runs: Path) -> list[str] | None:
    """Differences between each arm's command and its run's recorded config (``None``: the
    runs are not on this machine)."""
    problems = []
    for arm, run in zip(("with", "without"), row["runs"], strict=True):
        path = runs / run / "config.json"
        if not path.is_file():
            path = runs / run / "seed0" / "config.json"
        if not path.is_file():
            return None
        recorded = json.loads(config_from_json(path.read_text()).to_json())
        built = json.loads(load_config("quick", row[arm]).to_json())
        problems += [f"{run}: {d}" for d in _diff_fields(built, recorded)]
    return problems


def command(row: dict, arm: str) -> str:
    sets = "".join(f" --set {s}" for s in row[arm])
    if row["stage"] == "stage1":
        return f"darl train stage1 --preset quick --set run.seed=S{sets} --out OUT"
    return (
        f"darl train stage2 --preset quick --method {row['evader']} --stage1 BE "
        f"--set run.seed=S{sets} --out OUT"
    )


def entry(data_dir: Path, runs: Path) -> tuple[dict, list[str]]:
    rows, problems = [], []
    for row in ROWS:
        with_, without, be = _cells(data_dir, row)
        sets = {}
        for s in SETS:
            a = {k: v / 100 for k, v in with_[s].items()}
            b = {k: v / 100 for k, v in without[s].items()}
            sets[s] = {
                "with": [with_[s][k] for k in SEEDS],
                "without": [without[s][k] for k in SEEDS],
                "difference_pp": pair(a, b),
            }
        zero_share = [round(100 * with_["zero"][k] / be["zero"][k]) for k in SEEDS]
        zero_share_without = [round(100 * without["zero"][k] / be["zero"][k]) for k in SEEDS]
        found = check(row, runs)
        if found:
            problems += found
        rows.append(
            {
                k: row[k]
                for k in ("setting", "option", "paper", "quick", "rule", "evader", "notebook")
            }
            | {
                "data": f"data/{row['data'][0]}",
                "sets": sets,
                "zero_share_of_BE": zero_share if row["evader"] != "BE" else None,
                "zero_share_of_BE_without": zero_share_without if row["evader"] != "BE" else None,
                "command_with": command(row, "with"),
                "command_without": command(row, "without"),
                "without_adds": [x for x in row["without"] if x not in row["with"]],
                "commands_checked": found is not None,
            }
        )
    out = {
        "source": "docs/notebook.md, the rules named per row (2, 14, 16); numbers from the study "
        "files named per row, written by scripts/record_settings.py",
        "world": "12 s",
        "evaluation": "500 episodes per cell in the 12 s test world, evaluation seed 7, "
        "sampled evader actions; training seeds 0, 1, 2",
        "seeds": [0, 1, 2],
        "rows": rows,
    }
    return out, problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repo", default=".", help="darl checkout (default: .)")
    ap.add_argument("--runs", default="runs", help="where the study runs are (default: runs)")
    ap.add_argument("--check-only", action="store_true", help="check, write nothing")
    args = ap.parse_args(argv)
    repo = Path(args.repo)
    data_path = repo / "docs" / "data" / "results.json"
    new, problems = entry(repo / "docs" / "data", Path(args.runs))
    for p in problems:
        print(f"config differs: {p}")
    for r in new["rows"]:
        print(f"rule {r['rule']}: commands checked: {r['commands_checked']}")
    if problems:
        return 1
    if args.check_only:
        return 0
    data = json.loads(data_path.read_text(encoding="utf-8"))
    data["settings_beyond_paper"] = new
    data_path.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"{data_path}: settings_beyond_paper written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
