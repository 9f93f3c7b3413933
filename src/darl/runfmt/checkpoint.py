"""Atomic, pickle-free checkpoints of a training state pytree.

Format (one checkpoint = two or three files in a run directory):

* ``<name>.msgpack``: ``flax.serialization.to_bytes`` of the state pytree (msgpack of its
  state dict: arrays as raw bytes with dtype and shape; never pickle), without the fields
  saved in ``<name>.buffers``;
* ``<name>.buffers`` (only when ``save_checkpoint(buffers=...)`` names state fields: the
  replay buffers): those fields' arrays, zlib-compressed (:mod:`darl.runfmt.arrayfile`);
* ``<name>.json``: the metadata sidecar: ``format`` version, ``kind`` (e.g. ``"stage1"``),
  ``method``, ``step`` (env steps), the resolved ``config``, package ``versions``, the
  ``shapes`` of every leaf of the msgpack (``"path/to/leaf": [dtype, [dims]]``), the
  ``sha256`` and ``bytes`` of the msgpack file and, with buffers, ``buffers``: their
  ``fields``, ``shapes``, ``sha256`` and ``bytes``.

Writing is atomic and keeps the last good checkpoint: each file is written to a temporary
file in the same directory, flushed and ``fsync``-ed, then moved over the old one with
``os.replace`` (buffers first, then msgpack, then the sidecar, whose hashes must match the
data). The previous checkpoint is first kept as ``<name>.prev.*`` (hard links, or copies
where the file system has none; its sidecar last), so at every moment one of the two loads:
:func:`load_checkpoint` falls back to ``.prev`` when the newest one is inconsistent. A
finished run deletes its buffer files (:func:`drop_buffers`); a checkpoint whose buffer file
is gone loads without them (``metadata["buffers_restored"]`` is then false).

Loading validates before deserialising: missing files raise ``FileNotFoundError``; a corrupt
file (hash or size mismatch, undecodable data), another ``kind`` / ``method``, or leaf shapes
that differ from the template raise ``ValueError`` naming the mismatch.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from darl.runfmt import arrayfile, durable

FORMAT_VERSION = 1
RETIRED_LEAVES = ("env_state/obstacle_vel", "env_state/hists")
"""State fields of removed options (:data:`darl.runfmt.sections.RETIRED_KEYS`), left out when a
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


def _leaves(tree: Any) -> Iterator[tuple[str, Any]]:
    """``("a/b/c", leaf)`` of every non-``None`` leaf of a pytree's state dict, sorted."""

    def walk(node, prefix):
        if isinstance(node, dict):
            for k in sorted(node, key=str):
                yield from walk(node[k], f"{prefix}/{k}" if prefix else str(k))
        elif node is not None:
            yield prefix, node

    yield from walk(flax.serialization.to_state_dict(tree), "")


def tree_shapes(tree: Any) -> dict[str, list]:
    """``{"a/b/c": [dtype, [dims]]}`` of every array leaf of a pytree (via its state dict);
    a leaf may also be a ``jax.ShapeDtypeStruct``."""
    out: dict[str, list] = {}
    for path, node in _leaves(tree):
        a = node if hasattr(node, "shape") and hasattr(node, "dtype") else np.asarray(node)
        out[path] = [str(np.dtype(a.dtype)), [int(d) for d in a.shape]]
    return out


def paths(directory: str | Path, name: str = "checkpoint") -> tuple[Path, Path]:
    """``(<dir>/<name>.msgpack, <dir>/<name>.json)``."""
    d = Path(directory)
    return d / f"{name}.msgpack", d / f"{name}.json"


def buffers_path(directory: str | Path, name: str = "checkpoint") -> Path:
    """``<dir>/<name>.buffers``: the compressed replay buffers of a checkpoint."""
    return Path(directory) / f"{name}.buffers"


