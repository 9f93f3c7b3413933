"""A plugin evader: fly to the goal at the speed limit, sidestep the nearest body it senses.

darl plays it through the ``module:callable`` plugin interface (see
``darl.evaluate.plugins``): ``make(params)`` is called once with the episode's
``CatMouseParams`` and returns ``act(key, obs, env_state) -> action``, the evader's
normalised thrust, shape (3,), in [-1, 1]. The rule reads only the evader's observation, the
(6 + m²,) vector a learned evader sees:

* ``obs[0:3]``: (goal - position) / goal_distance;
* ``obs[3:6]``: velocity / velocity_scale;
* ``obs[6:6 + m²]``: the m × m proximity histogram, the value at ``6 + a·m + e`` is
  1 - d / sensor_range of the closest body point in azimuth bin a and elevation bin e (0: none
  within the sensor range).

Score it with ``darl evaluate`` (the spec is the file path, or the module name with the
folder on ``PYTHONPATH``)::

    darl evaluate --evader examples/sidestep_evader.py:make --adversaries experts
    PYTHONPATH=examples darl evaluate --evader sidestep_evader:make

or run this file, which compares it with darl's go-to-goal evader (``--help`` for the
options)::

    python examples/sidestep_evader.py --episodes 200
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

AVOID_RANGE_M = 9.0
"""A body whose closest point is nearer than this (m) is avoided (the sensor sees 10 m)."""
SIDESTEP_GAIN = 2.0
"""Weight of the sideways step against the unit vector to the goal, at contact."""
BACKOFF_GAIN = 1.5
"""Weight of flying straight away from the body, at contact (it grows as distance²)."""


def bin_directions(m: int) -> np.ndarray:
    """(m², 3) unit vectors to the centres of the histogram's bins, row ``a·m + e``."""
    az = -math.pi + (np.arange(m) + 0.5) * 2 * math.pi / m
    el = -math.pi / 2 + (np.arange(m) + 0.5) * math.pi / m
    a, e = np.meshgrid(az, el, indexing="ij")  # [a, e]: the histogram's flattening order
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
    return d.reshape(m * m, 3).astype(np.float32)


def _unit(v):
    return v / jnp.maximum(jnp.linalg.norm(v), 1e-6)


def make(params):
    """The sidestep evader of the world ``params`` (a ``CatMouseParams``)."""
    m = params.histogram_bins
    dirs = jnp.asarray(bin_directions(m))
    v_max = params.max_speed if params.max_speed is not None else params.velocity_scale
    # velocity change of one environment step at full thrust on one axis (m/s)
    dv = params.max_thrust / params.mass * params.substep_dt * params.substeps

    def act(key, obs, env_state):
        to_goal = _unit(obs[0:3])
        vel = obs[3:6] * params.velocity_scale  # m/s
        hist = obs[6 : 6 + m * m]  # with a histogram stack, the newest comes first
        i = jnp.argmax(hist)  # the bin of the nearest sensed point
        dist = params.sensor_range * (1.0 - hist[i])  # m to that point
        near = (hist[i] > 0) & (dist < AVOID_RANGE_M)
        w = jnp.where(near, 1.0 - dist / AVOID_RANGE_M, 0.0)  # 0 far ... 1 at contact
        body = dirs[i]  # unit vector towards the body
        # the body's direction without its component along the goal: step the other way
        across = body - jnp.dot(body, to_goal) * to_goal
        fallback = jnp.cross(to_goal, jnp.array([0.0, 0.0, 1.0]))  # body dead ahead
        fallback = jnp.where(jnp.linalg.norm(fallback) < 1e-3, jnp.array([0.0, 1.0, 0.0]), fallback)
        side = -_unit(jnp.where(jnp.linalg.norm(across) > 1e-3, across, fallback))
        ahead = jnp.dot(body, to_goal) > -0.3  # only bodies in front block the way
        heading = to_goal + jnp.where(ahead, SIDESTEP_GAIN * w, 0.0) * side
        heading = heading - BACKOFF_GAIN * w * w * body
        want = v_max * _unit(heading)
        return jnp.clip((want - vel) / dv, -1.0, 1.0)

    return act


def main(argv=None) -> int:
    import argparse
    import os

    from darl.cli import main as darl

    p = argparse.ArgumentParser(description="score the sidestep evader with darl evaluate")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--preset", default=None, help="world (smoke, quick, paper); default: paper")
    p.add_argument(
        "--adversaries", action="append", help="darl adversary specs (default: zero, experts)"
    )
    p.add_argument("--out", default="runs/examples/sidestep")
    args = p.parse_args(argv)
    here = os.path.relpath(__file__)
    cmd = ["evaluate", "--evader", "scripted", "--evader", f"{here}:make"]
    for spec in args.adversaries or ["zero", "experts"]:
        cmd += ["--adversaries", spec]
    cmd += ["--episodes", str(args.episodes), "--out", args.out]
    cmd += ["--preset", args.preset] if args.preset else []
    print("darl " + " ".join(cmd), flush=True)
    return darl(cmd)


if __name__ == "__main__":
    raise SystemExit(main())
