"""The reader pages' data file: a reproduction root's Table 1 as one entry of
``docs/data/results.json``, and the pages' generated blocks rewritten from it.

:func:`table1_entry` reads the finished jobs of a ``darl reproduce`` root (its ``plan.json``
and each evaluation's ``result.json``, through :func:`darl.reproduce.tables.collect`; a root
whose jobs were restored from committed records reads the same) and returns, per method, the
success / failure / time-out % per training seed against the experts, the kept score per seed
(the mean success of the last snapshots, ``eval.steady_window``) when the evaluations carry it,
the pooled rates, and the success per seed against ``zero``, ``lqr-experts@0.6``,
``lqr-experts,R=1000`` and ``experts,c=strong``; the cross-play success (each trained evader
against the experts and every learned adversary policy, pooled over the seeds) when the root
has it; then every method's success minus BE's and
the Stage II pairs (:data:`darl.reproduce.pages.PAIRS`, DARL against SA, MA and NSA), paired
by seed with the 95% percentile bootstrap interval over the seeds and P(X > Y) (rliable's
probability of improvement), against the experts, ``zero`` and ``lqr-experts,R=1000``; and
``jobs_run``, the dates the jobs finished and their JAX versions (the code's commit is not in
a root: the records hold it, and the results page's Setup reads it from ``code``, set by
whoever stores the entry). Rates
are in % rounded to 0.1; only numbers the jobs wrote are used, and a method without results is
left out.

:func:`write_pages` stores that entry under a key of the data file and rewrites the README's
and the results page's blocks (:mod:`darl.reproduce.pages`) and draws the results page's
Table 1 figure (:func:`draw_figure`): ``darl report ROOT --pages``.
"""

from __future__ import annotations

import json
from pathlib import Path

from darl.evaluate.protocol import PAPER_TABLE1
from darl.evaluate.stats import bootstrap_interval, paired_differences
from darl.files import atomic_write_text, read_json
from darl.reproduce import pages
from darl.reproduce.tables import collect
from darl.runfmt.config import config_from_json
from darl.viz.figures import job_done, plan_jobs, seeds_png

SETS = {
    "zero": "zero_success",
    "lqr-experts@0.6": "lqr_experts_0p6_success",
    "lqr-experts,R=1000": "lqr_experts_R1000_success",
    "experts,c=strong": "experts_strong_success",
}
"""Sensitivity adversary set -> the per-seed success key of a method's row."""

PAIR_SETS = ("experts", "zero", "lqr-experts,R=1000")
"""The adversary sets whose paired differences the entry holds."""


def pct(x: float | None) -> float | None:
    """A rate (fraction) in % rounded to 0.1 (``None`` stays ``None``)."""
    return None if x is None else round(100.0 * x, 1)


def _causes_by_seed(root: Path, plan: dict, method: str) -> dict[str, dict[str, float]]:
    """{seed: {cause: %}} of ``method``'s evaluations against the experts."""
    out = {}
    for j in plan_jobs(plan, "eval"):
        if j["inputs"]["method"] == method and job_done(root, j):
            r = read_json(root / j["out"] / "result.json")
            n = r["episodes"]
            out[str(r["training_seed"])] = {c: 100.0 * v / n for c, v in r["causes"].items()}
    return out


def pair(per_a: dict, per_b: dict) -> dict:
    """``a - b`` paired by seed (``{seed: rate}`` each), in pp: ``per_seed`` (seed order),
    ``mean``, ``ci95`` (percentile bootstrap over the seeds, ``None`` below two) and
    ``p_improvement`` (P(a > b) over the seeds)."""
    d = paired_differences(per_a, per_b)
    ci = d["ci95"]
    return {
        "per_seed": [pct(d["differences"][k]) for k in d["keys"]],
        "mean": pct(d["mean"]),
        "ci95": None if ci is None else [pct(ci[0]), pct(ci[1])],
        "p_improvement": None if d["p_improvement"] is None else round(d["p_improvement"], 3),
    }


