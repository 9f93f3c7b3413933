"""Who plays: turn the command line's ``--evader`` / ``--adversaries`` specs into policies.

Shared by ``darl render``, ``darl evaluate`` and the reproduction's evaluation jobs (the test
protocol of docs/spec.md §5, the methods of docs/spec.md §9). Every resolved player is a
:class:`darl.agents.policy.Policy` bound to one :class:`~darl.world.stage2.CatMouseParams`.
The ``module:callable`` plugins and the check every player passes live in
:mod:`darl.evaluate.plugins` (their names are importable from here too).

Evader specs (:func:`resolve_evader`):

* ``scripted``: the go-to-goal evader, blind to the adversaries;
* ``evade``: the EVADE planner baseline (docs/spec.md §6, :mod:`darl.agents.evade`);
* ``reactive``: a rule-based evader that flies at the speed limit and sidesteps adversaries
  within 9 m (:func:`darl.agents.experts.reactive`; a probe of how beatable adversaries are);
* ``sensed-reactive``: the same rule reading only the evader's observation (goal offset,
  velocity, histogram; :func:`darl.agents.experts.sensed_reactive`);
* a checkpoint directory written by training (:func:`load_evader_checkpoint`);
* ``FILE.onnx``: an evader exported by ``darl export``, played by onnxruntime with its mean
  action (:mod:`darl.evaluate.onnx_policy`; ``actions`` does not apply), or any ONNX evader
  model trained elsewhere (no darl metadata: its layout is inferred from its input width or
  stated in a ``FILE.onnx.json`` sidecar, see :mod:`darl.evaluate.onnx_policy`);
* ``module:callable``: a user plugin (:mod:`darl.evaluate.plugins`).

Adversary specs (:func:`resolve_adversaries`):

* ``experts``: the test protocol's expert heuristics (docs/spec.md §5: held relative goals fed
  to the learned controller c(), sampled actions), slots alternating blocker, collider;
* ``blocker`` / ``collider``: every slot plays that expert role;
* options after commas: ``,det`` (c()'s mean action instead of a sample), ``,N=S`` (retarget
  interval S, an integer >= 1; 15 steps by default) and ``,c=NAME`` (a shipped controller of
  :data:`darl.agents.controller.NAMED_CONTROLLERS`: ``c=strong`` is the strong controller of
  2026-12-15, for sensitivity studies), e.g. ``experts,det,N=30``. The controller is the
  shipped calibrated one unless the spec names one or the command is given ``--controller
  DIR|NAME`` (:func:`resolve_adversaries`'s ``controller``);
* ``lqr-experts`` / ``lqr-blocker`` / ``lqr-collider``: the earlier experts (target points
  tracked by an LQR with full state feedback), for sensitivity studies, with
  ``@F`` (their cruise speed at the fraction F in (0, 1] of the speed limit, default 0.9),
  ``,R=W`` (the LQR thrust weight W > 0, default 1; larger settles more slowly) and ``,N=S``,
  e.g. ``lqr-blocker@0.5,R=1000,N=30``;
* ``zero``: no thrust; ``random``: uniform random thrust in [-1, 1] per axis and step;
* ``RUN_DIR#k``: learned adversary policy ``k`` of a finished Stage II run directory
  (:func:`darl.evaluate.loaders.load_adversary_policies`: its deterministic actor drives
  every slot); ``RUN_DIR`` alone names the run's only policy (SA), and is an error listing
  ``RUN_DIR#0 ...`` when the run has several;
* ``module:callable``: a user plugin (:mod:`darl.evaluate.plugins`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Any

from darl.agents.control import TrackerConfig
from darl.agents.experts import RETARGET_EVERY
from darl.agents.policy import (
    Policy,
    expert_adversaries,
    expert_variant_suffix,
    lqr_expert_adversaries,
    random_policy,
    reactive_evader,
    scripted_evader,
    sensed_reactive_evader,
    zero_policy,
)
from darl.evaluate.expert_specs import (
    EXPERT_ROLES,
    LQR,
    expert_base,
    is_expert_variant,
    parse_expert_variant,
    role_of,
)
from darl.evaluate.plugins import (  # noqa: F401  (re-exported: darl.evaluate.players.<name>)
    _is_plugin,
    load_plugin,
    validate_policy,
)
from darl.world import stage2
from darl.world.stage2 import CatMouseParams

EVADER_SPECS = ("scripted", "evade", "reactive", "sensed-reactive")
"""Named evader specs; a checkpoint directory or ``module:callable`` are accepted too."""
ADVERSARY_SPECS = (
    "experts",
    "blocker",
    "collider",
    "lqr-experts",
    "lqr-blocker",
    "lqr-collider",
    "zero",
    "random",
)
"""Named adversary specs; ``module:callable`` is accepted too."""


def _allowed(role: str) -> str:
    if role == "evader":
        names = ", ".join(EVADER_SPECS)
        return f"{names}, a checkpoint directory, or module:callable (a plugin)"
    return (
        f"{', '.join(ADVERSARY_SPECS)}; experts / blocker / collider with the options ,det "
        "(mean controller action), ,c=strong (the strong shipped controller) and ,N=S "
        "(retarget interval S >= 1 steps); lqr-experts / "
        "lqr-blocker / lqr-collider with @F (cruise fraction F in (0, 1]), ,R=W (tracker "
        "thrust weight W > 0) and ,N=S; RUN_DIR#k (learned policy k of a Stage II run); or "
        "module:callable (a plugin)"
    )


def _check_spec(spec: Any, role: str) -> str:
    """``spec`` stripped, a ``zoo:`` spec turned into its record directory
    (:func:`darl.evaluate.zoo.expand`)."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"the {role} spec must be a non-empty string; allowed: {_allowed(role)}")
    from darl.evaluate import zoo

    return zoo.expand(spec) if zoo.is_zoo(spec) else spec.strip()


