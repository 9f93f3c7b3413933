"""Crash-safe output files, and tolerant reading of JSON / JSONL outputs."""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a unique temporary file beside it, fsync,
    then rename: a reader never sees a half-written file, and a failed write leaves no
    temporary behind. Parent directories are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_json(path: str | os.PathLike) -> Any | None:
    """The JSON value in ``path``, or ``None`` when the file is missing, unreadable or not
    valid JSON (a job output that is not there yet)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The rows of a JSON-lines file (e.g. ``metrics.jsonl``); lines that are not valid JSON
    (a row cut off by a crash) are skipped; ``[]`` when the file is missing or unreadable."""
    rows = []
    try:
        for line in Path(path).read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    except OSError:
        pass
    return rows
