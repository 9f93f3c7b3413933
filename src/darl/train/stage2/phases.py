"""One iteration of the Stage II trainer as the named, pure phases of the paper's Alg. 1
(docs/spec.md §8). The compiled chunk (:mod:`darl.train.stage2.trainer`) scans
:func:`iteration` over a :class:`ChunkCarry`; one iteration is, in this order:

1. :func:`iteration_keys` and :func:`iteration_clock`: the iteration's keys, split from the
   carried key, and where it stands on the Stage II timeline (``t`` in environment steps,
   adversary phase before ``t_update``, the adversaries' warm-up, update groups);
2. :func:`act_and_step`: the evader acts with its stochastic SAC actor; every adversary policy
   acts on every env's adversary observations and env ``e`` takes the actions of its drawn
   policy ``k_e`` for both adversaries (uniform random actions during
   ``adversary_sac.warmup_steps``); the envs step (auto-reset);
3. :func:`store`: the evader transition goes to the evader buffer (always, from the start of
   Stage II); adversary slot ``(e, j)`` goes to column ``e * K + j`` of buffer ``k`` iff
   ``k_e == k`` and adversary ``j`` was still in the game (masked insertion,
   :func:`darl.train.stage2.policies.route_adversaries`). Each column of buffer ``k`` thus
   receives whole episodes; every episode's last row is terminal (capture, goal, leash: an
   adversary leaving terminates alone) or truncated (time limit), so the next episode routed
   to that column never needs :func:`darl.agents.replay.break_streams`;
4. :func:`learn_adversaries`: before ``t_update`` (env steps) only the adversaries learn,
   with exact integer credits as in Stage I (``p / q = intensity / batch``; due updates run
   every ``run.update_every`` iterations from one sampling pass): policy ``k`` at ``p / q``
   updates per environment step (``stage2.update_counting="steps"``, the reference: every
   trained policy the same count) or per transition inserted into ITS buffer
   (``"inserts"``), each policy running all of its due updates at the group end where they
   fall due (so the count is exact at every group end) and the last iteration before
   ``t_update`` running every due update (flush); in update round ``u`` every policy with a
   ``u``-th due update updates, as if simultaneously: the divergent loss of each sees the
   other policies' actors as they are at the start of the round, with the weight ``w(t) =
   kl_alpha * schedule(t)`` (0 for SA/MA; for MA the KL pairs are still computed, with
   weight 0, for logging). Inside a chunk the policies' learners are a tuple, one state per
   policy, updated one after the other (:func:`darl.train.stage2.policies.policy_updates`;
   why, measured: ``docs/benchmarks.md``, "Adversary updates one policy at a time");
5. :func:`learn_evader`: from ``t_update`` the adversaries are frozen and the evader learns
   at ``p / q`` per inserted evader transition;
6. :func:`refresh_caches`: the acting parameters of the learners that changed;
7. :func:`next_episodes`: the episode returns, and an env whose episode ended draws a new
   ``k_e`` uniformly in ``[0, n)`` (the per-episode policy draw);
8. :func:`tally`: the chunk's sums for logging (:mod:`darl.train.stage2.tally`); then
   :func:`advance` assembles the next state.

Every phase is a pure function of its arguments and of the trainer's static
:class:`Stage2Setup`. The keys, their splits and the order of every operation that feeds the
learners are those of the loop before it was split into phases: a run is the same bit for
bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC, SACConfig
from darl.runfmt.stage2_config import Stage2Config
from darl.train.stage2 import tally as stage2_tally
from darl.train.stage2.aids import adversary_actions, draw_unopposed
from darl.train.stage2.policies import adversary_schedule, adversary_updates, route_adversaries
from darl.train.toolkit import acting_from, refresh_acting, run_updates

if TYPE_CHECKING:
    from darl.train.stage2.trainer import Stage2TrainState


class Stage2Setup(NamedTuple):
    """The static pieces of one compiled Stage II trainer that its phases read (Python values,
    built once per config by :func:`darl.train.stage2.trainer.make_stage2_trainer`)."""

    s2: Stage2Config
    sac_e: SAC  # the evader's learner
    sac_a: SAC  # the adversaries' learner (one per policy, the same networks)
    ecfg: SACConfig
    acfg: SACConfig
    n_pol: int  # adversary policies n
    n_envs: int  # parallel envs N
    every: int  # run.update_every: due updates run every `every` iterations
    pe: int  # evader update ratio p / q (exact integer credit)
    qe: int
    pa: int  # adversaries' update ratio p / q
    qa: int
    max_e: int  # bounds on the updates due in one group (one sampling pass)
    max_a: int
    zeros_e: dict  # the update metrics as zeros (evader, adversaries)
    zeros_a: dict
    by_inserts: bool  # stage2.update_counting == "inserts"
    vstep: Callable  # the vmapped auto-resetting env step
    kl_weight: Callable[[jax.Array], jax.Array]  # w(t) of the divergent loss


class ChunkCarry(NamedTuple):
    """The carry of a chunk's ``lax.scan`` over iterations. Inside a chunk the policies'
    learners are a tuple (one state per policy, see
    :func:`darl.train.stage2.policies.policy_updates`); the state keeps them stacked, so
    ``state.adversaries`` is ``None`` here."""

    state: Stage2TrainState
    adversaries: tuple  # one SACState per policy
    acc: dict  # the chunk's sums (darl.train.stage2.tally)
    acting_e: Any  # the evader's acting-parameter cache (darl.train.toolkit.acting_cache)
    acting_a: tuple  # each policy's acting-parameter cache


class IterationKeys(NamedTuple):
    """One iteration's keys: ``split(state.key, 8)``, in this order."""

    carry: jax.Array  # the next iteration's key
    evader_act: jax.Array
    adversary_act: jax.Array  # split once more, one per policy
    warmup: jax.Array  # the adversaries' uniform warm-up actions
    env: jax.Array  # split once more, one per env
    draw: jax.Array  # the per-episode policy draw (fold_in(., 1): the unopposed draw)
    evader_update: jax.Array
    adversary_update: jax.Array


