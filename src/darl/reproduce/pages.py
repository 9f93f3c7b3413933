"""Reader-page blocks written from the data file ``docs/data/results.json``, so that every
number of the README's Table 1 and of the results page's tables comes from one source.

:func:`readme_table1` renders the block between ``<!-- TABLE1 -->`` and ``<!-- /TABLE1 -->``
from the file's ``table1`` (and ``table1_paper_learner``, ``paper_table1``, and
``rule_evaders``, by world: the paper-learner column and the rule's row only when they were
measured in the table's world)
entries: per method the mean success over the training seeds with a 95%
percentile bootstrap interval over the seeds (:func:`darl.evaluate.stats.bootstrap_interval`,
inside [0, 100]), and the difference from BE paired by seed with its bootstrap interval.
:func:`update_readme` rewrites the block in place; :func:`readme_block` reads it back (the
default suite checks that the two agree: tests/test_docs.py). The README also carries the
sentences with numbers of :mod:`darl.reproduce.pagetext`: ``<!-- CLAIM -->`` (the first
screen's paragraph) and ``<!-- FINDINGS -->`` (the list under Table 1).

The results page (``docs/results.md``) carries the same Table 1 block and four more:
``<!-- SEEDS -->`` (:func:`results_seeds`: per seed and per adversary set),
``<!-- PAIRS -->`` (:func:`results_pairs`: the Stage II methods against each other),
``<!-- FINDINGS -->`` (the README's list: which pairs the data order, and how far the others
may differ, among others) and ``<!-- BEYOND -->`` (:func:`results_settings`: ``quick``'s settings beyond the
paper, each with and without); ``<!-- CROSSPLAY -->`` (:func:`results_crossplay`) and
``<!-- SETUP -->`` (:func:`results_setup`: the seeds, world, test, code and machine of the
Table 1) when the page has them. The numbers' formats are :mod:`darl.reproduce.pagefmt`'s.
:func:`update_blocks` rewrites any page's blocks.

Run ``python -m darl.reproduce.pages`` from the repository root to rewrite the blocks of both
pages.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from darl.evaluate.stats import bootstrap_interval, probability_of_improvement
from darl.reproduce import pagetext
from darl.reproduce.pagefmt import METHODS, PAIRS, RULES, ci_cell, same_world
from darl.reproduce.pagefmt import diff as _diff
from darl.reproduce.pagefmt import mean_ci as _mean_ci
from darl.reproduce.pagefmt import minus as _minus
from darl.reproduce.pagefmt import paper as _paper
from darl.reproduce.pagefmt import seeds as _seeds

BEGIN, END = "<!-- TABLE1 -->", "<!-- /TABLE1 -->"
_RULES = RULES


def readme_table1(data: dict) -> str:
    """The README's Table 1 block (without the markers) from the results data ``data``."""
    t = data["table1"]
    old = same_world(data.get("table1_paper_learner"), t)
    n = len(t["seeds"])
    steady = all("steady" in t["methods"][m]["experts"] for m in METHODS if m not in _RULES)
    head = (
        f"| method | paper | ours: `{t.get('preset', 'quick')}` ({n} seed{'s' * (n != 1)}, "
        "mean [95% bootstrap CI]) | ours − BE (pp, paired by seed) |"
    )
    rule = "|---|---|---|---|"
    if steady:
        w = max(t["methods"][m].get("steady_window", 0) for m in METHODS if m not in _RULES)
        head += f" kept score (mean of the last {w} snapshots) | kept score − BE (pp) |"
        rule += "---|---|"
    if old is not None:
        head += " ours at the paper's evader learner (entropy 0.3, one-step targets) |"
        rule += "---|"
    lines = [head, rule]
    be = t["methods"]["BE"]["experts"]["success"]
    for m in METHODS:
        s = t["methods"][m]["experts"]["success"]
        row = f"| {m} | {_paper(data['paper_table1'][m]['success'])} | {_mean_ci(s)} | "
        row += ("—" if m == "BE" else _diff(s, be)) + " |"
        if steady:
            k = t["methods"][m]["experts"].get("steady")
            if k is None:
                row += " — | — |"
            else:
                kb = t["methods"]["BE"]["experts"]["steady"]
                row += f" {_mean_ci(k)} | " + ("—" if m == "BE" else _diff(k, kb)) + " |"
        if old is not None:
            row += f" {_mean_ci(old['methods'][m]['experts']['success'])} |"
        lines.append(row)
    rule = data.get("rule_evaders", {}).get(t.get("world", "15 s world"), {})
    if "sensed-reactive" in rule:  # the rule's row only where it was played in the same world
        rule_rate = rule["sensed-reactive"]["experts"]
        tail = f"| `sensed-reactive` rule (not in the paper) | — | {rule_rate:g} (one rule) | |"
        lines.append(tail + " |" * ((old is not None) + 2 * steady))
    return "\n".join(lines) + "\n"


