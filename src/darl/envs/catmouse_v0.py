"""PettingZoo adapter of the Stage II cat-and-mouse game (:mod:`darl.world.stage2`).

* :func:`parallel_env` (``**overrides``: :class:`~darl.world.stage2.CatMouseParams` fields on
  the *training* defaults ``CatMouseParams()``, e.g. ``num_adversaries=3``) -> a
  :class:`pettingzoo.ParallelEnv`;
* :func:`raw_env` -> its AEC form (``pettingzoo.utils.conversions.parallel_to_aec``);
* :func:`env` -> ``raw_env`` wrapped in PettingZoo's ``OrderEnforcingWrapper``.

All three also take ``max_cycles`` (PettingZoo's name of the step limit, the same as
``max_steps``; giving both with different values raises ``ValueError``) and
``render_mode=None | "rgb_array"``; ``render(mode=None)`` (RLlib passes the mode) returns None
or a (256, 512, 3) uint8 frame (:mod:`darl.envs.render`).

Agents: ``"evader"``, ``"adversary_0"``, ..., ``"adversary_{K-1}"``. Observations: the
evader's (6 + m²,) vector (goal offset and velocity unbounded, histogram in [0, 1]) and each
adversary's (12 + 6 (K - 1),) vector; actions: thrust Box(-1, 1, (3,), float32) for everyone.

Step semantics:

* ``step(actions)`` takes a dict over (a subset of) ``self.agents``; a live agent missing from
  it gets zero thrust, actions of agents that already left are ignored, names that are not
  agents raise ``ValueError``, as does an action of a shape other than (3,). Values follow the
  world's rule (NaN -> 0, +-inf -> +-1, clipped).
* The returned dicts hold exactly the agents that were live at the start of the step.
* An adversary that leaves the game alone (beyond the leash) is terminated and dropped from
  ``self.agents`` after that step; the game goes on without it.
* When the evader's episode ends (goal twice, collision, out of bounds: terminated; step
  ``max_steps``: truncated), every live agent gets the same flag and ``self.agents`` becomes
  empty. This holds on the step of the time limit too when an adversary leaves on that same
  step: it is terminated, every other live agent truncated.
* Stepping before the first ``reset()``, or with no live agents, raises ``RuntimeError``
  ("call reset() first"). ``reset(options=...)`` takes no options: any raises ``ValueError``
  (except the name ``"options"``, PettingZoo's API-test probe, ignored).
* In a process forked from one that had initialised JAX, ``reset`` / ``step`` raise
  :class:`darl.envs.forksafe.ForkedJaxError` at once (instead of deadlocking).

SuperSuit (its vector envs need one observation shape and a fixed agent set): pad the
adversaries' observations to the evader's length and keep departed agents as zeros::

    import supersuit as ss
    penv = ss.black_death_v3(ss.pad_observations_v0(catmouse_v0.parallel_env()))
    venv = ss.pettingzoo_env_to_vec_env_v1(penv)  # 3 agents -> a 3-env Gymnasium VectorEnv
    venv = ss.concat_vec_envs_v1(venv, 4, num_cpus=0, base_class="gymnasium")

Padded adversary observations are the 12 + 6 (K - 1) values followed by zeros.

Seeding as in :mod:`darl.envs.gym_envs`: ``reset(seed=s)`` seeds a NumPy generator, each reset
draws a uint32 from it for ``jax.random.key``. Infos: every agent's dict holds the shared state
(positions / velocities of every body, goal, goal index, ``cause`` / ``cause_name``,
``result`` / ``outcome``; see :class:`~darl.envs.gym_envs.CatMouseVsExpertsEnv`) plus
``"active"``, whether that agent is still in the game.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from darl.envs.common import (
    action_space,
    as_action,
    episode_key,
    evader_observation_space,
    stage2_info,
    stage2_names,
    to_python,
)
from darl.envs.forksafe import check_not_forked
from darl.envs.render import RENDER_MODES, TrailRecorder, check_render_mode
from darl.world import stage2
from darl.world.stage2 import CatMouseParams

EVADER = "evader"
#: the reset option name PettingZoo's API tests pass (``options={"options": 1}``); ignored
PETTINGZOO_PROBE = "options"


def adversary_name(i: int) -> str:
    return f"adversary_{i}"


@functools.lru_cache(maxsize=32)
def catmouse_functions(params: CatMouseParams):
    """Jitted ``reset(key) -> (key, state, obs, info)`` and
    ``step(key, state, actions) -> (key, state, obs, rewards, terminated, truncated, info)``."""

    def reset_fn(key):
        key, sub = jax.random.split(key)
        state, obs = stage2.reset(sub, params)
        return key, state, obs, stage2_info(state, params)

    def step_fn(key, state, actions):
        key, sub = jax.random.split(key)
        return (key, *stage2.step(sub, state, actions, params))

    return jax.jit(reset_fn), jax.jit(step_fn)


def _check_max_cycles(value) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"max_cycles must be an integer >= 1, got {value!r}")


class CatMouseParallelEnv(ParallelEnv):
    """The cat-and-mouse game as a PettingZoo ParallelEnv (see the module docstring)."""

    metadata = {
        "name": "catmouse_v0",
        "render_modes": RENDER_MODES,
        "render_fps": 30,
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, max_cycles: int | None = None, **overrides):
        check_render_mode(render_mode)
        self.render_mode = render_mode
        if max_cycles is not None:
            _check_max_cycles(max_cycles)
            if overrides.get("max_steps", max_cycles) != max_cycles:
                raise ValueError(
                    "max_cycles is PettingZoo's name for max_steps; got both, and they differ "
                    f"(max_cycles={max_cycles!r}, max_steps={overrides['max_steps']!r})"
                )
            overrides["max_steps"] = int(max_cycles)
        self.params: CatMouseParams = CatMouseParams().replace(**overrides)
        k = self.params.num_adversaries
        self.possible_agents = [EVADER] + [adversary_name(i) for i in range(k)]
        self._index = {a: i - 1 for i, a in enumerate(self.possible_agents)}  # evader -1
        # one space object per agent (seeding one agent's space leaves the others alone)
        self.observation_spaces = {EVADER: evader_observation_space(self.params)}
        self.action_spaces = {EVADER: action_space()}
        for i in range(k):
            self.observation_spaces[adversary_name(i)] = spaces.Box(
                -np.inf, np.inf, shape=(self.params.adversary_obs_dim,), dtype=np.float32
            )
            self.action_spaces[adversary_name(i)] = action_space()
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(6 * (k + 1),), dtype=np.float32)
        self._reset_fn, self._step_fn = catmouse_functions(self.params)
        self.agents: list[str] = []
        self._np_random: np.random.Generator | None = None
        self._key = None
        self._state = None
        self._info: dict | None = None
        self._frames = TrailRecorder()

    @property
    def max_cycles(self) -> int:
        """PettingZoo's name of the step limit (``params.max_steps``). Setting it (as
        ``parallel_api_test`` does) changes the limit, from the current step on; the step is
        compiled anew for the new parameters."""
        return self.params.max_steps

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        _check_max_cycles(value)
        self.params = self.params.replace(max_steps=int(value))
        self._reset_fn, self._step_fn = catmouse_functions(self.params)

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, _ = seeding.np_random()
        return self._np_random

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode. There are no options: any name raises ``ValueError`` (as in the
        Gymnasium envs), except ``"options"``, which PettingZoo's ``api_test`` and
        ``parallel_api_test`` pass to probe the signature and which is ignored."""
        unknown = sorted(set(options or {}) - {PETTINGZOO_PROBE})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; this env takes none")
        check_not_forked()
        if seed is not None:
            self._np_random, _ = seeding.np_random(seed)
        self._key, self._state, obs, info = self._reset_fn(episode_key(self.np_random))
        self.agents = list(self.possible_agents)
        obs, info = jax.device_get((obs, info))
        self._info = info = stage2_names(to_python(info))
        self._frames.start(
            info["evader_pos"], np.stack([info["goal"], info["evader_pos"]]), info["adversary_pos"]
        )
        return self._split_obs(obs, self.agents), self._split_info(info, self.agents)

    def step(self, actions: dict):
        check_not_forked()
        if self._state is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        if not self.agents:
            raise RuntimeError(
                "step() called with no live agents: the episode is over; call reset() first"
            )
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> (3,) array, got {type(actions)}")
        unknown = sorted(set(actions) - set(self.possible_agents))
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown} in actions; agents: {self.agents}")
        k = self.params.num_adversaries
        evader = np.zeros(3, np.float32)
        adversary = np.zeros((k, 3), np.float32)
        live = list(self.agents)
        for agent in live:
            a = actions.get(agent)
            if a is None:
                continue
            a = as_action(a, f"actions[{agent!r}]")
            if agent == EVADER:
                evader = a
            else:
                adversary[self._index[agent]] = a
        self._key, self._state, *out = self._step_fn(
            self._key, self._state, {"evader": evader, "adversary": adversary}
        )
        obs, rewards, terminated, truncated, info = jax.device_get(out)
        self._info = info = stage2_names(to_python(info))
        self._frames.add(info["evader_pos"])
        # the world truncates at t == max_steps unless the evader's episode ended; an adversary
        # leaving on that step is terminated, everyone else still live is truncated
        trunc = bool(truncated) or int(info["t"]) >= self.params.max_steps
        over = bool(terminated["evader"]) or trunc
        rew, term, tru = {}, {}, {}
        for agent in live:
            if agent == EVADER:
                rew[agent] = float(rewards["evader"])
                term[agent] = bool(terminated["evader"])
                tru[agent] = trunc
            else:
                i = self._index[agent]
                rew[agent] = float(rewards["adversary"][i])
                term[agent] = bool(terminated["adversary"][i])
                tru[agent] = trunc and not term[agent]
        if trunc and term[EVADER]:
            tru = dict.fromkeys(live, False)
        if over:
            self.agents = []
        else:
            self.agents = [a for a in live if not (term[a] or tru[a])]
        return self._split_obs(obs, live), rew, term, tru, self._split_info(info, live)

    def _split_obs(self, obs, agents) -> dict:
        out = {}
        for agent in agents:
            i = self._index[agent]
            out[agent] = np.array(obs["evader"] if i < 0 else obs["adversary"][i])
        return out

    def _split_info(self, info: dict, agents) -> dict:
        active = info["adversary_active"]
        out = {}
        for agent in agents:
            i = self._index[agent]
            d = dict(info)
            d["active"] = True if i < 0 else bool(active[i])
            out[agent] = d
        return out

    def state(self) -> np.ndarray:
        """Global state: positions and velocities of the evader and every adversary, (6(K+1),)."""
        if self._state is None:
            raise RuntimeError("state() called before reset()")
        s = jax.device_get(self._state)
        return np.concatenate(
            [s.evader_pos, s.evader_vel, s.adv_pos.ravel(), s.adv_vel.ravel()]
        ).astype(np.float32)

    def render(self, mode: str | None = None):
        """A frame of the game: ``mode`` (default ``self.render_mode``, as RLlib passes it) None
        -> None, ``"rgb_array"`` -> a (256, 512, 3) uint8 image of the bodies, goals and the
        evader's trajectory so far (:mod:`darl.envs.render`)."""
        mode = self.render_mode if mode is None else mode
        check_render_mode(mode, "mode")
        if mode is None:
            return None
        if self._info is None:
            raise RuntimeError("render() called before reset(); call reset() first")
        info = self._info
        return self._frames.frame(
            min(int(info["goal_index"]), 1),
            info["adversary_pos"],
            info["adversary_active"],
            self.params.goal_radius,
            self.params.body_radius,
        )

    def close(self):
        pass


def parallel_env(**overrides) -> CatMouseParallelEnv:
    """The ParallelEnv; ``overrides``: ``CatMouseParams`` fields on the training defaults."""
    return CatMouseParallelEnv(**overrides)


def raw_env(**overrides):
    """The AEC form of :func:`parallel_env` (``parallel_to_aec``), no wrappers."""
    return parallel_to_aec(parallel_env(**overrides))


def env(**overrides):
    """:func:`raw_env` wrapped in PettingZoo's ``OrderEnforcingWrapper``."""
    return wrappers.OrderEnforcingWrapper(raw_env(**overrides))
