r"""Compact, jit-able, purely functional replay ring buffer with stream columns.

Layout
------
Arrays are ``[rows, columns, ...]``. Each column is one data stream (for instance one
environment slot of one agent) with its own write pointer ``ptr[c]`` (next row to write) and
fill count ``count[c] <= rows``; ``rows = capacity // columns``. Row ``r`` of column ``c``
holds one time step of that stream:

* ``obs_float[r, c]``: float32, the first ``n_float`` observation values;
* ``obs_hist[r, c]``:  uint8, the remaining ``n_hist`` values (a histogram in [0, 1]),
  quantised ``q = round(255 p)``, decoded ``p~ = q / 255``, so ``|p~ - p| <= 1/510`` for
  ``p in [0, 1]`` (values outside [0, 1] are clipped first);
* ``action`` float32 ``[act_dim]``, ``reward`` float32, ``terminal`` bool (no bootstrap),
  ``next_valid`` bool (the next row of this column is this step's true successor).

The next observation is NOT stored: the successor of the transition at ``(r, c)`` is the
observation stored at ``((r + 1) mod rows, c)``. Evader layout (6 floats + 900-bin histogram,
3-D action): 24 + 900 + 12 + 4 + 1 + 1 = 942 bytes per transition.

Next-observation / truncation rule
----------------------------------
A stored row ``(r, c)`` is *sampleable* iff it is written and

* it is ``terminal`` (no successor needed; the returned ``next_obs`` is a placeholder equal to
  ``obs`` and is multiplied by ``1 - terminal = 0`` in the TD target), or
* ``next_valid`` is set AND its successor row has already been written (the row is not the
  newest row of its column).

``next_valid = not truncated`` at insertion. So a time-limit-truncated step (whose true final
observation ``s_T`` is not stored; the next row is the reset observation of a new episode) is
never sampled: it only serves as the successor of the step before it. This drops one
transition per truncated episode (the last one) from training, a small, documented bias
(``1 / episode_length`` of the data); every other stored transition is sampled exactly
uniformly. The newest non-terminal row of each column becomes sampleable when the next row
of its column is written (one-step delay). When ``terminal`` and ``truncated`` are both set,
terminal wins (the transition is valid and not bootstrapped).

Callers must keep each column a sequence of consecutive steps of one stream, except across
rows flagged terminal or truncated. If a stream is re-routed away from a column mid-episode
(so the next row written to that column is not the successor), call :func:`break_streams` on
that column before writing to it again (it clears ``next_valid`` of the column's newest row).

Sampling cost: :func:`sample` and :func:`size` build the validity mask over all
``rows * columns`` slots and an int32 prefix sum (one O(capacity) pass), then draw with a
binary search, giving exact uniform sampling over sampleable transitions (with replacement).
That pass costs about 41 ms on the 2-core CPU at the paper's capacity of 1e7 (1.9 ms at 2e5),
more than one 512 x 512 SAC update, so the trainers use :func:`sample_many` /
:func:`sample_many_stacked`: rejection sampling in O(columns + batch). Candidates are drawn
uniformly among the *written* slots (a prefix sum over the per-column counts, then an age in
``[0, count_c)``); the sampleable ones among them are uniform over the sampleable slots, and
the first ``B`` of ``2 B`` candidates are kept. Only if fewer than ``B`` candidates are
sampleable (a nearly empty buffer) does it fall back to the exact O(capacity) pass. The
distribution is exactly that of :func:`sample` in both cases.

Empty buffer: if ``size(buffer) == 0`` :func:`sample` returns the (meaningless) contents of
slot ``(0, 0)`` for every batch entry; the caller must check ``size(buffer) > 0`` (SAC's
warm-up guarantees it) or request ``return_valid=True`` and use ``batch["valid"]``.

For in-place updates, jit :func:`insert` with ``donate_argnums=0``.
"""

from __future__ import annotations

import math

import flax
import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.seed_axis import all_seeds

HIST_LEVELS = 255
#: Maximum decode error of the uint8 histogram encoding, 1/(2*255).
HIST_MAX_ERROR = 0.5 / HIST_LEVELS

_SLOT_FIELDS = ("obs_float", "obs_hist", "action", "reward", "terminal", "next_valid")


