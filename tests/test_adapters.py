"""Gymnasium / PettingZoo adapters (darl.envs.gym_envs, darl.envs.catmouse_v0)."""

from __future__ import annotations

import re
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import darl  # noqa: F401  (registers the gymnasium ids)
from darl.bench import adapters as adapter_bench
from darl.envs import catmouse_v0
from darl.envs.gym_envs import CatMouseVsExpertsEnv, ObstacleAvoidanceEnv
from darl.world.common import CAUSE_NAMES
from darl.world.stage2 import RESULT_NAMES, TEST_PROTOCOL

OA_ID = "darl/ObstacleAvoidance-v0"
CM_ID = "darl/CatMouseVsExperts-v0"

# Warnings the checkers always raise for these envs, by design (unbounded observation values
# as specified, heterogeneous agents, the agent name "evader", a wrapped env given on purpose).
BENIGN = (
    "infinity",
    "different from the unwrapped version",
    "different observation space sizes",
    "Observations are different shapes",
    "<descriptor>_<number>",
)


def _run_without_bad_warnings(fn, *args, **kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn(*args, **kwargs)
    bad = [str(w.message) for w in caught if not any(b in str(w.message) for b in BENIGN)]
    assert not bad, bad


@pytest.fixture(scope="module")
def oa_env():
    env = gymnasium.make(OA_ID)
    yield env
    env.close()


@pytest.fixture(scope="module")
def cm_env():
    env = gymnasium.make(CM_ID)
    yield env
    env.close()


# ----------------------------------------------------------------------------- gymnasium


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_check_env(env_id, oa_env, cm_env):
    env = oa_env if env_id == OA_ID else cm_env
    _run_without_bad_warnings(check_env, env.unwrapped)
    _run_without_bad_warnings(check_env, env)


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_spaces(env_id, oa_env, cm_env):
    env = oa_env if env_id == OA_ID else cm_env
    n = env.unwrapped.params.evader_obs_dim
    assert env.observation_space.shape == (n,) and env.observation_space.dtype == np.float32
    assert np.all(env.observation_space.low[:6] == -np.inf)
    assert np.all(env.observation_space.high[:6] == np.inf)
    assert np.all(env.observation_space.low[6:] == 0) and np.all(
        env.observation_space.high[6:] == 1
    )
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (3,), np.float32)


def test_obstacle_info_and_override():
    env = gymnasium.make(OA_ID, num_obstacles=3)
    obs, info = env.reset(seed=3)
    assert info["num_obstacles"] == 3 and int(info["obstacle_active"].sum()) == 3
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert isinstance(reward, float) and terminated is False and truncated is False
    assert info["num_obstacles"] == 3
    assert info["outcome"] == "running" and info["cause_name"] in CAUSE_NAMES
    for key in ("evader_pos", "evader_vel", "goal"):
        assert info[key].shape == (3,)
    assert info["obstacle_pos"].shape == info["obstacle_vel"].shape == (5, 3)
    # the count of one episode can be set at reset, without a new parameter set
    _, info = env.reset(options={"num_obstacles": 1})
    assert info["num_obstacles"] == 1
    with pytest.raises(ValueError, match="num_obstacles"):
        env.reset(options={"num_obstacles": 6})
    env.close()


def test_max_speed_none_and_episode_end():
    env = gymnasium.make(OA_ID, max_speed=None, max_steps=3)
    assert env.unwrapped.params.max_speed is None
    env.reset(seed=0)
    for _ in range(2):
        *_, terminated, truncated, info = env.step(np.ones(3))
        assert not (terminated or truncated)
    *_, terminated, truncated, info = env.step(np.ones(3))
    assert truncated and not terminated and info["cause_name"] == "timeout"
    assert info["outcome"] == info["result_name"] == "failure"
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.unwrapped.step(np.zeros(3))
    env.reset()
    env.step(np.zeros(3))  # usable again after reset
    env.close()


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_unknown_override(env_id):
    with pytest.raises(ValueError, match="bogus_field") as err:
        gymnasium.make(env_id, bogus_field=1)
    assert "max_steps" in str(err.value)  # lists the allowed fields