class Clock(NamedTuple):
    """Where one iteration stands on the Stage II timeline (docs/spec.md §8, "Phases")."""

    t: jax.Array  # environment steps before this iteration
    adversary_phase: jax.Array  # t < t_update: the adversaries learn, the evader is frozen
    adversary_warmup: jax.Array  # t < adversary_sac.warmup_steps: random adversary actions
    adversaries_learn: jax.Array  # adversary phase, after the warm-up
    group_end: jax.Array  # the due updates run at the end of every run.update_every group
    flush: jax.Array  # the last iteration of the adversary phase: every due update runs


class Transition(NamedTuple):
    """What one env step produced (:func:`act_and_step`): the actions played, the next env
    state and observations, rewards / terminals (dicts by role), ``info`` and ``done``."""

    evader_action: jax.Array  # [N, 3]
    adversary_action: jax.Array  # [N, K, 3], as played
    env_state: Any
    obs: dict
    reward: dict
    terminal: dict
    truncated: jax.Array
    info: dict
    done: jax.Array  # [N] the episode ended (auto-reset)


class Stored(NamedTuple):
    """The buffers after :func:`store` and the transitions inserted per policy ``[n]``."""

    evader_buffer: replay.ReplayBuffer
    adversary_buffers: replay.ReplayBuffer
    inserted: jax.Array


class Learned(NamedTuple):
    """A learning phase's outcome: the learner (the evader's state, or the policies' tuple),
    its new integer credit, the updates done and their summed metrics."""

    learner: Any
    credit: jax.Array
    done: jax.Array
    sums: dict


class Episodes(NamedTuple):
    """The episode bookkeeping of :func:`next_episodes`."""

    ret_e: jax.Array  # [N] the evader's return so far, this step included
    ret_a: jax.Array  # [N, K] the adversaries' returns so far
    new_draw: jax.Array  # [N] the policy drawn for each env's next episode
    draw: jax.Array  # [N] the policy of each env's current episode after the step
    unopposed: jax.Array  # [N] the current episode is played unopposed


