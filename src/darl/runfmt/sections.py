"""Preset files and the typed-value helpers of :mod:`darl.runfmt.config`, plus its ``[eval]``
section (the evaluation sizes of a reproduction, test protocol of docs/spec.md §5).

Nothing here imports JAX, so the ``darl`` parser can read every preset's ``[eval]`` section
(:func:`preset_eval`) for its help text without loading the learners.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from darl.config import check_int

PRESETS = ("paper", "paper-nstep", "quick", "smoke")

EVADER_ACTIONS = ("sample", "mean")
"""How a learned evader acts at test (as :data:`darl.evaluate.loaders.EVADER_ACTIONS`)."""


@dataclass(frozen=True)
class EvalConfig:
    """``[eval]``: the episode counts of a reproduction's evaluations (``darl reproduce``).

    The defaults are the ``quick`` preset's sizes (so a preset file without ``[eval]`` gets
    them), but for ``steady_window``, off by default: it needs the run's snapshots.

    Attributes:
        episodes: test-protocol episodes per learned method and seed against the experts, >= 1.
        evade_episodes: the same for EVADE (its planner runs every step), >= 1.
        crossplay_episodes: episodes per (evader, learned adversary policy) pair and seed, >= 1.
        batch: episodes per compiled rollout call, >= 1.
        expert_speeds: cruise fractions F in (0, 1] of the slower LQR expert variants
            ``lqr-experts@F`` every method also meets (sensitivity jobs; ``[]``: none).
        expert_trackers: LQR thrust weights W (finite, > 0) of the slower-settling variants
            ``lqr-experts,R=W`` every method also meets (``[]``: none).
        expert_controllers: names of shipped controllers other than the default
            (:data:`darl.agents.controller.NAMED_CONTROLLERS`: ``"strong"``) whose experts
            ``experts,c=NAME`` every method also meets (``[]``: none).
        evader_actions: ``"sample"`` (the paper's test) or ``"mean"``: how learned evaders act.
        steady_window: 0 (default: off) or K in [1, 64]: Table 1 also reports each trained
            evader's *kept score* against the experts, the mean success of the last K actor
            snapshots of its run (``run.snapshot_interval``; Stage II: of the evader phase),
            each played on ``episodes // K`` episodes (:func:`darl.evaluate.steady.mean_last`;
            chosen by rule 6 of docs/notebook.md as steadier than the final weights'), beside
            the final weights' score. Needs ``episodes >= K``.
    """

    episodes: int = 1000
    evade_episodes: int = 1000
    crossplay_episodes: int = 200
    batch: int = 500
    expert_speeds: tuple[float, ...] = (0.6, 0.3)
    expert_trackers: tuple[float, ...] = (1000.0,)
    expert_controllers: tuple[str, ...] = ("strong",)
    evader_actions: str = "sample"
    steady_window: int = 0

    def __post_init__(self) -> None:
        for name in ("episodes", "evade_episodes", "crossplay_episodes", "batch"):
            check_int(f"eval.{name}", getattr(self, name), low=1)
        check_int("eval.steady_window", self.steady_window, low=0, high=min(64, self.episodes))
        speeds = numbers(
            "eval.expert_speeds", self.expert_speeds, lambda f: 0.0 < f <= 1.0, "in (0, 1]"
        )
        trackers = numbers(
            "eval.expert_trackers",
            self.expert_trackers,
            lambda w: w > 0 and math.isfinite(w),
            "finite and > 0",
        )
        object.__setattr__(self, "expert_speeds", speeds)
        object.__setattr__(self, "expert_trackers", trackers)
        object.__setattr__(self, "expert_controllers", _controller_names(self.expert_controllers))
        if self.evader_actions not in EVADER_ACTIONS:
            raise ValueError(
                f"eval.evader_actions must be one of {list(EVADER_ACTIONS)}, "
                f"got {self.evader_actions!r}"
            )


def _controller_names(values: Any) -> tuple[str, ...]:
    from darl.agents.controller import DEFAULT_CONTROLLER, NAMED_CONTROLLERS

    allowed = [n for n in NAMED_CONTROLLERS if n != DEFAULT_CONTROLLER]
    if (
        isinstance(values, str)
        or not isinstance(values, list | tuple)
        or any(v not in allowed for v in values)
    ):
        raise ValueError(
            f"eval.expert_controllers must be a list of names from {allowed}, got {values!r}"
        )
    return tuple(dict.fromkeys(values))


def numbers(name: str, values: Any, ok, allowed: str) -> tuple[float, ...]:
    """``values`` as a tuple of distinct floats in order; ``ValueError`` naming ``name`` for a
    value that is not a real number or fails ``ok`` (``allowed`` says what passes)."""
    if isinstance(values, str) or not isinstance(values, list | tuple):
        raise ValueError(f"{name} must be a list of numbers {allowed}, got {values!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not ok(v):
            raise ValueError(f"{name} must be numbers {allowed}, got {v!r}")
        out.append(float(v))
    return tuple(dict.fromkeys(out))


# --------------------------------------------------------------------------------------
# typed values


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be a boolean (true/false), got {value!r}")


def freeze(v: Any) -> Any:
    """Lists become tuples (hashable); the string ``"none"`` becomes ``None`` (TOML has no
    null: ``env.out_of_bounds="none"`` turns the 60 m cut-off off)."""
    if isinstance(v, str) and v.lower() == "none":
        return None
    return tuple(v) if isinstance(v, list) else v


def coerce(section: str, cls, key: str, value: Any) -> Any:
    """Type-check one value against the dataclass field default (ints accepted for floats)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[key]
    default = f.default if f.default is not dataclasses.MISSING else None
    name = f"{section}.{key}"
    if isinstance(default, bool):
        check_bool(name, value)
    elif isinstance(default, float):
        if isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, float):
            raise ValueError(f"{name} must be a number, got {value!r}")
    elif isinstance(default, int):
        if isinstance(value, float) and value.is_integer() and math.isfinite(value):
            value = int(value)  # 3e7 written as a float literal
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
    elif isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name} must be a list, got {value!r}")
        value = tuple(value)
    return value


