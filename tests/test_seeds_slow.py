"""Stage II with seeds as a batch axis (``run.seeds``): each seed of a batched DARL run (two
adversary policies, the divergent loss, per-seed update counts that differ between seeds)
matches its separate run, starting from the seed's own Stage I evader of a batched Stage I
run. Slow (the batched Stage II program compiles in ~1.5 min): ``pytest -m slow``.

Tolerance as in ``tests/test_seeds.py``: counts exactly, parameters to 1e-5 / 1e-4.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from darl.runfmt.config import load_config
from darl.train.stage1 import train_stage1
from darl.train.stage2 import train_stage2

pytestmark = pytest.mark.slow


def _leaves(tree):
    return [np.asarray(x, np.float64) for x in jax.tree.leaves(jax.device_get(tree))]


def test_batched_stage2_matches_separate_runs(tmp_path):
    # updates counted per inserted transition: each policy's count then depends on the seed's
    # episode draws, so the masked per-seed update path runs (per env step, the default,
    # every seed counts alike)
    cfg = load_config(
        "smoke", ["run.seeds=[3, 4]", "stage2.method=darl", 'stage2.update_counting="inserts"']
    )
    train_stage1(cfg, tmp_path / "s1")
    both = train_stage2(cfg, tmp_path / "s2", evader_dir=tmp_path / "s1")
    assert both["seeds"] == [3, 4]
    counts = []
    for i, s in enumerate((3, 4)):
        one = cfg.for_seed(s)
        alone = train_stage2(one, tmp_path / f"alone{s}", evader_dir=tmp_path / "s1" / f"seed{s}")
        run = both["runs"][i]
        assert run["evader_updates"] == alone["evader_updates"] > 0
        assert run["adversary_updates"] == alone["adversary_updates"]
        counts.append(tuple(run["adversary_updates"]))
        for f in ("evader", "adversaries"):
            got = _leaves(getattr(run["final_state"], f))
            want = _leaves(getattr(alone["final_state"], f))
            for x, y in zip(got, want, strict=True):
                np.testing.assert_allclose(x, y, atol=1e-5, rtol=1e-4)
        for k in ("eval/success_rate", "eval/failure_rate"):
            assert run[k] == alone[k]
    # the seeds' adversary update counts differ: the masked per-seed update path ran
    assert counts[0] != counts[1]
