"""The darl envs in worker processes that never ran ``import darl``: SB3's ``SubprocVecEnv``
(its default start method, forkserver), Gymnasium's ``AsyncVectorEnv`` with a spawn context and
RLlib with one remote env runner. Gymnasium 1.x loads no plugins, so a fresh worker knows the
``darl/...`` ids only when it imports darl; the ``darl:`` form (``"darl:darl/..."``) makes
Gymnasium import it first, and an RLlib env creator imports it itself. (And
``make_sb3_vec_env``, one process, takes that form too.)

Marked ``clients`` (``pytest -m clients``); each test is skipped when its client is absent.
Cost: every worker imports JAX and compiles its env (tens of seconds on a busy 2-core CPU)."""

from __future__ import annotations

import os

import gymnasium
import numpy as np
import pytest

import darl  # noqa: F401  (registers the ids in this process, for the local reference envs)

pytestmark = pytest.mark.clients

IDS = ["darl/ObstacleAvoidance-v0", "darl/CatMouseVsExperts-v0"]
OBS = 906  # the evader's observation: 6 + 30 x 30 histogram bins


# ----------------------------------------------------------------------------- SB3


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_subproc_vec_env_with_the_module_id(env_id):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(
        f"darl:{env_id}",
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,  # SB3's default start method: forkserver here
        env_kwargs=dict(max_steps=3),
    )
    try:
        assert venv.get_attr("spec")[0].id == env_id
        assert {p.pid for p in venv.processes}.isdisjoint({os.getpid()})
        obs = venv.reset()
        assert obs.shape == (2, OBS) and obs.dtype == np.float32 and np.isfinite(obs).all()
        for i in range(2):  # worker i's env is the single env reset with seed 0 + i
            local, _ = gymnasium.make(env_id, max_steps=3).reset(seed=i)
            np.testing.assert_allclose(obs[i], local, rtol=1e-5, atol=1e-6)
        for _ in range(3):
            obs, rew, done, infos = venv.step(np.zeros((2, 3), np.float32))
            assert obs.shape == (2, OBS) and np.isfinite(obs).all()
            assert rew.shape == (2,) and np.isfinite(rew).all()
        # step 3 is the time limit: each worker reset its env and kept the last observation
        assert done.tolist() == [True, True]
        for info in infos:
            assert info["TimeLimit.truncated"] and info["outcome"] == "failure"
            assert info["terminal_observation"].shape == (OBS,)
    finally:
        venv.close()


def test_make_sb3_vec_env_takes_the_module_id():
    pytest.importorskip("stable_baselines3")
    from darl.envs.sb3 import make_sb3_vec_env

    env_id = IDS[0]
    venv = make_sb3_vec_env(f"darl:{env_id}", n_envs=2, seed=0, max_steps=3)
    obs = venv.reset()
    local, _ = gymnasium.make(env_id, max_steps=3).reset(seed=1)
    assert obs.shape == (2, OBS)
    np.testing.assert_allclose(obs[1], local, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"or 'darl:' \+ one\), got 'darl:CartPole-v1'"):
        make_sb3_vec_env("darl:CartPole-v1", 2)


# ----------------------------------------------------------------------------- Gymnasium


def test_gymnasium_async_vector_env_spawn_with_the_module_id():
    env_id = IDS[0]

    parent = os.getpid()

    def make_in_a_bare_worker():  # pickled by value: the worker does not import this module
        import sys

        if os.getpid() != parent:  # (Gymnasium makes one env in the parent, for the spaces)
            assert "darl" not in sys.modules, "the worker imported darl before gymnasium.make"
        return gymnasium.make(f"darl:{env_id}", max_steps=3)

    venv = gymnasium.vector.AsyncVectorEnv([make_in_a_bare_worker] * 2, context="spawn")
    try:
        obs, _ = venv.reset(seed=0)
        assert obs.shape == (2, OBS) and obs.dtype == np.float32 and np.isfinite(obs).all()
        for i in range(2):
            local, _ = gymnasium.make(env_id, max_steps=3).reset(seed=i)
            np.testing.assert_allclose(obs[i], local, rtol=1e-5, atol=1e-6)
        for _ in range(3):
            obs, rew, term, trunc, _ = venv.step(np.ones((2, 3), np.float32))
            assert obs.shape == (2, OBS) and np.isfinite(obs).all() and np.isfinite(rew).all()
        assert trunc.tolist() == [True, True] and not term.any()
    finally:
        venv.close()


# ----------------------------------------------------------------------------- RLlib


