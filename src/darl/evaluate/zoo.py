"""The shipped evaders and adversary policies (``zoo:``): the job records of the Table 1
reproductions that come with the package (:mod:`darl.reproduce.records`), under
``darl/data/records/<preset>/`` (the folder ``darl reproduce --records`` writes and the
repository commits).

``zoo:<preset>/<METHOD>/seed<s>`` names the evader of that cell of Table 1 (``BE``: the Stage
I run; ``SA``, ``MA``, ``DARL``, ``NSA``: the Stage II run), ``zoo:<preset>/<METHOD>/seed<s>#k``
its learned adversary policy k (Stage II methods only). :func:`expand` turns such a spec into
the record directory, which the loaders read like a run directory. ``zoo:`` alone
(:func:`listing`) lists what is there.
"""

from __future__ import annotations

import json
import re
from importlib.resources import files
from pathlib import Path

PREFIX = "zoo:"
_SPEC = re.compile(r"^zoo:(?P<preset>[\w.-]+)/(?P<method>[A-Za-z]+)/seed(?P<seed>\d+)(?P<k>#\d+)?$")
STAGE2 = ("SA", "MA", "DARL", "NSA")


def root() -> Path:
    """The shipped records folder (``darl/data/records``)."""
    return Path(str(files("darl") / "data" / "records"))


def is_zoo(spec) -> bool:
    return isinstance(spec, str) and spec.strip().startswith(PREFIX)


def _run_out(method: str, seed: int) -> str:
    """The job directory of a method's training run (as :mod:`darl.reproduce.jobs` names it)."""
    return f"seed{seed}/stage1" if method == "BE" else f"seed{seed}/stage2_{method.lower()}"


def expand(spec: str, base: Path | None = None) -> str:
    """The record directory (``#k`` kept) that ``zoo:<preset>/<METHOD>/seed<s>[#k]`` names;
    ValueError naming the form, or what is there, when it is malformed or missing."""
    m = _SPEC.match(spec.strip())
    if m is None:
        raise ValueError(
            f"zoo spec {spec!r}: expected zoo:<preset>/<METHOD>/seed<s> (METHOD one of BE, "
            f"{', '.join(STAGE2)}; '#k' for adversary policy k); `darl evaluate --evader zoo:` "
            "lists what is there"
        )
    method = m["method"].upper()
    if method != "BE" and method not in STAGE2:
        raise ValueError(f"zoo spec {spec!r}: method must be one of BE, {', '.join(STAGE2)}")
    d = (base or root()) / m["preset"] / _run_out(method, int(m["seed"]))
    if not (d / "record.json").is_file():
        have = ", ".join(r["spec"] for r in listing(base)) or "none"
        raise FileNotFoundError(f"zoo spec {spec!r}: no such record ({d}); shipped: {have}")
    return str(d) + (m["k"] or "")


def listing(base: Path | None = None) -> list[dict]:
    """One row per shipped training record: ``spec``, ``preset``, ``method``, ``seed``,
    ``commit`` and the ``sha256`` of its evader actor."""
    base = base or root()
    rows = []
    if not base.is_dir():
        return rows
    for rec in sorted(base.glob("*/seed*/*/record.json")):
        meta = json.loads(rec.read_text())
        if meta.get("kind") not in ("stage1", "stage2"):
            continue
        d = rec.parent
        side = json.loads((d / "evader_actor.json").read_text())
        method, seed = side["extra"]["method"], int(d.parent.name.removeprefix("seed"))
        preset = d.parent.parent.name
        rows.append(
            {
                "spec": f"{PREFIX}{preset}/{method}/seed{seed}",
                "preset": preset,
                "method": method,
                "seed": seed,
                "commit": meta.get("commit"),
                "sha256": meta["files"]["evader_actor.msgpack"]["sha256"],
            }
        )
    return rows


def listing_markdown(base: Path | None = None) -> str:
    rows = listing(base)
    if not rows:
        return f"no shipped records in {base or root()}\n"
    out = "| spec | preset | method | seed | commit | sha256 |\n|---|---|---|---|---|---|\n"
    for r in rows:
        out += (
            f"| {r['spec']} | {r['preset']} | {r['method']} | {r['seed']} | "
            f"{(r['commit'] or '-')[:12]} | {r['sha256'][:16]}… |\n"
        )
    return out
