"""Checkpoints: msgpack + JSON sidecar, atomic writes, clear errors on mismatch/corruption."""

import json
from typing import Any

import flax.struct
import jax.numpy as jnp
import numpy as np
import pytest

from darl.train import checkpoint as ckpt
from darl.train.logger import RunLogger, read_jsonl


def _state(width=4, scale=1.0):
    return {
        "params": {"w": jnp.arange(width * 3, dtype=jnp.float32).reshape(width, 3) * scale},
        "key": jnp.array([1, 2], jnp.uint32),
        "step": jnp.int32(7),
        "flags": jnp.array([True, False]),
    }


def test_roundtrip_and_metadata(tmp_path):
    s = _state()
    ckpt.save_checkpoint(tmp_path, s, kind="stage1", step=123, config={"a": 1}, method="darl")
    out, meta = ckpt.load_checkpoint(tmp_path, _state(scale=0.0), kind="stage1", method="darl")
    for a, b in zip(
        jnp.asarray(out["params"]["w"]).ravel(), np.asarray(s["params"]["w"]).ravel(), strict=True
    ):
        assert a == b
    assert out["key"].dtype == np.uint32 and int(out["step"]) == 7
    assert meta["step"] == 123 and meta["config"] == {"a": 1} and meta["method"] == "darl"
    assert "jax" in meta["versions"] and meta["shapes"]["params/w"] == ["float32", [4, 3]]
    # the data file is msgpack, not pickle
    assert not (tmp_path / "checkpoint.msgpack").read_bytes().startswith(b"\x80")


def test_keeps_previous_and_falls_back_on_corruption(tmp_path):
    ckpt.save_checkpoint(tmp_path, _state(scale=1.0), kind="k", step=1)
    ckpt.save_checkpoint(tmp_path, _state(scale=2.0), kind="k", step=2)
    assert (tmp_path / "checkpoint.prev.msgpack").exists()
    _, meta = ckpt.load_checkpoint(tmp_path, _state(), kind="k")
    assert meta["step"] == 2
    # corrupt the newest data file: load falls back to the previous good one
    p = tmp_path / "checkpoint.msgpack"
    p.write_bytes(p.read_bytes()[:-5])
    out, meta = ckpt.load_checkpoint(tmp_path, _state(), kind="k")
    assert meta["step"] == 1 and float(out["params"]["w"][1, 0]) == 3.0
    # corrupt both: a clear error
    q = tmp_path / "checkpoint.prev.msgpack"
    q.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        ckpt.load_checkpoint(tmp_path, _state(), kind="k")


def test_mismatch_errors(tmp_path):
    ckpt.save_checkpoint(tmp_path, _state(width=4), kind="stage2", step=1, method="darl")
    with pytest.raises(ValueError, match=r"params/w"):
        ckpt.load_checkpoint(tmp_path, _state(width=5), kind="stage2")
    with pytest.raises(ValueError, match="method 'darl'.*'sa'"):
        ckpt.load_checkpoint(tmp_path, _state(), kind="stage2", method="sa")
    with pytest.raises(ValueError, match="'stage2' checkpoint, expected 'stage1'"):
        ckpt.load_checkpoint(tmp_path, _state(), kind="stage1")


def test_missing_and_bad_sidecar(tmp_path):
    with pytest.raises(FileNotFoundError):
        ckpt.load_checkpoint(tmp_path / "nope", _state())
    with pytest.raises(FileNotFoundError):
        ckpt.load_checkpoint(tmp_path, _state())
    ckpt.save_checkpoint(tmp_path, _state(), kind="k", step=1)
    (tmp_path / "checkpoint.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt checkpoint metadata"):
        ckpt.load_checkpoint(tmp_path, _state())
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary files left behind


def test_logger_writes_tensorboard_jsonl_and_config(tmp_path):
    log = RunLogger(tmp_path)
    log.write_config(json.dumps({"x": 1}))
    log.log(10, {"a": 1.5, "b": float("nan"), "finite_tag": 1.0, "overflow_tag": float("inf")})
    log.log(20, {"a": 2.5})
    log.truncate(10)
    log.log(30, {"a": 3.0})
    log.close()
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [10, 30]
    assert rows[0]["b"] is None
    assert json.loads((tmp_path / "config.json").read_text()) == {"x": 1}
    assert "jax" in json.loads((tmp_path / "versions.json").read_text())
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert events
    raw = b"".join(e.read_bytes() for e in events)
    assert b"finite_tag" in raw and b"overflow_tag" not in raw  # non-finite: JSONL only
    assert rows[0]["overflow_tag"] is None


def test_checkpoint_from_before_a_removed_option_loads(tmp_path):
    """A run state saved with the fields of removed options (Stage I obstacle velocities, the
    histogram stack: ``checkpoint.RETIRED_LEAVES``) loads into today's state, without them."""
    import dataclasses

    from flax import struct

    from darl.world import stage1

    @struct.dataclass
    class Before:
        pos: jnp.ndarray
        obstacle_vel: jnp.ndarray
        hists: jnp.ndarray | None = None

    @struct.dataclass
    class Now:
        pos: jnp.ndarray

    old = {"env_state": Before(jnp.ones((2, 3)), jnp.zeros((2, 5, 3))), "step": jnp.int32(3)}
    ckpt.save_checkpoint(tmp_path, old, kind="stage1", step=3)
    out, _ = ckpt.load_checkpoint(
        tmp_path, {"env_state": Now(jnp.zeros((2, 3))), "step": jnp.int32(0)}
    )
    np.testing.assert_array_equal(np.asarray(out["env_state"].pos), 1.0)
    assert int(out["step"]) == 3
    fields = {f.name for f in dataclasses.fields(stage1.Stage1State)}
    assert not {"obstacle_vel", "hists"} & fields  # the fields are gone from the world
    # any other unexpected leaf is still an error
    with pytest.raises(ValueError, match=r"unexpected \['step'\]"):
        ckpt.load_checkpoint(tmp_path, {"env_state": Now(jnp.zeros((2, 3)))})


@flax.struct.dataclass
class _Before:
    a: Any


@flax.struct.dataclass
class _After:
    a: Any
    b: Any = None  # a field added later, None while its option is off


def test_checkpoint_from_before_an_added_field_loads(tmp_path):
    """A state written before a field was added loads into a template where that field is
    off (None); with the field on, the missing leaves are a clear shape error."""
    ckpt.save_checkpoint(tmp_path, _Before(a=np.arange(3.0)), kind="stage2", step=1)
    state, _ = ckpt.load_checkpoint(tmp_path, _After(a=np.zeros(3)), kind="stage2")
    np.testing.assert_array_equal(state.a, np.arange(3.0))
    assert state.b is None
    with pytest.raises(ValueError, match="leaves missing from the checkpoint"):
        ckpt.load_checkpoint(tmp_path, _After(a=np.zeros(3), b=np.zeros(2)), kind="stage2")


def test_checkpoint_with_a_removed_off_field_loads(tmp_path):
    """A state written while a since-removed field was off (None) loads into the template
    without it."""
    ckpt.save_checkpoint(tmp_path, _After(a=np.arange(3.0)), kind="stage2", step=1)
    state, _ = ckpt.load_checkpoint(tmp_path, _Before(a=np.zeros(3)), kind="stage2")
    np.testing.assert_array_equal(state.a, np.arange(3.0))