def world_params(
    evader_specs=(), protocol: str = "test", preset: str | None = None, overrides=()
) -> CatMouseParams:
    """The Stage II world an evaluation or a rendering plays in.

    * ``preset`` (a preset name or TOML path, with ``overrides``): that config's test world
      (:meth:`~darl.runfmt.config.TrainConfig.stage2_test_env`) for
      ``protocol="test"``, its training world for ``"train"``;
    * otherwise, when an evader spec is a training run directory, the world of that run (so a
      ``quick`` evader with a 16 x 16 histogram plays in its own world); every run directory
      given must share one world, else a ``ValueError`` names the two that differ;
    * otherwise :data:`~darl.world.stage2.TEST_PROTOCOL` / ``CatMouseParams()``.
    """
    from darl.evaluate import loaders
    from darl.runfmt.config import load_config

    if protocol not in ("test", "train"):
        raise ValueError(f"unknown protocol {protocol!r}; allowed: test, train")

    def of(config):
        return config.stage2_test_env() if protocol == "test" else config.stage2_env()

    if preset is not None:
        return of(load_config(preset, list(overrides)))
    if overrides:
        raise ValueError("--set needs --preset (the config the overrides apply to)")
    found: tuple[str, CatMouseParams] | None = None
    for spec in evader_specs:
        spec = _check_spec(spec, "evader") if isinstance(spec, str) and spec.strip() else spec
        if isinstance(spec, str) and _is_onnx(spec) and Path(spec).expanduser().is_file():
            from darl.evaluate.onnx_evader import model_config

            config = model_config(spec)  # the world of the run the model was exported from
            if config is None:  # a generic model (no darl metadata) carries no world
                continue
        elif not isinstance(spec, str) or spec in EVADER_SPECS or not Path(spec).is_dir():
            continue
        else:
            config = loaders.read_run_config(spec)
        world = of(config)
        if found is None:
            found = (spec, world)
        elif world != found[1]:
            raise ValueError(
                f"evader runs {found[0]!r} and {spec!r} were trained in different worlds "
                "(e.g. histogram size); evaluate them separately or pass --preset"
            )
    if found is not None:
        return found[1]
    return stage2.TEST_PROTOCOL if protocol == "test" else CatMouseParams()


def actions_label(spec: str, actions: str) -> str:
    """How the evader named by ``spec`` acts, for tables: ``actions`` for a learned evader (a
    checkpoint directory), ``"mean"`` for an ONNX model (it plays its mean action), ``"-"``
    for rule-based evaders and plugins, which have no choice."""
    if _is_onnx(spec):
        return "mean"
    return actions if Path(spec).expanduser().is_dir() else "-"


def _is_onnx(spec: str) -> bool:
    return spec.strip().lower().endswith(".onnx")


