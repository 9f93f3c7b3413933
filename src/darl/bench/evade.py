"""``darl bench evade``: EVADE's cost per test-protocol episode against the experts, the
default program (plans only when due, the fast way of :mod:`darl.agents.evade_fast`) beside
the plain one (a full plan every step) and a rule evader (``sensed-reactive``) as the floor,
and whether the two EVADE programs end every episode alike.

On a machine shared with other jobs the seconds move from run to run, and XLA's splitting of
an operation over two threads waits for a busy core more often in the default program (many
small operations) than in the plain one: compare the two in one run, best of several
(``--repeats``), and say whether the run was pinned to one core (``taskset -c 0``).

Each row: the first call (compilation included) and the best of ``repeats`` timed calls on
new episodes, in s and s per 1000 episodes. JSON on stdout (and ``out``).
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from darl.agents.evade import evade_policy
from darl.agents.policy import expert_adversaries, sensed_reactive_evader
from darl.world import stage2
from darl.world.rollout import jit_rollout_catmouse


def _time(params, evader, adversary, episodes: int, repeats: int, seed: int):
    t0 = time.perf_counter()
    first = jit_rollout_catmouse(jax.random.key(seed), params, evader, adversary, episodes, False)
    jax.block_until_ready(first.result)
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        out = jit_rollout_catmouse(
            jax.random.key(seed + 1 + r), params, evader, adversary, episodes, False
        )
        jax.block_until_ready(out.result)
        best = min(best, time.perf_counter() - t0)
    row = {
        "first_call_s": round(compile_s, 2),
        "best_s": round(best, 3),
        "s_per_1000_episodes": round(1000 * best / episodes, 2),
    }
    return row, first


def bench_evade(episodes: int = 64, repeats: int = 2, seed: int = 3, out: Path | None = None):
    """Time the three evaders against the experts of the paper's test world; returns the
    JSON-ready dict (also printed, and written to ``out``)."""
    params = stage2.TEST_PROTOCOL
    adv = expert_adversaries(params)
    rows, firsts = {}, {}
    players = {
        "evade": evade_policy(params),
        "evade_plain": evade_policy(params, plan_when_due=False),
        "sensed_reactive": sensed_reactive_evader(params),
    }
    for name, ev in players.items():
        rows[name], firsts[name] = _time(params, ev, adv, episodes, repeats, seed)
    a, b = firsts["evade"], firsts["evade_plain"]
    same = {f: bool(np.array_equal(getattr(a, f), getattr(b, f))) for f in a._fields}
    result = {
        "episodes": episodes,
        "repeats": repeats,
        "machine": f"{platform.machine()}, {jax.device_count()} {jax.default_backend()} "
        f"device(s), {jax.local_devices()[0].device_kind}",
        "rows": rows,
        "speedup_vs_plain": round(rows["evade_plain"]["best_s"] / rows["evade"]["best_s"], 2),
        "identical_fields": same,
        "outcomes_identical": all(same[f] for f in ("result", "cause", "length")),
        "causes": np.bincount(np.asarray(a.cause), minlength=6).tolist(),
    }
    text = json.dumps(result, indent=1)
    print(text)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")
    return result
