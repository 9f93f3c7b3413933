"""RGB frames of an episode for the adapters' ``render_mode="rgb_array"`` (NumPy only).

A frame is an ``(H, W, 3)`` uint8 image (default 256 x 512) of two orthographic views side by
side: left the x-y plane (Hill frame: x radial, up; y along-track, right), right the x-z plane
(z cross-track, right). Drawn in each view:

* the evader's trajectory so far (blue line) and the evader (blue disc),
* the goal(s): rings of the goal radius; the current goal green, a later / earlier one grey,
* obstacles or adversaries (red discs of the body radius; grey when inactive / departed).

The scale (pixels per metre) is fixed per episode from the start, the goals and the bodies at
reset (a 25 % margin), so a video does not zoom; points outside the view are clamped to its
border. Bodies smaller than 3 px are drawn with 3 px. Drawing is a few vectorised NumPy
operations per body (about a millisecond per frame).
"""

from __future__ import annotations

import numpy as np

BACKGROUND = (250, 250, 250)
BORDER = (200, 200, 200)
EVADER = (31, 119, 180)
TRAIL = (120, 170, 215)
GOAL = (44, 160, 44)
OTHER_GOAL = (170, 170, 170)
BODY = (214, 39, 40)
INACTIVE = (190, 150, 150)
MIN_RADIUS_PX = 3.0
#: the two views: (horizontal axis, vertical axis) indices into (x, y, z)
VIEWS = ((1, 0), (1, 2))


class EpisodeCanvas:
    """Per-episode view and drawing of frames (see the module docstring).

    ``height`` / ``width``: frame size in pixels (each of the two views is ``width // 2`` wide,
    both at least 16 px); ``points``: (N, 3) positions in m that must be in view (start, goals,
    bodies at reset)."""

    def __init__(self, points, height: int = 256, width: int = 512):
        if not isinstance(height, int) or height < 16:
            raise ValueError(f"height must be an integer >= 16 px, got {height!r}")
        if not isinstance(width, int) or width < 32:
            raise ValueError(f"width must be an integer >= 32 px, got {width!r}")
        self.height, self.width = height, width
        self.view_w = width // 2
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        half = 0.5 * float(np.max(hi - lo)) * 1.25 + 2.0  # m
        self.scale = (min(self.view_w, height) / 2 - 2) / half  # px per m

    def to_px(self, pos, view: int) -> np.ndarray:
        """(N, 3) positions (m) -> (N, 2) pixel coordinates (column, row) in ``view`` (0 / 1),
        clamped to the view."""
        h, v = VIEWS[view]
        p = np.asarray(pos, np.float64).reshape(-1, 3) - self.centre
        col = self.view_w / 2 + p[:, h] * self.scale
        row = self.height / 2 - p[:, v] * self.scale
        col = np.clip(col, 1, self.view_w - 2) + view * self.view_w
        row = np.clip(row, 1, self.height - 2)
        return np.stack([col, row], axis=1)

    # ------------------------------------------------------------------ primitives

    def _disc(self, img, c, r, color, ring: float | None = None):
        x0, x1 = int(max(c[0] - r - 1, 0)), int(min(c[0] + r + 2, self.width))
        y0, y1 = int(max(c[1] - r - 1, 0)), int(min(c[1] + r + 2, self.height))
        if x0 >= x1 or y0 >= y1:
            return
        yy, xx = np.mgrid[y0:y1, x0:x1]
        d2 = (xx - c[0]) ** 2 + (yy - c[1]) ** 2
        mask = d2 <= r * r
        if ring is not None:
            mask &= d2 >= (r - ring) ** 2
        img[y0:y1, x0:x1][mask] = color

    def _polyline(self, img, px, color):
        if len(px) < 2:
            return
        seg = np.diff(px, axis=0)
        n = np.maximum(np.ceil(np.abs(seg).max(axis=1)), 1).astype(int)
        idx = np.repeat(np.arange(len(seg)), n)
        frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        pts = px[idx] + seg[idx] * frac[:, None]
        cols = np.clip(np.rint(pts[:, 0]).astype(int), 0, self.width - 1)
        rows = np.clip(np.rint(pts[:, 1]).astype(int), 0, self.height - 1)
        img[rows, cols] = color

    # ------------------------------------------------------------------ frame

    def frame(
        self,
        trail,
        goals,
        current_goal: int,
        bodies,
        active,
        goal_radius: float,
        body_radius: float,
    ) -> np.ndarray:
        """The frame: ``trail`` (T, 3) evader positions so far (the last one is the evader,
        m), ``goals`` (G, 3) m with ``current_goal`` the index of the current one,
        ``bodies`` (K, 3) m with ``active`` (K,) bool, radii in m."""
        img = np.empty((self.height, self.width, 3), np.uint8)
        img[:] = BACKGROUND
        img[:, self.view_w - 1 : self.view_w + 1] = BORDER
        trail = np.asarray(trail, np.float64).reshape(-1, 3)
        goals = np.asarray(goals, np.float64).reshape(-1, 3)
        bodies = np.asarray(bodies, np.float64).reshape(-1, 3)
        active = np.asarray(active, bool).reshape(-1)
        r_goal = max(goal_radius * self.scale, MIN_RADIUS_PX + 1)
        r_body = max(body_radius * self.scale, MIN_RADIUS_PX)
        for view in (0, 1):
            for i, g in enumerate(self.to_px(goals, view)):
                color = GOAL if i == current_goal else OTHER_GOAL
                self._disc(img, g, r_goal, color, ring=2.0)
            self._polyline(img, self.to_px(trail, view), TRAIL)
            for b, on in zip(self.to_px(bodies, view), active, strict=True):
                self._disc(img, b, r_body, BODY if on else INACTIVE)
            if len(trail):
                self._disc(img, self.to_px(trail[-1:], view)[0], MIN_RADIUS_PX + 1, EVADER)
        return img


class TrailRecorder:
    """What an adapter keeps for frames: the canvas of the episode and the evader's
    positions so far (one (3,) copy per step, m)."""

    def __init__(self, height: int = 256, width: int = 512):
        self.height, self.width = height, width
        self.canvas: EpisodeCanvas | None = None
        self.trail: list[np.ndarray] = []
        self.goals: np.ndarray | None = None

    def start(self, evader_pos, goals, bodies) -> None:
        """A new episode: ``goals`` (G, 3), ``bodies`` (K, 3), m."""
        start = np.array(evader_pos, np.float64).reshape(3)
        self.goals = np.asarray(goals, np.float64).reshape(-1, 3)
        pts = np.concatenate([start[None], self.goals, np.asarray(bodies).reshape(-1, 3)])
        self.canvas = EpisodeCanvas(pts, self.height, self.width)
        self.trail = [start]

    def add(self, evader_pos) -> None:
        self.trail.append(np.array(evader_pos, np.float64).reshape(3))

    def frame(self, current_goal, bodies, active, goal_radius, body_radius) -> np.ndarray:
        if self.canvas is None:
            raise RuntimeError("render() called before reset(); call reset() first")
        return self.canvas.frame(
            np.stack(self.trail), self.goals, current_goal, bodies, active, goal_radius, body_radius
        )


RENDER_MODES = ["rgb_array"]


def check_render_mode(render_mode, name: str = "render_mode") -> None:
    """ValueError naming ``name`` unless ``render_mode`` is None or one of RENDER_MODES."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"{name} must be one of {RENDER_MODES} or None, got {render_mode!r}")
