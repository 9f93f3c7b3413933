"""The adapters as real clients use them: render frames and videos, the shared outcome
vocabulary under outside wrappers, PettingZoo edge cases (max_cycles, render(mode), the
time limit, reset options), SuperSuit padding, fork safety and SB3 (skipped when absent).

The tests of third-party clients (RecordVideo, PettingZoo's ``max_cycles_test``, SuperSuit, SB3)
are marked ``clients``: outside the default suite, run by ``pytest -m clients`` in the CI step
that installs the ``[clients]`` extra (with tests/test_adapter_sb3_vec.py)."""

from __future__ import annotations

import re
import signal
import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import max_cycles_test

import darl  # noqa: F401  (registers the gymnasium ids)
from darl.envs import catmouse_v0, forksafe
from darl.envs.common import OUTCOMES

OA_ID = "darl/ObstacleAvoidance-v0"
CM_ID = "darl/CatMouseVsExperts-v0"
IDS = [OA_ID, CM_ID]


@pytest.fixture
def one_torch_thread():
    """SAC's small updates on one torch thread: on a shared 2-core CPU, torch's default two
    OpenMP threads ran these tests ~12x slower (57 s instead of 4.8 s, measured 2026-12-17)."""
    torch = pytest.importorskip("torch")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# ----------------------------------------------------------------------------- frames


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_frames(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] > 0
    with pytest.raises(gymnasium.error.ResetNeeded, match=re.escape("call reset() first")):
        env.unwrapped.render()
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (256, 512, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) >= 4  # background, evader, goal, bodies
    frames = [first]
    for _ in range(30):
        env.step(np.ones(3, np.float32))
        frames.append(env.render())
    assert not np.array_equal(frames[0], frames[-1])  # the evader moved, the trail grew
    assert sum(not np.array_equal(a, b) for a, b in zip(frames[:-1], frames[1:], strict=True)) >= 10
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_render_mode_none_and_bad(env_id):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    assert env.unwrapped.render() is None
    with pytest.raises(ValueError, match=re.escape("render_mode must be one of ['rgb_array']")):
        gymnasium.make(env_id).unwrapped.__class__(render_mode="ansi")


@pytest.mark.clients
@pytest.mark.parametrize("env_id", IDS)
def test_record_video(env_id, tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gymnasium.make(env_id, render_mode="rgb_array", max_steps=12),
        str(tmp_path / "videos"),
        episode_trigger=lambda episode: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


# ----------------------------------------------------------------------------- outcomes


@pytest.mark.parametrize("env_id", IDS)
def test_outcome_when_a_time_limit_wrapper_cuts(env_id):
    env = gymnasium.wrappers.TimeLimit(gymnasium.make(env_id), max_episode_steps=3)
    _, info = env.reset(seed=0)
    assert info["outcome"] == "running"
    for _ in range(3):
        *_, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert truncated and not terminated
    # the env did not end the episode: the same word for every adapter
    assert info["outcome"] == "running" and info["cause_name"] == "running"
    assert info["result_name"] in OUTCOMES
    env.close()


def test_outcome_at_the_envs_own_limit():
    outcomes = []
    for env_id in IDS:
        env = gymnasium.make(env_id, max_steps=3)
        env.reset(seed=0)
        for _ in range(3):
            *_, truncated, info = env.step(np.zeros(3, np.float32))
        assert truncated
        outcomes.append((info["outcome"], info["cause_name"]))
    penv = catmouse_v0.parallel_env(max_steps=3)
    penv.reset(seed=0)
    while penv.agents:
        *_, infos = penv.step({})
    outcomes.append((infos["evader"]["outcome"], infos["evader"]["cause_name"]))
    assert outcomes == [("failure", "timeout")] * 3


# ----------------------------------------------------------------------------- PettingZoo


class _NoLeash:
    """catmouse_v0 with the leash off, for PettingZoo's ``max_cycles_test``. That test resets
    unseeded and requires the median agent to live all ``max_cycles`` steps; with the
    reference's start (adversaries 10-30 m down the line, offset up to 6 m) and 30 m leash
    an adversary can start beyond the leash and leave on step 1 (both do in 1.6% of resets,
    measured over seeds 0-1999; once in CI), which is the game's rule, not a max_cycles fault:
    ``test_start_beyond_the_leash_leaves_on_step_one`` checks that rule."""

    @staticmethod
    def parallel_env(**kwargs):
        return catmouse_v0.parallel_env(leash_distance=None, **kwargs)

    @staticmethod
    def env(**kwargs):
        return catmouse_v0.env(leash_distance=None, **kwargs)


@pytest.mark.clients
def test_max_cycles():
    max_cycles_test(_NoLeash)


@pytest.mark.clients
def test_start_beyond_the_leash_leaves_on_step_one():
    # a 30 m leash that an adversary leaves alone (the default is 40 m and ends the episode,
    # which no start reaches: starts lie within 30 + 6 m)
    penv = catmouse_v0.parallel_env(max_cycles=4, leash_distance=30.0, leash_ends_episode=False)
    leash = penv.params.leash_distance
    for seed in range(200):
        _, info = penv.reset(seed=seed)
        dist = np.linalg.norm(
            np.asarray(info["evader"]["adversary_pos"]) - info["evader"]["evader_pos"], axis=-1
        )
        if dist.max() > leash + 0.5:  # beyond the leash even after one step of drift
            break
    else:
        pytest.fail("no start beyond the leash in 200 seeds")
    _, rew, term, trunc, _ = penv.step({})
    far = catmouse_v0.adversary_name(int(dist.argmax()))
    assert term[far] and not trunc[far] and rew[far] < -900
    assert far not in penv.agents and "evader" in penv.agents
    assert catmouse_v0.parallel_env(max_cycles=7).params.max_steps == 7
    assert catmouse_v0.env(max_cycles=7).unwrapped.max_cycles == 7
    assert catmouse_v0.parallel_env(max_cycles=7, max_steps=7).max_cycles == 7
    with pytest.raises(ValueError, match="max_cycles"):
        catmouse_v0.parallel_env(max_cycles=7, max_steps=8)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match=re.escape("max_cycles must be an integer >= 1")):
            catmouse_v0.parallel_env(max_cycles=bad)


