"""``darl demo``: the expert adversaries against the scripted go-to-goal evader."""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from darl.agents.experts import ROLE_NAMES
from darl.agents.policy import expert_adversaries, scripted_evader
from darl.evaluate.stats import wilson_interval
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import jit_rollout_catmouse


def run_demo(episodes: int, seed: int, out: Path, console=None) -> dict:
    """Play ``episodes`` test-protocol episodes; print rates; write ``trajectory.png`` and
    ``demo.json`` into ``out``. Returns the summary dict."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    params = stage2.TEST_PROTOCOL
    ev, adv = scripted_evader(params), expert_adversaries(params)
    t0 = time.perf_counter()
    summ = jit_rollout_catmouse(jax.random.key(seed), params, ev, adv, episodes, False)
    res = np.asarray(summ.result)
    wall = time.perf_counter() - t0
    table = Table(title=f"scripted evader vs expert adversaries ({episodes} episodes, seed {seed})")
    table.add_column("outcome")
    table.add_column("rate %", justify="right")
    table.add_column("95% Wilson", justify="right")
    rates = {}
    for code, name in enumerate(stage2.RESULT_NAMES):
        k = int(np.sum(res == code))
        lo, hi = wilson_interval(k, episodes)
        rates[name] = {"rate": k / episodes, "ci95": [lo, hi], "count": k}
        table.add_row(name, f"{100 * k / episodes:.1f}", f"[{100 * lo:.1f}, {100 * hi:.1f}]")
    console.print(table)
    causes = {CAUSE_NAMES[c]: int(np.sum(np.asarray(summ.cause) == c)) for c in range(5)}
    console.print(
        f"end causes: {causes}; mean length {np.mean(summ.length):.1f} steps; wall {wall:.1f} s"
    )

    one = jit_rollout_catmouse(jax.random.key(seed), params, ev, adv, 1, True)
    n = int(one.length[0]) + 1
    tr = jax.tree.map(lambda a: np.asarray(a[0, :n]), one.trajectory)
    out.mkdir(parents=True, exist_ok=True)
    from darl.viz.plots import trajectory_png

    roles = tuple(ROLE_NAMES[i % 2] for i in range(params.num_adversaries))
    png = trajectory_png(
        out / "trajectory.png",
        tr["evader_pos"],
        tr["adversary_pos"],
        tr["goal"][0],
        np.zeros(3),
        params.collision_radius,
        params.sensor_range,
        params.body_radius,
        title=f"episode 0: {stage2.RESULT_NAMES[int(one.result[0])]} "
        f"({CAUSE_NAMES[int(one.cause[0])]}, {n - 1} steps)",
        roles=roles,
    )
    summary = {
        "episodes": episodes,
        "seed": seed,
        "rates": rates,
        "causes": causes,
        "mean_length": float(np.mean(summ.length)),
        "wall_s": wall,
        "png": str(png),
    }
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    console.print(f"wrote {png} and {out / 'demo.json'}")
    return summary
