"""What the training reward says about passing: evaders' discounted returns in the training world.

    python scripts/training_returns.py --preset quick --adversaries 'runs/h3/darl/seed0#1' \\
        --evader sensed-reactive --evader runs/h3/seed0/stage1 --episodes 500 --seed 7

Plays each ``--evader`` (any ``darl evaluate`` evader spec) against the ``--adversaries`` on the
same episode starts in the preset's TRAINING world (its training collision radius, the 60 m
cut-off and the 30 m leash; docs/spec.md §4) and prints, per evader, the mean discounted return
``sum_t gamma^t r_t`` of the evader's training reward (``gamma`` = the preset's
``sac.gamma``) from the start, with a 95% interval, its paired difference to the first
evader, and the episodes' outcomes (success / collision / time-out %). If a rule that passes
the bodies earns more than a learned evader that waits, the reward favours passing and the
learner's problem is finding it (exploration); if not, the reward favours waiting.
"""

from __future__ import annotations

import argparse
import math

import jax
import numpy as np

from darl.evaluate.players import resolve_adversaries, resolve_evader, world_params
from darl.runfmt.config import load_config
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import jit_rollout_catmouse


def _ci(x: np.ndarray) -> str:
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x))
    return f"{x.mean():+8.1f} [{x.mean() - half:+8.1f}, {x.mean() + half:+8.1f}]"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="quick", help="config whose training world is played")
    p.add_argument("--set", action="append", default=[], help="config override (SECTION.KEY=V)")
    p.add_argument("--evader", action="append", required=True, help="evader spec, repeatable")
    p.add_argument("--adversaries", required=True, help="adversary spec (e.g. RUN#0)")
    p.add_argument("--episodes", type=int, default=500, help="episodes per evader")
    p.add_argument("--seed", type=int, default=7, help="episode seed (same starts for all)")
    a = p.parse_args(argv)
    cfg = load_config(a.preset, a.set)
    params = world_params(protocol="train", preset=a.preset, overrides=a.set)
    adv = resolve_adversaries(a.adversaries, params)
    key = jax.random.key(a.seed)
    first = None
    print(
        f"training world of {a.preset}, gamma {cfg.sac.gamma}, {a.episodes} episodes, "
        f"adversaries {a.adversaries}"
    )
    for spec in a.evader:
        ev = resolve_evader(spec, params)
        out = jit_rollout_catmouse(key, params, ev, adv, a.episodes, False, cfg.sac.gamma)
        ret, res, cause = (np.asarray(x) for x in (out.evader_return, out.result, out.cause))
        ok = 100 * np.mean(res == stage2.SUCCESS)
        col = 100 * np.mean(cause == CAUSE_NAMES.index("collision"))
        tout = 100 * np.mean(cause == CAUSE_NAMES.index("timeout"))
        diff = "" if first is None else f"  - first {_ci(ret - first)}"
        print(
            f"{spec:40s} return {_ci(ret)}{diff}  success {ok:5.1f}%  collision {col:5.1f}%  "
            f"time-out {tout:5.1f}%"
        )
        first = ret if first is None else first


if __name__ == "__main__":
    main()
