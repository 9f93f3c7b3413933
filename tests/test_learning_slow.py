"""Slow learning check (deselected by default; run with ``pytest -m slow``).

Stage I with ONE obstacle for the whole run, with the ``quick`` preset's learner (128x128
networks, 16 x 16 histogram, learning rates 1e-3, training intensity 8, updates grouped
every 8 iterations, 16 envs; the reward and dynamics of docs/spec.md, batch 256 and target
entropy 0.3, pinned: the preset itself now uses -3):
the evader's success rate must rise well above the untrained policy's within 600k env steps
(about 4 min on the 2-core development CPU).

Signals: the evaluation success (50 fixed episodes, deterministic and stochastic policy) at
step 0 (untrained) and at the end, and the success rate of the training episodes (the
stochastic policy being trained) over the last 100k steps. Measured: untrained 0.00 / 0.00;
at 400k steps a run of these settings had 0.98 / 0.96; learning typically "clicks" between
300k and 500k steps, so 600k leaves a margin.
"""

import time

import numpy as np
import pytest

from darl.runfmt.config import load_config
from darl.train.logger import read_jsonl
from darl.train.stage1 import train_stage1

TOTAL = 600_000
OVERRIDES = [
    # the target entropy this check was calibrated at (the paper's 0.3). The quick preset now
    # uses -3 for the evader; at -3 this 600k-step one-obstacle run had not "clicked" yet
    # (final eval 0.04 / 0.06, one CI run, 2026-12-23), while full quick Stage I at -3 reaches
    # 0.95-0.97 at 5 obstacles (docs/notebook.md)
    "sac.target_entropy=0.3",
    "stage1.o_max=1",
    f"stage1.total_steps={TOTAL}",
    "sac.buffer_capacity=300000",
    "run.eval_interval=50000",
    "run.eval_episodes=50",
    "run.checkpoint_interval=1000000",
    "run.progress=false",
]


@pytest.mark.slow
def test_stage1_learns_one_obstacle(tmp_path):
    # float32 only: bfloat16 (sac.matmul_dtype) reached 0.9 here in 5 of 7 seeded runs, not
    # reliably enough for a one-seed CI check (docs/benchmarks.md, "bfloat16 mixed precision")
    config = load_config("quick", OVERRIDES)
    t0 = time.perf_counter()
    result = train_stage1(config, tmp_path)
    wall = time.perf_counter() - t0
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    base, final = rows[0], rows[-1]
    assert base["step"] == 0 and final["step"] == TOTAL
    late = [r for r in rows[1:] if r["step"] > TOTAL - 100_000 and r["train/episodes"]]
    episodes = sum(r["train/episodes"] for r in late)
    train_success = sum(r["train/goal_rate"] * r["train/episodes"] for r in late) / episodes
    curve = [r["eval/success_rate"] for r in rows if "eval/success_rate" in r]
    print(
        f"\nstage1 1-obstacle (float32): {wall:.0f} s, {result['updates']} updates; eval success "
        f"untrained det {base['eval/success_rate']:.2f} sto "
        f"{base['eval_stochastic/success_rate']:.2f}, final det "
        f"{final['eval/success_rate']:.2f} sto {final['eval_stochastic/success_rate']:.2f}; "
        f"training-episode success (last 100k) {train_success:.2f} over {episodes} episodes; "
        f"curve {np.round(curve, 2).tolist()}"
    )
    assert max(base["eval/success_rate"], base["eval_stochastic/success_rate"]) <= 0.05
    assert max(final["eval/success_rate"], final["eval_stochastic/success_rate"]) >= 0.5
    assert train_success >= 0.3
