"""Checkpoints: msgpack + JSON sidecar, atomic writes, clear errors on mismatch/corruption."""

import json
import os
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.runfmt import checkpoint as ckpt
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


@flax.struct.dataclass
class _Run:
    params: Any
    buffer: Any
    step: Any


def _run(fill=1.0, rows=64):
    rng = np.random.default_rng(0)
    hist = (rng.random((rows, 3, 36)) < 0.1) * rng.integers(0, 256, (rows, 3, 36))
    buf = {
        "obs_hist": hist.astype(np.uint8),
        "obs_float": rng.normal(size=(rows, 3, 6)).astype(np.float32) * fill,
        "terminal": rng.random((rows, 3)) < 0.1,
        "ptr": np.arange(3, dtype=np.int32),
    }
    return _Run(params={"w": np.full((4, 3), fill, np.float32)}, buffer=buf, step=np.int32(7))


def _same_tree(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


def test_buffers_go_to_a_compressed_file_and_come_back(tmp_path):
    s = _run()
    ckpt.save_checkpoint(tmp_path, s, kind="k", step=5, buffers=("buffer",))
    meta = ckpt.read_metadata(tmp_path)
    assert set(meta["buffers"]["shapes"]) == {f"buffer/{k}" for k in s.buffer}
    assert not any(k.startswith("buffer/") for k in meta["shapes"])  # not in the msgpack
    raw = sum(a.nbytes for a in s.buffer.values())
    assert meta["buffers"]["bytes"] < raw
    assert ckpt.buffers_path(tmp_path).read_bytes()[:8] == b"DARLARR1"
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), s.buffer)
    out, meta = ckpt.load_checkpoint(tmp_path, _run(0.0).replace(buffer=like), buffers=["buffer"])
    assert meta["buffers_restored"] and _same_tree(out, s)
    # a template of another buffer shape: a clear error
    bad = _run(0.0, rows=32)
    with pytest.raises(ValueError, match="buffer shapes.*buffer/obs_float"):
        ckpt.load_checkpoint(tmp_path, bad, buffers=["buffer"])
    with pytest.raises(ValueError, match=r"buffers \['nope'\] are not fields"):
        ckpt.save_checkpoint(tmp_path, s, kind="k", step=6, buffers=("nope",))


def test_corrupt_buffers_fall_back_and_dropped_ones_load_without(tmp_path):
    ckpt.save_checkpoint(tmp_path, _run(1.0), kind="k", step=1, buffers=("buffer",))
    ckpt.save_checkpoint(tmp_path, _run(2.0), kind="k", step=2, buffers=("buffer",))
    prev = ckpt.buffers_path(tmp_path, "checkpoint.prev")
    assert prev.is_file()
    newest = ckpt.buffers_path(tmp_path)
    newest.write_bytes(newest.read_bytes()[:-3])  # a torn buffer file: the .prev one loads
    out, meta = ckpt.load_checkpoint(tmp_path, _run(0.0), kind="k", buffers=("buffer",))
    assert meta["step"] == 1 and meta["buffers_restored"] and _same_tree(out, _run(1.0))
    ckpt.drop_buffers(tmp_path)
    assert not list(tmp_path.glob("*.buffers"))
    template = _run(0.0)
    out, meta = ckpt.load_checkpoint(tmp_path, template, kind="k", buffers=("buffer",))
    assert meta["step"] == 2 and not meta["buffers_restored"]
    assert float(out.params["w"][0, 0]) == 2.0 and out.buffer is template.buffer
    # a save without buffers leaves no stale buffer file behind
    ckpt.save_checkpoint(tmp_path, _run(3.0), kind="k", step=3, buffers=("buffer",))
    ckpt.save_checkpoint(tmp_path, _run(3.0).replace(buffer=None), kind="k", step=4)
    assert [p.name for p in tmp_path.glob("*.buffers")] == ["checkpoint.prev.buffers"]


class _Killed(BaseException):
    pass


def test_a_kill_anywhere_in_a_save_leaves_a_loadable_checkpoint(tmp_path, monkeypatch):
    """A kill before any file operation of a save (``os.replace`` / ``link`` / ``unlink``,
    simulated by raising there) leaves a checkpoint that loads with its own buffers."""
    real = {fn: getattr(os, fn) for fn in ("replace", "link", "unlink")}
    kill_at, finished = 0, False
    while not finished:
        kill_at += 1
        d = tmp_path / f"kill{kill_at}"
        ckpt.save_checkpoint(d, _run(1.0), kind="k", step=1, buffers=("buffer",))
        ckpt.save_checkpoint(d, _run(2.0), kind="k", step=2, buffers=("buffer",))
        count = [0]

        def counted(fn, count=count, kill_at=kill_at):
            def op(*a, **kw):
                count[0] += 1
                if count[0] == kill_at:
                    raise _Killed
                return real[fn](*a, **kw)

            return op

        for fn in real:
            monkeypatch.setattr(os, fn, counted(fn))
        try:
            ckpt.save_checkpoint(d, _run(3.0), kind="k", step=3, buffers=("buffer",))
            finished = True
        except _Killed:
            pass
        finally:
            for fn, f in real.items():
                monkeypatch.setattr(os, fn, f)
        out, meta = ckpt.load_checkpoint(d, _run(0.0), kind="k", buffers=("buffer",))
        assert meta["buffers_restored"] and meta["step"] in (2, 3), kill_at
        assert _same_tree(out, _run(float(meta["step"]))), kill_at
    assert kill_at > 6  # the save was killed at each of its file operations


def test_array_file_roundtrip_and_bad_files():
    import io

    from darl.runfmt import arrayfile

    rng = np.random.default_rng(1)
    arrays = {
        "a/hist": (rng.random((50, 7)) < 0.2).astype(np.uint8) * 200,
        "a/x": rng.normal(size=(3, 5, 2)).astype(np.float32),
        "b": np.array([True, False]),
        "empty": np.zeros((0, 4), np.int32),
    }
    expected = {k: (a.dtype, a.shape) for k, a in arrays.items()}
    f = io.BytesIO()
    arrayfile.write(f, arrays)
    data = f.getvalue()
    back = arrayfile.read(io.BytesIO(data), expected)
    assert all(np.array_equal(back[k], a) and back[k].dtype == a.dtype for k, a in arrays.items())
    cases = {
        "bad magic": b"X" + data[1:],
        "ends inside": data[:-20],
        "trailing data": data + b"\0",
    }
    for what, bad in cases.items():
        with pytest.raises(ValueError, match=what):
            arrayfile.read(io.BytesIO(bad), expected)
    with pytest.raises(ValueError, match=r"'a/x' is \['float32', \[3, 5, 2\]\], expected"):
        arrayfile.read(io.BytesIO(data), {**expected, "a/x": (np.float32, (3, 5, 3))})
    with pytest.raises(ValueError, match="holds 4 arrays, expected 3"):
        arrayfile.read(io.BytesIO(data), {k: v for k, v in expected.items() if k != "b"})
    with pytest.raises(ValueError, match="not a numeric array"):
        arrayfile.write(io.BytesIO(), {"o": np.array([{}], dtype=object)})