@flax.struct.dataclass
class ReplayBuffer:
    """Ring-buffer pytree; shapes carry ``rows, columns, n_float, n_hist, act_dim``."""

    obs_float: jax.Array  # [rows, columns, n_float] float32
    obs_hist: jax.Array  # [rows, columns, n_hist] uint8
    action: jax.Array  # [rows, columns, act_dim] float32
    reward: jax.Array  # [rows, columns] float32
    terminal: jax.Array  # [rows, columns] bool
    next_valid: jax.Array  # [rows, columns] bool
    ptr: jax.Array  # [columns] int32, next row to write
    count: jax.Array  # [columns] int32, rows written (saturates at rows)

    @property
    def rows(self) -> int:
        return self.reward.shape[0]

    @property
    def columns(self) -> int:
        return self.reward.shape[1]

    @property
    def n_float(self) -> int:
        return self.obs_float.shape[-1]

    @property
    def n_hist(self) -> int:
        return self.obs_hist.shape[-1]

    @property
    def act_dim(self) -> int:
        return self.action.shape[-1]


def init_buffer(capacity: int, columns: int, n_float: int, n_hist: int, act_dim: int):
    """Zeroed buffer of ``rows = capacity // columns`` rows per column (static sizes).

    Observations have ``n_float + n_hist`` values: the first ``n_float`` stored as float32,
    the rest as uint8 histogram levels. Requires ``rows >= 2``.
    """
    for name, v, low in (
        ("capacity", capacity, 1),
        ("columns", columns, 1),
        ("n_float", n_float, 0),
        ("n_hist", n_hist, 0),
        ("act_dim", act_dim, 1),
    ):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < low:
            raise ValueError(f"replay.{name} must be an integer >= {low}, got {v!r}")
    if n_float + n_hist < 1:
        raise ValueError("replay observation must have n_float + n_hist >= 1 values")
    rows = int(capacity) // int(columns)
    if rows < 2:
        raise ValueError(
            f"replay.capacity // columns must be >= 2, got {capacity} // {columns} = {rows}"
        )
    shape = (rows, int(columns))
    return ReplayBuffer(
        obs_float=jnp.zeros((*shape, n_float), jnp.float32),
        obs_hist=jnp.zeros((*shape, n_hist), jnp.uint8),
        action=jnp.zeros((*shape, act_dim), jnp.float32),
        reward=jnp.zeros(shape, jnp.float32),
        terminal=jnp.zeros(shape, jnp.bool_),
        next_valid=jnp.zeros(shape, jnp.bool_),
        ptr=jnp.zeros((columns,), jnp.int32),
        count=jnp.zeros((columns,), jnp.int32),
    )


def encode_hist(p: jax.Array) -> jax.Array:
    """``q = round(255 * clip(p, 0, 1))`` as uint8."""
    return jnp.round(jnp.clip(p, 0.0, 1.0) * HIST_LEVELS).astype(jnp.uint8)


def decode_hist(q: jax.Array) -> jax.Array:
    """``p~ = q / 255`` as float32; ``|p~ - p| <= 1/510`` for ``p in [0, 1]``."""
    return q.astype(jnp.float32) / HIST_LEVELS


def bytes_per_transition(buffer: ReplayBuffer) -> int:
    """Bytes of storage per transition slot, from the per-slot array dtypes and shapes.

    ``sum over slot arrays of itemsize * prod(shape[2:])``; the per-column pointers
    (8 bytes per column) are excluded. Works on ``jax.eval_shape`` outputs (no allocation).
    """
    total = 0
    for name in _SLOT_FIELDS:
        x = getattr(buffer, name)
        total += np.dtype(x.dtype).itemsize * math.prod(x.shape[2:])
    return int(total)


