"""Helpers shared by the adapters: spaces, action checks, host copies, seeding, ``info``.

Outcome vocabulary (every adapter, Gymnasium and PettingZoo, at reset and every step):

* ``info["outcome"]``: ``"running"`` while the env itself has not ended the episode (also when
  an outside wrapper such as Gymnasium's ``TimeLimit`` cuts it: the env cannot know), then
  the episode's result, one of :data:`OUTCOMES` ``"success"`` / ``"partial"`` / ``"failure"``
  (ObstacleAvoidance: success = goal reached, anything else failure; CatMouse: success = goal
  and back to the start, partial = goal only, failure = neither).
* ``info["cause_name"]``: why it ended, ``running`` / ``goal`` / ``collision`` /
  ``out_of_bounds`` / ``timeout`` (``info["cause"]`` its integer).
* ``info["result"]`` / ``info["result_name"]``: the result so far (success / partial /
  failure), also while running.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from darl.world import sensing, stage1, stage2
from darl.world.common import CAUSE_NAMES, GOAL, RUNNING, WorldParams
from darl.world.stage1 import ObstacleAvoidanceParams
from darl.world.stage2 import FAILURE, RESULT_NAMES, SUCCESS, CatMouseParams

ACTION_SHAPE = (3,)
#: ``info["outcome"]`` values of every adapter
OUTCOMES = ("running", *RESULT_NAMES)


def evader_observation_space(params: WorldParams) -> spaces.Box:
    """Box of the evader observation: 6 unbounded values (goal offset, velocity), then the
    m² proximity histogram in [0, 1]."""
    n = params.evader_obs_dim
    low = np.zeros(n, np.float32)
    high = np.ones(n, np.float32)
    low[:6], high[:6] = -np.inf, np.inf
    return spaces.Box(low=low, high=high, shape=(n,), dtype=np.float32)


def action_space() -> spaces.Box:
    """Normalised thrust per axis, Box(-1, 1, (3,), float32)."""
    return spaces.Box(low=-1.0, high=1.0, shape=ACTION_SHAPE, dtype=np.float32)


def as_action(action, name: str = "action") -> np.ndarray:
    """``action`` as a float32 (3,) array; ValueError naming ``name`` when it is not one.

    Non-finite values are left for the world's sanitiser (NaN -> 0, +-inf -> +-1, clip)."""
    try:
        a = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"{name} must be a float array of shape {ACTION_SHAPE}, got {action!r}"
        ) from e
    if a.shape != ACTION_SHAPE:
        raise ValueError(f"{name} must have shape {ACTION_SHAPE}, got {a.shape}")
    return a


def to_python(tree: dict) -> dict:
    """Host copies of a dict of (device) arrays: 0-d -> Python scalars, others -> writable
    NumPy arrays."""
    out = {}
    for k, v in tree.items():
        v = np.asarray(v)
        out[k] = v.item() if v.ndim == 0 else np.array(v)
    return out


def episode_key(np_random: np.random.Generator) -> jax.Array:
    """A fresh JAX key from a uint32 drawn from ``np_random``."""
    return jax.random.key(int(np_random.integers(0, 2**32, dtype=np.uint64)))


def stage1_info(state: stage1.Stage1State, params: ObstacleAvoidanceParams) -> dict:
    """The step-info keys computed from a state (used at reset, cause "running")."""
    pts = sensing.body_points(
        state.obstacles, params.body_radius, params.points_per_body, params.point_layout
    )
    return {
        "evader_pos": state.pos,
        "evader_vel": state.vel,
        "obstacle_pos": state.obstacles,
        "obstacle_vel": jnp.zeros_like(state.obstacles),
        "obstacle_active": state.active,
        "goal": state.goal,
        "distance": jnp.linalg.norm(state.goal - state.pos),
        "min_obstacle_distance": sensing.min_distance(state.pos, pts, state.active),
        "cause": jnp.asarray(RUNNING, jnp.int32),
        "num_obstacles": jnp.sum(state.active).astype(jnp.int32),
        "t": state.t,
    }


def stage1_names(info: dict) -> dict:
    """Adds ``result`` (2 goal reached, else 0), ``result_name``, ``outcome``, ``cause_name``
    to a host info dict of Stage I (see the module docstring)."""
    info["result"] = SUCCESS if info["cause"] == GOAL else FAILURE
    return _names(info)


def stage2_info(state: stage2.Stage2State, params: CatMouseParams) -> dict:
    """The step-info keys computed from a state (used at reset: cause running, result 0)."""
    pts = sensing.body_points(
        state.adv_pos, params.body_radius, params.points_per_body, params.point_layout
    )
    return {
        "evader_pos": state.evader_pos,
        "evader_vel": state.evader_vel,
        "adversary_pos": state.adv_pos,
        "adversary_vel": state.adv_vel,
        "adversary_active": state.adv_active,
        "adversary_distance": jnp.linalg.norm(state.adv_pos - state.evader_pos, axis=-1),
        "goal": state.goal,
        "goal_index": state.goal_index,
        "distance": jnp.linalg.norm(state.goal - state.evader_pos),
        "min_adversary_distance": sensing.min_distance(state.evader_pos, pts, state.adv_active),
        "cause": jnp.asarray(RUNNING, jnp.int32),
        "result": jnp.minimum(state.goal_index, 2).astype(jnp.int32),
        "t": state.t,
    }


def stage2_names(info: dict) -> dict:
    """Adds ``result_name``, ``outcome`` and ``cause_name`` to a host info dict of Stage II."""
    return _names(info)


def _names(info: dict) -> dict:
    info["result_name"] = RESULT_NAMES[info["result"]]
    info["cause_name"] = CAUSE_NAMES[info["cause"]]
    info["outcome"] = "running" if info["cause"] == RUNNING else info["result_name"]
    return info
