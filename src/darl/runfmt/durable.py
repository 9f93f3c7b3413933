"""Durable file operations of the checkpoints (:mod:`darl.runfmt.checkpoint`).

Every file is written to a temporary ``.<name>.tmp-<pid>`` beside it, flushed, ``fsync``-ed
and moved over the old file with ``os.replace``, then the directory is ``fsync``-ed, so a
kill leaves either the old file or the new one, never a part. :func:`keep_copy` makes one
file another's (a hard link where the file system has them, else a copy), also atomically.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def fsync_dir(directory: Path) -> None:
    """Make the renames in ``directory`` durable (where the platform allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


class HashingFile:
    """A binary file that hashes (sha256) and counts what is written to it."""

    def __init__(self, f):
        self.f, self.sha, self.bytes = f, hashlib.sha256(), 0

    def write(self, b: bytes) -> None:
        self.f.write(b)
        self.sha.update(b)
        self.bytes += len(b)


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextmanager
def atomic_open(path: Path) -> Iterator[HashingFile]:
    """A :class:`HashingFile` that replaces ``path`` atomically when the block ends without
    an error (else ``path`` is left as it was)."""
    tmp = _tmp(path)
    try:
        with open(tmp, "wb") as f:
            out = HashingFile(f)
            yield out
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_dir(path.parent)


def write_atomic(path: Path, data: bytes) -> None:
    """``path`` holds ``data``, atomically."""
    with atomic_open(path) as f:
        f.write(data)


def keep_copy(src: Path, dst: Path) -> None:
    """``dst`` becomes the file ``src`` (a hard link, or a copy), atomically."""
    tmp = _tmp(dst)
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def remove_temporaries(directory: Path, prefix: str) -> None:
    """Delete the temporary files of the files ``<prefix>*`` in ``directory`` that a killed
    writer left behind (one process writes a run directory)."""
    for p in directory.glob(f".{prefix}*.tmp-*"):
        p.unlink(missing_ok=True)


def file_sha256(path: Path) -> tuple[str, int]:
    """``(sha256 hex digest, size in bytes)`` of a file, read in blocks."""
    h, n = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while block := f.read(1 << 22):
            h.update(block)
            n += len(block)
    return h.hexdigest(), n
