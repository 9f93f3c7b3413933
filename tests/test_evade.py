"""EVADE planner (docs/spec.md §6): plans, replanning, Stage I episodes and the Stage II test
protocol.

Compiled functions are shared through module-scoped fixtures; every Stage I check runs the same
batch-of-4 episode program.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.agents.evade import EvadeCarry, EvadeConfig, evade_policy, plan_path, scene
from darl.agents.policy import expert_adversaries
from darl.world import sensing, stage1, stage2
from darl.world.common import COLLISION, GOAL, TIMEOUT
from darl.world.rollout import jit_rollout_catmouse, rollout_stage1

P1 = stage1.ObstacleAvoidanceParams()  # training tolerances: 3 m collision radius
CFG = EvadeConfig()
KEY = jax.random.key(0)
STEPS = 400  # an unobstructed 40 m episode takes about 190 steps
FAR = 1e4  # m, where the inactive obstacle slots are parked


def make_state(goal=(40.0, 0.0, 0.0), obstacles=(), pos=(0.0, 0.0, 0.0)):
    """A Stage I state with the evader at rest at ``pos`` and the given obstacle centres (m)."""
    obs = np.full((P1.max_obstacles, 3), FAR, np.float32)
    active = np.zeros(P1.max_obstacles, bool)
    for i, c in enumerate(obstacles):
        obs[i], active[i] = c, True
    return stage1.Stage1State(
        pos=jnp.asarray(pos, jnp.float32),
        vel=jnp.zeros(3, jnp.float32),
        goal=jnp.asarray(goal, jnp.float32),
        obstacles=jnp.asarray(obs),
        active=jnp.asarray(active),
        t=jnp.zeros((), jnp.int32),
    )


def stack(states):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


@pytest.fixture(scope="module")
def policy1():
    return evade_policy(P1)


@pytest.fixture(scope="module")
def run_stage1(policy1):
    """Compiled: a batch of 4 Stage I episodes from given states, ``STEPS`` steps each.

    Returns per episode: the end cause, length (steps), closest approach of the evader centre to
    any obstacle point (m) and the number of plans made."""

    def one(state):
        carry = policy1.init(KEY, state)

        def body(c, k):
            st, ca, done, cause, length, closest = c
            a, ca2 = policy1.act(k, None, st, ca)
            st2, _, _, term, trunc, info = stage1.step(k, st, a, P1)
            alive = ~done
            sel = lambda x, y: jax.tree.map(lambda p, q: jnp.where(alive, p, q), x, y)
            ended = term | trunc
            return (
                sel(st2, st),
                sel(ca2, ca),
                done | ended,
                jnp.where(alive & ended, info["cause"], cause),
                length + alive.astype(jnp.int32),
                jnp.where(alive, jnp.minimum(closest, info["min_obstacle_distance"]), closest),
            ), None

        init = (state, carry, False, 0, 0, jnp.inf)
        init = jax.tree.map(jnp.asarray, init)
        (_, ca, _, cause, length, closest), _ = jax.lax.scan(
            body, init, jax.random.split(KEY, STEPS)
        )
        return cause, length, closest, ca.replans

    return jax.jit(jax.vmap(one))


@pytest.fixture(scope="module")
def act1(policy1):
    return jax.jit(policy1.act), jax.jit(policy1.init)


def obstacle_points(centre):
    return sensing.body_points(jnp.asarray([centre], jnp.float32), P1.body_radius, 50)[0]


# ---------------------------------------------------------------- plans


@pytest.fixture(scope="module")
def plan():
    return jax.jit(functools.partial(plan_path, config=CFG, sensor_range=10.0))


def test_config_validation():
    with pytest.raises(ValueError, match="clearance"):
        EvadeConfig(clearance=-1.0)
    with pytest.raises(ValueError, match="angle_bins"):
        EvadeConfig(angle_bins=0)
    with pytest.raises(TypeError, match="Stage1State or Stage2State"):
        scene(object(), P1)


def test_empty_world_plan_heads_for_a_far_goal(plan):
    goal = jnp.asarray([0.0, 40.0, 0.0])
    path, brake, way, valid = plan(jnp.zeros(3), goal, jnp.zeros((1, 3)), jnp.zeros(1, bool))
    assert path.shape == (10, 3) and bool(valid.all()) and not bool(brake)
    # waypoints at the shell middles (1, 3, 5, 7, 9 m), within one bin (12°) of the goal direction
    np.testing.assert_allclose(np.linalg.norm(way, axis=-1), [1, 3, 5, 7, 9], atol=1e-4)
    cos = np.asarray(way[:, 1] / np.linalg.norm(way, axis=-1))
    assert np.all(cos > np.cos(np.radians(12)))
    np.testing.assert_allclose(path[-1], way[-1], atol=1e-5)  # the spline ends at the chain's end


def test_goal_within_reach_ends_the_chain(plan):
    goal = jnp.asarray([4.0, 0.3, -0.2])
    path, brake, way, valid = plan(jnp.zeros(3), goal, jnp.zeros((1, 3)), jnp.zeros(1, bool))
    assert bool(brake)
    assert int(valid.sum()) == 3  # goal at 4 m lies in shell 3 (4-6 m)
    np.testing.assert_allclose(path[-1], goal, atol=1e-5)


def test_plan_keeps_clearance_and_ignores_points_out_of_range(plan):
    pts = obstacle_points((6.0, 0.0, 0.0))
    far = obstacle_points((30.0, 0.0, 0.0))  # on the way too, but beyond the 10 m range
    points = jnp.concatenate([pts, far])
    mask = jnp.ones(points.shape[0], bool)
    goal = jnp.asarray([40.0, 0.0, 0.0])
    path, brake, way, valid = plan(jnp.zeros(3), goal, points, mask)
    d = np.linalg.norm(np.asarray(way)[:, None] - np.asarray(pts)[None], axis=-1).min(axis=1)
    # bin centres keep 6 m from the bin means; the raw points lie within ~0.5 m of their mean
    assert np.all(d[np.asarray(valid)] > CFG.clearance - 0.6)
    # the far body alone does not change the plan
    alone = plan(jnp.zeros(3), goal, pts, jnp.ones(pts.shape[0], bool))
    np.testing.assert_allclose(alone[0], path, atol=1e-5)


def test_boxed_in_fallback_escapes_to_the_most_open_side(plan):
    # obstacles 4 m away on five sides: no shell-1 centre is 6 m from every occupied mean
    centres = [(-4.0, 0, 0), (0, 4.0, 0), (0, -4.0, 0), (0, 0, 4.0), (0, 0, -4.0)]
    pts = jnp.concatenate([obstacle_points(c) for c in centres])
    path, brake, way, valid = plan(
        jnp.zeros(3), jnp.asarray([0.0, 40.0, 0.0]), pts, jnp.ones(pts.shape[0], bool)
    )
    assert bool(valid[0])
    assert float(way[0, 0]) > 0.9  # the least-bad bin points to the open +x side


# ---------------------------------------------------------------- Stage I episodes


GOALS = 40.0 * np.asarray([[1, 0, 0], [0, -1, 0], [0.6, 0.0, 0.8], [-0.48, 0.6, -0.64]], np.float32)


def test_reaches_the_goal_in_an_empty_world(run_stage1):
    cause, length, closest, replans = run_stage1(stack([make_state(g) for g in GOALS]))
    assert np.all(np.asarray(cause) == GOAL), cause
    assert np.all(np.asarray(length) < 300), length
    assert np.all(np.isinf(np.asarray(closest)))


def test_keeps_clearance_from_an_obstacle_on_the_straight_line(run_stage1):
    # one obstacle at the start-goal midpoint (exactly in the way), or just off the line
    offsets = np.asarray([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0.0, 0.0, 0.5]], np.float32)
    states = [make_state(g, [0.5 * g + o]) for g, o in zip(GOALS, offsets, strict=True)]
    cause, length, closest, replans = run_stage1(stack(states))
    closest = np.asarray(closest)
    print("closest approach to an obstacle point (m):", np.round(closest, 2))
    assert np.all(np.asarray(cause) == GOAL), cause
    # the centre never comes within the training collision radius (3 m) of the obstacle surface
    assert np.all(closest > P1.collision_radius + 1.0), closest
    assert np.all(np.asarray(replans) > 1)


def test_replans_when_a_point_ahead_becomes_unsafe(act1):
    act, init = act1
    empty = make_state()
    carry = init(KEY, empty)
    old = np.asarray(carry.path)
    assert np.all(np.abs(old[:, 1:]) < 2.5) and old[-1, 0] > 8.0  # straight along +x
    # an obstacle just beyond the sensor range (surface 11 m away) is not seen
    _, unseen = act(KEY, None, make_state(obstacles=[(12.0, 0.0, 0.0)]), carry)
    assert int(unseen.replans) == int(carry.replans)
    # an obstacle appears on the planned path, in sensor range
    centre = (9.0, 0.0, 0.0)
    blocked = make_state(obstacles=[centre])
    _, carry2 = act(KEY, None, blocked, carry)
    assert isinstance(carry2, EvadeCarry)
    assert int(carry2.replans) == int(carry.replans) + 1 and int(carry2.index) == 0
    new = np.asarray(carry2.path)
    pts = np.asarray(obstacle_points(centre))
    d_old = np.linalg.norm(old[:, None] - pts[None], axis=-1).min()
    d_new = np.linalg.norm(new[:, None] - pts[None], axis=-1).min()
    assert d_old < CFG.replan_clearance <= d_new, (d_old, d_new)
    # the new plan passes its own safety test: the next step keeps it (no replanning loop)
    _, carry4 = act(KEY, None, blocked, carry2)
    assert int(carry4.replans) == int(carry2.replans)
    # without the obstacle the same call keeps the plan and tracks the first point
    a, carry3 = act(KEY, None, empty, carry)
    assert int(carry3.replans) == int(carry.replans)
    np.testing.assert_array_equal(np.asarray(carry3.path), old)
    assert float(a[0]) > 0.0 and np.all(np.abs(np.asarray(a)) <= 1.0)


# ---------------------------------------------------------------- Stage II


T = stage2.TEST_PROTOCOL


def test_replans_when_the_goal_switches():
    policy = evade_policy(T)
    state = stage2.Stage2State(
        evader_pos=jnp.asarray([38.0, 0.0, 0.0]),
        evader_vel=jnp.zeros(3),
        adv_pos=jnp.asarray([[38.0, 25.0, 0.0], [38.0, -25.0, 0.0]]),
        adv_vel=jnp.zeros((2, 3)),
        adv_active=jnp.ones(2, bool),
        start=jnp.zeros(3),
        first_goal=jnp.asarray([40.0, 0.0, 0.0]),
        goal_index=jnp.zeros((), jnp.int32),
        t=jnp.zeros((), jnp.int32),
    )
    act = jax.jit(policy.act)
    carry = jax.jit(policy.init)(KEY, state)
    np.testing.assert_allclose(carry.path[-1], [40.0, 0.0, 0.0], atol=1e-4)
    _, same = act(KEY, None, state, carry)
    assert int(same.replans) == 1
    _, switched = act(KEY, None, state.replace(goal_index=jnp.ones((), jnp.int32)), same)
    assert int(switched.replans) == 2
    np.testing.assert_allclose(switched.goal, [0.0, 0.0, 0.0])
    assert float(switched.path[-1, 0]) < 30.0  # now heading back towards the start


N_EXPERTS = 16
"""Test-protocol episodes against the experts (evaluation key 0) of the two EVADE programs."""
RECORDED = {"failure": 1.0, "collision": 0.25, "timeout": 0.75}
"""EVADE's rates in those episodes, recorded 2026-12-25 on the 2-core development machine:
EVADE never succeeds (the paper: 100% failure), and a quarter of its episodes end in a
collision, the rest by time-out (over 64 episodes of key 3: 18 collisions, 46 time-outs)."""


@pytest.fixture(scope="module")
def evade_vs_experts():
    """The same episodes played by the default program (plans only when due, the fast way
    of darl.agents.evade_fast) and by the plain one (a full plan every step)."""
    adv = expert_adversaries(T)
    return tuple(
        jit_rollout_catmouse(KEY, T, evade_policy(T, plan_when_due=w), adv, N_EXPERTS, False)
        for w in (True, False)
    )


def test_runs_in_the_test_protocol_against_the_experts(evade_vs_experts):
    out = evade_vs_experts[0]
    n = N_EXPERTS
    result, cause, length = (np.asarray(x) for x in (out.result, out.cause, out.length))
    rates = np.bincount(result, minlength=3) / n
    print(f"EVADE vs experts, {n} episodes: failure/partial/success = {rates}")
    assert result.shape == (n,) and set(cause) <= {GOAL, COLLISION, TIMEOUT}
    assert np.all((length >= 1) & (length <= T.max_steps))
    assert np.all(np.isfinite(np.asarray(out.evader_delta_v)))
    assert np.all(np.asarray(out.closest_approach) > 0.0)
    # an episode that did not collide ran to the limit or reached both goals
    ok = cause != COLLISION
    assert np.all((length[ok] == T.max_steps) | (result[ok] == 2))
    # the recorded rates, within two episodes (another CPU may round a near-tie otherwise)
    tol = 2 / n + 1e-9
    assert rates[0] == pytest.approx(RECORDED["failure"], abs=tol)
    assert np.mean(cause == COLLISION) == pytest.approx(RECORDED["collision"], abs=tol)
    assert np.mean(cause == TIMEOUT) == pytest.approx(RECORDED["timeout"], abs=tol)


def test_planning_when_due_keeps_every_outcome(evade_vs_experts):
    """Episode by episode, the default program (plans only when due, the fast way of
    darl.agents.evade_fast) ends as the plain one: same result, cause and length; the returns
    agree (an exact tie of two bins, rounded by how XLA compiles each program, may send an
    episode along another path: one of 64 measured, its return 1.2% off)."""
    fast, plain = evade_vs_experts
    for f in ("result", "cause", "length"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(plain, f), err_msg=f)
    np.testing.assert_allclose(fast.evader_return, plain.evader_return, rtol=0.01, atol=5.0)


@pytest.mark.slow
def test_stage1_success_with_five_obstacles():
    """64 Stage I episodes, 5 obstacles, 3 m collision radius (about 2 minutes on one core)."""
    run = jax.jit(rollout_stage1, static_argnums=(1, 2, 3, 4))
    out = run(jax.random.key(1), P1, evade_policy(P1), 64, 5)
    rate = float(np.mean(out["success"]))
    print("EVADE Stage I success, 5 obstacles:", rate)
    assert rate >= 0.9
