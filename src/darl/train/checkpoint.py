"""Atomic, pickle-free checkpoints of a training state pytree.

Format (one checkpoint = two files in a run directory):

* ``<name>.msgpack``: ``flax.serialization.to_bytes`` of the state pytree (msgpack of its
  state dict: arrays as raw bytes with dtype and shape; never pickle);
* ``<name>.json``: the metadata sidecar: ``format`` version, ``kind`` (e.g. ``"stage1"``),
  ``method``, ``step`` (env steps), the resolved ``config``, package ``versions``, the
  ``shapes`` of every leaf (``"path/to/leaf": [dtype, [dims]]``), and the ``sha256`` and
  ``bytes`` of the msgpack file.

Writing is atomic and keeps the last good checkpoint: each file is written to a temporary
file in the same directory, flushed and ``fsync``-ed, then moved over the old one with
``os.replace`` (msgpack first, then the sidecar, whose hash must match the data); the previous
pair is kept as ``<name>.prev.*``. A crash at any point leaves a loadable checkpoint
(:func:`load_checkpoint` falls back to ``.prev`` when the newest pair is inconsistent).

Loading validates before deserialising: missing files raise ``FileNotFoundError``; a corrupt
file (hash or size mismatch, undecodable data), another ``kind`` / ``method``, or leaf shapes
that differ from the template raise ``ValueError`` naming the mismatch.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import platform
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

FORMAT_VERSION = 1
RETIRED_LEAVES = ("env_state/obstacle_vel", "env_state/hists")
"""State fields of removed options (:data:`darl.train.sections.RETIRED_KEYS`), left out when a
checkpoint written before their removal is loaded: the Stage I obstacle velocities of
``env1.obstacle_speed`` (all 0 at its off value; a run with drifting obstacles has a config
that no longer loads) and the histogram stack of ``env.histogram_stack`` (``None`` at 1)."""
_PACKAGES = ("darl", "jax", "jaxlib", "flax", "optax", "numpy", "tensorboardX")


def package_versions() -> dict[str, str]:
    """Versions of the packages that define the numerics, plus Python and the JAX backend."""
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    try:
        out["jax_backend"] = jax.default_backend()
    except RuntimeError:
        out["jax_backend"] = "unknown"
    return out


def tree_shapes(tree: Any) -> dict[str, list]:
    """``{"a/b/c": [dtype, [dims]]}`` of every array leaf of a pytree (via its state dict)."""
    sd = flax.serialization.to_state_dict(tree)
    out: dict[str, list] = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for k in sorted(node, key=str):
                walk(node[k], f"{prefix}/{k}" if prefix else str(k))
        elif node is None:
            return
        else:
            a = np.asarray(node)
            out[prefix] = [str(a.dtype), list(a.shape)]

    walk(sd, "")
    return out


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:  # make the rename durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def paths(directory: str | Path, name: str = "checkpoint") -> tuple[Path, Path]:
    """``(<dir>/<name>.msgpack, <dir>/<name>.json)``."""
    d = Path(directory)
    return d / f"{name}.msgpack", d / f"{name}.json"


def exists(directory: str | Path, name: str = "checkpoint") -> bool:
    data, meta = paths(directory, name)
    return data.is_file() and meta.is_file()


def save_checkpoint(
    directory: str | Path,
    state: Any,
    *,
    kind: str,
    step: int,
    config: dict | None = None,
    method: str | None = None,
    extra: dict | None = None,
    name: str = "checkpoint",
) -> Path:
    """Serialise ``state`` (any pytree of arrays) atomically; returns the msgpack path.

    ``kind`` / ``method`` are checked on load; ``step`` is the env step count; ``config`` the
    resolved run config (JSON-able); ``extra`` any JSON-able additions (e.g. counters).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = jax.device_get(state)
    data = flax.serialization.to_bytes(state)
    meta = {
        "format": FORMAT_VERSION,
        "kind": kind,
        "method": method,
        "step": int(step),
        "config": config,
        "versions": package_versions(),
        "shapes": tree_shapes(state),
        "sha256": hashlib.sha256(data).hexdigest(),
        "bytes": len(data),
        "extra": extra or {},
    }
    data_path, meta_path = paths(d, name)
    prev_data, prev_meta = paths(d, f"{name}.prev")
    if exists(d, name) and _consistent(data_path, meta_path):
        os.replace(data_path, prev_data)
        os.replace(meta_path, prev_meta)
    _write_atomic(data_path, data)
    _write_atomic(meta_path, json.dumps(meta, indent=1, sort_keys=True).encode())
    return data_path


def _consistent(data_path: Path, meta_path: Path) -> bool:
    try:
        meta = json.loads(meta_path.read_text())
        data = data_path.read_bytes()
        return hashlib.sha256(data).hexdigest() == meta.get("sha256")
    except (OSError, ValueError):
        return False