def exists(directory: str | Path, name: str = "checkpoint") -> bool:
    data, meta = paths(directory, name)
    return data.is_file() and meta.is_file()


def drop_buffers(directory: str | Path, name: str = "checkpoint") -> None:
    """Delete the buffer files of checkpoint ``name`` and of its ``.prev`` (a finished run
    needs them no more); the checkpoints themselves stay and load without buffers."""
    for n in (name, f"{name}.prev"):
        buffers_path(directory, n).unlink(missing_ok=True)


def _split(state: Any, fields: Sequence[str]) -> tuple[Any, dict[str, Any]]:
    """``(state without fields (None), {field: value})`` of a dataclass or dict state."""
    fields = tuple(fields)
    if not fields:
        return state, {}
    have = state if isinstance(state, dict) else getattr(state, "__dataclass_fields__", {})
    missing = [f for f in fields if f not in have]
    if missing:
        raise ValueError(f"checkpoint buffers {missing} are not fields of the state")
    if isinstance(state, dict):
        return {k: None if k in fields else v for k, v in state.items()}, {
            f: state[f] for f in fields
        }
    return state.replace(**dict.fromkeys(fields)), {f: getattr(state, f) for f in fields}


def _join(state: Any, values: dict[str, Any]) -> Any:
    if isinstance(state, dict):
        return {**state, **values}
    return state.replace(**values) if values else state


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
    buffers: Sequence[str] = (),
) -> Path:
    """Serialise ``state`` (any pytree of arrays) atomically; returns the msgpack path.

    ``kind`` / ``method`` are checked on load; ``step`` is the env step count; ``config`` the
    resolved run config (JSON-able); ``extra`` any JSON-able additions (e.g. counters);
    ``buffers``: fields of ``state`` (a dataclass or dict) saved compressed in
    ``<name>.buffers`` instead of the msgpack.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    main, bufs = _split(jax.device_get(state), buffers)
    data = flax.serialization.to_bytes(main)
    meta = {
        "format": FORMAT_VERSION,
        "kind": kind,
        "method": method,
        "step": int(step),
        "config": config,
        "versions": package_versions(),
        "shapes": tree_shapes(main),
        "sha256": hashlib.sha256(data).hexdigest(),
        "bytes": len(data),
        "extra": extra or {},
    }
    data_path, meta_path = paths(d, name)
    durable.remove_temporaries(d, name)
    if exists(d, name) and _consistent(d, name):
        _keep_previous(d, name)
    buf_path = buffers_path(d, name)
    if bufs:
        arrays = {p: np.asarray(a) for p, a in _leaves(bufs)}
        with durable.atomic_open(buf_path) as f:
            arrayfile.write(f, arrays)
        meta["buffers"] = {
            "fields": list(buffers),
            "shapes": tree_shapes(bufs),
            "sha256": f.sha.hexdigest(),
            "bytes": f.bytes,
        }
    durable.write_atomic(data_path, data)
    durable.write_atomic(meta_path, json.dumps(meta, indent=1, sort_keys=True).encode())
    if not bufs:
        buf_path.unlink(missing_ok=True)
    return data_path


def _keep_previous(d: Path, name: str) -> None:
    """``<name>.prev.*`` become the files of ``<name>`` (which stay): the ``.prev`` sidecar
    goes first and comes back last, so ``<name>.prev`` never loads as a mix of two."""
    prev = f"{name}.prev"
    (data, meta), (prev_data, prev_meta) = paths(d, name), paths(d, prev)
    prev_meta.unlink(missing_ok=True)
    durable.keep_copy(data, prev_data)
    if buffers_path(d, name).is_file():
        durable.keep_copy(buffers_path(d, name), buffers_path(d, prev))
    else:
        buffers_path(d, prev).unlink(missing_ok=True)
    durable.keep_copy(meta, prev_meta)
    durable.fsync_dir(d)


def _consistent(d: Path, name: str) -> bool:
    """Whether the sidecar of ``name`` matches its msgpack and, when present, its buffers."""
    data_path, meta_path = paths(d, name)
    try:
        meta = json.loads(meta_path.read_text())
        if durable.file_sha256(data_path)[0] != meta.get("sha256"):
            return False
        buf, b = buffers_path(d, name), meta.get("buffers")
        return not b or not buf.is_file() or durable.file_sha256(buf) == (b["sha256"], b["bytes"])
    except (OSError, ValueError, KeyError, TypeError):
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
    buffers: Sequence[str] = (),
) -> tuple[Any, dict]:
    """Restore a state with the structure, shapes and dtypes of ``template``.

    Returns ``(state, metadata)``. Tries ``<name>`` then ``<name>.prev`` if the newest one is
    corrupt (a crash between the atomic writes). ``buffers``: fields of ``template`` (their
    leaves may be ``jax.ShapeDtypeStruct``) that the checkpoint may hold in its buffer file;
    ``metadata["buffers_restored"]`` says whether it did (else the state keeps the template's
    values there: a checkpoint saved without buffers, or one whose run finished). Raises
    ``FileNotFoundError`` if no checkpoint exists, ``ValueError`` naming the mismatch for
    another kind, method or shape, or for corrupt data.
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
            return _load_one(d, candidate, template, kind, method, tuple(buffers))
        except _CorruptError as e:
            errors.append(str(e))
    if all(e.endswith("missing") for e in errors):
        raise FileNotFoundError(f"no checkpoint in {d} ({'; '.join(errors)})")
    raise ValueError(f"no usable checkpoint in {d}: {'; '.join(errors)}")


