"""``histogram_stack`` (beyond the paper): the evader sees its last k histograms.

Checked on both stages: k = 1 is the paper's observation; with k > 1 the newest histogram is
the k = 1 observation's, each step shifts the stack by one, a reset repeats the first
histogram, the auto-reset rollout keeps the stack per episode, and bad values name the field.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.export.metadata import evader_layout
from darl.train.config import load_config
from darl.world import stage1, stage2
from darl.world.rollout import auto_reset

M = 6  # bins per angle: 36-value histograms
K = 3
P1 = stage1.ObstacleAvoidanceParams(histogram_bins=M, num_obstacles=3, max_obstacles=3)
P2 = stage2.CatMouseParams(histogram_bins=M)
STEP1 = jax.jit(stage1.step, static_argnums=3)
STEP2 = jax.jit(stage2.step, static_argnums=3)


def _toward_goal(obs):
    return jnp.clip(obs[:3] * 10.0, -1.0, 1.0)


def _play(stage, params, steps=60, key=2):
    """Observations of one episode flown straight at the goal (adversaries chase the evader)."""
    if stage == 1:
        s, o = stage1.reset(jax.random.key(key), params)
    else:
        s, o = stage2.reset(jax.random.key(key), params)
        o = o["evader"]
    out = [np.asarray(o)]
    for _ in range(steps):
        if stage == 1:
            s, o, *_ = STEP1(jax.random.key(0), s, _toward_goal(o), params)
        else:
            adv = jnp.clip((s.evader_pos - s.adv_pos) * 0.5, -1.0, 1.0)
            s, o, *_ = STEP2(jax.random.key(0), s, {"evader": _toward_goal(o), "adversary": adv},
                             params)  # fmt: skip
            o = o["evader"]
        out.append(np.asarray(o))
    return np.stack(out)


@pytest.mark.parametrize("stage", [1, 2])
def test_stack_shifts_and_newest_is_the_papers_histogram(stage):
    base = P1 if stage == 1 else P2
    one = _play(stage, base)
    many = _play(stage, base.replace(histogram_stack=K))
    n = M * M
    assert one.shape[1] == base.evader_obs_dim == 6 + n
    assert many.shape[1] == base.replace(histogram_stack=K).evader_obs_dim == 6 + K * n
    # same flight: goal offset, velocity and the newest histogram are the paper's
    np.testing.assert_array_equal(many[:, : 6 + n], one)
    h = many[:, 6:].reshape(len(many), K, n)
    for j in range(1, K):
        np.testing.assert_array_equal(h[j:, j], one[:-j, 6:])  # j steps ago
        np.testing.assert_array_equal(h[:j, j], np.broadcast_to(one[0, 6:], (j, n)))  # start
    assert np.abs(h[:, 0] - h[:, 1]).max() > 0.05  # the flight passes bodies: motion is seen


def test_auto_reset_starts_a_fresh_stack():
    params = P2.replace(histogram_stack=2, max_steps=5)
    step = jax.jit(auto_reset(stage2.reset, stage2.step, stage2.observe), static_argnums=3)
    s, o = stage2.reset(jax.random.key(5), params)
    act = {"evader": jnp.ones(3), "adversary": jnp.zeros((2, 3))}
    for _ in range(5):
        s, o, r, term, trunc, info = step(jax.random.key(1), s, act, params)
    assert bool(info["done"])  # the time limit restarted the episode
    h = np.asarray(o["evader"][6:]).reshape(2, M * M)
    np.testing.assert_array_equal(h[0], h[1])
    np.testing.assert_array_equal(np.asarray(s.hists), h)


def test_built_state_without_a_stack_gets_its_histogram_repeated():
    params = P2.replace(histogram_stack=2)
    s, o = stage2.reset(jax.random.key(3), params)
    bare = s.replace(hists=None)
    np.testing.assert_array_equal(
        np.asarray(stage2.observe(bare, params)["evader"]), np.asarray(o["evader"])
    )
    s1, o1, *_ = STEP2(jax.random.key(0), bare, {"evader": jnp.zeros(3),
                                                  "adversary": jnp.zeros((2, 3))}, params)  # fmt: skip
    assert s1.hists.shape == (2, M * M)


def test_bad_values_name_the_field():
    with pytest.raises(ValueError, match=r"histogram_stack must be an integer in \[1, 8\]"):
        stage2.CatMouseParams(histogram_stack=0)
    with pytest.raises(ValueError, match="histogram_stack"):
        load_config("smoke", ["env.histogram_stack=9"])
    cfg = load_config("smoke", ["env.histogram_stack=2"])
    assert cfg.stage1_env().histogram_stack == cfg.stage2_test_env().histogram_stack == 2


def test_export_layout_covers_the_stack():
    world = P2.replace(histogram_stack=K)
    segs = evader_layout(world)
    assert sum(s["size"] for s in segs) == world.evader_obs_dim
    starts = [s["start"] for s in segs]
    assert starts == sorted(starts) and starts[-1] == 6 + (K - 1) * M * M
    assert [s["name"] for s in segs][-1] == f"proximity_histogram_{K - 1}_steps_ago"
    assert sum(s["size"] for s in evader_layout(P2)) == P2.evader_obs_dim


def test_stage2_from_a_stacked_stage1_names_the_setting(tmp_path):
    from darl.train.stage1 import _world_hint

    cfg = load_config("smoke", ["env.histogram_stack=2"])
    (tmp_path / "config.json").write_text(cfg.to_json())
    plain = load_config("smoke").stage1_env().evader_obs_dim
    hint = _world_hint(tmp_path, plain)
    assert f"saw {cfg.stage1_env().evader_obs_dim} observation values" in hint
    assert "--set env.histogram_stack=2" in hint
    assert _world_hint(tmp_path, cfg.stage1_env().evader_obs_dim) == ""
