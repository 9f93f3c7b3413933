"""The whole comparison of the paper as independent, resumable jobs (``darl reproduce``).

Job model
---------
A :class:`Job` is a pure, JSON-able description: ``id``, ``kind``, ``deps`` (ids of the jobs
whose outputs it reads), ``out`` (its output directory, relative to the reproduction root) and
``inputs`` (everything it needs: preset, overrides, seed, method, episode counts, the relative
run directories of its dependencies). :func:`run_job` runs one job given the root directory and
nothing else, so a cluster scheduler can run the same descriptions unchanged (one process per
job, dependencies as scheduler dependencies); :func:`run_jobs` is the local sequential runner.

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
=========================  =================  ==============================================

Learned evaders act with ``EvalSizes.evader_actions`` (``sample``, the paper's test, or
``mean``); the experts' controller is the shipped one unless ``EvalSizes.controller`` names a
directory (its sha256 is part of every evaluation's inputs).

Every evaluation uses the test protocol (SPEC §5) on the run's world
(:meth:`~darl.train.config.TrainConfig.stage2_test_env`) and the fixed evaluation
seed ``EVAL_SEED_BASE + s``: every method of seed ``s`` meets the same episode starts (the key
scheme of :func:`darl.evaluate.protocol.evaluate`, so numbers agree with ``darl evaluate``).

Resume and failures: a finished job writes ``done.json`` into its directory (with a hash of its
inputs) and is skipped afterwards. The inputs hold ``config_sha``, a hash of the resolved config
sections the job reads (:data:`CONFIG_SECTIONS`), and ``upstream``, the input hashes of its dependencies, so editing a preset file in
place, or re-running a dependency with other inputs, makes the affected jobs (and only those) stale; a killed training job resumes from its checkpoint through the
trainers' ``resume``; a directory holding a job made from other inputs is refused. A job that
raises is recorded as failed (message, and the traceback in ``logs/<id>.traceback.txt``); its
dependents are skipped; every other job still runs and every finished result is kept.
``status.json`` in the root records the state of every job; the report is written at the end.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import shutil
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from darl.files import atomic_write_text

METHODS = ("EVADE", "BE", "SA", "MA", "DARL", "NSA")
"""The six methods of SPEC §9 / paper Table 1, in table order."""
STAGE2_METHODS = ("SA", "MA", "DARL", "NSA")
TRAINED_EVADERS = ("BE", "SA", "MA", "DARL", "NSA")
KINDS = ("stage1", "stage2", "eval", "crossplay", "sensitivity")
EVAL_SEED_BASE = 10_000
"""Evaluation seed of training seed s: ``EVAL_SEED_BASE + s`` (fixed episode starts)."""


@dataclass(frozen=True)
class EvalSizes:
    """Episode counts of the evaluations.

    Attributes:
        episodes: test-protocol episodes per learned method and seed against the experts.
        evade_episodes: the same for EVADE (its planner runs every step: ~0.2 s per episode on
            a 2-core CPU, ~3.5 min for 1000).
        crossplay_episodes: episodes per (evader, learned adversary policy) pair and seed.
        batch: episodes per compiled rollout call.
        expert_speeds: cruise fractions F of the slower expert variants every method also
            meets (``sensitivity`` jobs; same episode counts as the Table 1 evaluations).
        expert_trackers: LQR thrust weights W of the slower-settling LQR expert variants
            ``lqr-experts,R=W`` every method also meets (``sensitivity`` jobs, as above).
        evader_actions: ``"sample"`` (default, the paper's test) or ``"mean"``: how learned
            evaders act.
        controller: a controller directory for the experts, or None (the shipped one).
    """

    episodes: int
    evade_episodes: int
    crossplay_episodes: int
    batch: int = 500
    expert_speeds: tuple[float, ...] = ()
    expert_trackers: tuple[float, ...] = ()
    evader_actions: str = "sample"
    controller: str | None = None


EVAL_DEFAULTS = {
    "smoke": EvalSizes(8, 4, 4, 8, (0.5,)),
    "quick": EvalSizes(1000, 1000, 200, 500, (0.6, 0.3), (1000.0,)),
    "paper": EvalSizes(1000, 1000, 1000, 500, (0.6, 0.3), (1000.0,)),
}
"""Default episode counts per preset (a TOML file path gets the ``quick`` ones)."""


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
    preset: str,
    episodes: int | None = None,
    evade_episodes: int | None = None,
    crossplay_episodes: int | None = None,
    batch: int | None = None,
    expert_speeds: Sequence[float] | None = None,
    expert_trackers: Sequence[float] | None = None,
    evader_actions: str | None = None,
    controller: str | None = None,
) -> EvalSizes:
    """The preset's :data:`EVAL_DEFAULTS` with the given counts replacing them (each >= 1).

    ``episodes`` alone also caps the EVADE and cross-play counts (a small ``--episodes`` makes
    the whole evaluation small). ``expert_speeds``: cruise fractions in (0, 1] (``()``: no
    sensitivity jobs). ``expert_trackers``: LQR thrust weights > 0 (``()``: none)."""
    base = EVAL_DEFAULTS.get(str(preset), EVAL_DEFAULTS["quick"])
    for name, v in (
        ("episodes", episodes),
        ("evade_episodes", evade_episodes),
        ("crossplay_episodes", crossplay_episodes),
        ("batch", batch),
    ):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    e = episodes or base.episodes
    ev = evade_episodes or (min(base.evade_episodes, e) if episodes else base.evade_episodes)
    cp = crossplay_episodes or (
        min(base.crossplay_episodes, e) if episodes else base.crossplay_episodes
    )
    speeds = _numbers(
        "expert_speeds", expert_speeds, base.expert_speeds, lambda f: 0.0 < f <= 1.0, "in (0, 1]"
    )
    trackers = _numbers(
        "expert_trackers",
        expert_trackers,
        base.expert_trackers,
        lambda w: w > 0 and math.isfinite(w),
        "finite and > 0",
    )
    from darl.evaluate.loaders import check_evader_actions

    actions = evader_actions or base.evader_actions
    check_evader_actions(actions)
    ctrl = None if controller is None else str(Path(controller).expanduser().resolve())
    return EvalSizes(e, ev, cp, batch or base.batch, speeds, trackers, actions, ctrl)


def _numbers(name, values, default, ok, allowed: str) -> tuple[float, ...]:
    """``values`` as a tuple of distinct floats in order (``default`` when None); ValueError
    naming ``name`` for a value that is not a real number or fails ``ok``."""
    if values is None:
        return tuple(default)
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not ok(v):
            raise ValueError(f"{name} must be numbers {allowed}, got {v!r}")
        out.append(float(v))
    return tuple(dict.fromkeys(out))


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
}
"""Config fields added after reproductions were first run, left out of ``config_sha`` while
they hold the value that runs exactly the older code (so finished jobs stay valid)."""


def config_sha(config, kind: str) -> str:
    """sha256 of the resolved config a job of ``kind`` runs with (see the module docstring)."""
    d = config.to_dict()
    d.pop("preset", None)
    for (section, key), neutral in HASH_NEUTRAL_DEFAULTS.items():
        if section in d and d[section].get(key, neutral) == neutral:
            d[section] = {k: v for k, v in d[section].items() if k != key}
    if kind in CONFIG_SECTIONS:
        d = {k: d[k] for k in CONFIG_SECTIONS[kind]}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def _seal(jobs: list[Job]) -> list[Job]:
    """Add ``config_sha`` and ``upstream`` to every job's inputs (jobs in dependency order)."""
    from darl.train.config import load_config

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
    from darl.train.config import load_config

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    chosen = parse_methods(methods)
    sizes = sizes or eval_sizes(preset)
    overrides = [str(o) for o in overrides]
    base = load_config(preset, overrides)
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
        )
        for kind, adv, tag in variants:
            for m in chosen:
                if m == "EVADE":
                    deps, evader, n = (), "evade", sizes.evade_episodes
                else:
                    deps, evader, n = (train_job[m],), run_dirs[m], sizes.episodes
                out_dir = f"{root}/eval/{m}" if kind == "eval" else f"{root}/{kind}/{adv}/{m}"
                jobs.append(
                    Job(
                        f"{kind}/{m}{tag}/seed{seed}",
                        kind,
                        out_dir,
                        deps,
                        dict(ev_common, method=m, evader=evader, adversaries=adv, episodes=n),
                    )
                )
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


