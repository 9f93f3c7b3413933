"""The job plan of ``darl reproduce``: the paper's whole comparison as pure job descriptions.

A :class:`Job` is a pure, JSON-able description: ``id``, ``kind``, ``deps`` (ids of the jobs
whose outputs it reads), ``out`` (its output directory, relative to the reproduction root) and
``inputs`` (everything it needs: preset, overrides, seed, method, episode counts, the relative
run directories of its dependencies). :func:`plan_jobs` builds every job of a reproduction;
:mod:`darl.reproduce.runner` runs them.

Jobs per training seed ``s`` (``seed<s>/...`` under the root):

=========================  =================  ==============================================
id                         kind               what
=========================  =================  ==============================================
``stage1/seed<s>``         ``stage1``         Stage I training (the BE evader)
``stage2/<m>/seed<s>``     ``stage2``         Stage II of method m in SA, MA, DARL, NSA from
                                              that seed's Stage I evader
``eval/<M>/seed<s>``       ``eval``           M in EVADE, BE, SA, MA, DARL, NSA against the
                                              expert blocker + collider, test protocol
``crossplay/<E>-vs-<A>/    ``crossplay``      trained evader E (BE, SA, ...) against every
seed<s>``                                     learned adversary policy of Stage II run A
``sensitivity/<M>-vs-      ``sensitivity``    M against adversaries ``zero`` (never move:
zero/seed<s>``                                does the evader still fly to its goal?)
``sensitivity/<M>-vs-      ``sensitivity``    M against the LQR experts cruising at F x v_max,
lqr-experts@<F>/seed<s>``                     for each F in ``EvalSizes.expert_speeds``
``sensitivity/<M>-vs-      ``sensitivity``    M against the LQR experts with LQR thrust
lqr-experts,R=<W>/                            weight W, for each W in
seed<s>``                                     ``EvalSizes.expert_trackers``
``sensitivity/<M>-vs-      ``sensitivity``    M against the experts driven by the shipped
experts,c=<NAME>/seed<s>``                    controller NAME (``strong``: far stronger than
                                              the paper's), ``EvalSizes.expert_controllers``
=========================  =================  ==============================================

The episode counts (:class:`EvalSizes`) come from the preset's ``[eval]`` section
(:class:`darl.runfmt.sections.EvalConfig`; a preset file gets its own) with the command's
values replacing them. Learned evaders act with ``EvalSizes.evader_actions`` (``sample``, the
paper's test, or ``mean``); the experts' controller is the shipped one unless
``EvalSizes.controller`` names a directory (its sha256 is part of every evaluation's inputs).

Every evaluation uses the test protocol (docs/spec.md §5) on the run's world
(:meth:`~darl.runfmt.config.TrainConfig.stage2_test_env`) and the fixed evaluation
seed ``EVAL_SEED_BASE + s``: every method of seed ``s`` meets the same episode starts (the key
scheme of :func:`darl.evaluate.engine.play_batches`, so numbers agree with ``darl evaluate``).

Staleness: the inputs hold ``config_sha``, a hash of the resolved config sections the job
reads (:data:`CONFIG_SECTIONS`; never ``[eval]``, whose sizes are inputs of their own), and
``upstream``, the input hashes of its dependencies, so editing a preset file in place, or
re-running a dependency with other inputs, makes the affected jobs (and only those) stale.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from darl.runfmt.sections import EvalConfig

METHODS = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")
"""The six methods of docs/spec.md §9 / paper Table 1, in table order."""
STAGE2_METHODS = ("SA", "MA", "DARL", "NSA")
TRAINED_EVADERS = ("BE", "SA", "MA", "DARL", "NSA")
KINDS = ("stage1", "stage2", "eval", "crossplay", "sensitivity")
EVAL_SEED_BASE = 10_000
"""Evaluation seed of training seed s: ``EVAL_SEED_BASE + s`` (fixed episode starts)."""


@dataclass(frozen=True)
class EvalSizes(EvalConfig):
    """Episode counts of the evaluations: the preset's ``[eval]`` section
    (:class:`~darl.runfmt.sections.EvalConfig`: ``episodes``, ``evade_episodes``,
    ``crossplay_episodes``, ``batch``, ``expert_speeds``, ``expert_trackers``,
    ``expert_controllers``, ``evader_actions``, validated the same way) and ``controller``: a controller directory for
    the experts, or None (the shipped one). Built by :func:`eval_sizes`."""

    controller: str | None = None


# --------------------------------------------------------------------------------------
# jobs


@dataclass(frozen=True)
class Job:
    """A pure job description (see the module docstring). ``out`` is relative to the root."""

    id: str
    kind: str
    out: str
    deps: tuple[str, ...] = ()
    inputs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "out": self.out,
            "deps": list(self.deps),
            "inputs": self.inputs,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Job:
        return cls(d["id"], d["kind"], d["out"], tuple(d.get("deps", ())), dict(d["inputs"]))

    @property
    def inputs_sha(self) -> str:
        """sha256 of the canonical JSON of kind, out, deps and inputs (stale-output check)."""
        data = {k: v for k, v in self.to_dict().items() if k != "id"}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def is_test(job: Job) -> bool:
    """Whether ``job`` reads the test: an evaluation against the calibrated experts (``eval``)
    or against the experts flown by another controller (``sensitivity`` vs ``experts,c=...``).
    Every other job (training, cross-play against the runs' own adversaries, ``zero`` and the
    LQR experts) is the validation suite, on which choices are made."""
    if job.kind == "eval":
        return True
    return job.kind == "sensitivity" and job.inputs["adversaries"].startswith("experts")


def validation_ids(jobs: Sequence[Job]) -> list[str]:
    """The ids of the jobs of ``jobs`` that do not read the test (:func:`is_test`)."""
    return [j.id for j in jobs if not is_test(j)]


def parse_methods(methods: str | Sequence[str] | None) -> tuple[str, ...]:
    """Method ids (comma-separated string or list, case-insensitive) in table order.

    ``None`` means all six. Raises ``ValueError`` naming an unknown id and the allowed ones.
    """
    if methods is None:
        return METHODS
    items = methods.split(",") if isinstance(methods, str) else list(methods)
    chosen = set()
    for m in items:
        key = str(m).strip().upper()
        if not key:
            continue
        if key not in METHODS:
            raise ValueError(f"unknown method {m!r}; allowed: {', '.join(METHODS)}")
        chosen.add(key)
    if not chosen:
        raise ValueError(f"no method given; allowed: {', '.join(METHODS)}")
    return tuple(m for m in METHODS if m in chosen)


def eval_sizes(
    preset: str | Path,
    episodes: int | None = None,
    evade_episodes: int | None = None,
    crossplay_episodes: int | None = None,
    batch: int | None = None,
    expert_speeds: Sequence[float] | None = None,
    expert_trackers: Sequence[float] | None = None,
    evader_actions: str | None = None,
    controller: str | None = None,
    overrides: Sequence[str] = (),
) -> EvalSizes:
    """The ``[eval]`` section of ``preset`` (with ``overrides`` applied) with the given values
    replacing its own (None: the preset's), validated as the section (``ValueError`` naming the
    field and the allowed range).

    ``episodes`` alone also caps the EVADE and cross-play counts (a small ``--episodes`` makes
    the whole evaluation small). ``expert_speeds``: cruise fractions in (0, 1] (``()``: no
    such sensitivity jobs). ``expert_trackers``: LQR thrust weights > 0 (``()``: none)."""
    from darl.runfmt.config import load_config

    base = load_config(preset, list(overrides)).eval
    given = {
        "episodes": episodes,
        "evade_episodes": evade_episodes,
        "crossplay_episodes": crossplay_episodes,
        "batch": batch,
        "expert_speeds": None if expert_speeds is None else tuple(expert_speeds),
        "expert_trackers": None if expert_trackers is None else tuple(expert_trackers),
        "evader_actions": evader_actions,
    }
    sizes = dataclasses.replace(base, **{k: v for k, v in given.items() if v is not None})
    if episodes is not None:
        for name in ("evade_episodes", "crossplay_episodes"):
            if given[name] is None:
                sizes = dataclasses.replace(sizes, **{name: min(getattr(base, name), episodes)})
    from darl.agents.controller import NAMED_CONTROLLERS

    if controller is None or str(controller) in NAMED_CONTROLLERS:
        ctrl = None if controller is None else str(controller)
    else:
        ctrl = str(Path(controller).expanduser().resolve())
    return EvalSizes(**dataclasses.asdict(sizes), controller=ctrl)


CONFIG_SECTIONS = {
    "stage1": ("run", "sac", "stage1", "env", "env1"),
    "stage2": ("run", "sac", "adversary_sac", "stage1", "stage2", "env", "env1", "env2"),
    "eval": ("env", "env2"),
    "crossplay": ("env", "env2"),
    "sensitivity": ("env", "env2"),
}
"""The config sections each job kind reads (``config_sha`` covers only these; Stage II: all
but the controller's, which no reproduction job trains).
Evaluations read only the test world; the players they load are covered by ``upstream``."""


HASH_NEUTRAL_DEFAULTS = {
    ("sac", "matmul_dtype"): "float32",
    ("adversary_sac", "matmul_dtype"): "float32",
    ("sac", "activation"): "relu",
    ("adversary_sac", "activation"): "relu",
    ("sac", "n_step"): 1,
    ("adversary_sac", "n_step"): 1,
    # Stage II options off: no unopposed play, the evader's n-step target from sac.n_step
    ("stage2", "unopposed_fraction"): 0.0,
    ("stage2", "evader_n_step"): 0,
    # the adversary updates counted per inserted transition, as before the reference audit
    ("stage2", "update_counting"): "inserts",
    # the temperature loss as SAC eq. 18 writes it (the reference's form is "log_alpha")
    ("sac", "alpha_loss"): "alpha",
    ("adversary_sac", "alpha_loss"): "alpha",
    # actor snapshots (they change no weight: tests/test_snapshots.py)
    ("run", "snapshot_interval"): 0,
}
"""Config fields added after reproductions were first run, left out of ``config_sha`` while
they hold the value that runs exactly the older code (so finished jobs stay valid)."""

CHANGED_DEFAULTS = {("stage2", "update_counting")}
"""Fields of :data:`HASH_NEUTRAL_DEFAULTS` whose default is not the older code's value (the
audit against the reference, docs/spec.md §12): at the default they enter ``config_sha``, so
roots finished before the change are stale on purpose."""


NOT_HASHED = ("preset", "eval")
"""Top-level keys of the config never in ``config_sha``: the preset's name (a renamed copy of a
preset is the same config) and ``[eval]`` (its sizes are job inputs of their own, so adding or
editing the section leaves every training job done)."""


def config_sha(config, kind: str) -> str:
    """sha256 of the resolved config a job of ``kind`` runs with (see the module docstring)."""
    d = config.to_dict()
    for key in NOT_HASHED:
        d.pop(key, None)
    for (section, key), neutral in HASH_NEUTRAL_DEFAULTS.items():
        if section in d and d[section].get(key, neutral) == neutral:
            d[section] = {k: v for k, v in d[section].items() if k != key}
    if kind in CONFIG_SECTIONS:
        d = {k: d[k] for k in CONFIG_SECTIONS[kind]}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def _seal(jobs: list[Job]) -> list[Job]:
    """Add ``config_sha`` and ``upstream`` to every job's inputs (jobs in dependency order)."""
    from darl.runfmt.config import load_config

    done: dict[str, Job] = {}
    configs: dict[str, Any] = {}
    for j in jobs:
        key = json.dumps([j.inputs["preset"], j.inputs["overrides"]])
        if key not in configs:
            configs[key] = load_config(j.inputs["preset"], j.inputs["overrides"])
        inputs = dict(
            j.inputs,
            config_sha=config_sha(configs[key], j.kind),
            upstream={d: done[d].inputs_sha for d in j.deps},
        )
        done[j.id] = dataclasses.replace(j, inputs=inputs)
    return list(done.values())


