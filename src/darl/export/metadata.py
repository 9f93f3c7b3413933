"""What an exported model states about itself: the ``metadata_props`` of ``darl export``.

Every key starts with ``darl.``; every value is a string (ONNX metadata is string to string).
A user needs the observation layout (sizes, order, scales, units), the action's meaning and
limits, the network (activation, output type, weight precision) and the provenance (darl's
version, the run, the sha256 of its ``config.json``). :func:`metadata` builds the dict;
:func:`observation_layout` the layout, as text and as JSON (a list of segments
``{name, start, size, scale, unit, meaning}``).

Observations (docs/spec.md §3, :mod:`darl.world.common`, :mod:`darl.world.sensing`,
:mod:`darl.world.stage2`), Hill frame (x radial, y along-track, z cross-track), float32:

* evader, 6 + m² values: ``(goal - p) / goal_distance`` (3, m / m), ``v / velocity_scale``
  (3, (m/s) / (m/s)), then the m × m polar proximity histogram of the bodies' surface points
  within ``sensor_range`` (bin ``azimuth_bin * m + elevation_bin``, azimuth ``atan2(y, x)`` in
  [-pi, pi), elevation ``asin(z / r)`` in [-pi/2, pi/2], value ``1 - d / sensor_range`` of the
  closest point in the bin, 0 when empty), in [0, 1];
* adversary i, 12 + 6 (K - 1) values: ``(p_e - p_i) / s_p``, ``(v_e - v_i) / s_v``,
  ``(g - p_i) / s_p``, ``v_i / s_v``, then for every other adversary j (in index order)
  ``(p_j - p_i) / s_p``, ``(v_j - v_i) / s_v``; s_p = ``adversary_position_scale`` (60 m),
  s_v = ``velocity_scale`` (0.015 m/s).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from darl.agents.sac_config import actor_hidden
from darl.evaluate.onnx_format import (
    FORMAT,
    KEY_FORMAT,
    KEY_HISTOGRAM_BINS,
    KEY_OBS_DIM,
    KEY_ROLE,
)

FRAME = "Hill frame: x radial (away from Earth), y along-track, z cross-track"


def _seg(name, start, size, scale, unit, meaning) -> dict:
    return dict(name=name, start=start, size=size, scale=scale, unit=unit, meaning=meaning)


def evader_layout(world) -> list[dict]:
    """Segments of the evader observation of ``world`` (a
    :class:`~darl.world.common.WorldParams`)."""
    m = world.histogram_bins
    return [
        _seg("goal_offset", 0, 3, world.goal_distance, "m",
             f"(goal - evader position) / {world.goal_distance:g} m, x y z"),
        _seg("velocity", 3, 3, world.velocity_scale, "m/s",
             f"evader velocity / {world.velocity_scale:g} m/s, x y z"),
        _seg("proximity_histogram", 6, m * m, world.sensor_range, "m",
             f"{m} x {m} polar histogram: value at index 6 + a * {m} + e is 1 - d / "
             f"{world.sensor_range:g} m of the closest body surface point (d its distance) "
             f"with azimuth atan2(y, x) in bin a of {m} equal bins over [-pi, pi) and "
             f"elevation asin(z / d) in bin e of {m} over [-pi/2, pi/2], 0 when none is "
             f"within {world.sensor_range:g} m; bodies are spheres of {world.body_radius:g} m "
             f"sampled at {world.points_per_body} points"),
    ]  # fmt: skip


def adversary_layout(world) -> list[dict]:
    """Segments of one adversary's observation of ``world`` (a
    :class:`~darl.world.stage2.CatMouseParams` with K = ``num_adversaries``)."""
    ps, vs = world.adversary_position_scale, world.velocity_scale
    out = [
        _seg("evader_offset", 0, 3, ps, "m", f"(evader position - own position) / {ps:g} m"),
        _seg("evader_velocity", 3, 3, vs, "m/s", f"(evader velocity - own velocity) / {vs:g} m/s"),
        _seg("goal_offset", 6, 3, ps, "m", f"(evader's current goal - own position) / {ps:g} m"),
        _seg("velocity", 9, 3, vs, "m/s", f"own velocity / {vs:g} m/s"),
    ]
    for r in range(max(world.num_adversaries - 1, 0)):
        s = 12 + 6 * r
        other = f"other adversary {r} (the others in index order, skipping this one)"
        out += [
            _seg(f"other_{r}_offset", s, 3, ps, "m", f"({other} position - own) / {ps:g} m"),
            _seg(
                f"other_{r}_velocity", s + 3, 3, vs, "m/s",
                f"({other} velocity - own) / {vs:g} m/s",
            ),
        ]  # fmt: skip
    return out


def layout_text(segments: list[dict]) -> str:
    """One line per segment: ``[start:end] name: meaning``."""
    rows = [
        f"[{s['start']}:{s['start'] + s['size']}] {s['name']}: {s['meaning']}" for s in segments
    ]
    return "; ".join(rows) + f". Float32, {FRAME}."


def config_sha256(run_dir: str | Path) -> str:
    """sha256 (hex) of the run's ``config.json`` bytes; FileNotFoundError naming it."""
    path = Path(run_dir).expanduser() / "config.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} does not exist: the exported model states the sha256 of the run's "
            "training config (every darl training run writes config.json)"
        )
    return hashlib.sha256(path.read_bytes()).hexdigest()