def evader_schedule(credit, gain, q: int, group_end):
    """The evader's integer credit: ``gain`` (``num_envs * p`` per iteration of the evader
    phase, else 0); the whole updates are due at a group end. Returns (due, new credit)."""
    credit = credit + gain
    due = jnp.where(group_end, credit // q, 0).astype(jnp.int32)
    return due, jnp.where(group_end, credit % q, credit)


def iteration_keys(key: jax.Array) -> IterationKeys:
    """The keys of one iteration (Alg. 1's sampling: acting, env steps, policy draws and the
    minibatches of both learners), split from the carried key."""
    return IterationKeys(*jax.random.split(key, 8))


def iteration_clock(ctx: Stage2Setup, st: Stage2TrainState) -> Clock:
    """The Stage II timeline at this iteration (docs/spec.md §8, "Phases" and "Counting": all
    counts in environment steps, ``num_envs`` per iteration)."""
    t = st.iteration * ctx.n_envs
    adv_phase = t < st.t_switch
    adv_warm = t < ctx.acfg.warmup_steps
    return Clock(
        t=t,
        adversary_phase=adv_phase,
        adversary_warmup=adv_warm,
        adversaries_learn=adv_phase & ~adv_warm,
        group_end=(st.iteration + 1) % ctx.every == 0,
        flush=adv_phase & ((st.iteration + 1) * ctx.n_envs >= st.t_switch),
    )


def act_and_step(
    ctx: Stage2Setup,
    st: Stage2TrainState,
    adversaries: tuple,
    acting_e,
    acting_a: tuple,
    keys: IterationKeys,
    clock: Clock,
) -> Transition:
    """Alg. 1, acting (docs/spec.md §8: "policy k drives both adversary agents for the whole
    episode"): the evader samples from its SAC actor; every policy acts on every env and env
    ``e`` plays policy ``draw[e]`` for both adversaries (uniform random actions during the
    adversaries' warm-up; zero thrust in the evader phase's unopposed episodes,
    :func:`darl.train.stage2.aids.adversary_actions`, off by default); the envs step with
    auto-reset."""
    sac_e, sac_a, n_pol, n_envs = ctx.sac_e, ctx.sac_a, ctx.n_pol, ctx.n_envs
    a_e = sac_e.act(
        acting_from(sac_e, acting_e, st.evader.actor_params),
        st.obs["evader"],
        keys.evader_act,
        False,
    )
    k_pol = jax.random.split(keys.adversary_act, n_pol)
    a_all = jnp.stack(
        [
            sac_a.act(
                acting_from(sac_a, acting_a[i], adversaries[i].actor_params),
                st.obs["adversary"],
                k_pol[i],
                False,
            )
            for i in range(n_pol)
        ]
    )  # [n, N, K, 3]
    a_a = a_all[st.draw, jnp.arange(n_envs)]
    a_rand = jax.random.uniform(keys.warmup, a_a.shape, minval=-1.0, maxval=1.0)
    a_a = jnp.where(clock.adversary_warmup, a_rand, a_a)
    # beyond the paper (stage2.aids; unchanged when the options are off)
    a_a = adversary_actions(a_a, ctx.s2, ~clock.adversary_phase, st.unopposed)
    env_state, obs, rew, term, trunc, info = ctx.vstep(
        jax.random.split(keys.env, n_envs),
        st.env_state,
        {"evader": a_e, "adversary": a_a},
    )
    return Transition(a_e, a_a, env_state, obs, rew, term, trunc, info, info["done"])


def store(ctx: Stage2Setup, st: Stage2TrainState, tr: Transition) -> Stored:
    """Alg. 1, storing (docs/spec.md §8: "their transitions go to buffer k"; "the evader's
    replay buffer collects transitions from the very start of Stage II"): every env's evader
    transition into the evader buffer; each adversary slot still in the game before the step
    into its drawn policy's buffer (:func:`~darl.train.stage2.policies.route_adversaries`)."""
    eb = replay.insert(
        st.evader_buffer,
        st.obs["evader"],
        tr.evader_action,
        tr.reward["evader"],
        tr.terminal["evader"],
        tr.truncated,
        jnp.ones((ctx.n_envs,), bool),
    )
    ab, inserted = route_adversaries(
        st.adversary_buffers,
        st.obs["adversary"],
        tr.adversary_action,
        tr.reward["adversary"],
        tr.terminal["adversary"],
        tr.truncated,
        st.env_state.adv_active,  # [N, K] before the step
        st.draw,
        ctx.n_pol,
    )
    return Stored(eb, ab, inserted)


def learn_adversaries(
    ctx: Stage2Setup,
    st: Stage2TrainState,
    adversaries: tuple,
    stored: Stored,
    clock: Clock,
    key: jax.Array,
    axis: str | None,
) -> Learned:
    """Alg. 1, the adversaries' updates (docs/spec.md §8, "Divergent loss", "Weight",
    "Phases"): before ``t_update``, after their warm-up, each policy's due SAC updates on
    batches of its own buffer, the divergent loss against the other policies' actors at
    weight ``w(t)`` (:func:`~darl.train.stage2.policies.adversary_schedule`,
    :func:`~darl.train.stage2.policies.adversary_updates`)."""
    inserted = stored.inserted
    counted = inserted if ctx.by_inserts else jnp.full_like(inserted, ctx.n_envs)
    n_a, credit = adversary_schedule(
        st.adversary_credit,
        counted,
        ctx.pa,
        ctx.qa,
        clock.adversaries_learn,
        clock.group_end | clock.flush,
    )
    learners, sums, done = adversary_updates(
        ctx, adversaries, stored.adversary_buffers, key, n_a, clock.t, axis
    )
    return Learned(learners, credit, done, sums)


def learn_evader(
    ctx: Stage2Setup,
    st: Stage2TrainState,
    stored: Stored,
    clock: Clock,
    key: jax.Array,
    axis: str | None,
) -> Learned:
    """Alg. 1, the evader's updates (docs/spec.md §8, "Phases": "from t_update on the
    adversaries are frozen and the evader learns, starting from the Stage I weights"): its due
    SAC updates on batches of the evader buffer (:func:`evader_schedule`)."""
    ecfg = ctx.ecfg
    gain = jnp.where(clock.adversary_phase, 0, ctx.n_envs * ctx.pe)
    n_e, credit = evader_schedule(st.evader_credit, gain, ctx.qe, clock.group_end)
    evader, sums, done = run_updates(
        ctx.sac_e.update,
        st.evader,
        stored.evader_buffer,
        key,
        n_e,
        ctx.max_e,
        ecfg.batch_size,
        ctx.zeros_e,
        axis,
        ecfg.n_step,
        ecfg.gamma,
    )
    return Learned(evader, credit, done, sums)


def refresh_caches(
    ctx: Stage2Setup, evader: Learned, adversaries: Learned, acting_e, acting_a, axis
) -> tuple[Any, tuple]:
    """The acting parameters of the next iteration (:func:`darl.train.toolkit.refresh_acting`):
    recast for a learner that updated, else kept. Returns (evader's, policies' tuple)."""
    acting_e = refresh_acting(
        ctx.sac_e, evader.done > 0, evader.learner.actor_params, acting_e, axis
    )
    acting_a = tuple(
        refresh_acting(
            ctx.sac_a,
            adversaries.done[i] > 0,
            adversaries.learner[i].actor_params,
            acting_a[i],
            axis,
        )
        for i in range(ctx.n_pol)
    )
    return acting_e, acting_a


def next_episodes(
    ctx: Stage2Setup, st: Stage2TrainState, tr: Transition, key: jax.Array
) -> Episodes:
    """Alg. 1's per-episode policy draw (docs/spec.md §8: "at every episode reset one policy
    index k is drawn uniformly"): the episode returns, each env whose episode ended draws
    its next policy, and its next unopposed draw (beyond the paper,
    :func:`darl.train.stage2.aids.draw_unopposed`, off by default)."""
    ret_e = st.ep_return_e + tr.reward["evader"]
    ret_a = st.ep_return_a + tr.reward["adversary"]
    new_draw = jax.random.randint(key, (ctx.n_envs,), 0, ctx.n_pol, dtype=jnp.int32)
    draw = jnp.where(tr.done, new_draw, st.draw)
    k_u = jax.random.fold_in(key, 1)
    unopposed = draw_unopposed(k_u, tr.done, st.unopposed, ctx.s2.unopposed_fraction)
    return Episodes(ret_e, ret_a, new_draw, draw, unopposed)


def tally(
    ctx: Stage2Setup,
    acc: dict,
    st: Stage2TrainState,
    tr: Transition,
    ep: Episodes,
    evader: Learned,
    adversaries: Learned,
    clock: Clock,
) -> dict:
    """The chunk's sums plus this iteration (:func:`darl.train.stage2.tally.tally`): episodes
    and outcomes, draws, returns, both learners' updates and metrics, ``w(t)``. Logging
    only; nothing of Alg. 1 reads it."""
    return stage2_tally.tally(
        acc,
        done=tr.done,
        info=tr.info,
        draw=st.draw,
        new_draw=ep.new_draw,
        ret_e=ep.ret_e,
        ret_a=ep.ret_a,
        unopposed_done=tr.done & st.unopposed & ~clock.adversary_phase,
        evader=(evader.done, evader.sums),
        adversary=(adversaries.done, adversaries.sums),
        kl_weight=ctx.kl_weight(clock.t),
    )


def advance(
    st: Stage2TrainState,
    keys: IterationKeys,
    tr: Transition,
    stored: Stored,
    evader: Learned,
    adversaries: Learned,
    ep: Episodes,
) -> Stage2TrainState:
    """The state after one iteration (the adversaries' learners stay in the carry)."""
    return st.replace(
        evader=evader.learner,
        evader_buffer=stored.evader_buffer,
        adversary_buffers=stored.adversary_buffers,
        env_state=tr.env_state,
        obs=tr.obs,
        draw=ep.draw,
        key=keys.carry,
        iteration=st.iteration + 1,
        evader_credit=evader.credit.astype(jnp.int32),
        adversary_credit=adversaries.credit.astype(jnp.int32),
        evader_updates=st.evader_updates + evader.done,
        adversary_updates=st.adversary_updates + adversaries.done,
        ep_return_e=jnp.where(tr.done, 0.0, ep.ret_e),
        ep_return_a=jnp.where(tr.done[:, None], 0.0, ep.ret_a),
        unopposed=ep.unopposed,
    )


def iteration(ctx: Stage2Setup, carry: ChunkCarry, axis: str | None = None) -> ChunkCarry:
    """One iteration of Alg. 1 (this module's steps 1-8); ``axis``: the seed axis when run
    inside a ``vmap`` over seeds (:func:`darl.train.toolkit.any_seed`)."""
    st = carry.state
    keys = iteration_keys(st.key)
    clock = iteration_clock(ctx, st)
    tr = act_and_step(ctx, st, carry.adversaries, carry.acting_e, carry.acting_a, keys, clock)
    stored = store(ctx, st, tr)
    advs = learn_adversaries(ctx, st, carry.adversaries, stored, clock, keys.adversary_update, axis)
    evader = learn_evader(ctx, st, stored, clock, keys.evader_update, axis)
    acting_e, acting_a = refresh_caches(ctx, evader, advs, carry.acting_e, carry.acting_a, axis)
    ep = next_episodes(ctx, st, tr, keys.draw)
    acc = tally(ctx, carry.acc, st, tr, ep, evader, advs, clock)
    new = advance(st, keys, tr, stored, evader, advs, ep)
    return ChunkCarry(new, advs.learner, acc, acting_e, acting_a)
