"""Typed configuration of a whole training run (Stage I and Stage II), presets and overrides.

A run is described by one frozen :class:`TrainConfig` made of sections, each a frozen
dataclass whose fields are validated on construction (errors name ``section.field`` and the
allowed range):

==================  =========================================================================
section             contents
==================  =========================================================================
``run``             sizes shared by both stages: seed, vectorised envs, chunking, evaluation,
                    checkpointing (:class:`RunConfig`)
``sac``             the evader's SAC learner (:class:`darl.agents.sac.SACConfig`, docs/spec.md §7)
``adversary_sac``   each adversary policy's SAC learner (``output`` is set by the method)
``stage1``          Stage I length and curriculum (:class:`Stage1Config`, docs/spec.md §3)
``stage2``          Stage II method, timeline and divergent loss (:class:`Stage2Config`, §8,
                    §9; defined in :mod:`darl.runfmt.stage2_config`)
``env``             world fields applied to BOTH stages (:class:`darl.world.common.WorldParams`)
``env1``            Stage I-only fields (:class:`darl.world.stage1.ObstacleAvoidanceParams`),
                    and ``points_per_body`` for Stage I alone
``env2``            Stage II-only fields (:class:`darl.world.stage2.CatMouseParams`), and
                    ``points_per_body`` for Stage II (and its test world) alone
``controller``      the go-to-goal controller task's length and envs (:class:`ControllerConfig`,
                    docs/spec.md §5; its physics come from ``env``)
``controller_sac``  the controller's SAC learner (the reference's settings by default)
``eval``            episode counts of a reproduction's evaluations (:class:`EvalConfig`,
                    docs/spec.md §5; read by ``darl reproduce``, never by training)
==================  =========================================================================

Presets are TOML files in ``darl/runfmt/presets`` (``paper``, ``quick``, ``smoke``); see
:func:`load_config` (file helpers, typed-value checks and ``[eval]``: :mod:`darl.runfmt.sections`).
Overrides are ``section.key=value`` strings whose value is a TOML literal
(``sac.hidden=[128, 128]``, ``stage2.method="darl"``, ``run.seed=3``); a bare word that is not
a TOML literal is taken as a string (``stage2.method=darl``).

All step counts are environment steps: one step of one environment (so ``num_envs`` parallel
environments advance ``num_envs`` steps per iteration), the counting of docs/spec.md §8.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from darl.agents.sac import SACConfig
from darl.config import check_float, check_int
from darl.runfmt.sections import PRESETS as PRESETS  # re-exported: the preset names
from darl.runfmt.sections import (
    EvalConfig,
    RunConfig,
    build_section,
    drop_retired,
    freeze,
    read_preset,
    resolve_preset,
)
from darl.runfmt.sections import preset_path as preset_path  # re-exported
from darl.runfmt.stage2_config import METHODS as METHODS  # re-exported
from darl.runfmt.stage2_config import MethodSpec as MethodSpec  # re-exported
from darl.runfmt.stage2_config import Stage2Config as Stage2Config  # re-exported
from darl.runfmt.stage2_config import method_spec as method_spec  # re-exported
from darl.world.common import WorldParams
from darl.world.stage1 import ObstacleAvoidanceParams
from darl.world.stage2 import CatMouseParams

# --------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stage1Config:
    """Stage I (docs/spec.md §3): length and obstacle curriculum.

    Attributes:
        total_steps: env steps of Stage I training (paper 30M).
        o_max: final obstacle count of the curriculum (and of evaluation), >= 0.
        o_min: initial obstacle count, in [0, o_max].
        curriculum_start, curriculum_end: training fractions where the count starts rising and
            reaches ``o_max`` (paper/ref 0.10 and 0.85), 0 <= start <= end <= 1.
    """

    total_steps: int = 30_000_000
    o_max: int = 5
    o_min: int = 1
    curriculum_start: float = 0.10
    curriculum_end: float = 0.85

    def __post_init__(self) -> None:
        check_int("stage1.total_steps", self.total_steps, low=1)
        check_int("stage1.o_max", self.o_max, low=0, high=1000)
        check_int("stage1.o_min", self.o_min, low=0, high=self.o_max)
        check_float("stage1.curriculum_start", self.curriculum_start, low=0.0, high=1.0)
        check_float(
            "stage1.curriculum_end", self.curriculum_end, low=self.curriculum_start, high=1.0
        )


@dataclass(frozen=True)
class ControllerConfig:
    """The go-to-goal controller task (docs/spec.md §5 [decision]; :mod:`darl.world.controller`).

    Attributes:
        total_steps: env steps of controller training (the reference trained 20M).
        num_envs: parallel envs of the controller run (its other run sizes are ``[run]``'s).
        eval_interval: env steps between evaluations (the run keeps its best one's actor).
        eval_episodes: closed-loop episodes of each evaluation.
        candidate_interval: env steps between saved candidate actors (``candidates/step<N>/``,
            each a controller directory for ``--controller``, with the evaluation's goal
            rates; ``darl controller calibrate RUN`` ranks them); 0 saves none. Candidates
            are written at the first evaluation at or after each multiple.
    """

    total_steps: int = 20_000_000
    num_envs: int = 16
    eval_interval: int = 100_000
    eval_episodes: int = 200
    candidate_interval: int = 500_000

    def __post_init__(self) -> None:
        check_int("controller.total_steps", self.total_steps, low=1)
        check_int("controller.num_envs", self.num_envs, low=1, high=65536)
        check_int("controller.eval_interval", self.eval_interval, low=1)
        check_int("controller.eval_episodes", self.eval_episodes, low=1)
        check_int("controller.candidate_interval", self.candidate_interval, low=0)


def controller_sac_default() -> SACConfig:
    """SAC of the reference's controller (docs/spec.md §5): 2 x 256 tanh, target entropy 0.1,
    intensity 3, learning rates 3e-4, batch 256."""
    return SACConfig(
        hidden=(256, 256), target_entropy=0.1, training_intensity=3.0, activation="tanh"
    )


_WORLD_FIELDS = {f.name for f in dataclasses.fields(WorldParams)}
#: world fields a stage may set for itself too (the reference splits one point budget over the
#: bodies of each stage: 10 per Stage I obstacle, 50 per adversary)
_PER_STAGE_WORLD = {"points_per_body"}
_ENV1_FIELDS = (
    {f.name for f in dataclasses.fields(ObstacleAvoidanceParams)} - _WORLD_FIELDS
) | _PER_STAGE_WORLD
_ENV2_FIELDS = (
    {f.name for f in dataclasses.fields(CatMouseParams)} - _WORLD_FIELDS
) | _PER_STAGE_WORLD


@dataclass(frozen=True)
class TrainConfig:
    """A whole run. Env sections are stored as override dicts (sorted ``(key, value)``
    tuples, so the config stays hashable); :meth:`stage1_env` / :meth:`stage2_env` build the
    validated environment parameters."""

    run: RunConfig = field(default_factory=RunConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    adversary_sac: SACConfig = field(default_factory=SACConfig)
    stage1: Stage1Config = field(default_factory=Stage1Config)
    stage2: Stage2Config = field(default_factory=Stage2Config)
    env: tuple[tuple[str, Any], ...] = ()
    env1: tuple[tuple[str, Any], ...] = ()
    env2: tuple[tuple[str, Any], ...] = ()
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    controller_sac: SACConfig = field(default_factory=controller_sac_default)
    eval: EvalConfig = field(default_factory=EvalConfig)
    preset: str = "custom"

    def __post_init__(self) -> None:
        for name, allowed in (
            ("env", _WORLD_FIELDS),
            ("env1", _ENV1_FIELDS),
            ("env2", _ENV2_FIELDS),
        ):
            items = getattr(self, name)
            if isinstance(items, dict):
                items = tuple(sorted((k, freeze(v)) for k, v in items.items()))
                object.__setattr__(self, name, items)
            unknown = sorted(k for k, _ in items if k not in allowed)
            if unknown:
                raise ValueError(
                    f"unknown key(s) {[f'{name}.{k}' for k in unknown]}; allowed in "
                    f"[{name}]: {sorted(allowed)}"
                )
        # build both envs once so that bad values fail at load time, naming the key
        self.stage1_env()
        self.stage2_env()
        if self.stage1.o_max > self.stage1_env().max_obstacles:
            raise ValueError(
                f"stage1.o_max ({self.stage1.o_max}) must be <= env1.max_obstacles "
                f"({self.stage1_env().max_obstacles})"
            )

    def stage1_env(self) -> ObstacleAvoidanceParams:
        """Stage I environment parameters (``env`` then ``env1`` overrides)."""
        kw = dict(self.env) | dict(self.env1)
        kw.setdefault("max_obstacles", max(self.stage1.o_max, 1))
        kw.setdefault("num_obstacles", self.stage1.o_max)
        return _build_env(ObstacleAvoidanceParams, kw, "env1")

    def stage2_env(self) -> CatMouseParams:
        """Stage II training environment parameters (``env`` then ``env2`` overrides)."""
        return _build_env(CatMouseParams, dict(self.env) | dict(self.env2), "env2")

    def stage2_test_env(self) -> CatMouseParams:
        """The test protocol (docs/spec.md §5) on this run's world: 1 m collision, 3 m goal, no
        60 m cut-off, no leash; sensing (histogram size) and episode length from :meth:`stage2_env`
        so that the trained evader's observation size matches. Without a leash
        ``leash_ends_episode`` means nothing and is set to its default, so runs that differ
        only in it share one test world."""
        return self.stage2_env().replace(
            collision_radius=1.0,
            goal_radius=3.0,
            out_of_bounds=None,
            leash_distance=None,
            leash_ends_episode=True,
        )

    def controller_env(self):
        """The controller task (:class:`darl.world.controller.ControllerTaskParams`) on this
        run's physics (the ``env`` section's physics fields)."""
        from darl.world.controller import PHYSICS_FIELDS, ControllerTaskParams

        kw = {k: v for k, v in self.env if k in PHYSICS_FIELDS}
        return _build_env(ControllerTaskParams, kw, "env")

    def adversary_sac_resolved(self) -> SACConfig:
        """``adversary_sac`` with the actor output of the Stage II method (docs/spec.md §9)."""
        return dataclasses.replace(self.adversary_sac, output=self.stage2.spec.output)

    def evader_sac_stage2(self) -> SACConfig:
        """``sac`` as the evader learns in Stage II: ``n_step`` is ``stage2.evader_n_step``
        where that is set (> 0), else ``sac.n_step`` (the one Stage I uses)."""
        if not self.stage2.evader_n_step:
            return self.sac
        return dataclasses.replace(self.sac, n_step=self.stage2.evader_n_step)

    def for_seed(self, seed: int) -> TrainConfig:
        """This config as the one run of ``seed`` (``run.seed = seed``, ``run.seeds`` unset):
        the config of each seed of a batched run (:mod:`darl.train.seeds`)."""
        return dataclasses.replace(self, run=dataclasses.replace(self.run, seed=seed, seeds=None))

    def for_compile(self) -> TrainConfig:
        """The config that keys a trainer's compiled programs: :meth:`for_seed` (0) without
        the run fields that no compiled program reads (``run.snapshot_interval``), so runs
        that differ only in those share one compilation."""
        one = self.for_seed(0)
        return dataclasses.replace(one, run=dataclasses.replace(one.run, snapshot_interval=0))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (the TOML layout)."""
        out: dict[str, Any] = {"preset": self.preset}
        for name in _SECTIONS:
            d = dataclasses.asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        for name in ("env", "env1", "env2"):
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in getattr(self, name)}
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _build_env(cls, kw: dict[str, Any], section: str):
    try:
        return cls(**kw)
    except ValueError as e:
        raise ValueError(f"[env/{section}] {e}") from None
    except TypeError as e:
        raise ValueError(f"[env/{section}] {e}") from None