def _tiny_ppo(config):
    """One remote env runner, 16-step fragments and batches, 8-unit networks."""
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return (
        config.env_runners(num_env_runners=1, num_envs_per_env_runner=1, rollout_fragment_length=16)
        .training(train_batch_size_per_learner=16, minibatch_size=16, num_epochs=1)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[8]))
        .learners(num_learners=0)
        .debugging(seed=0)
    )


def _train_once(config):
    """The algorithm (one remote env runner) and the result of its first training iteration."""
    algo = config.build_algo()
    assert algo.env_runner_group.num_remote_env_runners() == 1
    return algo, algo.train()


def _remote_env_probe():
    """A function for ``foreach_env_runner`` (pickled by value): the runner's pid, the class of
    its first env under the Gymnasium / RLlib wrappers and that env's parameters. It must not
    raise: RLlib takes a runner whose ``apply`` raised out of service and restarts it."""

    def probe(runner):
        try:
            env = runner.env.unwrapped.envs[0].unwrapped  # under the vector env and wrappers
            env = getattr(env, "par_env", env)  # under RLlib's ParallelPettingZooEnv
            params = getattr(env, "params", None)
            fields = {} if params is None else dict(vars(params))
            return os.getpid(), type(env).__name__, fields
        except Exception as err:
            return os.getpid(), repr(err), {}

    return probe


def test_rllib_pettingzoo_env_on_a_remote_env_runner(ray_instance):
    pytest.importorskip("ray.rllib")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    def catmouse(env_config):  # runs in the env runner: it imports darl there
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

        from darl.envs import catmouse_v0

        return ParallelPettingZooEnv(catmouse_v0.parallel_env(**env_config))

    register_env("darl_catmouse_test", catmouse)
    config = _tiny_ppo(
        PPOConfig()
        .environment("darl_catmouse_test", env_config={"max_cycles": 8})
        .multi_agent(
            policies={"evader", "adversary"},  # 906 and 18 observation values
            policy_mapping_fn=lambda agent_id, *_, **__: (
                "evader" if agent_id == "evader" else "adversary"
            ),
        )
    )
    algo, result = _train_once(config)
    try:
        runs = result["env_runners"]
        assert runs["num_env_steps_sampled_lifetime"] >= 16
        assert runs["num_episodes_lifetime"] >= 2  # episodes of 8 steps
        agents = runs["num_agent_steps_sampled_lifetime"]
        assert set(agents) == {"evader", "adversary_0", "adversary_1"}
        assert min(agents.values()) >= 16
        modules = runs["num_module_steps_sampled_lifetime"]
        assert modules["adversary"] == 2 * modules["evader"]  # two adversaries, one module
        for module in ("evader", "adversary"):
            assert np.isfinite(result["learners"][module]["total_loss"])
        (pid, env_name, _), *_ = algo.env_runner_group.foreach_env_runner(
            _remote_env_probe(), local_env_runner=False
        )
        assert pid != os.getpid() and env_name == "CatMouseParallelEnv"
    finally:
        algo.stop()


def test_rllib_gymnasium_module_id_on_a_remote_env_runner(ray_instance):
    pytest.importorskip("ray.rllib")
    from ray.rllib.algorithms.ppo import PPOConfig

    config = _tiny_ppo(
        PPOConfig().environment(
            "darl:darl/ObstacleAvoidance-v0", env_config={"max_steps": 8, "num_obstacles": 3}
        )
    )
    algo, result = _train_once(config)
    try:
        runs = result["env_runners"]
        assert runs["num_env_steps_sampled_lifetime"] >= 16
        assert runs["num_episodes_lifetime"] >= 2
        assert np.isfinite(result["learners"]["default_policy"]["total_loss"])
        (pid, env_name, params), *_ = algo.env_runner_group.foreach_env_runner(
            _remote_env_probe(), local_env_runner=False
        )
        assert pid != os.getpid() and env_name == "ObstacleAvoidanceEnv"
        assert params["num_obstacles"] == 3 and params["max_steps"] == 8
    finally:
        algo.stop()


def test_ray_task_needs_the_module_id(ray_instance):
    env_id = IDS[1]

    def first_observation(make_id, seed):  # pickled by value: the worker imports no test code
        return gymnasium.make(make_id, max_steps=3).reset(seed=seed)[0]

    task = ray_instance.remote(first_observation)
    with pytest.raises(gymnasium.error.NamespaceNotFound, match="Namespace darl not found"):
        ray_instance.get(task.remote(env_id, 0))  # a fresh worker that never imported darl
    obs = ray_instance.get(task.remote(f"darl:{env_id}", 0))
    local, _ = gymnasium.make(env_id, max_steps=3).reset(seed=0)
    assert obs.shape == (OBS,)
    np.testing.assert_allclose(obs, local, rtol=1e-5, atol=1e-6)
