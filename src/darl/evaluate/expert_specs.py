"""The grammar of expert-variant adversary specs: ``lqr-experts@0.5,R=1000,N=30``,
``experts,det,N=30,c=strong`` and the like (the forms are listed in
:mod:`darl.evaluate.players`). Pure string parsing; :mod:`darl.evaluate.players` turns the
parsed settings into policies."""

from __future__ import annotations

import math
import re

from darl.agents.controller import NAMED_CONTROLLERS

#: Expert roles by name -> the role index of :func:`darl.agents.policy.expert_adversaries`.
EXPERT_ROLES = {"blocker": 0, "collider": 1}

LQR = "lqr-"


def expert_base(spec: str) -> str:
    """The name before any ``@`` or ``,`` of ``spec`` (``"lqr-experts@0.5,R=10"`` ->
    ``"lqr-experts"``)."""
    return re.split(r"[@,]", spec, maxsplit=1)[0].strip()


def role_of(base: str) -> str:
    return base.removeprefix(LQR)


def is_expert_variant(spec: str) -> bool:
    base = expert_base(spec)
    return spec != base and role_of(base) in ("experts", *EXPERT_ROLES)


#: Settings of an expert variant spec after a comma: name -> (what, parse, check, allowed).
VARIANT_KEYS = {
    "R": ("the tracker thrust weight", float, lambda v: v > 0 and math.isfinite(v), "> 0"),
    "N": ("the retarget interval", int, lambda v: v >= 1, "an integer >= 1 (steps)"),
}


def parse_expert_variant(spec: str, allowed: str) -> tuple:
    """``"lqr-experts@0.5,R=1000,N=30"`` -> ``("lqr-experts", 0.5, 1000.0, 30, False, None)``,
    ``"experts,det,N=30,c=strong"`` -> ``("experts", None, None, 30, True, "strong")``; an
    omitted setting is ``None`` (the default). ValueError naming the spec, the setting and the
    allowed forms (``allowed``: the list of every adversary spec, for the messages)."""
    head, *settings = spec.split(",")
    base, at, frac = head.partition("@")
    base = base.strip()
    lqr = base.startswith(LQR)
    if at and not lqr:
        raise ValueError(
            f"adversaries {spec!r}: '@F' (cruise fraction) applies to the LQR experts only "
            f"(lqr-{base}@F); allowed: {allowed}"
        )
    fraction = None
    if at:
        try:
            fraction = float(frac)
        except ValueError:
            fraction = float("nan")
        if not (0.0 < fraction <= 1.0):
            raise ValueError(
                f"adversaries {spec!r}: the cruise fraction after '@' must be a number in "
                f"(0, 1], got {frac.strip()!r}"
            )
    values: dict[str, float | int] = {}
    det = False
    cname = None
    options = "R=W (tracker thrust weight W > 0) or N=S" if lqr else "det, c=NAME or N=S"
    for item in settings:
        key, eq, raw = (t.strip() for t in item.partition("="))
        if not lqr and key == "det" and not eq:
            if det:
                raise ValueError(f"adversaries {spec!r}: det is given twice")
            det = True
            continue
        if not lqr and key == "c" and eq:
            if cname is not None:
                raise ValueError(f"adversaries {spec!r}: c is given twice")
            if raw not in NAMED_CONTROLLERS:
                raise ValueError(
                    f"adversaries {spec!r}: c (the shipped controller c()) must be one of "
                    f"{', '.join(NAMED_CONTROLLERS)}, got {raw!r}"
                )
            cname = raw
            continue
        if key not in VARIANT_KEYS or not eq or (key == "R" and not lqr):
            raise ValueError(
                f"adversaries {spec!r}: each option of {base} after ',' must be {options} "
                f"(retarget interval, integer S >= 1), got {item.strip()!r}; allowed: "
                f"{allowed}"
            )
        if key in values:
            raise ValueError(f"adversaries {spec!r}: {key} is given twice")
        what, parse, ok, bound = VARIANT_KEYS[key]
        try:
            value = parse(raw)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise ValueError(f"adversaries {spec!r}: {key} ({what}) must be {bound}, got {raw!r}")
        values[key] = value
    return base, fraction, values.get("R"), values.get("N"), det, cname
