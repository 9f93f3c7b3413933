"""An evader exported with ``darl export`` (an ONNX model) played through onnxruntime.

``darl evaluate --evader FILE.onnx`` (and every other user of
:func:`darl.evaluate.players.resolve_evader`) resolves a spec ending in ``.onnx`` to
:func:`load_onnx_evader`: the model runs in onnxruntime, not JAX, so an evaluation checks the
file a user takes away, not the checkpoint it came from.

* **Mean actions only.** The model's first output is the mean action ``tanh(mu(s))``; an ONNX
  evader samples nothing, so it plays like a run directory with ``--evader-actions mean``
  (whatever ``--evader-actions`` says).
* **Inside the compiled rollout.** The rollout calls its policies inside ``jit``, ``vmap``
  (over episodes) and ``lax.scan`` (over steps); the model is called through
  ``jax.pure_callback`` with ``vmap_method="expand_dims"``, so under ``vmap`` the callback
  receives the whole batch, (E, D) for E episodes, and onnxruntime runs once per step for all
  episodes (:attr:`OnnxActor.calls` / :attr:`OnnxActor.rows` count it), not once per episode.
* **Its world.** The model fixes the observation size (6 + m² values for an m × m histogram);
  ``params`` must imply the same size, else a ``ValueError`` names both and the run's
  histogram size (pass ``--preset`` of the run the model was exported from).

This module needs onnxruntime only (the ``[export]`` extra; a missing one raises
:class:`MissingExtraError` naming it). The metadata keys darl writes are defined here, with
the reader, and the exporter (:mod:`darl.export`) imports them.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.policy import Policy
from darl.world.stage2 import CatMouseParams

FORMAT = "darl-policy-onnx/1"
"""Value of the :data:`KEY_FORMAT` metadata entry of every model darl writes."""
PREFIX = "darl."
"""Every darl metadata key starts with this."""
KEY_FORMAT = "darl.format"
KEY_ROLE = "darl.role"  # "evader" | "adversary"
KEY_OBS_DIM = "darl.obs_dim"
KEY_HISTOGRAM_BINS = "darl.histogram_bins"
KEY_HISTOGRAM_STACK = "darl.histogram_stack"
ROLES = ("evader", "adversary")

INPUT = "obs"
"""The model's input: float32 observations, shape (batch, obs_dim)."""
OUTPUTS = ("action", "log_std", "mean")
"""The model's outputs, each float32 (batch, 3): the mean action ``tanh(mu)`` in [-1, 1]
(normalised thrust), the pre-squash log standard deviation and the pre-squash mean ``mu``."""
ACT_DIM = 3


class MissingExtraError(ImportError, ValueError):
    """onnx / onnxruntime is not installed. A ValueError too, so ``darl`` prints it as one
    line (``darl: error: ...``)."""