# --------------------------------------------------------------------------------------
# Building from dicts, presets, overrides
# --------------------------------------------------------------------------------------

_SECTIONS = {
    "run": RunConfig,
    "sac": SACConfig,
    "adversary_sac": SACConfig,
    "stage1": Stage1Config,
    "stage2": Stage2Config,
    "controller": ControllerConfig,
    "controller_sac": SACConfig,
    "eval": EvalConfig,
}
_ENV_SECTIONS = {"env": _WORLD_FIELDS, "env1": _ENV1_FIELDS, "env2": _ENV2_FIELDS}
_ALL_SECTIONS = sorted([*_SECTIONS, *_ENV_SECTIONS])


def config_from_dict(data: dict[str, Any], preset: str = "custom") -> TrainConfig:
    """Build and validate a :class:`TrainConfig` from a TOML-layout dict (missing keys take the
    dataclass defaults). Raises ``ValueError`` naming unknown sections/keys and bad values."""
    data = dict(data)
    data.pop("preset", None)
    unknown = sorted(set(data) - set(_ALL_SECTIONS))
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; allowed: {_ALL_SECTIONS}")
    kwargs: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        values = data.get(section, {})
        if section == "controller_sac" and isinstance(values, dict):
            values = dataclasses.asdict(controller_sac_default()) | values
        try:
            kwargs[section] = build_section(section, cls, values)
        except ValueError as e:
            msg = str(e)
            if section in ("adversary_sac", "controller_sac") and msg.startswith("sac."):
                raise ValueError(section.removesuffix("sac") + msg) from None
            raise  # as raised (a RetiredOptionError keeps its type)
    for section in _ENV_SECTIONS:
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise ValueError(f"[{section}] must be a table, got {values!r}")
        kwargs[section] = drop_retired(section, values)
    return TrainConfig(**kwargs, preset=preset)


