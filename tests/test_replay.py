"""Tests of the compact stream-column replay buffer (darl.agents.replay)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from darl.agents import replay as R

# Small layout used by most tests: obs = 3 float tags [column, t, 7] + 2 histogram values.
N_FLOAT, N_HIST, ACT_DIM = 3, 2, 1
COLS = 3
CAPACITY = 15  # rows = 5 per column
SAMPLE_B = 64


@pytest.fixture(scope="module")
def fns():
    return {
        "insert": jax.jit(R.insert),
        "sample": jax.jit(partial(R.sample, batch_size=SAMPLE_B, return_valid=True)),
        "size": jax.jit(R.size),
        "break": jax.jit(R.break_streams),
        "many": jax.jit(partial(R.sample_many, num_batches=2, batch_size=SAMPLE_B)),
    }


def _obs(cols, t):
    """Observation tags: float part [column, t, 7], hist part [(t mod 256)/255, 1 - that]."""
    t = np.asarray(t, np.float32)
    h = (t % 256) / 255.0
    return np.stack([np.arange(cols, dtype=np.float32), t, np.full(cols, 7.0), h, 1.0 - h], -1)


def _step(fns, buf, t, mask, terminal=None, truncated=None):
    cols = buf.columns
    z = np.zeros(cols, bool)
    return fns["insert"](
        buf,
        _obs(cols, t),
        np.asarray(t, np.float32).reshape(cols, 1) / 100.0,
        np.asarray(t, np.float32) + 0.5,
        z if terminal is None else np.asarray(terminal),
        z if truncated is None else np.asarray(truncated),
        np.asarray(mask),
    )


def _tags(x):
    x = np.asarray(x)
    return [(int(c), int(t)) for c, t in zip(x[:, 0], x[:, 1], strict=True)]


# ---------------------------------------------------------------- layout / memory


def test_init_validation():
    with pytest.raises(ValueError, match="capacity"):
        R.init_buffer(5, 3, 1, 0, 1)  # 1 row per column
    with pytest.raises(ValueError, match="act_dim"):
        R.init_buffer(10, 1, 1, 0, 0)


def test_evader_bytes_per_transition_and_10M_capacity():
    buf = R.init_buffer(4, 2, 6, 900, 3)
    bpt = R.bytes_per_transition(buf)
    assert bpt == 6 * 4 + 900 + 3 * 4 + 4 + 1 + 1  # float obs, uint8 hist, action, r, flags
    assert bpt <= 1024
    # 1e7 transitions: shapes only (jax.eval_shape allocates nothing)
    shapes = jax.eval_shape(lambda: R.init_buffer(10_000_000, 8, 6, 900, 3))
    assert shapes.obs_hist.dtype == jnp.uint8 and shapes.obs_hist.shape == (1_250_000, 8, 900)
    total = R.bytes_per_transition(shapes) * shapes.rows * shapes.columns
    assert total <= 10e9
    # the per-slot count agrees with the real total allocation of a small buffer
    leaves = jax.tree_util.tree_leaves(buf)
    assert sum(x.nbytes for x in leaves) == bpt * 4 + 2 * 2 * 4  # + ptr and count


def test_uint8_histogram_round_trip_error():
    p = np.concatenate(
        [np.linspace(0.0, 1.0, 10_001), (np.arange(255) + 0.5) / 255 + 1e-7, [0.0, 1.0]]
    ).astype(np.float32)
    q = jax.jit(R.encode_hist)(p)
    assert q.dtype == jnp.uint8
    err = np.abs(np.asarray(R.decode_hist(q), np.float64) - p.astype(np.float64))
    assert err.max() <= R.HIST_MAX_ERROR + 1e-6
    assert R.HIST_MAX_ERROR == pytest.approx(1 / 510)
    assert err.max() > 0.9 * R.HIST_MAX_ERROR  # the bound is tight (midpoints hit it)


# ---------------------------------------------------------------- insertion


def test_masked_insertion_routes_only_to_masked_columns(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    buf = _step(fns, buf, [1, 1, 1], [True, False, True])
    buf = _step(fns, buf, [2, 2, 2], [False, False, True])
    np.testing.assert_array_equal(buf.ptr, [1, 0, 2])
    np.testing.assert_array_equal(buf.count, [1, 0, 2])
    of = np.asarray(buf.obs_float)
    assert np.all(of[:, 1] == 0.0) and np.all(np.asarray(buf.reward)[:, 1] == 0.0)
    np.testing.assert_array_equal(of[0, 0], [0, 1, 7])
    np.testing.assert_array_equal(of[:2, 2, 1], [1, 2])
    np.testing.assert_array_equal(of[1:, 0], 0.0)
    # only column 2 has a transition with a stored successor
    assert int(fns["size"](buf)) == 1
    batch = fns["sample"](buf, jax.random.PRNGKey(0))
    assert set(_tags(batch["obs"])) == {(2, 1)}
    assert set(_tags(batch["next_obs"])) == {(2, 2)}
    np.testing.assert_allclose(batch["reward"], 1.5)
    np.testing.assert_allclose(batch["action"], 0.01)


def test_next_obs_is_next_insert_of_same_column(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    rng = np.random.default_rng(0)
    t = np.zeros(COLS, int)
    for _ in range(4):
        mask = rng.random(COLS) < 0.7
        buf = _step(fns, buf, t, mask)
        t = t + mask  # per-column time index
    batch = fns["sample"](buf, jax.random.PRNGKey(1))
    assert batch["valid"].min() == 1.0
    for (c, tt), (c2, t2) in zip(_tags(batch["obs"]), _tags(batch["next_obs"]), strict=True):
        assert c2 == c and t2 == tt + 1
    # the histogram part of next_obs is decoded from the successor row too
    h_next = (np.asarray(batch["obs"])[:, 1] + 1) % 256 / 255.0
    np.testing.assert_allclose(np.asarray(batch["next_obs"])[:, 3], h_next, atol=R.HIST_MAX_ERROR)
    assert set(batch.keys()) == {"obs", "action", "reward", "next_obs", "terminal", "valid"}
    assert all(v.dtype == jnp.float32 for v in batch.values())


def test_terminal_transitions(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    only0 = [True, False, False]
    buf = _step(fns, buf, [0, 0, 0], only0)
    buf = _step(fns, buf, [1, 1, 1], only0, terminal=[True, False, False])
    # the terminal step is sampleable at once (no successor needed)
    assert int(fns["size"](buf)) == 2
    buf = _step(fns, buf, [2, 2, 2], only0)  # reset observation of the next episode
    batch = fns["sample"](buf, jax.random.PRNGKey(2))
    tags = _tags(batch["obs"])
    assert set(tags) == {(0, 0), (0, 1)}
    for i, (_, t) in enumerate(tags):
        if t == 1:
            assert batch["terminal"][i] == 1.0
            # placeholder next_obs = obs, never the next episode's reset obs
            np.testing.assert_array_equal(batch["next_obs"][i], batch["obs"][i])
        else:
            assert batch["terminal"][i] == 0.0
            assert _tags(batch["next_obs"][i : i + 1]) == [(0, 1)]


def test_truncated_transitions_are_never_sampled(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    only1 = [False, True, False]
    buf = _step(fns, buf, [0, 0, 0], only1)
    buf = _step(fns, buf, [1, 1, 1], only1, truncated=[False, True, False])  # time limit
    buf = _step(fns, buf, [2, 2, 2], only1)  # reset obs: NOT the successor of t=1
    buf = _step(fns, buf, [3, 3, 3], only1)
    assert int(fns["size"](buf)) == 2  # t=0 (-> 1) and t=2 (-> 3)
    for seed in range(3):
        batch = fns["sample"](buf, jax.random.PRNGKey(seed))
        pairs = set(zip(_tags(batch["obs"]), _tags(batch["next_obs"]), strict=True))
        assert pairs == {((1, 0), (1, 1)), ((1, 2), (1, 3))}
    # both terminal and truncated: terminal wins, valid, no bootstrap
    buf = _step(fns, buf, [4, 4, 4], only1, terminal=only1, truncated=only1)
    assert int(fns["size"](buf)) == 4


def test_break_streams(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    buf = _step(fns, buf, [0, 0, 0], [True, True, True])
    buf = fns["break"](buf, np.array([True, False, False]))
    buf = _step(fns, buf, [1, 1, 1], [True, True, True])
    assert int(fns["size"](buf)) == 2
    batch = fns["sample"](buf, jax.random.PRNGKey(3))
    assert set(_tags(batch["obs"])) == {(1, 0), (2, 0)}


def test_ring_wraparound_keeps_newest(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)  # 5 rows per column
    for t in range(12):
        buf = _step(fns, buf, [t, t, t], [True, False, False])
    assert int(buf.count[0]) == 5 and int(buf.ptr[0]) == 12 % 5
    assert sorted(np.asarray(buf.obs_float)[:, 0, 1].astype(int)) == [7, 8, 9, 10, 11]
    assert int(fns["size"](buf)) == 4  # 7..10; 11 waits for its successor
    batch = fns["sample"](buf, jax.random.PRNGKey(4))
    pairs = set(zip(_tags(batch["obs"]), _tags(batch["next_obs"]), strict=True))
    assert pairs == {((0, t), (0, t + 1)) for t in (7, 8, 9, 10)}


def test_empty_buffer_sample_reports_invalid(fns):
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    assert int(fns["size"](buf)) == 0
    batch = fns["sample"](buf, jax.random.PRNGKey(5))
    assert batch["obs"].shape == (SAMPLE_B, N_FLOAT + N_HIST)
    assert float(batch["valid"].max()) == 0.0
    buf = _step(fns, buf, [0, 0, 0], [True, True, True])  # no successors yet: still empty
    assert int(fns["size"](buf)) == 0


def test_sampling_is_uniform_over_valid_transitions():
    # column 0: 7 steps, one truncated -> 5 valid; column 1: 3 steps -> 2 valid. 7 in all,
    # so each must have probability 1/7 regardless of its column's fill level.
    buf = R.init_buffer(16, 2, 2, 0, 1)
    ins = jax.jit(R.insert)
    for t in range(7):
        obs = np.array([[0, t], [1, t]], np.float32)
        mask = np.array([True, t < 3])
        trunc = np.array([t == 3, False])
        buf = ins(buf, obs, np.zeros((2, 1)), np.zeros(2), np.zeros(2, bool), trunc, mask)
    n = 7000
    batch = jax.jit(partial(R.sample, batch_size=n))(buf, jax.random.PRNGKey(6))
    tags, counts = np.unique(np.asarray(batch["obs"]), axis=0, return_counts=True)
    expected = {(0, 0), (0, 1), (0, 2), (0, 4), (0, 5), (1, 0), (1, 1)}
    assert {tuple(int(v) for v in row) for row in tags} == expected
    sigma = np.sqrt(n * (1 / 7) * (6 / 7))
    assert np.all(np.abs(counts - n / 7) < 4.5 * sigma)


# ---------------------------------------------------------------- property test


_step_strategy = st.tuples(
    st.lists(st.booleans(), min_size=COLS, max_size=COLS),  # mask
    st.lists(st.booleans(), min_size=COLS, max_size=COLS),  # terminal
    st.lists(st.booleans(), min_size=COLS, max_size=COLS),  # truncated
    st.lists(st.integers(0, 9), min_size=COLS, max_size=COLS),  # 0 -> break the stream
)


@settings(max_examples=25, deadline=None)
@given(steps=st.lists(_step_strategy, min_size=1, max_size=16), seed=st.integers(0, 2**16))
def test_sampling_never_returns_invalid_transition(fns, steps, seed):
    rows = CAPACITY // COLS
    buf = R.init_buffer(CAPACITY, COLS, N_FLOAT, N_HIST, ACT_DIM)
    # reference model: per column, list of [t, terminal, next_valid]
    ref: list[list[list]] = [[] for _ in range(COLS)]
    t = np.zeros(COLS, int)
    for mask, term, trunc, brk in steps:
        buf = _step(fns, buf, t, mask, term, trunc)
        for c in range(COLS):
            if mask[c]:
                ref[c].append([int(t[c]), term[c], not trunc[c]])
        t = t + np.asarray(mask)
        brk_mask = np.array([b == 0 for b in brk])
        buf = fns["break"](buf, brk_mask)
        for c in range(COLS):
            if brk_mask[c] and ref[c]:
                ref[c][-1][2] = False
    valid = {}
    for c in range(COLS):
        kept = ref[c][-rows:]
        for k, (tt, term, nv) in enumerate(kept):
            if term or (nv and k + 1 < len(kept)):
                valid[(c, tt)] = bool(term)
    assert int(fns["size"](buf)) == len(valid)
    batch = fns["sample"](buf, jax.random.PRNGKey(seed))
    if not valid:
        assert float(batch["valid"].max()) == 0.0
        assert not bool(fns["many"](buf, jax.random.PRNGKey(seed))["nonempty"])
        return
    assert float(batch["valid"].min()) == 1.0
    obs_tags, next_tags = _tags(batch["obs"]), _tags(batch["next_obs"])
    for i, (c, tt) in enumerate(obs_tags):
        assert (c, tt) in valid
        assert batch["terminal"][i] == float(valid[(c, tt)])
        if not valid[(c, tt)]:
            assert next_tags[i] == (c, tt + 1)
    # the rejection sampler (fast path, or its exact fallback on these small buffers)
    many = fns["many"](buf, jax.random.PRNGKey(seed + 1))
    assert bool(many["nonempty"])
    flat = {
        k: np.asarray(v).reshape((-1,) + np.shape(v)[2:])
        for k, v in many.items()
        if k != "nonempty"
    }
    for i, (c, tt) in enumerate(_tags(flat["obs"])):
        assert (c, tt) in valid
        assert flat["terminal"][i] == float(valid[(c, tt)])
        if not valid[(c, tt)]:
            assert _tags(flat["next_obs"][i : i + 1])[0] == (c, tt + 1)


# ---------------------------------------------------------------- rejection sampler


def _filled(cols, rows, steps, trunc_every, seed):
    """A buffer of ``cols`` columns after ``steps`` steps (ring wrapped if steps > rows), with
    a truncation every ``trunc_every`` steps in column-dependent phases and some terminals."""
    rng = np.random.default_rng(seed)
    buf = R.init_buffer(cols * rows, cols, N_FLOAT, N_HIST, ACT_DIM)
    insert = jax.jit(R.insert)
    for t in range(steps):
        tt = np.full(cols, t)
        trunc = (tt + np.arange(cols)) % trunc_every == 0
        term = rng.random(cols) < 0.05
        buf = insert(
            buf,
            _obs(cols, tt),
            np.zeros((cols, 1)),
            np.zeros(cols),
            term,
            trunc,
            np.ones(cols, bool),
        )
    return buf


def test_sample_many_is_uniform_over_sampleable_slots():
    """Fast path on a well-filled, wrapped buffer: only sampleable slots, each about equally
    often (chi-square), like the exact O(capacity) sampler."""
    from scipy import stats

    buf = _filled(cols=4, rows=25, steps=40, trunc_every=7, seed=0)
    mask = np.asarray(R.valid_mask(buf))
    n_valid = int(mask.sum())
    assert 0 < n_valid < mask.size  # there are holes
    nb, b = 40, 256
    _, _, enough = R._candidate_slots(buf, jax.random.PRNGKey(0), (nb, b))
    assert bool(enough)  # this test exercises the rejection path
    out = jax.jit(partial(R.sample_many, num_batches=nb, batch_size=b))(buf, jax.random.PRNGKey(1))
    obs = np.asarray(out["obs"]).reshape(-1, N_FLOAT + N_HIST)
    valid_tags = {
        (int(c), int(buf.obs_float[r, c, 1])) for r, c in zip(*np.nonzero(mask), strict=True)
    }
    tags = _tags(obs)
    assert set(tags) <= valid_tags
    counts = np.array([tags.count(v) for v in sorted(valid_tags)])
    assert stats.chisquare(counts).pvalue > 1e-3


def test_sample_many_stacked_falls_back_only_where_needed():
    """Stacked buffers: a well-filled one, a nearly empty one (1 sampleable slot of 5 written:
    the rejection path cannot find a batch, the exact pass must) and an empty one."""
    dense = _filled(cols=4, rows=25, steps=30, trunc_every=9, seed=1)
    sparse = R.init_buffer(100, 4, N_FLOAT, N_HIST, ACT_DIM)
    insert = jax.jit(R.insert)
    for t, m in enumerate(([1, 1, 1, 1], [1, 0, 0, 0])):
        sparse = insert(
            sparse,
            _obs(4, np.full(4, t)),
            np.zeros((4, 1)),
            np.zeros(4),
            np.zeros(4, bool),
            np.zeros(4, bool),
            np.asarray(m, bool),
        )
    assert int(R.size(sparse)) == 1  # only (column 0, t=0) has its successor
    empty = R.init_buffer(100, 4, N_FLOAT, N_HIST, ACT_DIM)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), dense, sparse, empty)
    out = jax.jit(partial(R.sample_many_stacked, num_batches=3, batch_size=32))(
        stacked, jax.random.PRNGKey(2)
    )
    assert out["obs"].shape == (3, 3, 32, N_FLOAT + N_HIST)
    assert np.asarray(out["nonempty"]).tolist() == [True, True, False]
    dense_valid = {
        (int(c), int(dense.obs_float[r, c, 1]))
        for r, c in zip(*np.nonzero(R.valid_mask(dense)), strict=True)
    }
    assert set(_tags(np.asarray(out["obs"][0]).reshape(-1, 5))) <= dense_valid
    assert set(_tags(np.asarray(out["obs"][1]).reshape(-1, 5))) == {(0, 0)}


def _n_step_reference(rewards, terminal, truncated, obs, t, n, gamma, newest):
    """Plain-Python n-step return of the step written at time t of one column (times 0..newest)."""
    ret, disc, m, term = 0.0, 1.0, 0, False
    for j in range(n):
        i = t + j
        if j > 0:
            prev = t + j - 1
            if terminal[prev] or truncated[prev]:
                break
            # step i must itself be sampleable: terminal, or not truncated with a successor
            if i > newest or not (terminal[i] or (not truncated[i] and i + 1 <= newest)):
                break
        ret += disc * rewards[i]
        disc *= gamma
        m += 1
        term = bool(terminal[i])
    next_obs = obs[t] if term else obs[t + m]
    return ret, disc, term, next_obs


def test_n_step_returns_match_a_plain_reference():
    """``sample_many(n_step=n)``: for every sampleable row, the discounted sum of up to n rewards
    cut at terminals, truncations and the newest row, the bootstrap discount gamma^m and the
    observation m rows later, exactly as a plain loop computes them; n = 1 is the one-step
    batch."""
    rng = np.random.default_rng(0)
    steps, cols, n, gamma = 40, 2, 4, 0.9
    buf = R.init_buffer(64, cols, 2, 0, 1)
    rewards = rng.normal(size=(steps, cols)).astype(np.float32)
    terminal = rng.random((steps, cols)) < 0.1
    truncated = (rng.random((steps, cols)) < 0.1) & ~terminal
    obs = rng.normal(size=(steps, cols, 2)).astype(np.float32)
    for t in range(steps):
        buf = R.insert(
            buf,
            obs[t],
            np.zeros((cols, 1)),
            rewards[t],
            terminal[t],
            truncated[t],
            np.ones(cols, bool),
        )
    rows = buf.rows
    slots = [
        (t, c)
        for c in range(cols)
        for t in range(steps)
        if steps - 1 - t < rows and (terminal[t, c] or (not truncated[t, c] and steps - 1 - t >= 1))
    ]
    r = jnp.array([t % rows for t, _ in slots])
    c_ = jnp.array([c for _, c in slots])
    got = jax.jit(R._gather_n, static_argnums=(3, 4))(buf, r, c_, n, gamma)
    for i, (t, c) in enumerate(slots):
        ret, disc, term, nxt = _n_step_reference(
            rewards[:, c], terminal[:, c], truncated[:, c], obs[:, c], t, n, gamma, steps - 1
        )
        np.testing.assert_allclose(float(got["reward"][i]), ret, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(got["discount"][i]), disc, rtol=1e-6)
        assert bool(got["terminal"][i]) == term
        np.testing.assert_allclose(np.asarray(got["next_obs"][i]), nxt, rtol=1e-6)
    assert len(slots) > 40
    assert R._gather_n(buf, r, c_, 1, gamma).keys() == R._gather(buf, r, c_).keys()
    batch = R.sample_many(buf, jax.random.key(0), 2, 8, n_step=n, gamma=gamma)
    assert batch["discount"].shape == (2, 8) and bool(jnp.all(batch["discount"] <= gamma))


def test_n_step_needs_gamma_and_reaches_stacked_buffers():
    """``n_step > 1`` without the discount is an error naming it; the stacked sampler (the
    adversaries') gives the same multi-step batch per buffer."""
    buf = R.init_buffer(16, 1, 2, 0, 1)
    for t in range(6):
        buf = R.insert(
            buf,
            np.full((1, 2), t, np.float32),
            np.zeros((1, 1)),
            np.ones(1),
            np.zeros(1, bool),
            np.zeros(1, bool),
            np.ones(1, bool),
        )
    with pytest.raises(ValueError, match="gamma"):
        R.sample_many(buf, jax.random.key(0), 1, 4, n_step=3)
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), buf)
    out = R.sample_many_stacked(stacked, jax.random.key(1), 2, 8, n_step=3, gamma=0.5)
    assert out["discount"].shape == (2, 2, 8)
    # rows 0..4 are sampleable; from row t <= 2 three rewards of 1 follow, later rows fewer
    start = np.asarray(out["obs"][..., 0]).astype(int)
    m = np.minimum(3, 5 - start)
    np.testing.assert_allclose(np.asarray(out["discount"]), 0.5**m)
    np.testing.assert_allclose(np.asarray(out["reward"]), (1 - 0.5**m) / 0.5)
    np.testing.assert_allclose(np.asarray(out["next_obs"][..., 0]), start + m)