class _CorruptError(Exception):
    pass


def _load_one(d: Path, name: str, full: Any, kind, method, buffers: tuple[str, ...]):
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
    saved = {k: v for k, v in meta.get("shapes", {}).items() if k not in RETIRED_LEAVES}
    inline = "buffers" not in meta and any(k.startswith(f"{f}/") for k in saved for f in buffers)
    # a checkpoint written before the buffer file existed holds them in the msgpack
    template, buf_template = (full, {}) if inline else _split(full, buffers)
    expected = tree_shapes(template)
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
    restored = _load_buffers(d, name, meta, buf_template) if buffers and not inline else None
    meta["buffers_restored"] = inline or restored is not None
    return _join(state, restored if restored is not None else buf_template), meta


def _load_buffers(d: Path, name: str, meta: dict, template: dict) -> dict | None:
    """The buffer fields of checkpoint ``name`` like ``template``, or ``None`` where it has
    none (saved without them, or deleted when its run finished)."""
    info, path = meta.get("buffers"), buffers_path(d, name)
    if not info or not path.is_file():
        return None
    if sorted(info.get("fields", [])) != sorted(template):
        raise ValueError(
            f"checkpoint {path} holds the buffers {info.get('fields')}, this run has "
            f"{sorted(template)}"
        )
    expected = tree_shapes(template)
    bad = _shape_mismatch(info.get("shapes", {}), expected)
    if bad:
        raise ValueError(f"checkpoint {path} does not match this run's buffer shapes: {bad}")
    if durable.file_sha256(path) != (info.get("sha256"), info.get("bytes")):
        raise _CorruptError(f"corrupt checkpoint {path}: size/sha256 differ from sidecar")
    try:
        with open(path, "rb") as f:
            arrays = arrayfile.read(f, {k: (v[0], v[1]) for k, v in expected.items()})
    except ValueError as e:
        raise _CorruptError(f"corrupt checkpoint {path}: {e}") from None

    def fill(node, prefix):
        if isinstance(node, dict):
            return {k: fill(v, f"{prefix}/{k}" if prefix else str(k)) for k, v in node.items()}
        return None if node is None else arrays[prefix]

    sd = fill(flax.serialization.to_state_dict(template), "")
    return flax.serialization.from_state_dict(template, sd)