def test_invalid_override_value():
    with pytest.raises(ValueError, match="num_obstacles"):
        ObstacleAvoidanceEnv(num_obstacles=9)
    with pytest.raises(ValueError, match="render_mode"):
        ObstacleAvoidanceEnv(render_mode="human")


def test_step_before_reset():
    with pytest.raises(gymnasium.error.ResetNeeded):
        ObstacleAvoidanceEnv().step(np.zeros(3))


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_wrong_action_shape(env_id, oa_env, cm_env):
    env = oa_env if env_id == OA_ID else cm_env
    env.reset(seed=0)
    for bad in (np.zeros(4), np.zeros((1, 3)), 0.5):
        with pytest.raises(ValueError, match=re.escape("action must have shape (3,)")):
            env.step(bad)
    with pytest.raises(ValueError, match="action"):
        env.step("left")
    env.step(np.zeros(3))  # the episode is not spoiled by rejected actions


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_non_finite_actions(env_id, oa_env, cm_env):
    env = oa_env if env_id == OA_ID else cm_env
    env.reset(seed=5)
    weird = [np.array([np.nan, np.inf, -np.inf]), np.array([np.nan] * 3), [7.0, -3.0, np.nan]]
    got = []
    for a in weird:
        obs, reward, *_ = env.step(a)
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        got.append(obs)
    # documented rule: NaN -> 0, +-inf -> +-1, clip
    env.reset(seed=5)
    for a, obs in zip([[0, 1, -1], [0, 0, 0], [1, -1, 0]], got, strict=True):
        np.testing.assert_array_equal(env.step(np.array(a, np.float32))[0], obs)


@pytest.mark.parametrize("env_id", [OA_ID, CM_ID])
def test_same_seed_same_episode(env_id, oa_env, cm_env):
    env1 = oa_env if env_id == OA_ID else cm_env
    env2 = gymnasium.make(env_id)  # another instance, sharing the compiled functions
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (5, 3)).astype(np.float32)
    runs = []
    for env in (env1, env2):
        obs, _ = env.reset(seed=11)
        seq = [obs] + [env.step(a)[0] for a in actions]
        obs2, _ = env.reset()  # the unseeded reset after it is reproducible too
        runs.append(np.stack(seq + [obs2]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(env1.reset(seed=12)[0], runs[0][0])
    env2.close()


def test_vs_experts_protocol_and_info(cm_env):
    assert cm_env.unwrapped.params == TEST_PROTOCOL
    p = CatMouseVsExpertsEnv(max_steps=5).params  # overrides on top of the test protocol
    assert p.max_steps == 5 and p.collision_radius == TEST_PROTOCOL.collision_radius
    assert p.leash_distance is None and p.out_of_bounds is None
    obs, info = cm_env.reset(seed=1)
    for _ in range(3):
        obs, reward, terminated, truncated, info = cm_env.step(np.zeros(3))
    assert isinstance(reward, float) and not terminated and not truncated
    assert info["adversary_pos"].shape == info["adversary_vel"].shape == (2, 3)
    assert info["evader_pos"].shape == info["goal"].shape == (3,)
    assert info["goal_index"] == 0
    assert info["outcome"] == "running" and info["cause_name"] == "running"
    assert info["result_name"] in RESULT_NAMES
    # the experts drive the adversaries (they start at rest)
    assert np.abs(info["adversary_vel"]).max() > 0
    assert np.abs(info["adversary_action"]).max() > 0


# ----------------------------------------------------------------------------- PettingZoo


@pytest.fixture(scope="module")
def par_env():
    return catmouse_v0.parallel_env()


def test_parallel_api(par_env):
    _run_without_bad_warnings(parallel_api_test, par_env, num_cycles=30)


def test_parallel_seed():
    _run_without_bad_warnings(parallel_seed_test, catmouse_v0.parallel_env, num_cycles=30)


def test_aec_api():
    _run_without_bad_warnings(api_test, catmouse_v0.env(), num_cycles=15)


def test_parallel_determinism_and_defaults(par_env):
    other = catmouse_v0.parallel_env()
    assert par_env.possible_agents == ["evader", "adversary_0", "adversary_1"]
    assert par_env.metadata["name"] == "catmouse_v0"
    outs = []
    for env in (par_env, other):
        obs, infos = env.reset(seed=4)
        acts = {a: np.full(3, 0.3 * (i + 1), np.float32) for i, a in enumerate(env.agents)}
        obs2, rew, *_ = env.step(acts)
        outs.append((obs, obs2, rew))
    for a in par_env.possible_agents:
        np.testing.assert_array_equal(outs[0][0][a], outs[1][0][a])
        np.testing.assert_array_equal(outs[0][1][a], outs[1][1][a])
        assert outs[0][2][a] == outs[1][2][a] and isinstance(outs[0][2][a], float)


def test_parallel_missing_agent_is_zero_thrust_and_bad_actions(par_env):
    par_env.reset(seed=2)
    explicit = par_env.step({a: np.zeros(3) for a in par_env.agents})[0]
    par_env.reset(seed=2)
    missing = par_env.step({"evader": np.zeros(3)})[0]
    for a in par_env.possible_agents:
        np.testing.assert_array_equal(explicit[a], missing[a])
    with pytest.raises(ValueError, match=re.escape("actions['adversary_1'] must have shape (3,)")):
        par_env.step({"adversary_1": np.zeros(2)})
    with pytest.raises(ValueError, match="nobody"):
        par_env.step({"nobody": np.zeros(3)})
    obs, *_ = par_env.step({"evader": [np.nan, np.inf, -np.inf]})
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    with pytest.raises(ValueError, match="bogus"):
        catmouse_v0.parallel_env(bogus=1)


def test_three_adversaries():
    env = catmouse_v0.parallel_env(num_adversaries=3)
    assert env.possible_agents == ["evader", "adversary_0", "adversary_1", "adversary_2"]
    assert env.observation_space("evader").shape == (906,)
    for i in range(3):
        a = f"adversary_{i}"
        assert env.observation_space(a) == gymnasium.spaces.Box(-np.inf, np.inf, (24,), np.float32)
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) == gymnasium.spaces.Box(-1, 1, (3,), np.float32)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents) == set(env.agents)
    assert all(env.observation_space(a).contains(obs[a]) for a in env.agents)
    obs, rew, term, trunc, infos = env.step({})
    assert len(env.agents) == 4 and infos["adversary_2"]["adversary_pos"].shape == (3, 3)


