"""Run-directory logging: TensorBoard event files and a JSONL of every logged scalar.

Layout of a run directory ``DIR``:

* ``DIR/tb/``: TensorBoard event files (tensorboardX), one scalar tag per metric;
* ``DIR/metrics.jsonl``: one JSON object per :meth:`RunLogger.log` call,
  ``{"step": env_steps, "time": unix_s, "<tag>": value, ...}`` (append mode, so a resumed run
  continues the same file; rows past the resume step are dropped on :meth:`RunLogger.truncate`);
* ``DIR/config.json``: the resolved configuration; ``DIR/versions.json``: package versions.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from darl.runfmt.checkpoint import package_versions


class RunLogger:
    """Scalars to TensorBoard and JSONL. Non-finite values are written as ``null`` in JSONL."""

    def __init__(self, directory: str | Path, tensorboard: bool = True):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.jsonl_path = self.directory / "metrics.jsonl"
        self._writer = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._writer = SummaryWriter(str(self.directory / "tb"), flush_secs=30)

    def write_config(self, config_json: str) -> None:
        """Save the resolved config and the package versions."""
        (self.directory / "config.json").write_text(config_json)
        (self.directory / "versions.json").write_text(json.dumps(package_versions(), indent=2))

    def truncate(self, step: int) -> None:
        """Drop JSONL rows logged after ``step`` (used on resume from a checkpoint at ``step``)."""
        if not self.jsonl_path.exists():
            return
        keep = []
        for line in self.jsonl_path.read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if row.get("step", 0) <= step:
                keep.append(line)
        self.jsonl_path.write_text("".join(f"{k}\n" for k in keep))

    def log(self, step: int, scalars: dict[str, Any]) -> None:
        """Log scalars at env step ``step`` (values converted with ``float``).

        A non-finite value (an overflowed gradient norm, say) is written to the JSONL as
        ``null`` and left out of the TensorBoard events (tensorboardX would warn on it).
        """
        row: dict[str, Any] = {"step": int(step), "time": time.time()}
        for tag, v in scalars.items():
            x = float(v)
            finite = math.isfinite(x)
            row[tag] = x if finite else None
            if self._writer is not None and finite:
                self._writer.add_scalar(tag, x, int(step))
        with open(self.jsonl_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def read_jsonl(path: str | Path) -> list[dict]:
    """All rows of a ``metrics.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
