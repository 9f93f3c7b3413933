"""The built wheel carries the package data the test protocol needs: both shipped controllers
(the calibrated default and ``strong``), byte for byte, with their sidecars."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"pip wheel failed: {proc.stderr[-2000:]}")
    (whl,) = out.glob("darl-*.whl")
    return whl


def test_wheel_carries_both_controllers(wheel):
    from darl.agents.controller import NAMED_CONTROLLERS, shipped_controller

    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for name, folder in NAMED_CONTROLLERS.items():
            data = z.read(f"darl/data/{folder}/controller.msgpack")
            meta = json.loads(z.read(f"darl/data/{folder}/controller.json"))
            assert hashlib.sha256(data).hexdigest() == meta["sha256"]
            assert meta["sha256"] == shipped_controller(name).sha256
        assert "darl/runfmt/presets/quick.toml" in names
        calibrated = json.loads(z.read("darl/data/controller/controller.json"))
        assert calibrated["extra"]["network"]["activation"] == "tanh"


def test_wheel_carries_the_shipped_records(wheel):
    """Every committed job record (the ``zoo:`` evaders, darl/data/records) is in the wheel,
    byte for byte, so that ``zoo:`` works from an installed package too."""
    recs = ROOT / "src" / "darl" / "data" / "records"
    files = [p for p in recs.rglob("*") if p.is_file()] if recs.is_dir() else []
    if not files:
        pytest.skip("no records shipped in this checkout")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for p in files:
            name = "darl/" + p.relative_to(ROOT / "src" / "darl").as_posix()
            assert name in names, name
            assert z.read(name) == p.read_bytes(), name
