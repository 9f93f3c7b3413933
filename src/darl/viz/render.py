"""``darl render``: play one Stage II episode and draw it.

Writes into the output directory

* ``episode.png``: a static 3D figure (:func:`darl.viz.plots.trajectory_png`):
  trajectories, start, goal, the collision spheres (body radius + collision radius) and the
  evader's sensing sphere;
* ``episode.html``: a self-contained interactive replay that works offline (plotly.js and the
  episode data are inlined, nothing is fetched): play / pause, a scrub slider, playback speed,
  the evader, adversaries, current goal, trails, collision and sensing spheres in 3D (m), and
  beside it the evader's m × m proximity histogram at the current step as a heat map
  (azimuth × elevation, degrees; proximity 1 - d/R). Keys: space plays / pauses, ← / → step.
  The URL fragment ``#frame=N`` opens frame N, ``#play`` starts playing and ``#speed=X`` sets
  the speed (0.25, 0.5, 1, 2 or 4), e.g. ``episode.html#frame=10&play&speed=2``.

The page and its JavaScript app are package data, ``darl/viz/assets/replay.html`` and
``replay.js`` (:func:`asset`); this module fills in the title, the plotly figure and the episode.
The episode is a Stage II game (docs/spec.md §4) under the test or training protocol
(docs/spec.md §5); it is the one :func:`darl.world.rollout.jit_rollout_catmouse` plays with
``jax.random.key(seed)`` and a batch of one (so ``seed`` 0 with the scripted evader and the
experts is the episode of ``darl demo``'s ``trajectory.png``).
"""

from __future__ import annotations

import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import numpy as np

from darl.agents.policy import Policy
from darl.evaluate import players
from darl.files import atomic_write_text
from darl.world import stage2
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import jit_rollout_catmouse

PROTOCOLS = ("test", "train")
MAX_FRAMES = 300
"""Default upper bound on the number of replay frames (the stride is chosen to fit)."""
FRAMES_PER_SECOND = 12
"""Replay speed at 1×, frames per second of wall time."""

_EVADER_COLOR = "#1f77b4"
_ADVERSARY_COLORS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
_GOAL_COLOR = "#2ca02c"


def play_episode(
    evader: Policy, adversaries: Policy, params: stage2.CatMouseParams, seed: int
) -> dict[str, Any]:
    """Play one episode; return its recorded states (numpy, only the ``length + 1`` states
    actually reached: the start and one per step) and outcome.

    Keys: ``evader_pos`` (n, 3) m, ``adversary_pos`` (n, K, 3) m, ``goal`` (n, 3) m (the
    current goal), ``adversary_active`` (n, K) bool, ``histogram`` (n, m²) proximities,
    ``result`` / ``cause`` (names), ``length`` (steps), ``evader_return``,
    ``closest_approach`` (m, evader centre to the nearest adversary point), ``evader_delta_v``
    (m/s).
    """
    summ = jit_rollout_catmouse(jax.random.key(int(seed)), params, evader, adversaries, 1, True)
    length = int(summ.length[0])
    n = length + 1
    tr = {k: np.asarray(v[0, :n]) for k, v in summ.trajectory.items()}
    return {
        "evader_pos": tr["evader_pos"].astype(np.float64),
        "adversary_pos": tr["adversary_pos"].astype(np.float64),
        "goal": tr["goal"].astype(np.float64),
        "adversary_active": tr["adversary_active"].astype(bool),
        "histogram": tr["histogram"].astype(np.float64),
        "result": stage2.RESULT_NAMES[int(summ.result[0])],
        "cause": CAUSE_NAMES[int(summ.cause[0])],
        "length": length,
        "evader_return": float(summ.evader_return[0]),
        "closest_approach": float(summ.closest_approach[0]),
        "evader_delta_v": float(summ.evader_delta_v[0]),
    }


def default_stride(num_states: int, max_frames: int = MAX_FRAMES) -> int:
    """The smallest stride (steps per frame) giving at most ``max_frames`` frames for an
    episode of ``num_states`` recorded states (the last state is always a frame)."""
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames}")
    return max(1, math.ceil((num_states - 1) / (max_frames - 1)))


