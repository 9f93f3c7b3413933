"""A killed and resumed job ends with the weights of the job that was never stopped, bit for
bit, in both stages (the replay buffers travel in the checkpoint's compressed buffer file),
and a finished job directory keeps no buffer files.

The configs are those of tests/test_train_stage1.py (``smoke``) and tests/test_train_stage2.py
(its ``OVERRIDES``), and the trainers are built the same way, so the suite's compilation cache
(tests/conftest.py) compiles their programs once for both modules."""

import hashlib
import shutil

import flax.serialization
import jax
import numpy as np
import pytest

from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config
from darl.train.stage1 import make_stage1_trainer, train_stage1
from darl.train.stage2 import make_stage2_trainer, train_stage2

#: tests/test_train_stage2.py's Stage II: 64 envs, one iteration (64 env steps) per chunk,
#: checkpoints every 1024 env steps, the phase switch at 2048.
STAGE2 = [
    "stage2.method=darl",
    "run.num_envs=64",
    "run.chunk_iterations=1",
    "env.max_steps=3",
    "stage2.total_steps=4096",
    "stage2.t_update=2048",
    "stage2.kl_t_stop=1536",
    "run.eval_interval=1024",
    "run.checkpoint_interval=1024",
    "sac.buffer_capacity=4096",
    "adversary_sac.buffer_capacity=4096",
]
STOP1 = 3
"""Stage I chunks (64 env steps) before the simulated kill: past the checkpoint at 128, so the
stop leaves a checkpoint and its ``.prev``, both with buffers."""
STOP2 = 20
"""Stage II chunks before the kill: past the checkpoint at 1024, in the adversary phase; the
resumed run crosses the phase switch (tests/test_train_stage2.py stops after it)."""


def leaf_hashes(tree) -> dict[str, str]:
    """sha256 of every leaf (dtype, shape and bytes) by its state-dict path."""
    out = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{prefix}/{k}")
        elif node is not None:
            a = np.asarray(node)
            h = hashlib.sha256(f"{a.dtype}{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
            out[prefix] = h.hexdigest()

    walk(flax.serialization.to_state_dict(tree), "")
    return out


def assert_same(a, b, what):
    ha, hb = leaf_hashes(a), leaf_hashes(b)
    assert ha.keys() == hb.keys(), what
    differ = sorted(k for k in ha if ha[k] != hb[k])
    assert not differ, f"{what}: leaves differ: {differ[:8]}"


def buffer_files(d):
    return sorted(p.name for p in d.glob("*.buffers"))


@pytest.fixture(scope="module")
def stage1_runs(tmp_path_factory):
    config = load_config("smoke")
    assert config.run.checkpoint_buffers
    root = tmp_path_factory.mktemp("exact1")
    trainer = make_stage1_trainer(config)
    full = train_stage1(config, root / "full", trainer=trainer)
    train_stage1(config, root / "part", stop_after_chunks=STOP1, trainer=trainer)
    during = buffer_files(root / "part")
    resumed = train_stage1(config, root / "part", resume=True, trainer=trainer)
    return root, full, resumed, during


def test_stage1_resume_is_exact(stage1_runs):
    root, full, resumed, during = stage1_runs
    assert during == ["checkpoint.buffers", "checkpoint.prev.buffers"]
    assert resumed["env_steps"] == full["env_steps"] and resumed["updates"] == full["updates"]
    assert_same(resumed["final_state"], full["final_state"], "Stage I final state")
    for name in ("evader", "checkpoint"):
        sha = [ckpt.read_metadata(root / d, name)["sha256"] for d in ("full", "part")]
        assert sha[0] == sha[1], name
    for d in ("full", "part"):  # finished: the buffers are gone, the checkpoints stay
        assert buffer_files(root / d) == []
        assert ckpt.exists(root / d) and ckpt.exists(root / d, "evader")


def test_stage2_resume_is_exact_and_needs_the_buffers(tmp_path):
    config = load_config("smoke", STAGE2)
    trainer = make_stage2_trainer(config)
    evader = trainer.evader_sac.init(jax.random.PRNGKey(42))
    kw = dict(evader_learner=evader, trainer=trainer)
    full = train_stage2(config, tmp_path / "full", **kw)
    part = tmp_path / "part"
    train_stage2(config, part, stop_after_chunks=STOP2, **kw)
    assert buffer_files(part) == ["checkpoint.buffers", "checkpoint.prev.buffers"]
    meta = ckpt.read_metadata(part)
    assert meta["step"] == STOP2 * 64
    assert meta["buffers"]["fields"] == ["evader_buffer", "adversary_buffers"]
    assert not any(k.startswith(("evader_buffer/", "adversary_buffers/")) for k in meta["shapes"])
    raw = sum(np.prod(s) * np.dtype(t).itemsize for t, s in meta["buffers"]["shapes"].values())
    assert meta["buffers"]["bytes"] < raw / 2  # compressed
    refilled = tmp_path / "refilled"  # the same kill, its buffer files lost
    shutil.copytree(part, refilled)
    for p in refilled.glob("*.buffers"):
        p.unlink()

    resumed = train_stage2(config, part, resume=True, trainer=trainer)
    assert resumed["env_steps"] == full["env_steps"]
    assert resumed["adversary_updates"] == full["adversary_updates"]
    assert_same(resumed["final_state"], full["final_state"], "Stage II final state")
    sha = [ckpt.read_metadata(d, "evader")["sha256"] for d in (tmp_path / "full", part)]
    assert sha[0] == sha[1]
    assert buffer_files(part) == [] and buffer_files(tmp_path / "full") == []

    with pytest.warns(UserWarning, match="holds no replay buffers"):
        other = train_stage2(config, refilled, resume=True, trainer=trainer)
    assert other["env_steps"] == full["env_steps"]
    a, b = leaf_hashes(other["final_state"].evader), leaf_hashes(full["final_state"].evader)
    assert a != b  # without the buffers the resumed run is another run