def test_pettingzoo_render():
    penv = catmouse_v0.parallel_env()
    with pytest.raises(RuntimeError, match=re.escape("call reset() first")):
        penv.render(mode="rgb_array")
    penv.reset(seed=0)
    assert penv.render() is None and penv.render(None) is None
    frame = penv.render(mode="rgb_array")  # as RLlib's ParallelPettingZooEnv passes it
    assert frame.shape == (256, 512, 3) and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="mode must be one of"):
        penv.render(mode="human")
    with pytest.raises(ValueError, match="render_mode"):
        catmouse_v0.parallel_env(render_mode="human")
    aec = catmouse_v0.env(render_mode="rgb_array")
    aec.reset(seed=0)
    before = aec.render()
    for agent in aec.agent_iter(30):
        aec.step(None if aec.terminations[agent] or aec.truncations[agent] else np.ones(3))
    assert before.shape == aec.render().shape and not np.array_equal(before, aec.render())


def test_pettingzoo_reset_options_and_step_before_reset():
    penv = catmouse_v0.parallel_env()
    with pytest.raises(RuntimeError, match=re.escape("step() called before reset(); call reset()")):
        penv.step({})
    with pytest.raises(ValueError, match="foo"):
        penv.reset(options={"foo": 1})
    penv.reset(seed=0, options={})  # empty options are fine
    penv.reset(seed=0, options={"options": 1})  # PettingZoo's API-test probe is ignored
    penv.step({})


LEASH = dict(
    leash_distance=12.0,
    leash_ends_episode=False,  # the adversary leaves alone (the default ends the episode)
    adversary_distance_min=10.0,
    adversary_distance_max=10.0,
    adversary_offset_max=1.0,
)


def _run_away(env, seed):
    """Steps with adversary_0 thrusting away from the evader; yields each step's output."""
    obs, _ = env.reset(seed=seed)
    while env.agents:
        live = list(env.agents)
        acts = {"adversary_0": -np.sign(obs["adversary_0"][:3])} if "adversary_0" in obs else {}
        out = env.step(acts)
        obs = out[0]
        yield live, out


def test_adversary_leaves_on_the_time_limit_step():
    # find the step on which adversary_0 leaves, then make that step the time limit
    left_at = None
    for t, (_, (_, _, term, _, _)) in enumerate(_run_away(catmouse_v0.parallel_env(**LEASH), 0)):
        if term.get("adversary_0"):
            left_at = t + 1
            break
    assert left_at is not None and left_at > 1
    env = catmouse_v0.parallel_env(max_cycles=left_at, **LEASH)
    steps = list(_run_away(env, 0))
    assert len(steps) == left_at
    live, (obs, rew, term, trunc, infos) = steps[-1]
    assert live == env.possible_agents
    assert term == {"evader": False, "adversary_0": True, "adversary_1": False}
    assert trunc == {"evader": True, "adversary_0": False, "adversary_1": True}
    assert infos["evader"]["cause_name"] == "timeout" and infos["adversary_0"]["active"] is False
    assert env.agents == []
    with pytest.raises(RuntimeError, match=re.escape("call reset() first")):
        env.step({})
    # the AEC form ends too: every agent gets its final (None) turn, then the iteration stops
    aec = catmouse_v0.env(max_cycles=left_at, **LEASH)
    aec.reset(seed=0)
    turns = 0
    for agent in aec.agent_iter(10 * left_at * 3):
        obs, *_ = aec.last()
        done = aec.terminations[agent] or aec.truncations[agent]
        act = None if done else (-np.sign(obs[:3]) if agent == "adversary_0" else np.zeros(3))
        aec.step(act)
        turns += 1
    assert turns <= 3 * (left_at + 1) and not aec.agents