def frame_steps(num_states: int, stride: int) -> np.ndarray:
    """Step indices shown as frames: 0, stride, 2 stride, ... and always the last state."""
    if int(stride) < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    steps = list(range(0, max(num_states - 1, 0), int(stride))) + [max(num_states - 1, 0)]
    return np.asarray(sorted(set(steps)), dtype=np.int64)


def _round(a: np.ndarray, decimals: int = 3) -> list:
    return np.round(np.asarray(a, dtype=np.float64), decimals).tolist()


def _sparse_histograms(hist: np.ndarray) -> list[list[list]]:
    """Per frame ``[indices, values]`` of the non-zero bins (values rounded to 1e-3)."""
    out = []
    for h in hist:
        idx = np.flatnonzero(h > 0)
        out.append([idx.tolist(), np.round(h[idx], 3).tolist()])
    return out


def _scene_range(episode: dict, params: stage2.CatMouseParams) -> list[list[float]]:
    allp = np.concatenate(
        [
            episode["evader_pos"],
            episode["adversary_pos"].reshape(-1, 3),
            episode["goal"],
        ]
    )
    lo, hi = allp.min(0), allp.max(0)
    mid = (lo + hi) / 2
    half = max(float((hi - lo).max()) / 2, params.sensor_range) + 2.0 * (
        params.body_radius + params.collision_radius
    )
    return [[float(m - half), float(m + half)] for m in mid]


def _figure(episode: dict, params: stage2.CatMouseParams, labels, title: str):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    k = episode["adversary_pos"].shape[1]
    m = params.histogram_bins
    fig = make_subplots(
        rows=1,
        cols=2,
        column_widths=[0.64, 0.36],
        horizontal_spacing=0.06,
        specs=[[{"type": "scene"}, {"type": "xy"}]],
        subplot_titles=("", "evader proximity histogram (1 - d/R)"),
    )
    line3 = lambda name, color, width, **kw: go.Scatter3d(
        x=[], y=[], z=[], mode="lines", name=name, line=dict(color=color, width=width), **kw
    )
    # 0: evader trail, 1..K: adversary trails
    fig.add_trace(line3("evader", _EVADER_COLOR, 5), 1, 1)
    for i in range(k):
        fig.add_trace(line3(labels[i], _ADVERSARY_COLORS[i % len(_ADVERSARY_COLORS)], 4), 1, 1)
    marker3 = lambda name, color, size, symbol, **kw: go.Scatter3d(
        x=[],
        y=[],
        z=[],
        mode="markers",
        name=name,
        marker=dict(color=color, size=size, symbol=symbol, line=dict(color="black", width=1)),
        **kw,
    )
    # K+1: evader now, K+2: adversaries now, K+3: current goal
    fig.add_trace(marker3("evader (now)", _EVADER_COLOR, 7, "circle", showlegend=False), 1, 1)
    fig.add_trace(
        marker3("adversaries (now)", [_ADVERSARY_COLORS[0]] * k, 6, "square", showlegend=False),
        1,
        1,
    )
    fig.add_trace(marker3("current goal", _GOAL_COLOR, 8, "diamond"), 1, 1)
    # K+4: collision spheres, K+5: sensing sphere
    fig.add_trace(
        line3(
            f"collision sphere ({params.body_radius + params.collision_radius:g} m)",
            "rgba(214,39,40,0.55)",
            2,
        ),
        1,
        1,
    )
    fig.add_trace(
        line3(f"sensing range ({params.sensor_range:g} m)", "rgba(31,119,180,0.35)", 2), 1, 1
    )
    # static: start and first goal
    start, goal0 = episode["evader_pos"][0], episode["goal"][0]
    fig.add_trace(
        go.Scatter3d(
            x=[start[0]],
            y=[start[1]],
            z=[start[2]],
            mode="markers",
            name="start",
            marker=dict(color="black", size=4),
        ),
        1,
        1,
    )
    fig.add_trace(
        go.Scatter3d(
            x=[goal0[0]],
            y=[goal0[1]],
            z=[goal0[2]],
            mode="markers",
            name="goal",
            marker=dict(color=_GOAL_COLOR, size=4, opacity=0.6),
        ),
        1,
        1,
    )
    centres = lambda n: ((np.arange(n) + 0.5) / n).tolist()
    fig.add_trace(
        go.Heatmap(
            z=np.zeros((m, m)).tolist(),
            x=[-180.0 + 360.0 * c for c in centres(m)],
            y=[-90.0 + 180.0 * c for c in centres(m)],
            zmin=0.0,
            zmax=1.0,
            colorscale="Inferno",
            colorbar=dict(title=dict(text="1 - d/R"), len=0.8),
            name="histogram",
            hovertemplate="azimuth %{x:.0f}°<br>elevation %{y:.0f}°<br>proximity %{z:.2f}"
            "<extra></extra>",
        ),
        1,
        2,
    )
    rng = _scene_range(episode, params)
    axis = lambda label, r: dict(title=dict(text=label), range=r, autorange=False)
    fig.update_layout(
        title=dict(text=title, x=0.01, font=dict(size=15)),
        template="plotly_white",
        margin=dict(l=10, r=10, t=60, b=10),
        legend=dict(x=0.0, y=1.0, bgcolor="rgba(255,255,255,0.7)", font=dict(size=11)),
        uirevision="keep",
        scene=dict(
            xaxis=axis("x radial (m)", rng[0]),
            yaxis=axis("y along-track (m)", rng[1]),
            zaxis=axis("z cross-track (m)", rng[2]),
            aspectmode="cube",
            camera=dict(eye=dict(x=1.4, y=1.4, z=0.8)),
        ),
        xaxis=dict(title=dict(text="azimuth (°)"), range=[-180, 180], constrain="domain"),
        yaxis=dict(
            title=dict(text="elevation (°)"),
            range=[-90, 90],
            scaleanchor="x",
            scaleratio=1.0,
            constrain="domain",
        ),
    )
    return fig