def _row(e: dict, order: list[str], causes: dict, sens: dict, method: str) -> dict:
    row = {
        "experts": {
            "success": [pct(e["success"]["per_seed"].get(s)) for s in order],
            "failure": [pct(e["failure"]["per_seed"].get(s)) for s in order],
            "timeout": [
                round(causes[s].get("timeout", 0.0), 1) if s in causes else None for s in order
            ],
        },
        "pooled": {
            "success": pct(e["success"]["rate"]),
            "success_wilson95": [pct(v) for v in e["success"]["ci95"]],
            "failure": pct(e["failure"]["rate"]),
            "collision": pct(e["causes"].get("collision", 0) / e["episodes"]),
            "timeout": pct(e["causes"].get("timeout", 0) / e["episodes"]),
        },
    }
    if "steady" in e:
        row["experts"]["steady"] = [pct(e["steady"]["per_seed"].get(s)) for s in order]
        row["steady_window"] = e["steady"]["window"]
    for spec, key in SETS.items():
        if method in sens.get(spec, {}):
            row[key] = [pct(sens[spec][method]["success"]["per_seed"].get(s)) for s in order]
    return row


def _world(root: Path, plan: dict) -> str | None:
    """``"12 s world"``: how long one step moves the bodies in the root's Stage I training
    world (its first finished Stage I job's config, read by today's code); ``None`` without
    one."""
    for j in plan_jobs(plan, "stage1"):
        path = root / j["out"] / "config.json"
        if job_done(root, j) and path.is_file():
            return f"{config_from_json(path.read_text()).stage1_env().dt:g} s world"
    return None


def _jobs_run(root: Path, plan: dict) -> dict:
    """When and with what the root's finished jobs ran: the first and last ``finished_utc``
    dates of their ``done.json`` and the JAX versions of their ``versions.json``."""
    dates, jax = [], set()
    for j in plan["jobs"]:
        if not job_done(root, j):
            continue
        dates.append(read_json(root / j["out"] / "done.json").get("finished_utc", "")[:10])
        v = root / j["out"] / "versions.json"
        if v.is_file():
            jax.add(read_json(v).get("jax", "?"))
    dates = sorted(d for d in dates if d)
    return {"finished_utc": [dates[0], dates[-1]] if dates else None, "jax": sorted(jax)}


def table1_entry(root: str | Path) -> dict:
    """The Table 1 entry of the reproduction root ``root`` (see the module)."""
    root = Path(root)
    plan = json.loads((root / "plan.json").read_text())
    col = collect(root, plan)
    methods = {m: e for m, e in col["methods"].items() if e.get("available")}
    sens = col.get("sensitivity", {})
    seeds = sorted({int(s) for e in methods.values() for s in e["success"]["per_seed"]})
    order = [str(s) for s in seeds]
    out: dict = {"preset": plan.get("preset"), "seeds": seeds, "methods": {}}
    world = _world(root, plan)
    if world:
        out["world"] = world
    out["jobs_run"] = _jobs_run(root, plan)
    for m, e in methods.items():
        out["methods"][m] = _row(e, order, _causes_by_seed(root, plan, m), sens, m)
    sets = {"experts": methods, **{s: sens[s] for s in PAIR_SETS[1:] if s in sens}}
    for spec, by_m in sets.items():
        per = {m: e["success"]["per_seed"] for m, e in by_m.items()}
        out[f"paired_minus_BE_{spec}_pp"] = {
            m: pair(per[m], per["BE"]) for m in per if m != "BE" and "BE" in per
        }
        out[f"paired_stage2_{spec}_pp"] = {
            f"{a}-{b}": pair(per[a], per[b]) for a, b in pages.PAIRS if a in per and b in per
        }
    cp = col.get("crossplay")
    if cp and any(v is not None for row in cp["success_rate"] for v in row[1:]):
        out["crossplay"] = {
            "rows": cp["rows"],
            "columns": cp["columns"],
            "success": [[pct(v) for v in row] for row in cp["success_rate"]],
            "episodes": cp["episodes"],
        }
    steady = {m: e["steady"]["per_seed"] for m, e in methods.items() if "steady" in e}
    if "BE" in steady:
        out["paired_minus_BE_steady_pp"] = {
            m: pair(v, steady["BE"]) for m, v in steady.items() if m != "BE"
        }
    return out


