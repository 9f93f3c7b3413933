"""The controller's report section: c()'s response to held commands beside the reference's
(docs/spec.md §5), its closed-loop success and how it was trained. ``darl controller`` prints
it; the reproduction report includes it."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from darl.agents.controller import controller_from, response_table
from darl.world import controller as task
from darl.world.common import GOAL


def closed_loop_rates(ctrl, episodes: int = 500, seed: int = 0) -> dict:
    """Closed-loop goal rates on the controller task (mean and sampled actions): the share of
    episodes reaching the 6-D tolerance within the episode, and the mean final distance (m)."""
    env = task.ControllerTaskParams()
    out = {}
    for name, det in (("mean", True), ("sampled", False)):
        res = jax.jit(
            lambda k, det=det: task.closed_loop(
                k, env, lambda kk, obs: ctrl.action(obs, kk, det), episodes
            )
        )(jax.random.key(seed))
        out[name] = {
            "goal_rate": float(jnp.mean(res["cause"] == GOAL)),
            "final_distance_m": float(jnp.mean(res["final_distance"])),
            "length_mean": float(jnp.mean(res["length"])),
        }
    return out


def controller_report(directory: str | None = None, episodes: int = 500) -> str:
    """Markdown: the response table, the bias at g = 0, closed-loop rates, provenance."""
    ctrl = controller_from(directory)
    t = response_table(ctrl)
    where = "the shipped one (`darl/data/controller/`)" if directory is None else f"`{directory}`"
    lines = [
        f"Controller c(): {where}, sha256 {ctrl.sha256[:16]}…",
        "",
        "Response to held commands g = (Δp, 0), mean action over 2000 random directions:",
        "",
        "| ‖Δp‖ (m) | ‖a‖ darl | ‖a‖ reference | cos(a, Δp) darl | cos reference |",
        "|---|---|---|---|---|",
    ]
    for r in t["rows"]:
        lines.append(
            f"| {r['distance_m']:g} | {r['norm_a']:.2f} | {r['reference_norm_a']:.2f} | "
            f"{r['cosine']:.2f} | {r['reference_cosine']:.2f} |"
        )
    bias = ", ".join(f"{x:.2f}" for x in t["bias_at_zero"])
    std = ", ".join(f"{x:.2f}" for x in t["pre_tanh_std_at_zero"])
    lines += [
        "",
        f"Mean action at g = 0: ({bias}) (reference ≈ (0.82, 0.96, -0.94)); pre-tanh std "
        f"({std}) (reference ≈ 0.65).",
        "",
    ]
    cl = closed_loop_rates(ctrl, episodes)
    lines.append(
        f"Closed loop on the controller task ({episodes} episodes, goal = 6-D distance < 0.1): "
        + "; ".join(
            f"{k} actions {v['goal_rate']:.1%} reached, final distance {v['final_distance_m']:.3f} m"
            for k, v in cl.items()
        )
        + "."
    )
    trained = ctrl.meta.get("trained", {})
    if trained:
        lines += ["", "Trained: " + ", ".join(f"{k} {v}" for k, v in trained.items()) + "."]
    return "\n".join(lines) + "\n"