RETIRED_KEYS = {
    ("stage2", "evader_buffer_reset"): (False, "e0d516e"),
    ("stage2", "teacher_fraction"): (0.0, "e0d516e"),
    ("stage2", "adversary_ramp_start"): (1.0, "b4033a0"),
    ("stage2", "adversary_ramp_steps"): (0, "b4033a0"),
    ("env", "histogram_stack"): (1, "433ff7e"),
    ("env1", "obstacle_speed"): (0.0, "433ff7e"),
    ("env2", "evader_time_penalty"): (0.0, "433ff7e"),
    ("stage2", "scripted_fraction"): (0.0, "09f708f"),
    ("stage2", "scripted_cruise"): (0.6, "09f708f"),
    ("stage2", "evader_noise_correlation"): (0.0, "31af04d"),
    ("stage2", "handover_win_rate"): (0.0, "74e58d7"),
    ("stage2", "anchor_kl"): (0.0, "74e58d7"),
    ("stage2", "anchor_kl_decay"): (0, "74e58d7"),
    ("stage2", "teacher_bc"): (0.0, "74e58d7"),
    ("stage2", "teacher_bc_decay"): (0, "74e58d7"),
}
"""Options beyond the paper that were removed: ``(off value, commit)``, the value that ran the
code as it is now and the last commit (short hash) that has the option. Most were studied and
measured no gain or a loss; the last five (the adaptive handover, the anchor to the Stage I
evader and the cloning term, with their decays) went so that the learner keeps to the paper
(the handover ran only with the anchor, the cloning decay never ran).
A saved run config (``config.json``) that holds them at the off value still loads; any other
value is a :class:`RetiredOptionError` naming the option, the study's record (docs/notebook.md)
and that commit."""


