"""The ONNX policy format that darl writes and reads, without onnxruntime or JAX: the ``darl.*``
metadata keys and values, a darl model's input and output names, a generic model's layout
(:class:`GenericLayout`, its sidecar ``FILE.onnx.json`` and the rules it is read by), and the
import of the ``[export]`` extra (:func:`import_extra`, :class:`MissingExtraError`).

The reader (:class:`darl.evaluate.onnx_policy.OnnxActor`, whose module docstring describes
generic models and their sidecar) and the exporter (:mod:`darl.export`) both import these.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

FORMAT = "darl-policy-onnx/1"
"""Value of the :data:`KEY_FORMAT` metadata entry of every model darl writes."""
PREFIX = "darl."
"""Every darl metadata key starts with this."""
KEY_FORMAT = "darl.format"
KEY_ROLE = "darl.role"  # "evader" | "adversary"
KEY_OBS_DIM = "darl.obs_dim"
KEY_HISTOGRAM_BINS = "darl.histogram_bins"
KEY_HISTOGRAM_STACK = "darl.histogram_stack"  # removed option: read only to refuse k > 1
ROLES = ("evader", "adversary")

INPUT = "obs"
"""The model's input: float32 observations, shape (batch, obs_dim)."""
OUTPUTS = ("action", "log_std", "mean")
"""The model's outputs, each float32 (batch, 3): the mean action ``tanh(mu)`` in [-1, 1]
(normalised thrust), the pre-squash log standard deviation and the pre-squash mean ``mu``."""
ACT_DIM = 3

SIDECAR_SUFFIX = ".json"
"""A generic model's layout sidecar is the model's file name plus this: ``FILE.onnx.json``."""
SIDECAR_KEYS = ("histogram_bins", "obs_dim", "squash", "input", "output")
"""The keys a sidecar may state (:mod:`darl.evaluate.onnx_policy`, "Generic models")."""
SQUASHES = ("none", "tanh")
"""``squash`` values: the output is the action (clipped to [-1, 1] by the world), or its tanh
is."""

_DTYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(float16)": np.float16}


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


def sidecar_path(path: str | os.PathLike) -> Path:
    """The layout sidecar of the model ``path``: ``FILE.onnx`` → ``FILE.onnx.json``."""
    p = Path(path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


@dataclasses.dataclass(frozen=True)
class GenericLayout:
    """How a model without darl metadata is read (:mod:`darl.evaluate.onnx_policy`, "Generic
    models").

    Attributes:
        obs_dim: its input width D = 6 + ``histogram_bins``².
        histogram_bins: m, the histogram it takes is m × m.
        squash: ``"none"`` (its output is the action) or ``"tanh"``.
        input, output: the tensors read.
        batch: the fixed batch size of the input, None when dynamic.
        stated: the sidecar's keys (the rest was inferred); ``sidecar``: its path or None.
    """

    obs_dim: int
    histogram_bins: int
    squash: str
    input: str
    output: str
    batch: int | None
    stated: tuple[str, ...] = ()
    sidecar: Path | None = None


def _no_stack(value: str, what: str) -> None:
    """``histogram_stack`` k > 1 (stacked histograms) was removed; k = 1 reads as unsaid."""
    if value != "1":
        from darl.runfmt.sections import RETIRED_KEYS

        c = RETIRED_KEYS[("env", "histogram_stack")][1]
        raise ValueError(
            f"{what} states histogram_stack={value}: stacked histograms have since been removed "
            f"(the evader sees one histogram, 6 + m² values); the last commit that has them is "
            f"{c}: evaluate the model there (git checkout {c})"
        )


def _square_root(n: int) -> int | None:
    if n < 1:
        return None
    r = math.isqrt(n)
    return r if r * r == n else None