def resolve_evader(spec: str, params: CatMouseParams, actions: str = "sample") -> Policy:
    """The evader policy named by ``spec`` (see the module docstring), bound to ``params``.

    ``actions``: how a learned evader (a checkpoint directory) acts, ``"sample"`` (the
    paper's test, default) or ``"mean"``; named evaders and plugins ignore it.

    Named evaders are cached per ``(spec, params)``, so repeated calls return the same (hashable)
    Policy and ``jax.jit`` reuses its compiled rollout. Raises ValueError for an unknown spec or
    a non-conforming plugin / checkpoint, and FileNotFoundError for a path that does not exist.
    """
    spec = _check_spec(spec, "evader")
    from darl.evaluate.loaders import check_evader_actions

    check_evader_actions(actions)
    if spec in EVADER_SPECS:
        return _named_evader(spec, params)
    path = Path(spec).expanduser()
    if path.suffix.lower() == ".onnx":  # darl export's model, mean actions (onnx_policy)
        from darl.evaluate.onnx_evader import load_onnx_evader

        return validate_policy(load_onnx_evader(path, params), params, "evader", f"model {spec!r}")
    if path.is_dir():
        return validate_policy(
            load_evader_checkpoint(path, params, actions), params, "evader", f"checkpoint {spec!r}"
        )
    if _is_plugin(spec):
        return load_plugin(spec, params, "evader")
    if os.sep in spec or spec.startswith((".", "~")) or path.exists():
        if path.exists():
            raise ValueError(f"evader checkpoint {spec!r} is not a directory")
        raise FileNotFoundError(f"evader checkpoint directory {spec!r} does not exist")
    raise ValueError(f"unknown evader {spec!r}; allowed: {_allowed('evader')}")


@functools.lru_cache(maxsize=64)
def _named_evader(spec: str, params: CatMouseParams) -> Policy:
    if spec == "scripted":
        return scripted_evader(params)
    if spec == "reactive":
        return reactive_evader(params)
    if spec == "sensed-reactive":
        return sensed_reactive_evader(params)
    from darl.agents.evade import evade_policy

    return evade_policy(params)


def resolve_adversaries(
    spec: str, params: CatMouseParams, controller: str | os.PathLike | None = None
) -> Policy:
    """The adversary policy (all K slots) named by ``spec``, bound to ``params``.

    ``controller``: a controller directory (``darl train controller``) for the ``experts``
    family instead of the shipped one. Named adversaries are cached per ``(spec, params,
    controller)`` like named evaders. Raises ValueError for an unknown spec (listing the
    allowed forms) or a non-conforming plugin; FileNotFoundError / ValueError naming the
    file for a missing or corrupt controller.
    """
    spec = _check_spec(spec, "adversaries")
    ctrl = None if controller is None else str(Path(controller).expanduser())
    if spec in ADVERSARY_SPECS:
        return _named_adversaries(spec, params=params, controller=ctrl)
    if is_expert_variant(spec):
        return _named_adversaries(
            *parse_expert_variant(spec, _allowed("adversaries")), params=params, controller=ctrl
        )
    run = _learned_spec(spec)
    if run is not None:
        return _learned_adversaries(spec, *run, params)
    if _is_plugin(spec):
        return load_plugin(spec, params, "adversaries")
    if os.sep in spec or spec.startswith((".", "~")):
        raise FileNotFoundError(f"adversaries: Stage II run directory {spec!r} does not exist")
    raise ValueError(f"unknown adversaries {spec!r}; allowed: {_allowed('adversaries')}")


def adversary_controller(spec: str, controller: str | os.PathLike | None = None) -> dict | None:
    """``{"controller": label, "controller_sha256": sha}`` of the controller c() that drives the
    adversaries ``spec`` (the held-goal experts family: ``experts``, ``blocker``, ``collider``
    and their variants), None for any other spec. The label is the shipped name or the
    directory."""
    from darl.agents.controller import DEFAULT_CONTROLLER, controller_from

    spec = _check_spec(spec, "adversaries")
    if spec in ("experts", *EXPERT_ROLES):
        cname = None
    elif is_expert_variant(spec) and not expert_base(spec).startswith(LQR):
        cname = parse_expert_variant(spec, _allowed("adversaries"))[5]
    else:
        return None
    which = cname if cname is not None else controller
    label = DEFAULT_CONTROLLER if which is None else str(which)
    return {"controller": label, "controller_sha256": controller_from(which).sha256}