def insert(
    buffer: ReplayBuffer,
    obs: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    truncated: jax.Array,
    mask: jax.Array,
) -> ReplayBuffer:
    """Write one step per masked column at its pointer; unmasked columns are untouched.

    Args (leading axis ``columns``): ``obs [C, n_float + n_hist]``, ``action [C, act_dim]``,
    ``reward [C]``, ``terminal [C]`` (no bootstrap), ``truncated [C]`` (episode cut, e.g.
    time limit: the next row of the column is not this step's successor), ``mask [C]`` bool.

    Masked columns advance ``ptr <- (ptr + 1) mod rows`` and ``count <- min(count + 1, rows)``
    (ring overwrite of the oldest row when full). Stored ``next_valid = not truncated``.
    """
    cols = buffer.columns
    n_float = buffer.n_float
    obs = jnp.asarray(obs, jnp.float32)
    if obs.shape != (cols, n_float + buffer.n_hist):
        raise ValueError(
            f"replay.insert obs must have shape {(cols, n_float + buffer.n_hist)}, got {obs.shape}"
        )
    mask = jnp.asarray(mask, jnp.bool_).reshape(cols)
    terminal = jnp.asarray(terminal).astype(jnp.bool_).reshape(cols)
    truncated = jnp.asarray(truncated).astype(jnp.bool_).reshape(cols)
    new = {
        "obs_float": obs[:, :n_float],
        "obs_hist": encode_hist(obs[:, n_float:]),
        "action": jnp.asarray(action, jnp.float32).reshape(cols, buffer.act_dim),
        "reward": jnp.asarray(reward, jnp.float32).reshape(cols),
        "terminal": terminal,
        "next_valid": jnp.logical_not(truncated),
    }
    col_idx = jnp.arange(cols)
    ptr = buffer.ptr
    updates = {}
    for name, value in new.items():
        arr = getattr(buffer, name)
        old = arr[ptr, col_idx]
        m = mask.reshape((cols,) + (1,) * (value.ndim - 1))
        updates[name] = arr.at[ptr, col_idx].set(jnp.where(m, value.astype(arr.dtype), old))
    updates["ptr"] = jnp.where(mask, (ptr + 1) % buffer.rows, ptr).astype(jnp.int32)
    updates["count"] = jnp.where(
        mask, jnp.minimum(buffer.count + 1, buffer.rows), buffer.count
    ).astype(jnp.int32)
    return buffer.replace(**updates)


def break_streams(buffer: ReplayBuffer, mask: jax.Array) -> ReplayBuffer:
    """Mark the newest row of each masked (non-empty) column as having no valid successor.

    Use when the next row written to a column will not be the successor of its newest row
    (e.g. the stream was re-routed mid-episode); that row is then never sampled unless it is
    terminal.
    """
    cols = buffer.columns
    mask = jnp.asarray(mask, jnp.bool_).reshape(cols) & (buffer.count > 0)
    newest = (buffer.ptr - 1) % buffer.rows
    col_idx = jnp.arange(cols)
    old = buffer.next_valid[newest, col_idx]
    nv = buffer.next_valid.at[newest, col_idx].set(jnp.where(mask, False, old))
    return buffer.replace(next_valid=nv)


def valid_mask(buffer: ReplayBuffer) -> jax.Array:
    """Bool ``[rows, columns]``: slots holding a sampleable transition (module docstring rule).

    ``age = (ptr - 1 - r) mod rows`` (0 = newest); written iff ``age < count``; the successor
    is stored iff ``age >= 1``.
    """
    r = jnp.arange(buffer.rows)[:, None]
    age = (buffer.ptr[None, :] - 1 - r) % buffer.rows
    written = age < buffer.count[None, :]
    has_successor = age >= 1
    return written & (buffer.terminal | (buffer.next_valid & has_successor))


def size(buffer: ReplayBuffer) -> jax.Array:
    """Number of sampleable transitions (int32 scalar)."""
    return jnp.sum(valid_mask(buffer), dtype=jnp.int32)


def _decode_obs(buffer: ReplayBuffer, r: jax.Array, c: jax.Array) -> jax.Array:
    return jnp.concatenate([buffer.obs_float[r, c], decode_hist(buffer.obs_hist[r, c])], axis=-1)


def _gather(buffer: ReplayBuffer, r: jax.Array, c: jax.Array) -> dict[str, jax.Array]:
    """The transitions at rows ``r`` / columns ``c`` (any equal shapes) as a float32 batch."""
    terminal = buffer.terminal[r, c]
    obs = _decode_obs(buffer, r, c)
    next_obs = _decode_obs(buffer, (r + 1) % buffer.rows, c)
    next_obs = jnp.where(terminal[..., None], obs, next_obs)
    return {
        "obs": obs,
        "action": buffer.action[r, c],
        "reward": buffer.reward[r, c],
        "next_obs": next_obs,
        "terminal": terminal.astype(jnp.float32),
    }


