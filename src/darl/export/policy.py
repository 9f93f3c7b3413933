"""``export_policy``: one trained policy of a run directory as a checked ONNX model.

``darl export RUN_DIR [--policy evader|k] --out FILE.onnx``. The model takes float32
observations (batch, D) and returns ``action`` (the mean action ``tanh(mu)``, normalised thrust
in [-1, 1]^3; the env multiplies by ``max_thrust``, 0.15 N), ``log_std`` and ``mean``
(pre-squash; :mod:`darl.export.graph`); its ``metadata_props`` state the observation layout,
the action limits, the network and the run (:mod:`darl.export.metadata`).

Policies: ``evader`` (the default) is the final evader of a finished Stage I or Stage II run;
``k`` (an integer) is learned adversary policy k of a finished Stage II run (one adversary's
observation, 12 + 6 (K - 1) values, in; its action out; every slot plays the same network).

Before the file is put in place it is loaded in onnxruntime and compared with the JAX actor on
random observations (:data:`CHECK_OBSERVATIONS`); a difference above the tolerance
(:func:`tolerance`) is an error and no file is written.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from darl.evaluate import loaders
from darl.evaluate.onnx_policy import OnnxActor
from darl.export.graph import actor_model
from darl.export.metadata import (
    adversary_layout,
    config_sha256,
    evader_layout,
    layout_text,
    metadata,
)

CHECK_OBSERVATIONS = 64
"""Random observations (uniform in [-1, 1] per value) the written model is checked on."""


def tolerance(matmul_dtype: str) -> float:
    """Largest accepted |ONNX - JAX| of ``action``, ``log_std`` and ``mean``, relative to
    ``max(1, max |mean|)`` (the sums of a wide layer with large outputs round at that scale):
    1e-5 for float32 networks (measured <= 1e-6, also at 512 x 512), 1e-4 for bfloat16 ones
    (measured <= 1e-5: the trained network rounds its hidden inputs to ~16 bits;
    :mod:`darl.export.graph`)."""
    return 1e-5 if matmul_dtype == "float32" else 1e-4


def jax_outputs(config, obs_dim: int, actor_params: Any, obs) -> dict[str, np.ndarray]:
    """The JAX actor's ``action`` (= ``sac.act(..., deterministic=True)``), ``log_std`` and
    ``mean`` for observations ``(..., obs_dim)``, as the trained networks compute them."""
    import jax.numpy as jnp

    from darl.agents.sac import make_sac

    sac = make_sac(config, obs_dim, 3)
    mean, log_std = sac.actor.apply(sac.acting_params(actor_params), jnp.asarray(obs, jnp.float32))
    return {
        "action": np.asarray(jnp.tanh(mean)),
        "log_std": np.asarray(log_std),
        "mean": np.asarray(mean),
    }


def parse_policy(policy: str | int) -> str | int:
    """``"evader"`` or an adversary policy index >= 0; ValueError naming the allowed values."""
    if isinstance(policy, int) and not isinstance(policy, bool) and policy >= 0:
        return policy
    text = str(policy).strip()
    if text == "evader":
        return text
    if text.isdigit():
        return int(text)
    raise ValueError(
        f"--policy must be 'evader' (the run's evader) or an integer k >= 0 (learned "
        f"adversary policy k of a Stage II run), got {policy!r}"
    )


def _out_path(out: str | os.PathLike) -> Path:
    path = Path(out).expanduser()
    if path.suffix.lower() != ".onnx":
        raise ValueError(f"--out must name a .onnx file, got {str(out)!r}")
    if path.is_dir():
        raise ValueError(f"--out {str(out)!r} is a directory; name a .onnx file")
    return path


def _load(d: Path, config, policy: str | int):
    """``(role, label, world, segments, actor structure, actor params)`` of ``policy``."""
    stage = loaders.run_kind(d)
    test = config.stage2_test_env()
    if policy == "evader":
        world = config.stage1_env() if stage == "stage1" else config.stage2_env()
        params = test.replace(histogram_bins=world.histogram_bins)
        actor, p = loaders.load_evader_actor(d, params, "mean")
        return "evader", "evader", world, evader_layout(world), actor, p
    actor, plist = loaders.load_adversary_actors(d, test)
    n = len(plist)
    if policy >= n:
        raise ValueError(
            f"--policy {policy}: run {d} has {n} learned adversary "
            f"polic{'y' if n == 1 else 'ies'}; allowed: evader or an integer in [0, {n - 1}]"
        )
    world = config.stage2_env()
    return "adversary", f"adversary {policy}", world, adversary_layout(world), actor, plist[policy]


def export_policy(run_dir: str | os.PathLike, out: str | os.PathLike, policy="evader") -> dict:
    """Write ``policy`` (``"evader"`` or adversary index k) of the finished run ``run_dir`` to
    the ONNX file ``out`` (module docstring) and return a JSON-able summary: ``out``,
    ``role``, ``policy``, ``obs_dim``, ``obs_layout``, ``config_sha256``,
    ``check`` (ONNX vs JAX on the check observations: ``observations``, ``max_abs_diff``,
    ``scale``, ``tolerance``; :func:`tolerance`) and ``metadata``.

    Raises ``FileNotFoundError`` for a missing run directory, checkpoint or ``config.json``;
    ``ValueError`` for a run without the policy (an unfinished run, adversaries of a Stage I
    run, an index out of range), a bad ``out`` or a failed check;
    :class:`~darl.evaluate.onnx_policy.MissingExtraError` without onnx / onnxruntime.
    """
    from darl.evaluate.onnx_format import import_extra

    import_extra("onnx")  # fail before any loading
    import_extra("onnxruntime")
    policy = parse_policy(policy)
    path = _out_path(out)
    d = Path(run_dir).expanduser()
    config = loaders.read_run_config(d)
    role, label, world, segments, actor, params = _load(d, config, policy)
    sha = config_sha256(d)
    meta = metadata(
        role=role,
        policy=label,
        world=world,
        segments=segments,
        sac_config=actor.config,
        run=loaders.describe_run(d),
        config_sha=sha,
        config_json=(d / "config.json").read_text(),
    )
    doc = f"darl {label} of run {d}: {layout_text(segments)}"
    model = actor_model(actor.config, actor.obs_dim, params, meta, doc)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(model.SerializeToString())
        check = _check(OnnxActor(tmp), actor, params)
        if not check["max_abs_diff"] <= check["tolerance"] * check["scale"]:
            raise ValueError(
                f"the exported {label} differs from the JAX actor by {check['max_abs_diff']:.3g}"
                f" (> {check['tolerance']:g} x {check['scale']:.3g}) on random observations; "
                "not written"
            )
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return {
        "out": str(path),
        "role": role,
        "policy": label,
        "obs_dim": actor.obs_dim,
        "obs_layout": meta["darl.obs_layout"],
        "config_sha256": sha,
        "check": check,
        "metadata": meta,
    }


def _check(onnx_actor: OnnxActor, actor, params) -> dict:
    """max |ONNX - JAX| of ``action``, ``log_std`` and ``mean`` on :data:`CHECK_OBSERVATIONS`
    random observations, with the scale and tolerance it is held to (:func:`tolerance`)."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1.0, 1.0, (CHECK_OBSERVATIONS, actor.obs_dim)).astype(np.float32)
    got = onnx_actor.run(obs)
    want = jax_outputs(actor.config, actor.obs_dim, params, obs)
    diff = max(float(np.max(np.abs(got[k] - want[k]))) for k in want)
    return {
        "observations": CHECK_OBSERVATIONS,
        "max_abs_diff": diff,
        "scale": max(1.0, float(np.max(np.abs(want["mean"])))),
        "tolerance": tolerance(actor.config.matmul_dtype),
    }
