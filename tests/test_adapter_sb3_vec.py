"""The SB3 VecEnv over the native vector env (darl.envs.sb3), checked against SB3's own
DummyVecEnv of single-env adapters, under SB3's wrappers and with SAC learning through it.

Marked ``clients`` (``pytest -m clients``, the CI step that installs the ``[clients]`` extra);
skipped when stable-baselines3 is absent."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import SAC  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    DummyVecEnv,
    VecCheckNan,
    VecEnv,
    VecMonitor,
)

import darl  # noqa: E402, F401  (registers the gymnasium ids)
from darl.envs.sb3 import DarlVecEnv, make_sb3_vec_env  # noqa: E402

pytestmark = pytest.mark.clients

OA_ID = "darl/ObstacleAvoidance-v0"
CM_ID = "darl/CatMouseVsExperts-v0"
IDS = [OA_ID, CM_ID]
# one parameter set and N = 2 throughout (one compilation per env id): short episodes, and a
# 0.6 m margin beyond the start so that random thrust ends some episodes out of bounds
KW = dict(max_steps=30, out_of_bounds=40.6)
N = 2


@pytest.fixture
def one_torch_thread():
    """SAC's small updates on one torch thread: on a shared 2-core CPU, torch's default two
    OpenMP threads ran these tests ~12x slower (57 s instead of 4.8 s, measured 2026-12-17)."""
    torch = pytest.importorskip("torch")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _dummy(env_id, seed):
    venv = DummyVecEnv([lambda: gymnasium.make(env_id, **KW) for _ in range(N)])
    venv.seed(seed)
    return venv


def _same(a, b):
    if isinstance(a, np.ndarray):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-5, abs=1e-5)
    else:
        assert type(a) is type(b) and a == b


@pytest.mark.parametrize("env_id", IDS)
def test_matches_dummy_vec_env_up_to_each_first_end(env_id):
    # seeds 2 and 3: the first episode of env 0 ends at the time limit, that of env 1 out of
    # bounds (asserted below), so both kinds of end and of TimeLimit.truncated are compared
    ours, ref = make_sb3_vec_env(env_id, N, seed=2, **KW), _dummy(env_id, 2)
    assert isinstance(ours, VecEnv) and ours.num_envs == N
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    obs, r_obs = ours.reset(), ref.reset()
    assert obs.dtype == np.float32 and obs.shape == (N, 906)
    np.testing.assert_array_equal(obs, r_obs)
    for mine, theirs in zip(ours.reset_infos, ref.reset_infos, strict=True):
        # the vector env's reset info also carries adversary_action (zeros) in Stage II
        extra = {"adversary_action"} if env_id == CM_ID else set()
        assert set(mine) == set(theirs) | extra
        for k in theirs:
            _same(mine[k], theirs[k])
    acts = np.random.default_rng(0).uniform(-1, 1, (KW["max_steps"] + 2, N, 3)).astype(np.float32)
    ended, first_ends = [None] * N, {}
    for t, a in enumerate(acts):
        obs, rew, dones, infos = ours.step(a)
        r_obs, r_rew, r_dones, r_infos = ref.step(a)
        assert obs.shape == (N, 906) and rew.dtype == np.float32 and dones.dtype == np.bool_
        assert isinstance(infos, list) and len(infos) == N
        for i in range(N):
            if ended[i] is not None:  # later episodes are seeded differently (see the module)
                if t == ended[i] + 1:  # the new episode's first step
                    assert infos[i]["t"] == 1 and not dones[i]
                continue
            assert dones[i] == r_dones[i] and set(infos[i]) == set(r_infos[i])
            assert rew[i] == pytest.approx(r_rew[i], rel=1e-5, abs=1e-5)
            for k in r_infos[i]:
                _same(infos[i][k], r_infos[i][k])
            if dones[i]:
                ended[i] = t
                first_ends[i] = (infos[i]["cause_name"], infos[i]["TimeLimit.truncated"])
                # the reset happened in this step: obs is the next episode's first observation
                assert ours.reset_infos[i]["t"] == 0 and ours.reset_infos[i]["outcome"] == "running"
                assert not np.allclose(obs[i], infos[i]["terminal_observation"])
            else:
                np.testing.assert_allclose(obs[i], r_obs[i], rtol=1e-5, atol=1e-5)
    assert first_ends == {0: ("timeout", True), 1: ("out_of_bounds", False)}
    assert ended[0] == KW["max_steps"] - 1 and ended[1] < ended[0]
    ours.close()
    ref.close()


def test_seed_reset_and_options():
    venv = make_sb3_vec_env(OA_ID, N, **KW)
    assert venv.seed(3) == [3, 4]
    first = venv.reset()
    single = gymnasium.make(OA_ID, **KW)
    for i in range(N):
        np.testing.assert_array_equal(first[i], single.reset(seed=3 + i)[0])
    second = venv.reset()  # seeds are used once: a new start, from the seeded generator
    assert not np.allclose(first, second)
    again = make_sb3_vec_env(OA_ID, N, seed=3, **KW)
    np.testing.assert_array_equal(again.reset(), first)
    np.testing.assert_array_equal(again.reset(), second)
    venv._seeds = [9, 3]  # per-env seeds (SB3 keeps them here; seed() sets consecutive ones)
    mixed = venv.reset()
    np.testing.assert_array_equal(mixed[0], single.reset(seed=9)[0])
    np.testing.assert_array_equal(mixed[1], single.reset(seed=3)[0])
    assert venv._seeds == [None, None]
    with pytest.raises(RuntimeError, match="step_async"):
        venv.step_wait()
    venv.set_options({})
    venv.set_options([{}, {}])
    with pytest.raises(ValueError, match="num_obstacles"):
        venv.set_options({"num_obstacles": 2})
    venv.reset()  # the refused options were not kept
    single.close()
    venv.close()


def test_attributes_methods_and_render():
    venv = make_sb3_vec_env(OA_ID, N, seed=0, **KW)
    venv.reset()
    assert venv.get_attr("render_mode") == [None, None] and venv.render_mode is None
    assert venv.get_attr("observation_space")[0].shape == (906,)
    assert venv.get_attr("action_space", indices=1)[0].shape == (3,)
    assert venv.get_attr("params", indices=[1])[0].max_steps == 30
    assert venv.has_attr("params") and not venv.has_attr("nope")
    with pytest.raises(AttributeError):
        venv.get_attr("nope")
    with pytest.raises(ValueError, match=r"indices must be in \[0, 2\)"):
        venv.get_attr("params", indices=[2])
    venv.set_attr("tag", 7)
    assert venv.get_attr("tag") == [7, 7]
    with pytest.raises(ValueError, match="indices=None"):
        venv.set_attr("tag", 1, indices=[0])
    with pytest.raises(ValueError, match="indices=None"):
        venv.env_method("__repr__", indices=0)
    assert venv.env_method("__repr__") == [repr(venv.venv)] * N
    assert venv.env_is_wrapped(Monitor) == [False, False]
    for mode in (None, "rgb_array"):
        with pytest.warns(UserWarning, match="no render mode"):
            assert venv.render(mode) is None
    with pytest.raises(ValueError, match=r"mode must be one of \[None, 'rgb_array', 'human'\]"):
        venv.render("ansi")
    venv.close()


def test_errors():
    with pytest.raises(TypeError, match="DarlVectorEnv"):
        DarlVecEnv(gymnasium.make(OA_ID))
    next_step = gymnasium.make_vec(OA_ID, num_envs=N, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="autoreset_mode='SameStep'.*'NextStep'"):
        DarlVecEnv(next_step)
    with pytest.raises(ValueError, match=r"env_id must be one of \['darl/CatMouseVsExperts-v0'"):
        make_sb3_vec_env("CartPole-v1", N)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
            make_sb3_vec_env(OA_ID, bad)
    with pytest.raises(ValueError, match="seed must be None or an integer"):
        make_sb3_vec_env(OA_ID, N, seed="0")
    with pytest.raises(ValueError, match="autoreset_mode is set by make_sb3_vec_env"):
        make_sb3_vec_env(OA_ID, N, autoreset_mode="NextStep")
    with pytest.raises(ValueError, match="bogus"):
        make_sb3_vec_env(OA_ID, N, bogus=1)


def test_vec_monitor_and_vec_check_nan_on_top():
    venv = VecCheckNan(VecMonitor(make_sb3_vec_env(OA_ID, N, seed=2, **KW)), raise_exception=True)
    venv.reset()
    rng = np.random.default_rng(1)
    returns, lengths, episodes = np.zeros(N), np.zeros(N, int), []
    for _ in range(2 * KW["max_steps"]):
        _, rew, dones, infos = venv.step(rng.uniform(-1, 1, (N, 3)).astype(np.float32))
        returns += rew
        lengths += 1
        for i in range(N):
            assert ("episode" in infos[i]) == bool(dones[i])
            if dones[i]:
                ep = infos[i]["episode"]
                assert ep["l"] == lengths[i] and ep["r"] == pytest.approx(returns[i], rel=1e-5)
                assert "terminal_observation" in infos[i]
                episodes.append(int(ep["l"]))
                returns[i], lengths[i] = 0.0, 0
    assert len(episodes) >= 3 and KW["max_steps"] in episodes and min(episodes) < KW["max_steps"]
    venv.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sac_learns_through_it(env_id, one_torch_thread):
    venv = VecMonitor(make_sb3_vec_env(env_id, N, seed=0, **KW))
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=100,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model._n_updates > 0
    rb = model.replay_buffer
    assert rb.pos == 300 // N
    done = rb.dones[: rb.pos - 1].astype(bool)
    assert rb.timeouts.sum() >= 1 and done.sum() > rb.timeouts.sum()  # both kinds of end
    # after an end the buffer holds the terminal observation, not the next episode's first
    for t, e in zip(*np.nonzero(done), strict=True):
        assert not np.allclose(rb.next_observations[t, e], rb.observations[t + 1, e])
    t, e = np.nonzero(~done)
    np.testing.assert_array_equal(rb.next_observations[t, e], rb.observations[t + 1, e])
    assert len(model.ep_info_buffer) == int(rb.dones[: rb.pos].sum())
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (N, 3) and np.all(np.abs(action) <= 1)
    venv.close()


def test_darl_does_not_import_sb3():
    code = (
        "import sys, darl, darl.envs.gym_envs, darl.envs.vector, darl.bench.adapters, "
        "darl.bench.envs, darl.cli; "
        "assert 'stable_baselines3' not in sys.modules and 'torch' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