def _gather_n(buffer: ReplayBuffer, r, c, n_step: int, gamma: float | None) -> dict[str, jax.Array]:
    """:func:`_gather` with ``n_step``-step returns (``n_step == 1``: :func:`_gather` itself).

    From the sampled row ``t`` it follows the column's later rows while the steps continue
    (not terminal, ``next_valid``) and are sampleable themselves, up to ``m <= n_step`` steps:
    ``reward = sum_{i < m} gamma^i r_{t+i}``, ``next_obs`` the observation of row ``t + m``,
    ``terminal`` that of step ``t + m - 1``, and ``discount = gamma^m`` (the TD target's
    bootstrap factor). A truncated step, the newest row of a column and a terminal step each
    end the sum where the one-step rule (module docstring) would: so ``m`` is shorter at
    episode ends and for the newest data, never reaching past what is stored. ``gamma`` is
    required when ``n_step > 1`` (the learner's discount)."""
    if n_step == 1:
        return _gather(buffer, r, c)
    if gamma is None:
        raise ValueError(f"n_step={n_step} needs the discount gamma of the TD target")
    rows = buffer.rows
    after = (buffer.ptr[c] - 1 - r) % rows  # rows of column c written after row r
    term = buffer.terminal[r, c]
    go = ~term & buffer.next_valid[r, c]
    ret, disc, m = buffer.reward[r, c], jnp.full(r.shape, gamma, jnp.float32), jnp.ones_like(r)
    for j in range(1, n_step):
        rj = (r + j) % rows
        t_j = buffer.terminal[rj, c]
        ok = go & (j <= after) & (t_j | (buffer.next_valid[rj, c] & (j + 1 <= after)))
        ret = ret + jnp.where(ok, disc * buffer.reward[rj, c], 0.0)
        disc = jnp.where(ok, disc * gamma, disc)
        m = m + ok.astype(m.dtype)
        term = jnp.where(ok, t_j, term)
        go = ok & ~t_j & buffer.next_valid[rj, c]
    obs = _decode_obs(buffer, r, c)
    next_obs = _decode_obs(buffer, (r + m) % rows, c)
    return {
        "obs": obs,
        "action": buffer.action[r, c],
        "reward": ret,
        "next_obs": jnp.where(term[..., None], obs, next_obs),
        "terminal": term.astype(jnp.float32),
        "discount": disc,
    }


def _exact_slots(buffer: ReplayBuffer, key: jax.Array, shape: tuple[int, ...]):
    """O(capacity) exact draw: ``(r, c, flat, valid_flat, total)`` for ``shape`` draws."""
    valid = valid_mask(buffer).reshape(-1)
    cum = jnp.cumsum(valid, dtype=jnp.int32)
    total = cum[-1]
    u = jax.random.randint(key, shape, 0, jnp.maximum(total, 1), dtype=jnp.int32)
    flat = jnp.searchsorted(cum, u.reshape(-1), side="right").astype(jnp.int32)
    flat = jnp.minimum(flat, valid.shape[0] - 1).reshape(shape)
    return flat // buffer.columns, flat % buffer.columns, flat, valid, total


def _candidate_slots(buffer: ReplayBuffer, key: jax.Array, shape: tuple[int, ...]):
    """O(columns + draws) rejection draw (module docstring): ``(r, c, enough)``, where
    ``enough`` says that at least ``prod(shape)`` of the ``2 prod(shape)`` candidates were
    sampleable (otherwise ``r, c`` are not a valid draw)."""
    k = math.prod(shape)
    counts = buffer.count
    ccum = jnp.cumsum(counts, dtype=jnp.int32)
    written = ccum[-1]
    u = jax.random.randint(key, (2 * k,), 0, jnp.maximum(written, 1), dtype=jnp.int32)
    c = jnp.minimum(jnp.searchsorted(ccum, u, side="right"), buffer.columns - 1)
    c = c.astype(jnp.int32)
    age = u - (ccum[c] - counts[c])  # in [0, count_c): 0 = newest row of column c
    r = (buffer.ptr[c] - 1 - age) % buffer.rows
    ok = (written > 0) & (buffer.terminal[r, c] | (buffer.next_valid[r, c] & (age >= 1)))
    (pos,) = jnp.nonzero(ok, size=k, fill_value=0)
    enough = jnp.sum(ok, dtype=jnp.int32) >= k
    return r[pos].reshape(shape), c[pos].reshape(shape), enough