# --------------------------------------------------------------------------------------
# evaluation with traced parameters (one compile per network structure, not per run)


class FixedPolicy(NamedTuple):
    """A structure for a player without parameters (EVADE, the experts): ``policy(_)``."""

    fixed: Any  # a darl.agents.policy.Policy

    def policy(self, _params: Any):
        return self.fixed


class Player(NamedTuple):
    """A player for :func:`evaluate_players`: a hashable ``structure`` with
    ``structure.policy(params) -> Policy`` and its (traced) ``params`` pytree."""

    structure: Any
    params: Any = None
    name: str = ""


@functools.partial(jax.jit, static_argnums=(1, 2, 4, 6))
def _rollout_players(key, env, ev_struct, ev_params, adv_struct, adv_params, n):
    from darl.world.rollout import rollout_catmouse

    s = rollout_catmouse(key, env, ev_struct.policy(ev_params), adv_struct.policy(adv_params), n)
    return s._replace(trajectory=None)


def _bare(structure):
    """Drop display names from a structure so equal networks share one compiled rollout."""
    return (
        structure._replace(name="")
        if hasattr(structure, "_replace") and hasattr(structure, "name")
        else structure
    )


def evaluate_players(
    evader: Player,
    adversary: Player,
    params,
    episodes: int,
    seed: int,
    batch: int = 500,
    name: str = "",
) -> dict:
    """The test-protocol statistics of :func:`darl.evaluate.protocol.evaluate` for players
    whose parameters are traced arguments (same key scheme, so the same episodes and results;
    equal network structures share one compiled rollout).

    Returns a JSON-ready dict: ``failure`` / ``partial`` / ``success`` (``rate``, ``ci95``
    95% Wilson interval, ``count``), ``causes``, ``mean_length`` (steps),
    ``closest_approach_m``, ``delta_v_m_s`` (m/s per agent), ``mean_evader_return``, ``wall_s``.
    """
    from darl.evaluate.protocol import summarize_episodes

    if episodes < 1 or batch < 1:
        raise ValueError(f"episodes and batch must be >= 1, got {episodes}, {batch}")
    t0 = time.perf_counter()
    ev_s, adv_s = _bare(evader.structure), _bare(adversary.structure)
    keys = jax.random.split(jax.random.key(seed), -(-episodes // batch))
    parts = []
    for i, k in enumerate(keys):
        n = min(batch, episodes - i * batch)
        s = _rollout_players(k, params, ev_s, evader.params, adv_s, adversary.params, n)
        parts.append(jax.tree.map(np.asarray, s))
    out = summarize_episodes(parts, params, episodes, seed, name)
    out["wall_s"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------------------
# running one job


def _config(inputs: dict):
    from darl.train.config import load_config

    return load_config(inputs["preset"], inputs["overrides"])


def _train(job: Job, root: Path) -> dict:
    from darl.train import checkpoint as ckpt

    out = root / job.out
    resume = ckpt.exists(out) or ckpt.exists(out, "checkpoint.prev")
    if not resume and out.exists():  # killed before its first checkpoint: start clean
        for p in out.iterdir():
            if p.name != "job.json":
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    config = _config(job.inputs)
    if job.kind == "stage1":
        result = train_stage1(config, out, resume=resume)
    else:
        result = train_stage2(
            config, out, evader_dir=root / job.inputs["evader_dir"], resume=resume
        )
    summary = {k: v for k, v in result.items() if k != "final_state"}
    summary["resumed"] = bool(resume)
    return json.loads(json.dumps(summary, default=float))


def train_stage1(config, out, resume=False):
    """Indirection to :func:`darl.train.stage1.train_stage1` (patchable)."""
    from darl.train.stage1 import train_stage1 as f

    return f(config, out, resume=resume)


def train_stage2(config, out, evader_dir=None, resume=False):
    """Indirection to :func:`darl.train.stage2.train_stage2` (patchable)."""
    from darl.train.stage2 import train_stage2 as f

    return f(config, out, evader_dir=evader_dir, resume=resume)


def _evader_player(spec: str, root: Path, params, actions: str = "sample") -> Player:
    from darl.evaluate import loaders, players

    if spec == "evade":
        return Player(FixedPolicy(players.resolve_evader("evade", params)), None, "EVADE")
    actor, p = loaders.load_evader_actor(root / spec, params, actions)
    return Player(actor, p, actor.name)


def _actions(inp: dict) -> str:
    """How the job's learned evader acts (jobs planned before the option: the mean)."""
    return inp.get("evader_actions", "mean")


def _eval(job: Job, root: Path) -> dict:
    from darl.evaluate import players

    inp = job.inputs
    params = _config(inp).stage2_test_env()
    evader = _evader_player(inp["evader"], root, params, _actions(inp))
    adv = players.resolve_adversaries(inp["adversaries"], params, inp.get("controller"))
    experts = Player(FixedPolicy(adv))
    r = evaluate_players(
        evader,
        experts,
        params,
        inp["episodes"],
        inp["eval_seed"],
        inp["batch"],
        name=f"{inp['method']} vs {inp['adversaries']}",
    )
    r |= {"method": inp["method"], "evader": inp["method"], "adversaries": inp["adversaries"]}
    r["evader_actions"] = "-" if inp["evader"] == "evade" else _actions(inp)
    r["training_seed"] = inp["seed"]
    atomic_write_text(root / job.out / "result.json", json.dumps(r, indent=1))
    return {k: r[k]["rate"] for k in ("failure", "partial", "success")}


def _crossplay(job: Job, root: Path) -> dict:
    from darl.evaluate import loaders

    inp = job.inputs
    params = _config(inp).stage2_test_env()
    evader = _evader_player(inp["evader_dir"], root, params, _actions(inp))
    actor, plist = loaders.load_adversary_actors(root / inp["adversary_dir"], params)
    results = []
    for i, p in enumerate(plist):
        label = f"{inp['adversary_method']}/{i}"
        r = evaluate_players(
            evader,
            Player(actor, p, label),
            params,
            inp["episodes"],
            inp["eval_seed"],
            inp["batch"],
            name=f"{inp['evader_method']} vs {label}",
        )
        r |= {"evader": inp["evader_method"], "adversaries": label, "policy_index": i}
        r["evader_actions"] = _actions(inp)
        results.append(r)
    out = {
        "evader": inp["evader_method"],
        "adversary_method": inp["adversary_method"],
        "training_seed": inp["seed"],
        "results": results,
    }
    atomic_write_text(root / job.out / "result.json", json.dumps(out, indent=1))
    return {r["adversaries"]: r["success"]["rate"] for r in results}


RUNNERS: dict[str, Callable[[Job, Path], dict]] = {
    "stage1": _train,
    "stage2": _train,
    "eval": _eval,
    "crossplay": _crossplay,
    "sensitivity": _eval,
}


def is_done(job: Job, root: str | Path) -> bool:
    """Whether ``job`` finished earlier (``done.json`` with the same inputs hash)."""
    p = Path(root) / job.out / "done.json"
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("inputs_sha") == job.inputs_sha
    except (OSError, ValueError):
        return False


def check_conflict(job: Job, root: str | Path) -> None:
    """Raise ``ValueError`` when ``job``'s directory holds a job made from other inputs."""
    p = Path(root) / job.out / "job.json"
    if not p.is_file():
        return
    try:
        old = Job.from_dict(json.loads(p.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return  # unreadable description: it is rewritten when the job runs
    if old.inputs_sha != job.inputs_sha:
        diff = sorted(
            k for k in set(old.inputs) | set(job.inputs) if old.inputs.get(k) != job.inputs.get(k)
        )
        raise ValueError(
            f"{p.parent} holds job {old.id!r} made from other inputs (differing: {diff}); "
            "use another --out or delete that directory"
        )


def run_job(job: Job, root: str | Path) -> dict:
    """Run one job (its dependencies must be done) and write its ``done.json``.

    Returns the job's small JSON-able summary. Raises whatever the job raises; a partial
    training run is kept so that running the job again resumes it.
    """
    root = Path(root)
    if job.kind not in RUNNERS:
        raise ValueError(f"unknown job kind {job.kind!r}; allowed: {', '.join(KINDS)}")
    check_conflict(job, root)
    out = root / job.out
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "job.json", json.dumps(job.to_dict(), indent=1))
    t0 = time.perf_counter()
    summary = RUNNERS[job.kind](job, root)
    done = {
        "id": job.id,
        "inputs_sha": job.inputs_sha,
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": time.perf_counter() - t0,
        "summary": summary,
    }
    atomic_write_text(out / "done.json", json.dumps(done, indent=1))
    return done


# --------------------------------------------------------------------------------------
# the local runner


def _log_name(job_id: str) -> str:
    return job_id.replace("/", "__")


def _write_status(root: Path, status: dict[str, dict]) -> None:
    atomic_write_text(root / "status.json", json.dumps(status, indent=1))


def run_jobs(
    jobs: Sequence[Job],
    root: str | Path,
    only: Sequence[str] | None = None,
    log: Callable[[str], None] = print,
    status_file: bool = True,
) -> dict[str, dict]:
    """Run ``jobs`` (in order; dependencies first) into ``root``; return their status.

    Status per job id: ``{"state": s, ...}`` with ``s`` one of ``done`` (finished earlier,
    skipped), ``ran`` (finished now, with ``wall_s``), ``failed`` (``error``: the message,
    ``traceback``: the file under ``root/logs``), ``skipped`` (``reason``: the dependency that
    failed or was skipped), ``not_selected`` (outside ``only``) and ``blocked`` (selected with
    ``only`` but a dependency is not done). With ``status_file``, ``status.json`` in ``root``
    is rewritten after every job (jobs run one by one elsewhere, e.g. ``--job`` on a cluster,
    leave it alone: their ``done.json`` markers are the record).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    by_id = {j.id: j for j in jobs}
    for j in jobs:
        for d in j.deps:
            if d not in by_id:
                raise ValueError(f"job {j.id!r} depends on unknown job {d!r}")
        check_conflict(j, root)
    if only is not None:
        unknown = sorted(set(only) - set(by_id))
        if unknown:
            raise ValueError(f"unknown job id(s) {unknown}; `darl reproduce --list` lists them")
    status: dict[str, dict] = {}
    n_todo = sum(1 for j in jobs if not is_done(j, root) and (only is None or j.id in only))
    n_started = 0
    for j in jobs:
        if is_done(j, root):
            status[j.id] = {"state": "done", "kind": j.kind, "out": j.out}
            continue
        if only is not None and j.id not in only:
            status[j.id] = {"state": "not_selected", "kind": j.kind, "out": j.out}
            continue
        bad = [d for d in j.deps if status.get(d, {}).get("state") not in ("done", "ran")]
        if bad:
            d = bad[0]
            st = status.get(d, {}).get("state", "unknown")
            state = (
                "blocked" if st in ("not_selected", "blocked") and only is not None else "skipped"
            )
            status[j.id] = {
                "state": state,
                "kind": j.kind,
                "out": j.out,
                "reason": f"dependency {d} {st}",
            }
            log(f"[skip] {j.id}: dependency {d} {st}")
            if status_file:
                _write_status(root, status)
            continue
        n_started += 1
        log(f"[run ] {j.id} ({n_started} of {n_todo} to run)")
        t0 = time.perf_counter()
        try:
            done = run_job(j, root)
        except Exception as e:  # one job's failure must not lose the others' results
            tb = root / "logs" / f"{_log_name(j.id)}.traceback.txt"
            atomic_write_text(tb, traceback.format_exc())
            msg = f"{type(e).__name__}: {e}"
            status[j.id] = {
                "state": "failed",
                "kind": j.kind,
                "out": j.out,
                "error": msg,
                "traceback": str(tb.relative_to(root)),
                "wall_s": time.perf_counter() - t0,
            }
            log(f"[FAIL] {j.id}: {msg} (traceback: {tb})")
        else:
            status[j.id] = {"state": "ran", "kind": j.kind, "out": j.out, "wall_s": done["wall_s"]}
            log(f"[done] {j.id} in {done['wall_s']:.1f} s")
        if status_file:
            _write_status(root, status)
    if status_file:
        _write_status(root, status)
    return status


def failed_jobs(status: dict[str, dict]) -> dict[str, dict]:
    """The jobs that failed or were skipped because of a failure."""
    return {k: v for k, v in status.items() if v["state"] in ("failed", "skipped")}


def summary_text(status: dict[str, dict]) -> str:
    """A short human summary: counts per state, then every failed / skipped job and why."""
    counts: dict[str, int] = {}
    for v in status.values():
        counts[v["state"]] = counts.get(v["state"], 0) + 1
    lines = ["jobs: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))]
    for k, v in status.items():
        if v["state"] == "failed":
            lines.append(f"FAILED  {k}: {v['error']} (traceback: {v['traceback']})")
    for k, v in status.items():
        if v["state"] in ("skipped", "blocked"):
            lines.append(f"{v['state'].upper():7s} {k}: {v['reason']}")
    return "\n".join(lines)


@dataclass
class Reproduction:
    """Result of :func:`reproduce`: the jobs, their status, the report dir and the exit code
    (0 when every selected job is done, 1 otherwise)."""

    root: Path
    jobs: list[Job]
    status: dict[str, dict]
    report_dir: Path | None
    exit_code: int
    wall_s: float = 0.0
    report_error: str | None = None


def reproduce(
    out: str | Path,
    preset: str = "quick",
    seeds: int = 1,
    overrides: Sequence[str] = (),
    methods: str | Sequence[str] | None = None,
    episodes: int | None = None,
    evade_episodes: int | None = None,
    crossplay_episodes: int | None = None,
    batch: int | None = None,
    expert_speeds: Sequence[float] | None = None,
    expert_trackers: Sequence[float] | None = None,
    evader_actions: str | None = None,
    controller: str | None = None,
    only: Sequence[str] | None = None,
    report: bool = True,
    progress: bool = False,
    log: Callable[[str], None] = print,
) -> Reproduction:
    """Plan, run (skipping finished jobs) and report a reproduction into ``out``.

    Writes ``plan.json`` (every job description), ``status.json``, the job directories
    ``seed<s>/...`` and, with ``report``, the report in ``out/report``
    (:func:`darl.reproduce.report.write_report`; written even when jobs failed, from the
    results that exist). ``only``: run just these job ids (their dependencies must be done).
    Raises ``ValueError`` for an unknown preset or method or a bad override before any job runs.
    """
    t0 = time.perf_counter()
    root = Path(out)
    sizes = eval_sizes(
        preset,
        episodes,
        evade_episodes,
        crossplay_episodes,
        batch,
        expert_speeds,
        expert_trackers,
        evader_actions,
        controller,
    )
    jobs = plan_jobs(preset, seeds, overrides, methods, sizes, progress)
    for j in jobs:  # refuse before plan.json is rewritten: the root keeps its own plan
        check_conflict(j, root)
    root.mkdir(parents=True, exist_ok=True)
    plan = {
        "preset": str(preset),
        "seeds": seeds,
        "overrides": list(overrides),
        "methods": list(parse_methods(methods)),
        "sizes": dataclasses.asdict(sizes),
        "eval_seed_base": EVAL_SEED_BASE,
        "jobs": [j.to_dict() for j in jobs],
    }
    if only is None or not (root / "plan.json").exists():
        atomic_write_text(root / "plan.json", json.dumps(plan, indent=1))
    status = run_jobs(jobs, root, only=only, log=log, status_file=only is None)
    report_dir, report_error = None, None
    if report:
        from darl.reproduce.report import write_report

        try:
            report_dir = write_report(root, plan, status)
        except Exception as e:  # keep the job results; say why the report is missing
            report_error = f"{type(e).__name__}: {e}"
            tb = root / "logs" / "report.traceback.txt"
            atomic_write_text(tb, traceback.format_exc())
            log(f"[FAIL] report: {report_error} (traceback: {tb})")
    selected = [k for k, v in status.items() if v["state"] != "not_selected"]
    ok = all(status[k]["state"] in ("done", "ran") for k in selected) and report_error is None
    return Reproduction(
        root, jobs, status, report_dir, 0 if ok else 1, time.perf_counter() - t0, report_error
    )