def results_seeds(data: dict) -> str:
    """The results page's per-seed table: success per seed, failure (paper / pooled), how the
    episodes end (pooled), and the other adversary sets per seed (`zero` as % of BE's
    success for the Stage II methods)."""
    t = data["table1"]["methods"]
    lines = [
        "| method | success per seed | failure: paper / ours | time-out / collision % "
        "| `zero`, % of BE | `lqr-experts,R=1000` | `experts,c=strong` |",
        "|---|---|---|---|---|---|---|",
    ]
    be_zero = t["BE"].get("zero_success")
    for m in METHODS:
        r, pooled = t[m], t[m]["pooled"]
        if m in ("EVADE", "BE"):
            zero = f"{_seeds(r.get('zero_success'))} (success %)"
        elif r.get("zero_success") is None or be_zero is None:
            zero = "—"
        else:
            zero = " / ".join(
                "–" if not b else f"{100 * a / b:.0f}"
                for a, b in zip(r["zero_success"], be_zero, strict=True)
            )
        lines.append(
            f"| {m} | {_seeds(r['experts']['success'])} "
            f"| {_paper(data['paper_table1'][m]['failure'])} / {pooled['failure']:.1f} "
            f"| {pooled['timeout']:.1f} / {pooled['collision']:.1f} | {zero} "
            f"| {_seeds(r.get('lqr_experts_R1000_success'))} "
            f"| {_seeds(r.get('experts_strong_success'))} |"
        )
    return "\n".join(lines) + "\n"


def results_pairs(data: dict) -> str:
    """The results page's pair table: X − Y against the experts, paired by seed, with the
    95% percentile bootstrap interval over the seeds (bold when it excludes 0) and P(X > Y)
    (rliable's probability of improvement over the seeds)."""
    t = data["table1"]["methods"]
    seeds = " / ".join(str(k) for k in data["table1"]["seeds"])
    lines = [
        f"| pair | mean [95% bootstrap CI] | per seed {seeds} | P(X > Y) |",
        "|---|---|---|---|",
    ]
    for x, y in PAIRS:
        a, b = t[x]["experts"]["success"], t[y]["experts"]["success"]
        d = [u - v for u, v in zip(a, b, strict=True)]
        cell = _diff(a, b)
        ci = bootstrap_interval(d)
        if ci is not None and (ci[0] > 0 or ci[1] < 0):
            cell = f"**{cell}**"
        per = " / ".join(_minus(f"{v:+.1f}") for v in d)
        lines.append(f"| {x} − {y} | {cell} | {per} | {probability_of_improvement(a, b):.2f} |")
    return "\n".join(lines) + "\n"


def results_settings(data: dict) -> str:
    """The results page's table of ``quick``'s settings beyond the paper (the data file's
    ``settings_beyond_paper``, written by ``scripts/record_settings.py``): per setting the
    validation success per seed with and without it, the paired difference with its
    bootstrap interval, what `zero` keeps of BE, and the two commands."""
    e = data["settings_beyond_paper"]
    seeds = " / ".join(str(k) for k in e["seeds"])
    lines = [
        f"| setting: paper → `quick` (option; rule) | `lqr-experts@0.6`, with; without, "
        f"seeds {seeds} | with − without (pp) | `lqr-experts,R=1000`, with − without (pp) "
        "| `zero`: with − without (pp); the Stage II run's % of BE | commands (S = "
        f"{', '.join(str(k) for k in e['seeds'])}) |",
        "|---|---|---|---|---|---|",
    ]
    for r in e["rows"]:
        v = r["sets"]
        zero = ci_cell(v["zero"]["difference_pp"])
        if r["zero_share_of_BE"] is not None:
            share = " / ".join(str(x) for x in r["zero_share_of_BE"])
            without = " / ".join(str(x) for x in r["zero_share_of_BE_without"])
            zero += f"; {share} with, {without} without"
        lines.append(
            f"| {r['setting']}: {r['paper']} → **{r['quick']}** (`{r['option']}`; "
            f"[rule {r['rule']}]({r['notebook']})) "
            f"| {_seeds(v['lqr-experts@0.6']['with'])}; {_seeds(v['lqr-experts@0.6']['without'])} "
            f"| {ci_cell(v['lqr-experts@0.6']['difference_pp'])} "
            f"| {ci_cell(v['lqr-experts,R=1000']['difference_pp'])} | {zero} "
            f"| `{r['command_with']}`; without: the same with "
            f"`{' '.join('--set ' + x for x in r['without_adds'])}` |"
        )
    return "\n".join(lines) + "\n"


