"""Parameters and helpers shared by the Stage I and Stage II environments.

Environment parameters are frozen (hashable) dataclasses: they are passed to the pure
``reset`` / ``step`` functions as static arguments, so one compiled program serves a whole run.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from darl.config import check_float, check_int, replace_checked
from darl.world.dynamics import GOVERNORS, mean_motion
from darl.world.sensing import POINT_LAYOUTS

# End causes (``info["cause"]``)
RUNNING, GOAL, COLLISION, OUT_OF_BOUNDS, TIMEOUT, LEASH = 0, 1, 2, 3, 4, 5
CAUSE_NAMES = ("running", "goal", "collision", "out_of_bounds", "timeout", "leash")


@dataclasses.dataclass(frozen=True)
class WorldParams:
    """Physics, sensing and task constants common to both stages (docs/spec.md §1-§3).

    Units: m, s, kg, N. ``max_speed=None`` turns the speed governor off; ``out_of_bounds=None``
    removes the 60 m cut-off. One step moves the bodies ``substeps × substep_dt`` = 12 s (the
    reference's clock says 15 s per step, but its integration stops at 12 s: docs/spec.md §1);
    ``governor`` is :data:`darl.world.dynamics.GOVERNORS`' choice of speed-governor semantics.
    """

    semi_major_axis: float = 42_164_000.0  # m, GEO [decision]
    mass: float = 2000.0  # kg, every body [ref]
    max_thrust: float = 0.15  # N per axis (paper)
    substep_dt: float = 3.0  # s [ref]
    substeps: int = 4  # per environment step: the bodies move 12 s per step [ref]
    max_speed: float | None = 0.015  # m/s, governor per velocity component [ref]
    governor: str = "reference"  # position rate clipped in the step, velocity at its end [ref]
    velocity_scale: float = 0.015  # m/s, observation normalisation of velocities
    max_steps: int = 1024  # episode limit [ref]
    goal_distance: float = 40.0  # m, start-goal distance (also the observation position scale)
    goal_radius: float = 3.0  # m, goal tolerance
    collision_radius: float = 3.0  # m, training 3 m [ref], test 1 m
    out_of_bounds: float | None = 60.0  # m, episode ends when farther from the goal
    reward_distance_scale: float = 60.0  # m, dense reward -d / scale
    goal_reward: float = 1000.0
    crash_penalty: float = 1000.0
    body_radius: float = 1.0  # m, obstacles and adversaries
    points_per_body: int = 50  # Fibonacci lattice over the whole sphere [decision]
    point_layout: str = "sphere"  # "octant": the reference's one-octant cloud [ref], a defect
    sensor_range: float = 10.0  # m
    histogram_bins: int = 30  # m × m bins [ref]

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        check_float("semi_major_axis", self.semi_major_axis, low=0.0, low_open=True)
        check_float("mass", self.mass, low=0.0, low_open=True)
        check_float("max_thrust", self.max_thrust, low=0.0)
        check_float("substep_dt", self.substep_dt, low=0.0, low_open=True)
        check_int("substeps", self.substeps, low=1, high=1000)
        check_float("max_speed", self.max_speed, low=0.0, low_open=True, optional=True)
        if self.governor not in GOVERNORS:
            raise ValueError(f"governor must be one of {GOVERNORS}, got {self.governor!r}")
        check_float("velocity_scale", self.velocity_scale, low=0.0, low_open=True)
        check_int("max_steps", self.max_steps, low=1)
        check_float("goal_distance", self.goal_distance, low=0.0, low_open=True)
        check_float("goal_radius", self.goal_radius, low=0.0, low_open=True)
        check_float("collision_radius", self.collision_radius, low=0.0)
        check_float("out_of_bounds", self.out_of_bounds, low=0.0, low_open=True, optional=True)
        check_float("reward_distance_scale", self.reward_distance_scale, low=0.0, low_open=True)
        check_float("goal_reward", self.goal_reward)
        check_float("crash_penalty", self.crash_penalty)
        check_float("body_radius", self.body_radius, low=0.0)
        check_int("points_per_body", self.points_per_body, low=1, high=100_000)
        if self.point_layout not in POINT_LAYOUTS:
            raise ValueError(
                f"point_layout must be one of {POINT_LAYOUTS}, got {self.point_layout!r}"
            )
        check_float("sensor_range", self.sensor_range, low=0.0, low_open=True)
        check_int("histogram_bins", self.histogram_bins, low=1, high=1024)

    @property
    def mean_motion(self) -> float:
        """n = sqrt(μ / a³) (rad/s)."""
        return mean_motion(self.semi_major_axis)

    @property
    def dt(self) -> float:
        """Time the bodies move per environment step (s): 12 s by default [ref]."""
        return self.substep_dt * self.substeps

    @property
    def histogram_size(self) -> int:
        return self.histogram_bins * self.histogram_bins

    @property
    def evader_obs_dim(self) -> int:
        """3 (goal / goal_distance) + 3 (velocity / velocity_scale) + m² histogram values."""
        return 6 + self.histogram_size

    def replace(self, **overrides):
        """A copy with some fields changed; unknown names raise a ValueError listing the fields."""
        return replace_checked(self, overrides)


def uniform_direction(key: jax.Array, shape=()) -> jnp.ndarray:
    """Unit vectors uniform on the sphere, shape (*shape, 3)."""
    v = jax.random.normal(key, (*shape, 3))
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return v / jnp.maximum(n, 1e-12)


def uniform_in_ball(key: jax.Array, radius: float, shape=()) -> jnp.ndarray:
    """Points uniform in a ball of ``radius`` (m) centred at 0, shape (*shape, 3)."""
    k1, k2 = jax.random.split(key)
    u = jax.random.uniform(k2, shape) ** (1.0 / 3.0)
    return uniform_direction(k1, shape) * (radius * u)[..., None]


def evader_observation(
    params: WorldParams, pos: jnp.ndarray, vel: jnp.ndarray, goal: jnp.ndarray, hist: jnp.ndarray
) -> jnp.ndarray:
    """``[(goal - p) / goal_distance, v / velocity_scale, H_f]`` (docs/spec.md §3), float32."""
    return jnp.concatenate(
        [(goal - pos) / params.goal_distance, vel / params.velocity_scale, hist], axis=-1
    ).astype(jnp.float32)