@pytest.mark.clients
def test_supersuit_padding_recipe():
    ss = pytest.importorskip("supersuit")
    penv = ss.black_death_v3(ss.pad_observations_v0(catmouse_v0.parallel_env(max_steps=5)))
    plain = catmouse_v0.parallel_env(max_steps=5)
    padded, _ = penv.reset(seed=3)
    raw, _ = plain.reset(seed=3)
    for agent, o in raw.items():
        assert padded[agent].shape == (906,)
        np.testing.assert_array_equal(padded[agent][: o.size], o)
        assert not padded[agent][o.size :].any()
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(penv), 2, num_cpus=0, base_class="gymnasium"
    )
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (6, 906)  # 2 copies x 3 agents
    for _ in range(12):  # past the 5-step limit: the vector env resets itself
        acts = np.stack([venv.action_space.sample() for _ in range(venv.num_envs)])
        obs, rew, term, trunc, _ = venv.step(acts)
        assert obs.shape == (6, 906) and np.all(np.isfinite(obs)) and rew.shape == (6,)
    venv.close()


# ----------------------------------------------------------------------------- fork safety


def test_forked_child_fails_fast():
    env = gymnasium.make(OA_ID)
    env.reset(seed=0)
    env.step(np.zeros(3))  # JAX is initialised in this (the parent) process
    vec = None

    def alarm(*_):
        raise TimeoutError("a forked worker hung instead of failing fast")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(120)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # JAX's own "os.fork() was called" warning
            vec = gymnasium.vector.AsyncVectorEnv(
                [lambda: gymnasium.make(OA_ID)] * 2, context="fork"
            )
            with pytest.raises(RuntimeError, match="spawn") as err:
                vec.reset(seed=0)
        message = str(err.value)
        assert "forked" in message and "vector_entry_point" in message
        # the fix for spawned workers, which have not imported darl: the darl: id form
        assert "'darl:darl/ObstacleAvoidance-v0'" in message and "forkserver" in message
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        if vec is not None:
            vec.close(terminate=True)
    env.close()


def test_fork_flag_guards_every_adapter(monkeypatch):
    gym_env = gymnasium.make(CM_ID)
    gym_env.reset(seed=0)
    penv = catmouse_v0.parallel_env()
    penv.reset(seed=0)
    monkeypatch.setattr(forksafe, "_forked_after_jax", True)
    assert forksafe.forked_after_jax()
    for call in (
        lambda: gym_env.reset(seed=1),
        lambda: gym_env.step(np.zeros(3)),
        lambda: penv.reset(seed=1),
        lambda: penv.step({}),
    ):
        with pytest.raises(forksafe.ForkedJaxError, match="forkserver"):
            call()
    monkeypatch.setattr(forksafe, "_forked_after_jax", False)
    gym_env.step(np.zeros(3))  # nothing was spoiled


# ----------------------------------------------------------------------------- SB3


@pytest.mark.clients
def test_sb3_make_vec_env_without_kwargs():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    for env_id in IDS:
        venv = make_vec_env(env_id, n_envs=2, seed=0)
        obs = venv.reset()
        assert obs.shape == (2, 906)
        obs, rew, done, infos = venv.step(np.zeros((2, 3), np.float32))
        assert obs.shape == (2, 906) and rew.shape == (2,) and infos[0]["outcome"] == "running"
        venv.close()


@pytest.mark.clients
@pytest.mark.parametrize("env_id", IDS)
def test_sb3_sac_through_make_vec_env(env_id, one_torch_thread):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(env_id, n_envs=2, seed=0, env_kwargs=dict(max_steps=40))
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
    assert rb.pos == 150 and rb.timeouts.sum() == 6  # episodes of 40 steps, 3 per env
    assert [ep["l"] for ep in model.ep_info_buffer] == [40] * 6  # SB3's Monitor saw them end
    assert np.isfinite(rb.observations[: rb.pos]).all() and np.isfinite(rb.rewards).all()
    venv.close()