def read_metadata(directory: str | Path, name: str = "checkpoint") -> dict:
    """The sidecar of a checkpoint (``FileNotFoundError`` / ``ValueError`` when missing or
    unreadable)."""
    _, meta_path = paths(directory, name)
    if not meta_path.is_file():
        raise FileNotFoundError(f"no checkpoint metadata at {meta_path}")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"corrupt checkpoint metadata {meta_path}: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION:
        raise ValueError(
            f"checkpoint metadata {meta_path} has format {meta.get('format')!r}, "
            f"expected {FORMAT_VERSION}"
        )
    return meta


def _shape_mismatch(saved: dict, expected: dict) -> str | None:
    missing = sorted(set(expected) - set(saved))
    unexpected = sorted(set(saved) - set(expected))
    if missing or unexpected:
        return f"leaves missing from the checkpoint {missing[:5]}, unexpected {unexpected[:5]}"
    for k in sorted(expected):
        if list(saved[k]) != list(expected[k]):
            return f"leaf {k!r}: checkpoint has {saved[k]}, expected {expected[k]}"
    return None


def load_checkpoint(
    directory: str | Path,
    template: Any,
    *,
    kind: str | None = None,
    method: str | None = None,
    name: str = "checkpoint",
) -> tuple[Any, dict]:
    """Restore a state with the structure, shapes and dtypes of ``template``.

    Returns ``(state, metadata)``. Tries ``<name>`` then ``<name>.prev`` if the newest pair is
    corrupt (a crash between the two atomic writes). Raises ``FileNotFoundError`` if no
    checkpoint exists, ``ValueError`` naming the mismatch for another kind, method or shape,
    or for corrupt data.
    """
    d = Path(directory)
    if not d.exists():
        raise FileNotFoundError(f"checkpoint directory not found: {d}")
    errors = []
    for candidate in (name, f"{name}.prev"):
        if not exists(d, candidate):
            errors.append(f"{candidate}: missing")
            continue
        try:
            return _load_one(d, candidate, template, kind, method)
        except _CorruptError as e:
            errors.append(str(e))
    if all(e.endswith("missing") for e in errors):
        raise FileNotFoundError(f"no checkpoint in {d} ({'; '.join(errors)})")
    raise ValueError(f"no usable checkpoint in {d}: {'; '.join(errors)}")


class _CorruptError(Exception):
    pass


def _load_one(d: Path, name: str, template: Any, kind, method):
    data_path, meta_path = paths(d, name)
    try:
        meta = read_metadata(d, name)
    except ValueError as e:
        raise _CorruptError(str(e)) from None
    data = data_path.read_bytes()
    if len(data) != meta.get("bytes") or hashlib.sha256(data).hexdigest() != meta.get("sha256"):
        raise _CorruptError(f"corrupt checkpoint {data_path}: size/sha256 differ from sidecar")
    if kind is not None and meta.get("kind") != kind:
        raise ValueError(
            f"checkpoint {data_path} is a {meta.get('kind')!r} checkpoint, expected {kind!r}"
        )
    if method is not None and meta.get("method") != method:
        raise ValueError(
            f"checkpoint {data_path} was written by method {meta.get('method')!r}, "
            f"but this run uses {method!r}"
        )
    expected = tree_shapes(template)
    saved = {k: v for k, v in meta.get("shapes", {}).items() if k not in RETIRED_LEAVES}
    bad = _shape_mismatch(saved, expected)
    if bad:
        raise ValueError(f"checkpoint {data_path} does not match this run's shapes: {bad}")
    try:
        raw = flax.serialization.msgpack_restore(data)
        for leaf in RETIRED_LEAVES:
            *up, key = leaf.split("/")
            node = raw
            for k in up:
                node = node.get(k) if isinstance(node, dict) else None
            if isinstance(node, dict):
                node.pop(key, None)
        if isinstance(raw, dict):
            fields = flax.serialization.to_state_dict(template)
            # a field added later, off (None) in this run: absent in checkpoints written
            # before it existed
            for field, value in fields.items():
                if field not in raw and getattr(template, field, 0) is None:
                    raw[field] = value
            # a field of a removed option, off (None) when the checkpoint was written
            for field in [k for k, v in raw.items() if v is None and k not in fields]:
                del raw[field]
        state = flax.serialization.from_state_dict(template, raw)
    except Exception as e:  # msgpack/flax raise assorted errors on bad data
        raise _CorruptError(f"corrupt checkpoint {data_path}: {type(e).__name__}: {e}") from None
    got = tree_shapes(state)
    bad = _shape_mismatch(got, expected)
    if bad:
        raise _CorruptError(f"corrupt checkpoint {data_path}: {bad}")
    return state, meta