def import_extra(name: str):
    """``import name`` (``onnx`` or ``onnxruntime``), or :class:`MissingExtraError` naming the
    ``[export]`` extra."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise MissingExtraError(
            f"{name} is not installed ({e}); ONNX export and ONNX evaders need darl's "
            "[export] extra: pip install -e '.[export]' (onnx, onnxruntime)"
        ) from None


class OnnxActor:
    """A darl ONNX policy model in an onnxruntime session (one CPU thread).

    Attributes:
        path: the model file.
        metadata: its ``metadata_props`` (``darl.*`` keys, strings).
        obs_dim: observation size D the model takes.
        calls / rows: how many times :meth:`__call__` ran and how many observations it
            processed in all (a batched rollout of E episodes and T steps: T calls, E · T rows).
    """

    def __init__(self, path: str | os.PathLike):
        ort = import_extra("onnxruntime")
        self.path = Path(path).expanduser()
        if not self.path.is_file():
            if self.path.exists():
                raise ValueError(f"ONNX model {str(self.path)!r} is not a file")
            raise FileNotFoundError(f"ONNX model {str(self.path)!r} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # onnxruntime raises its own classes for bad files
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"{self.path} is not a readable ONNX model: {first}") from None
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self._check()
        self.obs_dim = int(self.metadata[KEY_OBS_DIM])
        self.role = self.metadata[KEY_ROLE]
        self.calls = 0
        self.rows = 0

    def _check(self) -> None:
        meta = self.metadata
        if meta.get(KEY_FORMAT) != FORMAT:
            found = sorted(k for k in meta if k.startswith(PREFIX))
            raise ValueError(
                f"{self.path} is not a darl policy model: its metadata {KEY_FORMAT!r} is "
                f"{meta.get(KEY_FORMAT)!r}, expected {FORMAT!r} (darl keys found: "
                f"{found or 'none'}); export one with `darl export RUN_DIR --out FILE.onnx`"
            )
        if meta.get(KEY_ROLE) not in ROLES:
            raise ValueError(
                f"{self.path}: metadata {KEY_ROLE!r} must be one of {ROLES}, got "
                f"{meta.get(KEY_ROLE)!r}"
            )
        try:
            dim = int(meta.get(KEY_OBS_DIM, ""))
        except ValueError:
            dim = 0
        inputs = self.session.get_inputs()
        outputs = [o.name for o in self.session.get_outputs()]
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (
            dim < 1
            or len(inputs) != 1
            or inputs[0].name != INPUT
            or len(shape) != 2
            or shape[1] != dim
            or tuple(outputs[: len(OUTPUTS)]) != OUTPUTS
        ):
            raise ValueError(
                f"{self.path}: the graph does not match its darl metadata (expected one input "
                f"{INPUT!r} of shape (batch, {meta.get(KEY_OBS_DIM)}) and outputs {OUTPUTS}; "
                f"got inputs {[(i.name, i.shape) for i in inputs]}, outputs {outputs})"
            )

    def run(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """All outputs for float32 observations ``(..., D)``, each ``(..., 3)``."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"{self.path} takes observations of shape (..., {self.obs_dim}), got {x.shape}"
            )
        flat = np.ascontiguousarray(x.reshape(-1, self.obs_dim))
        out = self.session.run(list(OUTPUTS), {INPUT: flat})
        lead = x.shape[:-1]
        return {
            n: np.asarray(v, np.float32).reshape(*lead, ACT_DIM)
            for n, v in zip(OUTPUTS, out, strict=True)
        }

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The mean action ``tanh(mu(s))``, float32 ``(..., 3)`` in [-1, 1], of ``(..., D)``."""
        x = np.asarray(obs, np.float32)
        self.calls += 1
        self.rows += int(np.prod(x.shape[:-1], dtype=np.int64))
        return self.run(x)["action"]

    def jax_act(self, obs: jax.Array) -> jax.Array:
        """:meth:`__call__` as a JAX function usable inside ``jit`` / ``vmap`` / ``scan``
        (``jax.pure_callback``; a ``vmap`` hands the callback the whole batch)."""
        out = jax.ShapeDtypeStruct((*obs.shape[:-1], ACT_DIM), jnp.float32)
        return jax.pure_callback(self, out, obs.astype(jnp.float32), vmap_method="expand_dims")


def _hint(actor: OnnxActor, params: CatMouseParams) -> str:
    bins = actor.metadata.get(KEY_HISTOGRAM_BINS, "?")
    stack = actor.metadata.get(KEY_HISTOGRAM_STACK, "1")
    return (
        f" (6 + k m² values: the model's run used {stack} stacked {bins} × {bins} "
        f"histogram(s), the world has histogram_stack={params.histogram_stack}, "
        f"histogram_bins={params.histogram_bins}; pass --preset of the run it was exported "
        "from)"
    )


def model_config(path: str | os.PathLike):
    """The :class:`~darl.train.config.TrainConfig` embedded in a darl ONNX model
    (``darl.config_json``), so ``darl evaluate`` plays it in its training run's world."""
    from darl.train.config import config_from_json

    actor = OnnxActor(path)
    raw = actor.metadata.get("darl.config_json")
    if not raw:
        raise ValueError(f"{actor.path}: no darl.config_json in its metadata; pass --preset")
    try:
        return config_from_json(raw)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{actor.path}: corrupt darl.config_json ({e}); pass --preset") from None


def load_onnx_evader(path: str | os.PathLike, params: CatMouseParams) -> Policy:
    """The evader Policy of a darl ONNX evader model, bound to ``params``: the mean action
    ``tanh(mu(s))`` (normalised thrust (3,) in [-1, 1]) of the (6 + m²,) observation, computed
    by onnxruntime; ``env_state`` is ignored.

    Cached per (file, its size and modification time, ``params``), so repeated calls return the
    same Policy and ``jax.jit`` reuses its compiled rollout. Raises ``FileNotFoundError`` for a
    missing file, ``ValueError`` for a file that is not a darl evader model or takes another
    observation size than ``params`` implies, :class:`MissingExtraError` without onnxruntime.
    """
    p = Path(path).expanduser().resolve()
    st = p.stat() if p.is_file() else None
    return _cached_evader(str(p), st and (st.st_size, st.st_mtime_ns), params)


@functools.lru_cache(maxsize=16)
def _cached_evader(path: str, stamp, params: CatMouseParams) -> Policy:
    actor = OnnxActor(path)
    if actor.role != "evader":
        raise ValueError(
            f"{path} is an ONNX {actor.role} policy (metadata {KEY_ROLE}="
            f"{actor.role!r}); --evader needs an evader model (darl export RUN_DIR --policy "
            "evader)"
        )
    if actor.obs_dim != params.evader_obs_dim:
        raise ValueError(
            f"the ONNX evader {path} takes observations of shape ({actor.obs_dim},), but the "
            f"world implies ({params.evader_obs_dim},)" + _hint(actor, params)
        )

    def init(key, env_state):
        return ()

    def act(key, obs, env_state, carry):
        return actor.jax_act(obs), carry

    act.onnx_actor = actor
    return Policy(init, act, f"onnx evader {Path(path).name}")


def onnx_actor(policy: Policy) -> OnnxActor:
    """The :class:`OnnxActor` behind a Policy from :func:`load_onnx_evader` (its call counters,
    metadata); ``ValueError`` for any other Policy."""
    actor = getattr(policy.act, "onnx_actor", None)
    if actor is None:
        raise ValueError(f"policy {policy.name!r} is not an ONNX evader (load_onnx_evader)")
    return actor
