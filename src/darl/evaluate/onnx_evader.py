"""An ONNX evader model as an evaluation's evader: checked against the evaluation's world and
bound to a :class:`~darl.agents.policy.Policy` (cached), plus the run config a darl model
carries.

``darl evaluate --evader FILE.onnx`` (through :func:`darl.evaluate.players.resolve_evader`)
lands here. The model itself (darl metadata, generic layouts and sidecars, the onnxruntime
session and its JAX callback) is :class:`darl.evaluate.onnx_policy.OnnxActor`; its module
docstring describes both kinds of model.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

from darl.agents.policy import Policy
from darl.evaluate.onnx_format import KEY_HISTOGRAM_BINS, KEY_ROLE, sidecar_path
from darl.evaluate.onnx_policy import OnnxActor
from darl.world.stage2 import CatMouseParams


def _hint(actor: OnnxActor, params: CatMouseParams) -> str:
    bins = actor.metadata.get(KEY_HISTOGRAM_BINS, "?")
    return (
        f" (6 + m² values: the model's run used a {bins} × {bins} histogram, the world has "
        f"histogram_bins={params.histogram_bins}; pass --preset of the run it was exported "
        "from)"
    )


def _presets_with(bins: int) -> list[str]:
    """The packaged presets whose test world has a ``bins`` × ``bins`` histogram, the first of
    each distinct world only (``paper-nstep`` plays in ``paper``'s world: ``paper`` is named)."""
    from darl.runfmt.config import load_config
    from darl.runfmt.sections import PRESETS

    out, seen = [], []
    for name in PRESETS:
        try:
            world = load_config(name).stage2_test_env()
        except Exception:  # a preset that does not load names nothing
            continue
        if world.histogram_bins == bins and world not in seen:
            out.append(name)
            seen.append(world)
    return out


def _generic_mismatch(actor: OnnxActor, params: CatMouseParams) -> str | None:
    """The error text when the generic model's layout does not fit ``params``, else None."""
    lay, m = actor.layout, params.histogram_bins
    if (lay.obs_dim, lay.histogram_bins) == (params.evader_obs_dim, m):
        return None
    names = _presets_with(lay.histogram_bins)
    wanted = f"one {lay.histogram_bins} × {lay.histogram_bins} histogram"
    if names:
        has = "its world has" if len(names) == 1 else "their worlds have"
        fix = "pass " + " or ".join(f"--preset {n}" for n in names) + f" ({has} {wanted})"
    else:
        fix = f"pass --preset P --set env.histogram_bins={lay.histogram_bins}"
    stated = "histogram_bins" in lay.stated
    how = "stated in its sidecar" if stated else "inferred from its input width"
    return (
        f"the ONNX evader {actor.path} expects {lay.obs_dim} inputs = 6 + {lay.histogram_bins}² "
        f"({wanted}, {how}), but the world of this evaluation gives {params.evader_obs_dim} = "
        f"6 + {m}² (histogram_bins={m}); {fix}, or retrain the model in a {m} × {m} world"
    )


def model_config(path: str | os.PathLike):
    """The :class:`~darl.runfmt.config.TrainConfig` embedded in a darl ONNX model
    (``darl.config_json``), so ``darl evaluate`` plays it in its training run's world; None for
    a generic model (no darl metadata: it carries no world, the caller picks one)."""
    from darl.runfmt.config import config_from_json
    from darl.runfmt.sections import RetiredOptionError

    actor = OnnxActor(path)
    if actor.generic:
        return None
    raw = actor.metadata.get("darl.config_json")
    if not raw:
        raise ValueError(f"{actor.path}: no darl.config_json in its metadata; pass --preset")
    try:
        return config_from_json(raw)
    except RetiredOptionError as e:
        raise ValueError(e.for_run(f"{actor.path} (darl.config_json)")) from None
    except (ValueError, TypeError) as e:
        raise ValueError(f"{actor.path}: corrupt darl.config_json ({e}); pass --preset") from None


def _stamp(p: Path):
    st = p.stat() if p.is_file() else None
    return st and (st.st_size, st.st_mtime_ns)


def load_onnx_evader(path: str | os.PathLike, params: CatMouseParams) -> Policy:
    """The evader Policy of an ONNX evader model, bound to ``params``: a darl model's mean
    action ``tanh(mu(s))`` or a generic model's output (module docstring), normalised thrust
    (3,), of the (6 + m²,) observation, computed by onnxruntime; ``env_state`` is ignored.

    Cached per (file and its sidecar, their sizes and modification times, ``params``), so
    repeated calls return the same Policy and ``jax.jit`` reuses its compiled rollout. Raises
    ``FileNotFoundError`` for a missing file, ``ValueError`` for a file that is not an evader
    model, has an unusable layout or takes another observation size than ``params`` implies,
    :class:`MissingExtraError` without onnxruntime.
    """
    p = Path(path).expanduser().resolve()
    return _cached_evader(str(p), _stamp(p), _stamp(sidecar_path(p)), params)


@functools.lru_cache(maxsize=16)
def _cached_evader(path: str, stamp, sidecar_stamp, params: CatMouseParams) -> Policy:
    actor = OnnxActor(path)
    if actor.role != "evader":
        raise ValueError(
            f"{path} is an ONNX {actor.role} policy (metadata {KEY_ROLE}="
            f"{actor.role!r}); --evader needs an evader model (darl export RUN_DIR --policy "
            "evader)"
        )
    if actor.generic:
        mismatch = _generic_mismatch(actor, params)
        if mismatch:
            raise ValueError(mismatch)
    elif actor.obs_dim != params.evader_obs_dim:
        raise ValueError(
            f"the ONNX evader {path} takes observations of shape ({actor.obs_dim},), but the "
            f"world implies ({params.evader_obs_dim},)" + _hint(actor, params)
        )

    def init(key, env_state):
        return ()

    def act(key, obs, env_state, carry):
        return actor.jax_act(obs), carry

    act.onnx_actor = actor
    kind = "generic onnx evader" if actor.generic else "onnx evader"
    return Policy(init, act, f"{kind} {Path(path).name}")


def onnx_actor(policy: Policy) -> OnnxActor:
    """The :class:`OnnxActor` behind a Policy from :func:`load_onnx_evader` (its call counters,
    metadata); ``ValueError`` for any other Policy."""
    actor = getattr(policy.act, "onnx_actor", None)
    if actor is None:
        raise ValueError(f"policy {policy.name!r} is not an ONNX evader (load_onnx_evader)")
    return actor