class RetiredOptionError(ValueError):
    """A config sets a removed option (:data:`RETIRED_KEYS`) at a value other than its off
    value. ``name`` (``section.key``), ``value``, ``off`` and ``commit`` say which and where it
    last existed; :meth:`for_run` words it for a saved run."""

    def __init__(self, name: str, value: Any, off: Any, commit: str):
        self.name, self.value, self.off, self.commit = name, value, off, commit
        super().__init__(
            f"{name}={value!r}: this option has since been removed ({self._why()}); only its "
            f"off value {off!r} is accepted. {self._there('a run trained with it')}"
        )

    @staticmethod
    def _why() -> str:
        return "it was beyond the paper; the record of its study is in docs/notebook.md"

    def _there(self, run: str) -> str:
        c = self.commit
        return f"The last commit that has it is {c}: evaluate {run} there (git checkout {c})"

    def for_run(self, where: str) -> str:
        """The message for the saved run config ``where`` (the run was trained with it)."""
        return (
            f"{where}: the run was trained with {self.name}={self.value!r}, an option that has "
            f"since been removed ({self._why()}); this darl runs only its off value "
            f"{self.off!r}. {self._there('the run')}"
        )


def drop_retired(section: str, values: dict) -> dict:
    """``values`` without the :data:`RETIRED_KEYS` of ``section`` held at their off value;
    :class:`RetiredOptionError` for one at any other value."""
    out = dict(values)
    for (sec, key), (off, commit) in RETIRED_KEYS.items():
        if sec == section and key in out:
            if out[key] != off or isinstance(out[key], bool) != isinstance(off, bool):
                raise RetiredOptionError(f"{section}.{key}", out[key], off, commit)
            del out[key]
    return out


def build_section(section: str, cls, values: Any):
    """``cls(**values)`` from a TOML table: unknown keys and bad values name ``section.key``."""
    if not isinstance(values, dict):
        raise ValueError(f"[{section}] must be a table, got {values!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    values = drop_retired(section, values)
    bad = sorted(set(values) - names)
    if bad:
        raise ValueError(
            f"unknown key(s) {[f'{section}.{k}' for k in bad]}; allowed in [{section}]: "
            f"{sorted(names)}"
        )
    return cls(**{k: coerce(section, cls, k, v) for k, v in values.items()})


@dataclass(frozen=True)
class RunConfig:
    """Run sizes shared by both stages.

    Attributes:
        seed: the one seed of the run (everything is derived from it), integer >= 0.
        num_envs: parallel (vmapped, auto-reset) environments, >= 1.
        chunk_iterations: iterations per compiled chunk (one iteration = one step of every
            env, so a chunk is ``num_envs * chunk_iterations`` env steps); Python only runs
            between chunks (logs, evaluation, checkpoints, curriculum).
        update_every: iterations per update group (>= 1): the update credit accumulates every
            iteration but the due gradient steps run together every ``update_every``
            iterations, from ONE replay sampling pass (O(columns + batch)); the update
            count is unchanged (still exactly intensity / batch per inserted transition), only
            interleaving coarsens (like SB3's train_freq / gradient_steps).
        eval_interval: env steps between evaluations (rounded up to whole chunks), >= 1.
        eval_episodes: episodes per evaluation (fixed seeds), >= 1.
        eval_stochastic: also evaluate the stochastic (sampling) policy, logged as
            ``eval_stochastic/*`` beside the deterministic ``eval/*`` (tanh of the mean).
            Early in training the sampling policy often succeeds long before its mean does.
        checkpoint_interval: env steps between checkpoints (rounded up to whole chunks).
        checkpoint_buffers: also save the replay buffers (needed for an exact resume; large).
        progress: show a rich progress bar.
        snapshot_interval: env steps between actor snapshots (rounded up to whole chunks),
            0 (default) for none: the evader's actor is written as an actor-only directory
            ``<run>/snapshots/<step>/`` (:mod:`darl.runfmt.actor_record`) that ``darl
            evaluate --evader`` plays; Stage II writes them in the evader phase only. They
            do not change the training (same seed, same weights), and survive the run.
        seeds: train several seeds at once in one compiled program (:mod:`darl.train.seeds`):
            a count K (seeds ``seed, seed + 1, ..., seed + K - 1``) or a list of distinct
            seeds; each seed gets its own run directory ``<out>/seed<s>`` holding what a
            separate run of that seed holds. ``None`` (default): one run of ``seed`` in
            ``<out>``.
    """

    seed: int = 0
    num_envs: int = 16
    chunk_iterations: int = 1000
    update_every: int = 1
    eval_interval: int = 500_000
    eval_episodes: int = 100
    eval_stochastic: bool = False
    checkpoint_interval: int = 1_000_000
    checkpoint_buffers: bool = True
    progress: bool = True
    snapshot_interval: int = 0
    seeds: int | tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.seeds, list | tuple):
            object.__setattr__(self, "seeds", tuple(self.seeds))
            if not self.seeds:
                raise ValueError("run.seeds must be a count >= 1 or a non-empty list of seeds")
            for s in self.seeds:
                check_int("run.seeds[]", s, low=0, high=2**31 - 1)
            if len(set(self.seeds)) != len(self.seeds):
                raise ValueError(f"run.seeds must be distinct, got {list(self.seeds)}")
        elif self.seeds is not None:
            check_int("run.seeds", self.seeds, low=1, high=1024)
        check_int("run.seed", self.seed, low=0, high=2**31 - 1)
        check_int("run.num_envs", self.num_envs, low=1, high=65536)
        check_int("run.chunk_iterations", self.chunk_iterations, low=1)
        check_int("run.update_every", self.update_every, low=1)
        check_int("run.eval_interval", self.eval_interval, low=1)
        check_int("run.eval_episodes", self.eval_episodes, low=1)
        check_int("run.checkpoint_interval", self.checkpoint_interval, low=1)
        check_int("run.snapshot_interval", self.snapshot_interval, low=0)
        check_bool("run.eval_stochastic", self.eval_stochastic)
        check_bool("run.checkpoint_buffers", self.checkpoint_buffers)
        check_bool("run.progress", self.progress)

    def seed_list(self) -> tuple[int, ...] | None:
        """The seeds of a batched run (``run.seeds``), or ``None`` for a single run."""
        if self.seeds is None:
            return None
        if isinstance(self.seeds, tuple):
            return self.seeds
        return tuple(range(self.seed, self.seed + self.seeds))