def sample(
    buffer: ReplayBuffer, key: jax.Array, batch_size: int, return_valid: bool = False
) -> dict[str, jax.Array]:
    """Draw ``batch_size`` transitions uniformly (with replacement) among sampleable ones.

    Returns float32 ``obs [B, n_float + n_hist]``, ``action [B, act_dim]``, ``reward [B]``,
    ``next_obs [B, n_float + n_hist]`` (decoded from row ``r + 1`` of the same column;
    equals ``obs`` for terminal transitions), ``terminal [B]`` (1.0 = no bootstrap); with
    ``return_valid=True`` (static) also ``valid [B]`` (1.0 iff a sampleable transition was
    drawn, i.e. 0.0 everywhere only for an empty buffer). Method: int32 prefix sum of the
    validity mask and ``searchsorted`` of ``u ~ U{0, .., size - 1}``: exactly uniform, one
    O(capacity) pass (the reference; the trainers use :func:`sample_many`).
    """
    r, c, flat, valid, total = _exact_slots(buffer, key, (batch_size,))
    batch = _gather(buffer, r, c)
    if return_valid:
        batch["valid"] = (valid[flat] & (total > 0)).astype(jnp.float32)
    return batch


def _sample_many_parts(buffer, key, num_batches, batch_size):
    k_fast, k_exact = jax.random.split(key)
    r, c, enough = _candidate_slots(buffer, k_fast, (num_batches, batch_size))
    return r, c, enough, k_exact


def sample_many(
    buffer: ReplayBuffer,
    key: jax.Array,
    num_batches: int,
    batch_size: int,
    axis: str | None = None,
    n_step: int = 1,
    gamma: float | None = None,
) -> dict[str, jax.Array]:
    """Draw ``num_batches`` independent batches of ``batch_size`` for several gradient steps on
    the same buffer contents, in O(columns + num_batches * batch_size) (rejection sampling,
    module docstring) unless the buffer is nearly empty (then one exact O(capacity) pass).
    ``n_step > 1``: multi-step returns at discount ``gamma`` (required then; :func:`_gather_n`;
    the batch gains ``discount``).

    Same distribution per entry as :func:`sample` (uniform with replacement among sampleable
    transitions). Returns the :func:`sample` keys with a leading ``[num_batches]`` axis
    (``obs [N, B, obs_dim]``, ...), plus ``nonempty`` (bool scalar: the buffer holds a
    sampleable transition; the batches are meaningless otherwise). ``axis``: the name of a
    ``vmap`` over buffers this call runs under (training seeds): the exact pass then runs only
    when some buffer needs it, each buffer keeping its own fast draw when it has one.
    """
    shape = (num_batches, batch_size)
    r, c, enough, k_exact = _sample_many_parts(buffer, key, num_batches, batch_size)

    def exact(_):
        r1, c1, _, _, total = _exact_slots(buffer, k_exact, shape)
        return jnp.where(enough, r, r1), jnp.where(enough, c, c1), enough | (total > 0)

    r, c, nonempty = jax.lax.cond(
        all_seeds(enough, axis), lambda _: (r, c, jnp.bool_(True)), exact, None
    )
    return dict(_gather_n(buffer, r, c, n_step, gamma), nonempty=nonempty)


def sample_many_stacked(
    buffers: ReplayBuffer,
    key: jax.Array,
    num_batches: int,
    batch_size: int,
    axis: str | None = None,
    n_step: int = 1,
    gamma: float | None = None,
) -> dict[str, jax.Array]:
    """:func:`sample_many` for ``n`` buffers stacked on a leading axis (one key split ``n``
    ways): leaves ``[n, num_batches, batch_size, ...]``, ``nonempty [n]``. The exact fallback
    runs (for every buffer) only when some buffer needs it, so that, unlike ``vmap`` of
    :func:`sample_many` (which would compute both branches), the usual cost stays
    O(columns + draws) per buffer (``axis``, ``n_step``, ``gamma``: as for
    :func:`sample_many`)."""
    n = buffers.reward.shape[0]
    shape = (num_batches, batch_size)
    keys = jax.random.split(key, n)
    r, c, enough, k_exact = jax.vmap(
        lambda b, k: _sample_many_parts(b, k, num_batches, batch_size)
    )(buffers, keys)

    def exact(_):
        def one(b, k, r0, c0, ok):
            r1, c1, _, _, total = _exact_slots(b, k, shape)
            return jnp.where(ok, r0, r1), jnp.where(ok, c0, c1), ok | (total > 0)

        return jax.vmap(one)(buffers, k_exact, r, c, enough)

    r, c, nonempty = jax.lax.cond(
        all_seeds(jnp.all(enough), axis), lambda _: (r, c, jnp.ones((n,), bool)), exact, None
    )
    gather = jax.vmap(lambda b, r_, c_: _gather_n(b, r_, c_, n_step, gamma))
    return dict(gather(buffers, r, c), nonempty=nonempty)