def results_crossplay(data: dict) -> str:
    """The results page's cross-play table: each trained evader's success (%) against the
    experts and every learned adversary policy (``SA/0``: SA's policy 0), pooled over the
    seeds (the data file's ``table1.crossplay``)."""
    cp = data["table1"].get("crossplay")
    if cp is None:
        return "No cross-play is recorded in the data file for this Table 1.\n"
    lines = [
        "| evader \\ adversaries | " + " | ".join(f"`{c}`" for c in cp["columns"]) + " |",
        "|---" * (len(cp["columns"]) + 1) + "|",
    ]
    for e, row in zip(cp["rows"], cp["success"], strict=True):
        cells = ["—" if v is None else f"{v:.1f}" for v in row]
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def results_setup(data: dict) -> str:
    """The results page's Setup table: the data file's ``setup`` (the preset, the test, the
    experts' controller, the world's description) and the Table 1 entry's seeds, world, code,
    machine and the dates and JAX versions its jobs ran with (``jobs_run``); the interval
    row's words follow the number of seeds."""
    s, t = data["setup"], data["table1"]
    n, preset = len(t["seeds"]), t.get("preset") or s["preset"]
    world = t.get("world", "15 s world")
    run = t.get("jobs_run") or {}
    dates = run.get("finished_utc")
    when = "" if not dates else f", finished {' to '.join(dict.fromkeys(dates))}"
    jax = ", ".join(run.get("jax") or []) or "not recorded"
    few = (
        f" With {n} seeds this interval is close to the range of the seeds' values, and it "
        "under-covers."
        if n <= 5
        else ""
    )
    rows = [
        ("preset", f"`{preset}` (`src/darl/runfmt/presets/{preset}.toml`): {s['preset_summary']}"),
        ("training seeds", ", ".join(str(k) for k in t["seeds"])),
        ("world", f"the {world}: {s['worlds'][world]}"),
        (
            "test",
            "[spec.md](spec.md) §5: 1 m collision radius, 3 m goal threshold, 1024 steps, the "
            f"expert blocker and collider; {s['test_episodes_per_method_and_seed']} episodes "
            f"per method and seed, episode seed {s['episode_seed']}; learned evaders "
            + (
                "sample their actions, as in the paper"
                if s["evader_actions"] == "sample"
                else "play their mean actions"
            ),
        ),
        (
            "experts' controller c()",
            f"`{s['experts_controller']}` {s['experts_controller_note']}, sha256 "
            f"`{s['experts_controller_sha256']}`",
        ),
        (
            "intervals",
            f"the mean over the {n} seeds with its 95% percentile bootstrap interval over the "
            "seeds (10 000 resamples), as in the README; differences are paired by seed."
            f"{few} P(X > Y), as rliable defines it: the share of the {n} × {n} pairs of seeds "
            "in which X's run beats Y's (ties count half)",
        ),
        (
            "code and machine",
            f"the jobs ran with the code of {t.get('code', 'a commit not recorded')}{when}, on "
            f"{t.get('machine', 'a machine not recorded')}, JAX {jax}. On another machine the "
            "same seed lands elsewhere ([index.md](index.md))",
        ),
    ]
    return "| | |\n|---|---|\n" + "".join(f"| {k} | {v} |\n" for k, v in rows)


BLOCKS = {
    "TABLE1": readme_table1,
    "SEEDS": results_seeds,
    "PAIRS": results_pairs,
    "BEYOND": results_settings,
    "CROSSPLAY": results_crossplay,
    "SETUP": results_setup,
    "CLAIM": pagetext.claim,
    "FINDINGS": pagetext.findings,
    "NOTE": pagetext.table1_note,
}
"""Marker name -> renderer: a page's ``<!-- NAME -->`` ... ``<!-- /NAME -->`` block."""


def block(text: str, name: str = "TABLE1") -> str:
    """The text between a page's ``name`` markers (ValueError when they are missing)."""
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if begin not in text or end not in text:
        raise ValueError(f"the page has no {begin} ... {end} block")
    return text.split(begin, 1)[1].split(end, 1)[0].lstrip("\n")


def readme_block(text: str) -> str:
    """The text between the README's Table 1 markers (ValueError when they are missing)."""
    return block(text, "TABLE1")


def page_blocks(text: str) -> list[str]:
    """The names of the :data:`BLOCKS` that ``text`` carries."""
    return [n for n in BLOCKS if f"<!-- {n} -->" in text and f"<!-- /{n} -->" in text]


def update_blocks(page: Path, results: Path) -> bool:
    """Rewrite every :data:`BLOCKS` block of ``page`` from ``results``; whether it changed."""
    text = page.read_text(encoding="utf-8")
    data = json.loads(results.read_text(encoding="utf-8"))
    new = text
    for name in page_blocks(text):
        begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
        before, rest = new.split(begin, 1)
        after = rest.split(end, 1)[1]
        new = f"{before}{begin}\n{BLOCKS[name](data)}{end}{after}"
    if new == text:
        return False
    page.write_text(new, encoding="utf-8")
    return True


def update_readme(readme: Path, results: Path) -> bool:
    """Rewrite the README's Table 1 block from ``results``; whether it changed."""
    readme_block(readme.read_text(encoding="utf-8"))  # the block must be there
    return update_blocks(readme, results)


PAGES = ("README.md", "docs/results.md")
"""The pages whose blocks :func:`main` rewrites."""


def main(argv: list[str] | None = None) -> int:
    root = Path(argv[0]) if argv else Path(".")
    for page in PAGES:
        changed = update_blocks(root / page, root / "docs" / "data" / "results.json")
        print(f"{page}: " + ("rewritten" if changed else "already up to date"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