def _learned_spec(spec: str) -> tuple[Path, str | None] | None:
    """``RUN_DIR#k`` / ``RUN_DIR`` -> ``(path, "k" or None)`` when the path is a directory."""
    path, sep, index = spec.rpartition("#")
    if sep and Path(path).expanduser().is_dir():
        return Path(path).expanduser(), index.strip()
    if Path(spec).expanduser().is_dir():
        return Path(spec).expanduser(), None
    return None


def _learned_adversaries(spec: str, path: Path, index: str | None, params) -> Policy:
    """Learned adversary policy ``index`` of the Stage II run in ``path`` (module docstring)."""
    from darl.evaluate.loaders import load_adversary_policies

    policies = load_adversary_policies(path, params)
    n = len(policies)
    names = ", ".join(f"{path}#{i}" for i in range(n))
    if index is None:
        if n != 1:
            raise ValueError(
                f"adversaries {spec!r}: the run has {n} learned adversary policies; name one "
                f"of {names}"
            )
        k = 0
    else:
        try:
            k = int(index)
        except ValueError:
            k = -1
        if not 0 <= k < n:
            raise ValueError(
                f"adversaries {spec!r}: the policy index after '#' must be an integer in "
                f"[0, {n - 1}] (the run has {n} learned adversary policies: {names}), "
                f"got {index!r}"
            )
    label = f"learned adversaries {spec!r}"
    return validate_policy(policies[k], params, "adversaries", label)


@functools.lru_cache(maxsize=64)
def _named_adversaries(
    spec: str,
    cruise: float | None = None,
    thrust_weight: float | None = None,
    retarget: int | None = None,
    det: bool = False,
    cname: str | None = None,
    *,
    params: CatMouseParams,
    controller: str | None = None,
) -> Policy:
    from darl.agents.controller import controller_from

    k = params.num_adversaries
    n = RETARGET_EVERY if retarget is None else retarget
    role = role_of(spec)
    roles = None if role == "experts" else (EXPERT_ROLES.get(role, 0),) * k
    if spec.startswith(LQR):
        tracker = TrackerConfig()
        if cruise is not None:
            tracker = dataclasses.replace(tracker, cruise_fraction=cruise)
        if thrust_weight is not None:
            tracker = dataclasses.replace(tracker, thrust_weight=thrust_weight)
        pol = lqr_expert_adversaries(params, roles, tracker, n)
        return pol._replace(name=spec + expert_variant_suffix(tracker, n))
    if role in ("experts", *EXPERT_ROLES):
        ctrl = controller_from(cname if cname is not None else controller)
        pol = expert_adversaries(params, roles, ctrl, n, det)
        suffix = "" if cname is None else f",c={cname}"
        return pol._replace(name=role + pol.name.removeprefix("experts") + suffix)
    if spec == "zero":
        return zero_policy((k, 3))
    return random_policy((k, 3))


def adversary_labels(spec: str, params: CatMouseParams) -> tuple[str, ...]:
    """Display names of the K adversary slots for ``spec`` (figure legends).

    ``experts`` → ``("blocker", "collider", ...)``; ``blocker`` / ``collider`` → that role with
    the slot index; anything else → ``"adversary 0"``, ``"adversary 1"``, ...
    """
    k = params.num_adversaries
    spec = spec.strip() if isinstance(spec, str) else ""
    if is_expert_variant(spec) or spec.startswith(LQR):
        spec = role_of(expert_base(spec))
    if spec == "experts":
        names = [("blocker", "collider")[i % 2] for i in range(k)]
        counts = {n: names.count(n) for n in names}
        seen: dict[str, int] = {}
        out = []
        for n in names:
            seen[n] = seen.get(n, 0) + 1
            out.append(n if counts[n] == 1 else f"{n} {seen[n] - 1}")
        return tuple(out)
    if spec in EXPERT_ROLES:
        return tuple(spec if k == 1 else f"{spec} {i}" for i in range(k))
    return tuple(f"adversary {i}" for i in range(k))


def load_evader_checkpoint(
    path: str | os.PathLike, params: CatMouseParams, actions: str = "sample"
) -> Policy:
    """The evader Policy (sampled or mean ``actions``) of a finished training run directory.

    Delegates to :func:`darl.evaluate.loaders.load_evader_policy`: the networks are rebuilt
    from the run's ``config.json`` and the weights read from its final ``evader.*``. Raises
    ``FileNotFoundError`` for a missing checkpoint and ``ValueError`` for a corrupt or
    unfinished one, or one trained for another observation shape than ``params`` implies.
    """
    from darl.evaluate.loaders import load_evader_policy

    return load_evader_policy(Path(path), params, actions)