def parse_override(text: str) -> tuple[str, str, Any]:
    """``"section.key=value"`` -> ``(section, key, value)``, value parsed as a TOML literal
    (a bare word that is not valid TOML is taken as a string)."""
    if "=" not in text:
        raise ValueError(f"override must look like section.key=value, got {text!r}")
    lhs, rhs = text.split("=", 1)
    lhs, rhs = lhs.strip(), rhs.strip()
    if lhs.count(".") != 1 or not all(lhs.split(".")):
        raise ValueError(f"override key must look like section.key, got {lhs!r} in {text!r}")
    section, key = lhs.split(".")
    if section not in _ALL_SECTIONS:
        raise ValueError(
            f"unknown section {section!r} in override {text!r}; allowed: {_ALL_SECTIONS}"
        )
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError:
        if rhs and all(c.isalnum() or c in "_-" for c in rhs):
            value = rhs
        else:
            raise ValueError(f"override value of {lhs} is not a TOML literal: {rhs!r}") from None
    return section, key, value


def load_config(preset: str | Path = "quick", overrides: list[str] | tuple[str, ...] = ()):
    """Load a preset by name (``paper``, ``paper-nstep``, ``quick``, ``smoke``) or a TOML file
    path (which may name a ``base`` preset it varies, :func:`~darl.runfmt.sections.read_preset`),
    apply ``section.key=value`` overrides in order, validate, and return a
    :class:`TrainConfig`."""
    path, name = resolve_preset(preset)
    data = read_preset(path)
    for ov in overrides:
        section, key, value = parse_override(ov)
        data.setdefault(section, {})
        if not isinstance(data[section], dict):
            raise ValueError(f"[{section}] must be a table")
        data[section][key] = value
    return config_from_dict(data, preset=name)


def config_from_json(text: str) -> TrainConfig:
    """Inverse of :meth:`TrainConfig.to_json`."""
    data = json.loads(text)
    return config_from_dict(data, preset=data.get("preset", "custom"))