# --------------------------------------------------------------------------------------
# preset files


def preset_path(name: str) -> Path:
    """Path of a packaged preset (one of :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; allowed: {list(PRESETS)} or a .toml path")
    return Path(str(resources.files("darl.runfmt") / "presets" / f"{name}.toml"))


def resolve_preset(preset: str | Path) -> tuple[Path, str]:
    """``(file, name)`` of a preset name or a TOML file path (``ValueError`` for neither)."""
    text = str(preset)
    if text in PRESETS:
        return preset_path(text), text
    path = Path(text)
    if path.suffix != ".toml" and not path.exists():
        raise ValueError(f"unknown preset {text!r}; allowed: {list(PRESETS)} or a .toml path")
    return path, path.stem


def read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"invalid TOML in {path}: {e}") from None


MAX_BASE_DEPTH = 8
"""How many ``base = ...`` links a preset may follow (a longer chain is taken as a cycle)."""


def read_preset(path: Path, _depth: int = 0) -> dict[str, Any]:
    """A preset file's tables, with its optional top-level ``base`` resolved.

    ``base = "NAME"`` (a packaged preset) or ``base = "FILE.toml"`` (relative to this file's
    folder) makes the file a variant: it starts from the base's tables and replaces them key
    by key (``[sac] target_entropy = -3.0`` changes that one value and keeps the rest of the
    base's ``[sac]``). A base may have a base of its own. ``ValueError`` for a ``base`` that
    is not a string, names no preset or file, or forms a cycle."""
    data = read_toml(path)
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise ValueError(f"base in {path} must be a preset name or a .toml path, got {base!r}")
    if _depth >= MAX_BASE_DEPTH:
        raise ValueError(f"base in {path}: more than {MAX_BASE_DEPTH} links (a cycle?)")
    if base in PRESETS:
        base_path = preset_path(base)
    else:
        base_path = Path(base) if Path(base).is_absolute() else path.parent / base
        if base_path.suffix != ".toml":
            raise ValueError(
                f"base in {path} must be one of {list(PRESETS)} or a .toml path, got {base!r}"
            )
    merged = read_preset(base_path, _depth + 1)
    for section, table in data.items():
        if isinstance(table, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **table}
        else:
            merged[section] = table
    return merged


def preset_eval(preset: str | Path) -> EvalConfig:
    """The validated ``[eval]`` section of a preset name or TOML file (no JAX import)."""
    return build_section("eval", EvalConfig, read_preset(resolve_preset(preset)[0]).get("eval", {}))
