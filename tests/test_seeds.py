"""Seeds as a batch axis (``run.seeds``, :mod:`darl.train.seeds`): a batched Stage I run gives
every seed the results of its separate run, in that run's layout, resumes exactly, and refuses
a state that will not fit. (Stage II: ``tests/test_seeds_slow.py``.)

Tolerance: the batched program computes the same operations over a leading seed axis; XLA's
batched matrix products may round differently in the last bit, so parameters agree to
``ATOL`` / ``RTOL`` (measured at smoke size: max abs difference ~1e-7) and every count
(updates, episodes, end causes, evaluation outcomes) agrees exactly.
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

from darl.cli import main
from darl.errors import InsufficientMemory
from darl.evaluate import loaders
from darl.runfmt import checkpoint as ckpt
from darl.runfmt.config import load_config
from darl.train.stage1 import train_stage1

ATOL, RTOL = 1e-5, 1e-4
SEEDS = (0, 1)
COUNTS = ("train/updates", "train/episodes", "train/updates_in_chunk", "step")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A batched smoke Stage I of seeds 0 and 1 through the command line, and the two
    separate runs."""
    root = tmp_path_factory.mktemp("seeds")
    rc = main(
        ["train", "stage1", "--preset", "smoke", "--seeds", "2", "--out", str(root / "batch")]
    )
    assert rc == 0
    cfg = load_config("smoke")
    separate = {s: train_stage1(cfg.for_seed(s), root / f"alone{s}") for s in SEEDS}
    return root, separate


def _leaves(tree):
    return [np.asarray(x, np.float64) for x in jax.tree.leaves(jax.device_get(tree))]