def test_adversary_leaves_then_episode_ends():
    # adversaries start 9-11 m from the evader; the leash is 12 m
    env = catmouse_v0.parallel_env(
        leash_distance=12.0,
        leash_ends_episode=False,  # the adversary leaves alone (the default ends the episode)
        adversary_distance_min=10.0,
        adversary_distance_max=10.0,
        adversary_offset_max=1.0,
        max_steps=60,
    )
    obs, _ = env.reset(seed=0)
    left_at = None
    for t in range(59):
        away = -np.sign(obs["adversary_0"][:3])  # thrust away from the evader
        live = list(env.agents)
        obs, rew, term, trunc, infos = env.step({"adversary_0": away})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(live)
        if term.get("adversary_0"):
            left_at = t
            assert rew["adversary_0"] < -900  # the leash penalty
            assert not term["evader"] and not trunc["evader"]
            assert infos["adversary_0"]["active"] is False
            assert env.agents == ["evader", "adversary_1"]
            break
    assert left_at is not None, "adversary_0 never left"
    obs, rew, term, trunc, infos = env.step({"evader": np.zeros(3)})
    assert "adversary_0" not in obs and set(obs) == {"evader", "adversary_1"}
    assert env.agents == ["evader", "adversary_1"]
    # run out the clock: everyone left is truncated and the agent list empties
    while env.agents:
        obs, rew, term, trunc, infos = env.step({})
    assert trunc == {"evader": True, "adversary_1": True}
    assert infos["evader"]["cause_name"] == "timeout"
    with pytest.raises(RuntimeError, match=re.escape("call reset() first")):
        env.step({})
    env.reset()
    assert env.agents == env.possible_agents


# ----------------------------------------------------------------------------- benchmarks


def test_bench_helpers(oa_env):
    assert adapter_bench.gym_steps_per_second(oa_env, n_steps=30, seed=0) > 0
    assert adapter_bench.pettingzoo_steps_per_second(n_steps=30, seed=0) > 0
