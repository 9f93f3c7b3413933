"""A compressed file of named numeric arrays (the replay buffers of a checkpoint).

Pickle-free and streamed: a file holds, after the 8-byte magic ``DARLARR1`` and a
little-endian ``u32`` leaf count, one record per array

* ``u32`` header length, then a JSON header ``{"path", "dtype", "shape", "shuffle",
  "chunk", "chunks"}``;
* ``chunks`` frames, each a ``u64`` length and a zlib stream of one chunk of ``chunk``
  elements of the array in C order (the last one may be shorter; ``CHUNK_BYTES`` of raw data
  per chunk when written);

and ends with the magic ``DARLEND1``. With ``shuffle`` (every dtype wider than one byte)
a chunk's bytes are stored grouped by byte position (all first bytes of its elements, then
all second bytes, ...), which lets zlib find the runs in the sign/exponent bytes of float
data. The replay histograms are uint8 and mostly zero, so they shrink many times
(:mod:`darl.agents.replay`); an unwritten part of a ring buffer (zeros) costs almost
nothing. Chunks are compressed and decompressed on a few threads (zlib releases the GIL).

Reading is driven by the expected ``{path: (dtype, shape)}``: another set of paths, dtype or
shape, a bad frame or trailing data raise ``ValueError`` naming it. The caller checks the
file's hash first (:mod:`darl.runfmt.checkpoint` keeps it in the sidecar).
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import BinaryIO

import numpy as np

MAGIC = b"DARLARR1"
END = b"DARLEND1"
CHUNK_BYTES = 1 << 23
LEVEL = 1
"""zlib level: on replay buffers 1 compresses about twice as fast as the default 6, to
within 5% of its size (measured on a ``quick`` Stage I buffer)."""
_MAX_HEADER = 1 << 16


def _threads() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def _chunks(a: np.ndarray, step: int) -> list[np.ndarray]:
    flat = a.reshape(-1)
    return [flat[i : i + step] for i in range(0, flat.size, step)] or [flat]


def _ordered(pool: ThreadPoolExecutor, fn, items) -> Iterator:
    """``fn(*item)`` of each item on ``pool``, in order, with a bounded number in flight."""
    window = 2 * _threads()
    pending: deque = deque()
    for item in items:
        pending.append(pool.submit(fn, *item))
        if len(pending) >= window:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def _pack(chunk: np.ndarray, shuffle: bool) -> bytes:
    raw = chunk.view(np.uint8).reshape(-1, chunk.itemsize).T if shuffle else chunk
    return zlib.compress(np.ascontiguousarray(raw).tobytes(), LEVEL)


def write(f: BinaryIO, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` (numeric numpy arrays by path) to the binary file ``f``."""
    for path, a in arrays.items():
        if not isinstance(a, np.ndarray) or a.dtype.hasobject or a.dtype.kind not in "biuf":
            raise ValueError(f"array file: {path!r} is not a numeric array")
    f.write(MAGIC + struct.pack("<I", len(arrays)))
    with ThreadPoolExecutor(_threads()) as pool:
        for path, a in arrays.items():
            a = np.ascontiguousarray(a)
            shuffle = a.itemsize > 1
            step = max(1, CHUNK_BYTES // a.itemsize)
            parts = _chunks(a, step)
            head = {
                "path": path,
                "dtype": str(a.dtype),
                "shape": list(a.shape),
                "shuffle": shuffle,
                "chunk": step,
                "chunks": len(parts),
            }
            hb = json.dumps(head).encode()
            f.write(struct.pack("<I", len(hb)) + hb)
            for packed in _ordered(pool, _pack, ((c, shuffle) for c in parts)):
                f.write(struct.pack("<Q", len(packed)) + packed)
    f.write(END)


def _exact(f: BinaryIO, n: int, what: str) -> bytes:
    b = f.read(n)
    if len(b) != n:
        raise ValueError(f"array file ends inside {what}")
    return b


def _frames(f: BinaryIO, n: int, size: int, path: str) -> Iterator[bytes]:
    for i in range(n):
        (clen,) = struct.unpack("<Q", _exact(f, 8, f"{path!r} frame {i}"))
        if clen > size + (size >> 3) + 1024:
            raise ValueError(f"array file: {path!r} frame {i} has an impossible length {clen}")
        yield _exact(f, clen, f"{path!r} frame {i}")


def _unpack(packed: bytes, n_elems: int, dtype: np.dtype, shuffle: bool, where: str):
    try:
        d = zlib.decompressobj()
        raw = d.decompress(packed, n_elems * dtype.itemsize + 1)
        ended = d.eof and not d.unused_data
    except zlib.error as e:
        raise ValueError(f"array file: {where} does not decompress: {e}") from None
    if not ended or len(raw) != n_elems * dtype.itemsize:
        raise ValueError(
            f"array file: {where} does not hold exactly {n_elems * dtype.itemsize} bytes"
        )
    b = np.frombuffer(raw, np.uint8)
    if shuffle:
        b = b.reshape(dtype.itemsize, n_elems).T
    return np.ascontiguousarray(b).view(dtype).reshape(-1)


def read(f: BinaryIO, expected: dict[str, tuple[np.dtype, tuple[int, ...]]]) -> dict:
    """The arrays of the file ``f``, which must be exactly ``expected`` (path: dtype, shape)."""
    if _exact(f, 8, "the magic") != MAGIC:
        raise ValueError("not a darl array file (bad magic)")
    (n,) = struct.unpack("<I", _exact(f, 4, "the leaf count"))
    if n != len(expected):
        raise ValueError(f"array file holds {n} arrays, expected {len(expected)}")
    out: dict[str, np.ndarray] = {}
    with ThreadPoolExecutor(_threads()) as pool:
        for _ in range(n):
            (hlen,) = struct.unpack("<I", _exact(f, 4, "a header length"))
            if hlen > _MAX_HEADER:
                raise ValueError(f"array file: header of {hlen} bytes")
            try:
                head = json.loads(_exact(f, hlen, "a header"))
                path, shuffle, n_chunks = head["path"], bool(head["shuffle"]), int(head["chunks"])
                step = int(head["chunk"])
                saved = (str(head["dtype"]), [int(d) for d in head["shape"]])
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"array file: bad header ({type(e).__name__}: {e})") from None
            if path not in expected or path in out:
                raise ValueError(f"array file: unexpected array {path!r}")
            dtype, shape = np.dtype(expected[path][0]), tuple(expected[path][1])
            if saved != (str(dtype), list(shape)):
                raise ValueError(
                    f"array file: {path!r} is {list(saved)}, expected {[str(dtype), list(shape)]}"
                )
            a = np.empty(shape, dtype)
            parts = _chunks(a, step) if step >= 1 else []
            if n_chunks != len(parts):
                raise ValueError(
                    f"array file: {path!r} has {n_chunks} chunks of {step}, expected {len(parts)}"
                )
            frames = _frames(f, n_chunks, step * dtype.itemsize, path)
            items = (
                (fr, p.size, dtype, shuffle, f"{path!r} chunk {i}")
                for i, (fr, p) in enumerate(zip(frames, parts, strict=True))
            )
            for p, got in zip(parts, _ordered(pool, _unpack, items), strict=True):
                p[...] = got
            out[path] = a
    if f.read(len(END) + 1) != END:
        raise ValueError("array file: missing end marker or trailing data")
    return out