def _job_overrides(overrides: Sequence[str]) -> list[str]:
    """``overrides`` without those of ``[eval]`` (already in the sizes; not job inputs)."""
    from darl.runfmt.config import parse_override

    return [str(o) for o in overrides if parse_override(str(o))[0] != "eval"]


def _seed_overrides(overrides: Sequence[str], seed: int, progress: bool) -> list[str]:
    out = list(overrides) + [f"run.seed={seed}"]
    if not progress:
        out.append("run.progress=false")
    return out


def plan_jobs(
    preset: str = "quick",
    seeds: int = 1,
    overrides: Sequence[str] = (),
    methods: str | Sequence[str] | None = None,
    sizes: EvalSizes | None = None,
    progress: bool = False,
) -> list[Job]:
    """All jobs of a reproduction, in a dependency-respecting order.

    ``seeds`` training seeds ``base, base + 1, ...`` (``base`` = the config's ``run.seed``).
    Every config is built and validated here, so a bad preset, override or method fails before
    any job runs (``ValueError`` / ``FileNotFoundError``).
    """
    from darl.runfmt.config import load_config

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    chosen = parse_methods(methods)
    sizes = sizes or eval_sizes(preset, overrides=overrides)
    base = load_config(preset, [str(o) for o in overrides])  # validate them all
    if base.run.seeds is not None:
        raise ValueError(
            "run.seeds is not an override of a reproduction: give --seeds K (the training "
            "seeds run.seed, run.seed + 1, ...), trained together with --batch-seeds on"
        )
    overrides = _job_overrides(overrides)
    preset_s = str(preset)
    learned = [m for m in chosen if m in STAGE2_METHODS]
    trained = [m for m in chosen if m in TRAINED_EVADERS]
    from darl.agents.controller import controller_from

    ctrl_sha = controller_from(sizes.controller).sha256  # fails early on a bad controller
    s_ = "sensitivity"
    jobs: list[Job] = []
    for i in range(seeds):
        seed = base.run.seed + i
        ov = _seed_overrides(overrides, seed, progress)
        load_config(preset_s, ov)  # validate
        root = f"seed{seed}"
        common = {"preset": preset_s, "overrides": ov, "seed": seed}
        s1 = f"stage1/seed{seed}"
        run_dirs = {"BE": f"{root}/stage1"}
        if trained:
            jobs.append(Job(s1, "stage1", f"{root}/stage1", (), dict(common)))
        for m in learned:
            ov2 = ov + [f"stage2.method={m.lower()}"]
            load_config(preset_s, ov2)  # validate the method's config
            run_dirs[m] = f"{root}/stage2_{m.lower()}"
            jobs.append(
                Job(
                    f"stage2/{m.lower()}/seed{seed}",
                    "stage2",
                    run_dirs[m],
                    (s1,),
                    dict(common, overrides=ov2, method=m, evader_dir=run_dirs["BE"]),
                )
            )
        train_job = {"BE": s1} | {m: f"stage2/{m.lower()}/seed{seed}" for m in learned}
        ev_common = dict(
            common,
            eval_seed=EVAL_SEED_BASE + seed,
            batch=sizes.batch,
            evader_actions=sizes.evader_actions,
            controller=sizes.controller,
            controller_sha256=ctrl_sha,
        )
        # Table 1 evaluations vs the experts, then the same against zero and the LQR variants
        variants = (
            [("eval", "experts", ""), ("sensitivity", "zero", "-vs-zero")]
            + [(s_, f"lqr-experts@{f:g}", f"-vs-lqr-experts@{f:g}") for f in sizes.expert_speeds]
            + [
                (s_, f"lqr-experts,R={w:g}", f"-vs-lqr-experts,R={w:g}")
                for w in sizes.expert_trackers
            ]
            + [(s_, f"experts,c={c}", f"-vs-experts,c={c}") for c in sizes.expert_controllers]
        )
        for kind, adv, tag in variants:
            for m in chosen:
                if m == "EVADE":
                    deps, evader, n = (), "evade", sizes.evade_episodes
                else:
                    deps, evader, n = (train_job[m],), run_dirs[m], sizes.episodes
                out_dir = f"{root}/eval/{m}" if kind == "eval" else f"{root}/{kind}/{adv}/{m}"
                inputs = dict(ev_common, method=m, evader=evader, adversaries=adv, episodes=n)
                if kind == "eval" and m != "EVADE" and sizes.steady_window:
                    inputs["steady_window"] = sizes.steady_window  # absent when off
                jobs.append(Job(f"{kind}/{m}{tag}/seed{seed}", kind, out_dir, deps, inputs))
        for e in trained:
            for a in learned:
                deps = tuple(dict.fromkeys((train_job[e], train_job[a])))
                jobs.append(
                    Job(
                        f"crossplay/{e}-vs-{a}/seed{seed}",
                        "crossplay",
                        f"{root}/crossplay/{e}-vs-{a}",
                        deps,
                        dict(
                            ev_common,
                            evader_method=e,
                            evader_dir=run_dirs[e],
                            adversary_method=a,
                            adversary_dir=run_dirs[a],
                            episodes=sizes.crossplay_episodes,
                        ),
                    )
                )
    return _seal(jobs)
