"""A plugin adversary: every adversary chases the evader, aiming where it will be.

darl plays it through the ``module:callable`` plugin interface (see
``darl.evaluate.plugins``): ``make(params)`` is called once with the episode's
``CatMouseParams`` and returns ``act(key, obs, env_state) -> action``, the normalised thrust
of all K adversaries, shape (K, 3), in [-1, 1]. The rule reads only the adversaries' own
observation (``obs``, shape (K, 12 + 6 (K - 1))); ``env_state`` (positions in m, velocities
in m/s) is there too for rules that want it.

Score it against darl's evaders with ``darl evaluate`` (the spec is the file path, or the
module name with the folder on ``PYTHONPATH``)::

    darl evaluate --adversaries examples/pursuit_adversaries.py:make --evader scripted
    PYTHONPATH=examples darl evaluate --adversaries pursuit_adversaries:make

or run this file, which does the same for two evaders (``--help`` for the options)::

    python examples/pursuit_adversaries.py --episodes 200
"""

from __future__ import annotations

import jax.numpy as jnp

LEAD_CAP_S = 600.0
"""Longest look-ahead (s) of the aim point: 40 steps of the 15 s environment step."""


def make(params):
    """The lead-pursuit adversaries of the world ``params`` (a ``CatMouseParams``)."""
    ps, vs = params.adversary_position_scale, params.velocity_scale
    v_max = params.max_speed if params.max_speed is not None else vs  # m/s per axis
    # velocity change of one environment step at full thrust on one axis (m/s)
    dv = params.max_thrust / params.mass * params.substep_dt * params.substeps

    def act(key, obs, env_state):
        # the first 12 values of each adversary's row (docs/spec.md §4): evader offset / ps,
        # evader velocity relative to it / vs, goal offset / ps, own velocity / vs
        to_evader = obs[:, 0:3] * ps  # (K, 3) m
        own_vel = obs[:, 9:12] * vs  # (K, 3) m/s
        evader_vel = obs[:, 3:6] * vs + own_vel
        dist = jnp.linalg.norm(to_evader, axis=-1, keepdims=True)
        lead = jnp.minimum(dist / v_max, LEAD_CAP_S)  # time to close the distance, capped
        aim = to_evader + evader_vel * lead  # where the evader will be
        heading = aim / jnp.maximum(jnp.linalg.norm(aim, axis=-1, keepdims=True), 1e-6)
        want = v_max * heading  # fly at the speed limit towards the aim point
        return jnp.clip((want - own_vel) / dv, -1.0, 1.0)

    return act


def main(argv=None) -> int:
    import argparse
    import os

    from darl.cli import main as darl

    p = argparse.ArgumentParser(description="score the pursuit adversaries with darl evaluate")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--preset", default=None, help="world (smoke, quick, paper); default: paper")
    p.add_argument(
        "--evader", action="append", help="darl evader specs (default: scripted, reactive)"
    )
    p.add_argument("--out", default="runs/examples/pursuit")
    args = p.parse_args(argv)
    cmd = ["evaluate", "--adversaries", f"{os.path.relpath(__file__)}:make"]
    for spec in args.evader or ["scripted", "reactive"]:
        cmd += ["--evader", spec]
    cmd += ["--episodes", str(args.episodes), "--out", args.out]
    cmd += ["--preset", args.preset] if args.preset else []
    print("darl " + " ".join(cmd), flush=True)
    return darl(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