ASSETS = ("replay.html", "replay.js")
"""The replay's page (with the ``__TITLE__``, ``__PLOT__``, ``__DATA__`` and ``__APP__``
placeholders) and its JavaScript app, package data in ``darl/viz/assets/``."""


def asset(name: str) -> str:
    """The text of the package data file ``darl/viz/assets/<name>`` (one of :data:`ASSETS`),
    read through :mod:`importlib.resources` (so it is found in an installed wheel too)."""
    if name not in ASSETS:
        raise ValueError(f"unknown replay asset {name!r}; allowed: {', '.join(ASSETS)}")
    return (resources.files("darl.viz") / "assets" / name).read_text(encoding="utf-8")


def episode_html(
    path: str | os.PathLike,
    episode: dict,
    params: stage2.CatMouseParams,
    labels: tuple[str, ...],
    title: str,
    stride: int,
) -> Path:
    """Write the self-contained interactive replay of ``episode`` (see :func:`play_episode`)
    to ``path`` atomically; frames every ``stride`` steps (plus the last state). Positions are
    stored at every step (rounded to 1 mm), histograms only at the frames (sparse)."""
    import plotly.io as pio

    path = Path(path)
    steps = frame_steps(len(episode["evader_pos"]), stride)
    k = episode["adversary_pos"].shape[1]
    data = {
        "title": title,
        "dt": params.dt,
        "fps": FRAMES_PER_SECOND,
        "length": int(episode["length"]),
        "result": episode["result"],
        "cause": episode["cause"],
        "num_adversaries": int(k),
        "labels": list(labels),
        "colors": list(_ADVERSARY_COLORS),
        "bins": int(params.histogram_bins),
        "sensor_range": float(params.sensor_range),
        "body_radius": float(params.body_radius),
        "danger_radius": float(params.body_radius + params.collision_radius),
        "frames": steps.tolist(),
        "evader": _round(episode["evader_pos"]),
        "adversaries": _round(episode["adversary_pos"]),
        "goal": _round(episode["goal"]),
        "active": episode["adversary_active"].astype(bool).tolist(),
        "hist": _sparse_histograms(episode["histogram"][steps]),
    }
    fig = _figure(episode, params, labels, title)
    plot = pio.to_html(
        fig,
        include_plotlyjs=True,
        full_html=False,
        div_id="darl-episode",
        default_height="100%",
        config={"displaylogo": False, "responsive": True},
        auto_play=False,
    )
    as_json = json.dumps(data, separators=(",", ":"), allow_nan=False)
    html_title = title.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    page = (
        asset("replay.html")
        .replace("__TITLE__", html_title)
        .replace("__APP__", asset("replay.js"))
        .replace("__DATA__", as_json.replace("<", "\\u003c"))
        .replace("__PLOT__", plot)
    )
    atomic_write_text(path, page)
    return path


