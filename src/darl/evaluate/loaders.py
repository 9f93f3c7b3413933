"""Learned players from training run directories (Stage I and Stage II).

A run directory written by :func:`darl.train.stage1.train_stage1` or
:func:`darl.train.stage2.train_stage2` holds ``config.json`` (the resolved
:class:`~darl.runfmt.config.TrainConfig`), ``checkpoint.*`` (the full training state)
and, once the run has finished, ``evader.*`` (the final evader SAC learner). This module turns
them into :class:`darl.agents.policy.Policy` objects bound to a
:class:`~darl.world.stage2.CatMouseParams`:

* :func:`load_evader_policy`: the deterministic evader actor ``tanh(mu(s))`` of a finished
  Stage I (``BE``) or Stage II run; it acts on its own (6 + m²,) observation and ignores
  ``env_state``;
* :func:`load_adversary_policies`: one Policy per learned adversary policy of a finished
  Stage II run; each drives all K adversary slots with the same deterministic actor, vmapped
  over the slots (observation (K, 12 + 6 (K - 1)) -> actions (K, 3)).

For evaluating many learned players without recompiling, :func:`load_evader_actor` and
:func:`load_adversary_actors` return the hashable network structure (:class:`LearnedActor`)
and the actor parameters separately, so the parameters can be traced arguments of one compiled
rollout (see :func:`darl.evaluate.engine.evaluate_players`).

Errors: ``FileNotFoundError`` for a missing directory or checkpoint; ``ValueError`` for a
corrupt checkpoint, an unfinished run, a run of the wrong kind (e.g. adversaries asked from a
Stage I run), or a checkpoint trained for another observation shape than ``params`` implies
(the message names both shapes).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Any, NamedTuple

import flax.serialization
import jax
import numpy as np

from darl.agents.policy import Policy
from darl.agents.sac import SAC, SACConfig, make_sac
from darl.runfmt import checkpoint as ckpt
from darl.world.stage2 import CatMouseParams

ACT_DIM = 3
"""Action size of every player (normalised thrust per axis, in [-1, 1])."""

EVADER_KINDS = {"stage1_evader": "stage1", "stage2_evader": "stage2"}
"""Checkpoint kinds of the final evader files (``evader.json``) and the stage they come from."""


EVADER_ACTIONS = ("sample", "mean")
"""How a learned evader acts at test: a sample of its policy (the paper's test, the default)
or the mean action ``tanh(mu(s))``."""


def check_evader_actions(actions: str) -> bool:
    """``True`` (deterministic) for ``"mean"``, ``False`` for ``"sample"``; else ValueError."""
    if actions not in EVADER_ACTIONS:
        raise ValueError(f"evader actions must be one of {EVADER_ACTIONS}, got {actions!r}")
    return actions == "mean"


class LearnedActor(NamedTuple):
    """Hashable structure of a SAC actor (no parameters).

    Attributes:
        config: the SAC hyperparameters that define the networks (widths, output activation).
        obs_dim: observation size per player (values).
        role: ``"evader"`` (observation (obs_dim,), action (3,)) or ``"adversaries"``
            (observation (K, obs_dim), action (K, 3), the same actor for every slot).
        name: display name of the player.
        deterministic: act with ``tanh(mu(s))`` (True) or a sample of the policy (False);
            the evader's is set by ``--evader-actions``, learned adversaries use the mean.
    """

    config: SACConfig
    obs_dim: int
    role: str
    name: str = "learned"
    deterministic: bool = True

    def policy(self, actor_params: Any) -> Policy:
        """The :class:`Policy` of this actor with ``actor_params`` (concrete or traced)."""
        sac = _sac(self.config, self.obs_dim)
        acting = sac.acting_params(actor_params)  # cast once (bfloat16), not at every step
        if self.role == "evader":
            det = self.deterministic

            def act(key, obs, env_state, carry):
                return sac.act(acting, obs, key, det), carry

        else:

            def act(key, obs, env_state, carry):
                one = lambda o: sac.act(acting, o, key, True)  # noqa: E731
                return jax.vmap(one)(obs), carry

        return Policy(_no_carry, act, self.name)


def _no_carry(key, env_state):
    return ()


@functools.lru_cache(maxsize=32)
def _sac(config: SACConfig, obs_dim: int, c_kl: float = 1.0) -> SAC:
    return make_sac(config, obs_dim, ACT_DIM, c_kl=c_kl)


# --------------------------------------------------------------------------------------
# run directories


def _run_dir(run_dir: str | Path) -> Path:
    d = Path(run_dir).expanduser()
    if not d.exists():
        raise FileNotFoundError(f"run directory {str(d)!r} does not exist")
    if not d.is_dir():
        raise ValueError(f"run directory {str(d)!r} is not a directory")
    return d


def read_run_config(run_dir: str | Path):
    """The :class:`~darl.runfmt.config.TrainConfig` of a run directory, from its
    ``config.json`` (falling back to the config stored in the evader or checkpoint sidecar).

    Raises ``FileNotFoundError`` / ``ValueError`` for a directory that is not a training run,
    and a ``ValueError`` naming the option and its last commit for a run trained with a removed
    option (:data:`darl.runfmt.sections.RETIRED_KEYS`).
    """
    from darl.runfmt.config import config_from_dict, config_from_json
    from darl.runfmt.sections import RetiredOptionError

    d = _run_dir(run_dir)
    path = d / "config.json"
    if path.is_file():
        try:
            return config_from_json(path.read_text())
        except RetiredOptionError as e:
            raise ValueError(e.for_run(str(path))) from None
        except (ValueError, TypeError) as e:
            raise ValueError(f"corrupt run config {path}: {e}") from None
    for name in ("evader", "checkpoint"):
        if ckpt.exists(d, name):
            meta = ckpt.read_metadata(d, name)
            if isinstance(meta.get("config"), dict):
                data = meta["config"]
                try:
                    return config_from_dict(data, preset=data.get("preset", "custom"))
                except RetiredOptionError as e:
                    raise ValueError(e.for_run(str(d / f"{name}.json"))) from None
    raise ValueError(
        f"{d} is not a darl training run directory (no config.json, evader.* or checkpoint.*; "
        "make one with `darl train stage1` / `darl train stage2`)"
    )


def run_kind(run_dir: str | Path) -> str:
    """``"stage1"`` or ``"stage2"``: which trainer wrote the run directory.

    Read from the final evader sidecar (``evader.json``), else from the training checkpoint
    sidecar. Raises ``FileNotFoundError`` when neither exists, ``ValueError`` for another kind.
    """
    d = _run_dir(run_dir)
    for name in ("evader", "checkpoint"):
        if ckpt.exists(d, name):
            kind = str(ckpt.read_metadata(d, name).get("kind"))
            stage = kind.removesuffix("_evader")
            if stage in ("stage1", "stage2"):
                return stage
            raise ValueError(
                f"{d / (name + '.json')} is a checkpoint of kind {kind!r}, not a Stage I or "
                "Stage II training run"
            )
    raise FileNotFoundError(
        f"no checkpoint in {d} (expected evader.msgpack + evader.json of a finished run): "
        "not a darl training run directory"
    )


def _finished_evader_meta(d: Path) -> dict:
    if not ckpt.exists(d, "evader") and not ckpt.exists(d, "evader.prev"):
        if ckpt.exists(d, "checkpoint"):
            meta = ckpt.read_metadata(d, "checkpoint")
            raise ValueError(
                f"run {d} has not finished: it holds a {meta.get('kind')!r} checkpoint at "
                f"step {meta.get('step')} but no final evader.*; resume it to the end first"
            )
        raise FileNotFoundError(
            f"no evader checkpoint in {d} (expected {d / 'evader.msgpack'} and "
            f"{d / 'evader.json'}): not a finished darl training run"
        )
    name = "evader" if ckpt.exists(d, "evader") else "evader.prev"
    meta = ckpt.read_metadata(d, name)
    if meta.get("kind") not in EVADER_KINDS:
        raise ValueError(
            f"{d / (name + '.json')} is a checkpoint of kind {meta.get('kind')!r}; expected "
            f"one of {sorted(EVADER_KINDS)} (the final evader of a Stage I or Stage II run)"
        )
    return meta


def _check_obs(what: str, d: Path, trained: int, params_dim: int, params: CatMouseParams):
    if trained != params_dim:
        hint = ""
        if what == "evader":
            hint = (
                f" (6 + m² values: {_bins(trained)}; params have "
                f"histogram_bins={params.histogram_bins})"
            )
        else:
            hint = f" (12 + 6 (K - 1) values; params have num_adversaries={params.num_adversaries})"
        raise ValueError(
            f"the {what} checkpoint in {d} was trained on observations of shape ({trained},), "
            f"but the given params imply observations of shape ({params_dim},){hint}"
        )


def _bins(evader_obs_dim: int) -> str:
    """What the trained size says: "the run used a 16 × 16 histogram" when it is a square,
    else the histogram values it saw."""
    n = max(evader_obs_dim - 6, 0)
    m = int(round(n**0.5))
    if m * m == n:
        return f"the run used a {m} × {m} histogram"
    return f"the run saw {n} histogram values"


def _zeros_template(sac: SAC):
    shapes = jax.eval_shape(sac.init, jax.random.PRNGKey(0))
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)


def _method_label(config, stage: str) -> str:
    return "BE" if stage == "stage1" else config.stage2.method.upper()


# --------------------------------------------------------------------------------------
# evader


def load_evader_actor(
    run_dir: str | Path, params: CatMouseParams, actions: str = "sample"
) -> tuple[LearnedActor, Any]:
    """``(structure, actor_params)`` of the final evader of a finished Stage I or II run,
    acting with ``actions`` (:data:`EVADER_ACTIONS`: ``"sample"`` or ``"mean"``).

    The networks are rebuilt from the run's config (``sac`` section, evader observation size
    6 + m² of its world). Raises ``ValueError`` when the run's observation shape differs from
    ``params.evader_obs_dim``, for a corrupt checkpoint or an unfinished run, and
    ``FileNotFoundError`` when the directory or checkpoint is missing.
    """
    det = check_evader_actions(actions)
    from darl.evaluate import actor_files

    if actor_files.is_actor_record(_run_dir(run_dir)):  # a job record: the actor only
        return actor_files.load_evader(_run_dir(run_dir), params, det)
    config, sac, learner, stage = _load_evader(run_dir, params)
    label = _method_label(config, stage)
    actor = LearnedActor(config.sac, sac.obs_dim, "evader", f"{label} evader", det)
    return actor, jax.device_put(learner.actor_params)


def load_evader_learner(run_dir: str | Path, params: CatMouseParams):
    """``(config, sac, learner)`` of the final evader of a finished Stage I or II run: its
    :class:`~darl.runfmt.config.TrainConfig`, the :class:`~darl.agents.sac.SAC` functions and
    the whole :class:`~darl.agents.sac.SACState` (actor, twin critics, temperature), for
    diagnostics that read the critic (``scripts/critic_view.py``). Checks and errors as
    :func:`load_evader_actor`."""
    config, sac, learner, _ = _load_evader(run_dir, params)
    return config, sac, jax.device_put(learner)


def _load_evader(run_dir: str | Path, params: CatMouseParams):
    """``(config, sac, learner on the host, stage)`` of a finished run's final evader."""
    d = _run_dir(run_dir)
    meta = _finished_evader_meta(d)
    stage = EVADER_KINDS[meta["kind"]]
    config = read_run_config(d)
    env = config.stage1_env() if stage == "stage1" else config.stage2_env()
    _check_obs("evader", d, env.evader_obs_dim, params.evader_obs_dim, params)
    sac = _sac(config.sac, env.evader_obs_dim)
    try:
        learner, _ = ckpt.load_checkpoint(d, _zeros_template(sac), kind=meta["kind"], name="evader")
    except ValueError as e:
        raise ValueError(f"cannot load the evader of run {d}: {e}") from None
    return config, sac, learner, stage