def _metrics(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_batched_run_writes_each_seed_in_the_separate_layout(runs):
    root, _ = runs
    listing = json.loads((root / "batch" / "seeds.json").read_text())
    assert listing == {"seeds": [0, 1], "dirs": ["seed0", "seed1"]}
    for s in SEEDS:
        d = root / "batch" / f"seed{s}"
        alone = root / f"alone{s}"
        names = {p.name for p in alone.iterdir()} - {"tb"}
        assert names <= {p.name for p in d.iterdir()}
        cfg = json.loads((d / "config.json").read_text())
        assert cfg["run"]["seed"] == s and cfg["run"]["seeds"] is None
        assert cfg == json.loads((alone / "config.json").read_text())
        assert ckpt.read_metadata(d, "evader")["kind"] == "stage1_evader"
        # what `darl evaluate` / `render` read from a run directory
        params = load_config("smoke").stage2_test_env()
        actor, p = loaders.load_evader_actor(d, params)
        actor_alone, p_alone = loaders.load_evader_actor(alone, params)
        assert actor == actor_alone
        for x, y in zip(_leaves(p), _leaves(p_alone), strict=True):
            np.testing.assert_allclose(x, y, atol=ATOL, rtol=RTOL)


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_each_seed_matches_its_separate_run(runs):
    root, separate = runs
    cfg = load_config("smoke")
    from darl.train.stage1 import load_stage1_evader, make_stage1_trainer

    sac = make_stage1_trainer(cfg).sac
    learners = {}
    for s in SEEDS:
        a, _ = load_stage1_evader(root / "batch" / f"seed{s}", sac)
        b, _ = load_stage1_evader(root / f"alone{s}", sac)
        learners[s] = a
        for x, y in zip(_leaves(a), _leaves(b), strict=True):
            np.testing.assert_allclose(x, y, atol=ATOL, rtol=RTOL)
        assert int(separate[s]["updates"]) > 0
        rows_a = _metrics(root / "batch" / f"seed{s}" / "metrics.jsonl")
        rows_b = _metrics(root / f"alone{s}" / "metrics.jsonl")
        assert len(rows_a) == len(rows_b) > 2
        for ra, rb in zip(rows_a, rows_b, strict=True):
            assert set(ra) == set(rb)
            for k, va in ra.items():
                if k == "time" or k.startswith("perf/"):
                    continue
                vb = rb[k]
                if k in COUNTS or k.endswith("_rate") or k.startswith("curriculum/"):
                    assert va == pytest.approx(vb, abs=1e-9), (k, ra["step"])
                else:
                    assert math.isclose(va, vb, rel_tol=RTOL, abs_tol=ATOL), (k, va, vb)
    # the seeds are different runs, not copies
    diff = [
        np.max(np.abs(x - y))
        for x, y in zip(_leaves(learners[0]), _leaves(learners[1]), strict=True)
    ]
    assert max(diff) > 1e-3


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_batched_run_resumes_exactly(runs, tmp_path):
    root, _ = runs
    cfg = load_config("smoke", ["run.seeds=[0, 1]"])
    out = tmp_path / "killed"
    part = train_stage1(cfg, out, stop_after_chunks=3)
    assert [r["env_steps"] for r in part["runs"]] == [192, 192]
    with pytest.raises(ValueError, match="already holds a run"):
        train_stage1(cfg, out)
    done = train_stage1(cfg, out, resume=True)
    assert [r["env_steps"] for r in done["runs"]] == [512, 512]
    assert done["env_steps_per_s"] > 0
    sac_leaves = {}
    for s in SEEDS:
        whole = ckpt.read_metadata(root / "batch" / f"seed{s}", "evader")
        resumed = ckpt.read_metadata(out / f"seed{s}", "evader")
        assert whole["sha256"] == resumed["sha256"], f"seed {s}: resumed run differs"
        sac_leaves[s] = resumed["sha256"]
        rows_a = _metrics(root / "batch" / f"seed{s}" / "metrics.jsonl")
        rows_b = _metrics(out / f"seed{s}" / "metrics.jsonl")
        assert [r["step"] for r in rows_a] == [r["step"] for r in rows_b]


@pytest.mark.slow  # a whole training or bench run: the slow CI step (docs/test-suite.md)
def test_resume_refuses_seeds_at_different_steps(runs, tmp_path):
    cfg = load_config("smoke", ["run.seeds=2"])
    out = tmp_path / "uneven"
    train_stage1(cfg, out, stop_after_chunks=2)
    train_stage1(cfg.for_seed(1), out / "seed1", resume=True, stop_after_chunks=1)
    with pytest.raises(ValueError, match="different steps"):
        train_stage1(cfg, out, resume=True)


def test_memory_estimate_refuses_before_allocating(tmp_path, capsys):
    cfg = load_config("smoke", ["run.seeds=3", "sac.buffer_capacity=2000000000"])
    with pytest.raises(InsufficientMemory, match=r"3 seed\(s\) need about .* GiB.*run\.seeds"):
        train_stage1(cfg, tmp_path / "big")
    assert not (tmp_path / "big" / "seed0").exists()
    rc = main(
        [
            "train",
            "stage1",
            "--preset",
            "smoke",
            "--seeds",
            "3",
            "--set",
            "sac.buffer_capacity=2000000000",
            "--out",
            str(tmp_path / "big"),
        ]
    )
    assert rc == 1
    err = capsys.readouterr().err
    assert "GiB" in err and "available host memory" in err


@pytest.mark.parametrize(
    "value, message",
    [
        ("0", "run.seeds"),
        ("[]", "run.seeds"),
        ("[1, 1]", "distinct"),
        ("[-1]", r"run\.seeds\[\]"),
        ('"two"', "run.seeds"),
    ],
)
def test_bad_seeds_are_refused_naming_the_field(value, message):
    with pytest.raises(ValueError, match=message):
        load_config("smoke", [f"run.seeds={value}"])


def test_seed_list_and_for_seed():
    cfg = load_config("smoke", ["run.seed=5", "run.seeds=3"])
    assert cfg.run.seed_list() == (5, 6, 7)
    assert load_config("smoke", ["run.seeds=[4, 2]"]).run.seed_list() == (4, 2)
    assert load_config("smoke").run.seed_list() is None
    one = cfg.for_seed(6)
    assert one.run.seed == 6 and one.run.seeds is None
    assert one.sac == cfg.sac