def render_episode(
    evader_spec: str = "scripted",
    adversary_spec: str = "experts",
    seed: int = 0,
    out_dir: str | os.PathLike = "runs/render",
    protocol: str = "test",
    stride: int | None = None,
    params: stage2.CatMouseParams | None = None,
    preset: str | None = None,
    evader_actions: str = "sample",
    controller: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Play one episode and write ``episode.png`` and ``episode.html`` into ``out_dir``.

    Args:
      evader_spec, adversary_spec: player specs (:mod:`darl.evaluate.players`).
      seed: the episode's PRNG seed (reset and stochastic policies).
      protocol: ``"test"`` (default: 1 m collision, no cut-off, no leash) or ``"train"``
        (3 m collision, 60 m cut-off, 30 m leash); ignored when ``params`` is given.
      preset: play in this config's world (name or TOML path); default: the world of the
        evader's run directory if it is one, else the paper's world
        (:func:`darl.evaluate.players.world_params`).
      stride: steps per replay frame (default: the smallest giving <= 300 frames).
      evader_actions: a learned evader's ``"sample"`` (default) or ``"mean"`` actions.
      controller: a controller directory for the experts (default: the shipped one).

    Returns a dict: ``png`` and ``html`` (Paths), ``result`` (``success`` / ``partial`` /
    ``failure``), ``cause`` (end cause), ``length`` (steps), ``duration_s`` (s of simulated
    time), ``evader_return``, ``closest_approach`` (m), ``evader_delta_v`` (m/s), ``frames``,
    ``stride``, ``seed``, ``protocol``, ``evader``, ``adversaries``.
    """
    from darl.viz.plots import trajectory_png

    if params is None:
        params = players.world_params([evader_spec], protocol, preset)
    if stride is not None and (isinstance(stride, bool) or int(stride) != stride or stride < 1):
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    evader = players.resolve_evader(evader_spec, params, evader_actions)
    shown_actions = players.actions_label(evader_spec, evader_actions)
    adversaries = players.resolve_adversaries(adversary_spec, params, controller)
    labels = players.adversary_labels(adversary_spec, params)
    out = Path(out_dir)
    episode = play_episode(evader, adversaries, params, int(seed))
    n = len(episode["evader_pos"])
    stride = default_stride(n) if stride is None else int(stride)
    # a run directory is named by its last two path parts (e.g. seed0/stage2_darl)
    shown = evader_spec
    if Path(evader_spec).is_dir():
        shown = "/".join(Path(evader_spec).resolve().parts[-2:])
    title = (
        f"{shown}{'' if shown_actions == '-' else f' ({shown_actions})'} vs {adversary_spec} · "
        f"seed {seed} · {protocol} protocol: "
        f"{episode['result']} ({episode['cause']}, {episode['length']} steps)"
    )
    png = trajectory_png(
        out / "episode.png",
        episode["evader_pos"],
        episode["adversary_pos"],
        episode["goal"][0],
        episode["evader_pos"][0],
        params.collision_radius,
        params.sensor_range,
        params.body_radius,
        title=title,
        roles=labels,
    )
    html = episode_html(out / "episode.html", episode, params, labels, title, stride)
    return {
        "png": png,
        "html": html,
        "result": episode["result"],
        "cause": episode["cause"],
        "length": episode["length"],
        "duration_s": episode["length"] * params.dt,
        "evader_return": episode["evader_return"],
        "closest_approach": episode["closest_approach"],
        "evader_delta_v": episode["evader_delta_v"],
        "frames": len(frame_steps(n, stride)),
        "stride": stride,
        "seed": int(seed),
        "protocol": protocol,
        "evader": evader_spec,
        "adversaries": adversary_spec,
        "evader_actions": shown_actions,
    }