def load_evader_policy(
    run_dir: str | Path, params: CatMouseParams, actions: str = "sample"
) -> Policy:
    """The evader Policy of a finished Stage I or II run: a sample of its policy
    (``actions="sample"``) or ``tanh(mu(s))`` (``"mean"``).

    See :func:`load_evader_actor` for the checks and errors. The Policy ignores ``env_state``
    and returns a (3,) action in [-1, 1] (normalised thrust) from the (6 + m²,) observation.
    """
    actor, actor_params = load_evader_actor(run_dir, params, actions)
    return actor.policy(actor_params)


# --------------------------------------------------------------------------------------
# adversaries


def _read_checkpoint_state_dict(d: Path, name: str = "checkpoint") -> tuple[dict, dict]:
    """Raw state dict and sidecar of ``<d>/<name>.*``, integrity-checked (sha256, size)."""
    data_path, _ = ckpt.paths(d, name)
    meta = ckpt.read_metadata(d, name)
    data = data_path.read_bytes()
    if len(data) != meta.get("bytes") or hashlib.sha256(data).hexdigest() != meta.get("sha256"):
        raise ValueError(f"corrupt checkpoint {data_path}: size/sha256 differ from its sidecar")
    try:
        state = flax.serialization.msgpack_restore(data)
    except Exception as e:  # msgpack raises assorted errors on bad data
        raise ValueError(f"corrupt checkpoint {data_path}: {type(e).__name__}: {e}") from None
    return state, meta