def metadata(
    *,
    role: str,
    policy: str,
    world,
    segments: list[dict],
    sac_config,
    run: dict,
    config_sha: str,
    config_json: str,
) -> dict[str, str]:
    """The ``metadata_props`` of an exported policy (module docstring).

    ``role``: ``"evader"`` or ``"adversary"``; ``policy``: ``"evader"`` or ``"adversary k"``;
    ``world``: the params the policy was trained in (observation scales, thrust); ``segments``:
    its observation layout; ``sac_config``: the actor's :class:`~darl.agents.sac.SACConfig`;
    ``run``: :func:`darl.evaluate.loaders.describe_run`'s dict.
    """
    import darl

    obs_dim = sum(s["size"] for s in segments)
    bf16 = sac_config.matmul_dtype == "bfloat16"
    log_std = (
        "sin of the last layer's second half, in [-1, 1]"
        if sac_config.output == "sine"
        else "the last layer's second half clipped to [-20, 2]"
    )
    meta = {
        KEY_FORMAT: FORMAT,
        "darl.version": darl.__version__,
        KEY_ROLE: role,
        "darl.policy": policy,
        "darl.method": run["method"],
        "darl.stage": run["stage"],
        "darl.env_steps": run["env_steps"],
        "darl.preset": run["preset"],
        "darl.seed": run["seed"],
        "darl.run_dir": run["dir"],
        "darl.config_sha256": config_sha,
        "darl.config_json": config_json,
        KEY_OBS_DIM: obs_dim,
        "darl.obs_layout": layout_text(segments),
        "darl.obs_layout_json": json.dumps(segments),
        "darl.frame": FRAME,
        "darl.action": (
            "output 'action' (batch, 3): normalised thrust per Hill axis x y z in [-1, 1], the "
            f"mean action tanh(mean); the env applies thrust = action * {world.max_thrust:g} N "
            f"per axis on a {world.mass:g} kg body, held for one step of {world.dt:g} s"
        ),
        "darl.action_low": -1.0,
        "darl.action_high": 1.0,
        "darl.max_thrust_n": world.max_thrust,
        "darl.mass_kg": world.mass,
        "darl.step_s": world.dt,
        "darl.outputs": (
            "action = tanh(mean) (batch, 3); log_std (batch, 3), pre-squash, "
            f"{log_std}; mean (batch, 3), pre-squash mu. A sample of the policy is "
            "tanh(mean + exp(log_std) * eps), eps ~ N(0, I)"
        ),
        "darl.hidden": ",".join(str(h) for h in actor_hidden(sac_config)),
        "darl.activation": sac_config.activation,
        "darl.output": sac_config.output,
        "darl.trained_matmul_dtype": sac_config.matmul_dtype,
        "darl.weights": (
            "float32: hidden kernels rounded to bfloat16 as trained, biases and output "
            "layer float32"
            if bf16
            else "float32 as trained"
        ),
    }
    if role == "evader":
        meta[KEY_HISTOGRAM_BINS] = world.histogram_bins
        meta["darl.sensor_range_m"] = world.sensor_range
    else:
        meta["darl.num_adversaries"] = world.num_adversaries
    return {k: str(v) for k, v in meta.items()}