FIGURE = "docs/images/table1.png"
"""The results page's Table 1 figure, drawn by :func:`write_pages` from the entry."""


def draw_figure(entry: dict, path: str | Path) -> bool:
    """Draw Table 1's figure from a data-file entry: every training seed as a dot per method,
    the mean with its 95% percentile bootstrap interval, the paper's value beside it
    (:func:`darl.viz.figures.seeds_png`). False when the entry has no method."""
    methods = {}
    for m in pages.METHODS:
        if m not in entry["methods"]:
            continue
        values = entry["methods"][m]["experts"]["success"]
        per = {
            str(k): v / 100 for k, v in zip(entry["seeds"], values, strict=True) if v is not None
        }
        if not per:
            continue
        ci = bootstrap_interval(list(per.values()))
        methods[m] = {
            "available": True,
            "success": {
                "per_seed": per,
                "seed_mean": sum(per.values()) / len(per),
                "seed_ci95": None if ci is None else list(ci),
            },
        }
    n = len(entry["seeds"])
    world = f", {entry['world']}" if entry.get("world") else ""
    title = f"Success per training seed: {entry.get('preset') or 'quick'}, {n} seeds{world}"
    return seeds_png({"methods": methods}, path, paper=PAPER_TABLE1, title=title)


def _redraw(entry: dict, path: Path) -> str | None:
    """Draw the figure beside ``path`` and put it in place when its bytes changed: "drawn",
    "already up to date", or None (nothing to draw)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".new" + path.suffix)
    if not draw_figure(entry, tmp):
        return None
    if path.is_file() and path.read_bytes() == tmp.read_bytes():
        tmp.unlink()
        return "already up to date"
    tmp.replace(path)
    return "drawn"


def write_pages(
    root: str | Path,
    repo: str | Path = ".",
    key: str = "table1",
    command: str | None = None,
    source: str | None = None,
) -> list[str]:
    """Store :func:`table1_entry` of ``root`` under ``key`` of ``repo``'s
    ``docs/data/results.json`` (``command`` and ``source`` beside it: the given ones, else those
    the key held) and rewrite the blocks of the README and the results page from the file
    (:func:`darl.reproduce.pages.update_blocks`; with another ``key`` only the data file is
    written). Returns one line per file: rewritten or already up to date."""
    repo = Path(repo)
    data_path = repo / "docs" / "data" / "results.json"
    if not data_path.is_file():
        raise FileNotFoundError(f"{data_path} not found: --repo must be a darl checkout")
    data = json.loads(data_path.read_text(encoding="utf-8"))
    entry = table1_entry(root)
    if not entry["methods"]:
        raise ValueError(f"{root}: no finished evaluation against the experts to record")
    missing = [m for m in pages.METHODS if m not in entry["methods"]]
    if key == "table1" and missing:
        raise ValueError(
            f"{root}: the pages' Table 1 needs all of {', '.join(pages.METHODS)} evaluated "
            f"against the experts; missing {', '.join(missing)} (store a partial root under "
            "another --key)"
        )
    kept = data.get(key, {})  # a stored command / source stays unless a new one is given
    extra = {k: v or kept.get(k) for k, v in (("source", source), ("command", command))}
    extra = {k: v for k, v in extra.items() if v}
    new = json.dumps({**data, key: {**extra, **entry}}, indent=1, ensure_ascii=False) + "\n"
    lines = []
    if new != data_path.read_text(encoding="utf-8"):
        atomic_write_text(data_path, new)
        lines.append(f"{data_path}: {key} rewritten")
    else:
        lines.append(f"{data_path}: {key} already up to date")
    if key == "table1":
        drawn = _redraw(entry, repo / FIGURE)
        if drawn:
            lines.append(f"{repo / FIGURE}: {drawn}")
        for page in pages.PAGES:
            changed = pages.update_blocks(repo / page, data_path)
            lines.append(f"{repo / page}: " + ("rewritten" if changed else "already up to date"))
    return lines