def load_adversary_actors(
    run_dir: str | Path, params: CatMouseParams
) -> tuple[LearnedActor, list[Any]]:
    """``(structure, [actor_params of policy 0, 1, ...])`` of a finished Stage II run.

    The adversary networks are rebuilt from the run's config (``adversary_sac`` with the
    method's output activation, observation 12 + 6 (K - 1)); the parameters come from the final
    training checkpoint (``checkpoint.*``; the adversaries are frozen after ``t_update``).
    Raises ``ValueError`` for a Stage I run, an unfinished run, a corrupt checkpoint or another
    observation shape than ``params`` implies; ``FileNotFoundError`` when files are missing.
    """
    d = _run_dir(run_dir)
    from darl.evaluate import actor_files

    if actor_files.is_actor_record(d):  # a job record: the actors only
        return actor_files.load_adversaries(d, params)
    meta_e = _finished_evader_meta(d)
    if EVADER_KINDS[meta_e["kind"]] != "stage2":
        raise ValueError(
            f"{d} is a Stage I run (kind {meta_e['kind']!r}): it has no learned adversaries; "
            "learned adversary policies come from a Stage II run (`darl train stage2`)"
        )
    config = read_run_config(d)
    env = config.stage2_env()
    _check_obs("adversary", d, env.adversary_obs_dim, params.adversary_obs_dim, params)
    if not ckpt.exists(d, "checkpoint"):
        raise FileNotFoundError(
            f"no training checkpoint in {d} (expected {d / 'checkpoint.msgpack'} and "
            f"{d / 'checkpoint.json'}, which hold the adversary policies)"
        )
    state, meta = _read_checkpoint_state_dict(d)
    if meta.get("kind") != "stage2":
        raise ValueError(
            f"{d / 'checkpoint.json'} is a {meta.get('kind')!r} checkpoint, expected 'stage2'"
        )
    n = config.stage2.num_policies
    acfg = config.adversary_sac_resolved()
    sac = _sac(acfg, env.adversary_obs_dim, float(config.stage2.kl_c))
    one = _zeros_template(sac).actor_params
    template = jax.tree.map(lambda x: np.zeros((n, *x.shape), x.dtype), one)
    expected = {f"adversaries/actor_params/{k}": v for k, v in ckpt.tree_shapes(template).items()}
    saved = {k: v for k, v in meta.get("shapes", {}).items() if k in expected}
    for k, v in expected.items():
        if k not in saved or list(saved[k]) != list(v):
            raise ValueError(
                f"the adversary policies in {d / 'checkpoint.msgpack'} do not match the run's "
                f"config: leaf {k!r} is {saved.get(k)} in the checkpoint, the config implies {v}"
            )
    try:
        raw = state["adversaries"]["actor_params"]
        stacked = flax.serialization.from_state_dict(template, raw)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(
            f"corrupt checkpoint {d / 'checkpoint.msgpack'}: no adversary actor parameters "
            f"({type(e).__name__}: {e})"
        ) from None
    got = ckpt.tree_shapes(stacked)
    if got != ckpt.tree_shapes(template):
        raise ValueError(f"corrupt checkpoint {d / 'checkpoint.msgpack'}: adversary leaf shapes")
    label = config.stage2.method.upper()
    actor = LearnedActor(acfg, env.adversary_obs_dim, "adversaries", f"{label} adversaries")
    policies = [
        jax.device_put(jax.tree.map(lambda x, i=i: np.asarray(x[i]), stacked)) for i in range(n)
    ]
    return actor, policies


def load_adversary_policies(run_dir: str | Path, params: CatMouseParams) -> list[Policy]:
    """One Policy per learned adversary policy of a finished Stage II run (policy 0, 1, ...).

    Each Policy drives all K adversary slots with the same deterministic actor, vmapped over
    the slots: observation (K, 12 + 6 (K - 1)) -> normalised thrust (K, 3). See
    :func:`load_adversary_actors` for the checks and errors.
    """
    actor, plist = load_adversary_actors(run_dir, params)
    out = []
    for i, p in enumerate(plist):
        out.append(actor._replace(name=f"{actor.name.split()[0]} adversary {i}").policy(p))
    return out


def describe_run(run_dir: str | Path) -> dict:
    """Small JSON-able description of a run directory: stage, method, env steps, config preset."""
    d = _run_dir(run_dir)
    meta = _finished_evader_meta(d)
    config = read_run_config(d)
    stage = EVADER_KINDS[meta["kind"]]
    return {
        "dir": str(d),
        "stage": stage,
        "method": _method_label(config, stage),
        "env_steps": int(meta.get("step", 0)),
        "preset": config.preset,
        "seed": config.run.seed,
    }
