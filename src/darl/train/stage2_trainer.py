"""Stage II compiled trainer: divergent adversaries, then the evader (docs/spec.md §8, Alg. 1).

State: one evader SAC learner (initialised from a finished Stage I run), ``n`` adversary SAC
learners stacked on a leading axis (``vmap`` over policies), one evader replay buffer
(columns = ``num_envs``) and ``n`` stacked adversary buffers (columns = ``num_envs * K``, one
per (env, adversary slot)).

One iteration (inside one jitted ``lax.scan`` per chunk, as in Stage I):

1. the evader acts with its stochastic SAC actor; every adversary policy acts on every env's
   adversary observations and env ``e`` takes the actions of its drawn policy ``k_e`` for
   both adversaries (uniform random actions during ``adversary_sac.warmup_steps``);
2. the envs step (auto-reset); an env whose episode ended draws a new ``k_e`` uniformly in
   ``[0, n)`` (per-episode policy draw, docs/spec.md §8);
3. routing: the evader transition goes to the evader buffer (always, from the start of
   Stage II); adversary slot ``(e, j)`` goes to
   column ``e * K + j`` of buffer ``k`` iff ``k_e == k`` and adversary ``j`` was still in
   the game (masked insertion). Each column of buffer ``k`` thus receives whole episodes;
   every episode's last row is terminal (capture, goal, leash: an adversary leaving
   terminates alone) or truncated (time limit), so the next episode routed to that column
   never needs :func:`darl.agents.replay.break_streams`;
4. updates, with exact integer credits as in Stage I (``p / q = intensity / batch``; due
   updates run every ``run.update_every`` iterations from one sampling pass):
   before ``t_update`` (env steps) only the adversaries learn, policy ``k`` at ``p / q``
   updates per environment step (``stage2.update_counting="steps"``, the reference: every
   trained policy the same count) or per transition inserted into ITS buffer (``"inserts"``),
   each policy running all of
   its due updates at the group end where they fall due (so the count is exact at every
   group end) and the last iteration before ``t_update`` running every due update (flush);
   in update round ``u`` every policy with a ``u``-th due update updates, as if
   simultaneously: the divergent loss of each sees the other policies' actors as they are
   at the start of the round, with the weight ``w(t) = kl_alpha * schedule(t)`` (0 for
   SA/MA; for MA the KL pairs are still computed, with weight 0, for logging). Inside a
   chunk the policies' learners are a tuple, one state per policy, updated one after the
   other (:func:`policy_updates`; why, measured: ``docs/benchmarks.md``, "Adversary updates
   one policy at a time"); the state keeps them stacked.
   From ``t_update`` the adversaries are frozen and the evader learns at ``p / q`` per
   inserted evader transition.

Evaluation (the paper's validation curve): the deterministic evader against the expert
blocker + collider under the test protocol (:meth:`TrainConfig.stage2_test_env`), on a fixed
key; success / partial / failure rates. The run itself (resume, logs, checkpoints) is
:func:`darl.train.stage2.train_stage2`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import flax
import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC, SACState, kl_schedule, make_sac
from darl.runfmt.config import TrainConfig
from darl.train.stage1 import N_FLOAT_OBS
from darl.train.stage2_aids import adversary_actions, draw_unopposed
from darl.train.stage2_eval import make_evaluate, make_handover
from darl.train.stage2_policies import (  # noqa: F401  (re-exported)
    policy_updates,
    restack,
    unstack,
)
from darl.train.stage2_tally import tally, tally_zeros
from darl.train.toolkit import (
    SEED_AXIS,
    acting_cache,
    acting_from,
    any_seed,
    eval_key,
    max_updates_per_iteration,
    metric_template,
    refresh_acting,
    reseed,
    run_updates,
    update_ratio,
)
from darl.world import stage2
from darl.world.rollout import auto_reset


@flax.struct.dataclass
class Stage2TrainState:
    """Whole Stage II training state (a pytree). ``adversaries`` / ``adversary_buffers`` /
    ``adversary_credit`` / ``adversary_updates`` are stacked over the ``n`` policies;
    ``draw`` ``[num_envs]`` is the policy index driving each env's current episode."""

    evader: SACState
    adversaries: SACState
    evader_buffer: replay.ReplayBuffer | None
    adversary_buffers: replay.ReplayBuffer | None
    env_state: stage2.Stage2State
    obs: dict
    draw: jax.Array
    key: jax.Array
    iteration: jax.Array
    evader_credit: jax.Array
    adversary_credit: jax.Array
    evader_updates: jax.Array
    adversary_updates: jax.Array
    ep_return_e: jax.Array
    ep_return_a: jax.Array
    t_switch: jax.Array  # env step at which the evader phase starts (stage2.t_update)
    unopposed: jax.Array  # [num_envs] this episode's adversaries do not thrust


class Stage2Trainer(NamedTuple):
    config: TrainConfig
    env_params: stage2.CatMouseParams
    test_params: stage2.CatMouseParams
    evader_sac: SAC
    adversary_sac: SAC
    n_policies: int
    init: Callable[[jax.Array, SACState], Stage2TrainState]
    chunk: Callable[[Stage2TrainState], tuple[Stage2TrainState, dict]]
    evaluate: Callable[[Any, jax.Array], dict]
    eval_key: jax.Array
    kl_weight: Callable[[jax.Array], jax.Array]
    handover: Callable[[Any, Any, jax.Array], dict]
    eval_tag: int
    init_seeds: Callable[[jax.Array, SACState], Stage2TrainState]
    chunk_seeds: Callable[[Stage2TrainState], tuple[Stage2TrainState, dict]]


EVAL_TAG = 0xE7A1
"""The evaluation-key tag of Stage II (:func:`darl.train.toolkit.eval_key`)."""


def _stack(tree, n: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)).copy(), tree)


def route_adversaries(buffers, obs, actions, reward, terminal, trunc, active, draw, n_pol):
    """Alg. 1's per-policy buffers (step 3 above): slot ``(e, j)`` of ``[N, K]`` goes to
    column ``e * K + j`` of buffer ``draw[e]`` iff adversary ``j`` was still in the game.
    Returns the stacked buffers and the transitions inserted per policy ``[n]``."""
    n_envs, k_adv = active.shape
    cols = n_envs * k_adv
    route = (draw[None, :, None] == jnp.arange(n_pol)[:, None, None]) & active[None]
    route = route.reshape(n_pol, cols)
    trunc_a = jnp.broadcast_to(trunc[:, None], (n_envs, k_adv)).reshape(cols)
    flat = (
        obs.reshape(cols, -1),
        actions.reshape(cols, actions.shape[-1]),
        reward.reshape(cols),
        terminal.reshape(cols),
    )
    buffers = jax.vmap(lambda b, m: replay.insert(b, *flat, trunc_a, m))(buffers, route)
    return buffers, jnp.sum(route, axis=1, dtype=jnp.int32)


def adversary_schedule(credit, inserted, p: int, q: int, learn, due_now):
    """Exact integer update credits of the adversary policies (step 4): ``p / q`` updates per
    transition inserted into a policy's buffer while ``learn``; the whole updates are due at
    a group end or at the flush (``due_now``). Returns (updates due ``[n]``, new credit)."""
    credit = credit + jnp.where(learn, inserted * p, 0)
    due = jnp.where(due_now, credit // q, 0).astype(jnp.int32)
    return due, credit - due * q


def evader_schedule(credit, gain, q: int, group_end):
    """The evader's integer credit: ``gain`` (``num_envs * p`` per iteration of the evader
    phase, else 0); the whole updates are due at a group end. Returns (due, new credit)."""
    credit = credit + gain
    due = jnp.where(group_end, credit // q, 0).astype(jnp.int32)
    return due, jnp.where(group_end, credit % q, credit)


def make_stage2_trainer(config: TrainConfig) -> Stage2Trainer:
    """Build (and cache per config but the seed, so that repeated runs in one process share
    compiled code) the jitted ``init(key, evader_learner)``, ``chunk(state)`` and
    ``evaluate(evader_actor_params, key)`` of a Stage II run of ``config.stage2.method``.

    ``chunk`` returns per-chunk sums: ``episodes``, ``results`` ``[3]`` (failure, partial,
    success), ``draws`` ``[n]`` (episodes started per policy), ``evader_return_sum``,
    ``adversary_return_sum`` ``[n]`` (summed over slots, per drawn policy),
    ``evader_updates``, ``evader_metric_sums``, ``adversary_updates`` ``[n]``,
    ``adversary_metric_sums`` (each ``[n]``), ``kl_weight`` (at the chunk's last iteration).
    """
    return reseed(_stage2_trainer(config.for_seed(0)), config)


@functools.lru_cache(maxsize=8)
def _stage2_trainer(config: TrainConfig) -> Stage2Trainer:
    env = config.stage2_env()
    test_env = config.stage2_test_env()
    s2 = config.stage2
    spec = s2.spec
    n_pol = s2.num_policies
    n_envs = config.run.num_envs
    k_adv = env.num_adversaries
    if k_adv < 1:
        raise ValueError("env2.num_adversaries must be >= 1 for Stage II training")
    ecfg = config.evader_sac_stage2()  # sac, with stage2.evader_n_step where set
    acfg = config.adversary_sac_resolved()
    obs_e, obs_a, act_dim = env.evader_obs_dim, env.adversary_obs_dim, 3
    sac_e = make_sac(ecfg, obs_e, act_dim)
    sac_a = make_sac(acfg, obs_a, act_dim, c_kl=s2.kl_c)
    pe, qe = update_ratio(ecfg)
    pa, qa = update_ratio(acfg)
    every = config.run.update_every
    max_e = max_updates_per_iteration(n_envs * every, pe, qe)
    # due updates per group <= (credit + inserted * p) // q with credit <= q - 1
    max_a = max(1, (qa - 1 + n_envs * k_adv * every * pa) // qa)
    zeros_e = metric_template(sac_e, obs_e, act_dim)
    with_others = n_pol - 1 if n_pol >= 2 else 0
    zeros_a = metric_template(sac_a, obs_a, act_dim, with_others)
    cols = n_envs * k_adv
    iters = config.run.chunk_iterations
    by_inserts = s2.update_counting == "inserts"

    def kl_weight(t):
        if not spec.divergent:
            return jnp.float32(0.0)
        return kl_schedule(t, s2.kl_alpha, s2.kl_t_start, s2.kl_t_stop)

    step_auto = auto_reset(lambda k, p: stage2.reset(k, p), stage2.step, stage2.observe)
    vstep = jax.vmap(lambda k, s, a: step_auto(k, s, a, env))

    def init(key: jax.Array, evader: SACState) -> Stage2TrainState:
        k_adv_init, k_env, k_draw, k_run = jax.random.split(key, 4)
        adversaries = jax.vmap(sac_a.init)(jax.random.split(k_adv_init, n_pol))
        eb = replay.init_buffer(ecfg.buffer_capacity, n_envs, N_FLOAT_OBS, obs_e - 6, act_dim)
        ab = replay.init_buffer(acfg.buffer_capacity, cols, obs_a, 0, act_dim)
        env_state, obs = jax.vmap(lambda k: stage2.reset(k, env))(jax.random.split(k_env, n_envs))
        return Stage2TrainState(
            evader=evader,
            adversaries=adversaries,
            evader_buffer=eb,
            adversary_buffers=_stack(ab, n_pol),
            env_state=env_state,
            obs=obs,
            draw=jax.random.randint(k_draw, (n_envs,), 0, n_pol, dtype=jnp.int32),
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            evader_credit=jnp.zeros((), jnp.int32),
            adversary_credit=jnp.zeros((n_pol,), jnp.int32),
            evader_updates=jnp.zeros((), jnp.int32),
            adversary_updates=jnp.zeros((n_pol,), jnp.int32),
            ep_return_e=jnp.zeros((n_envs,), jnp.float32),
            ep_return_a=jnp.zeros((n_envs, k_adv), jnp.float32),
            t_switch=jnp.asarray(s2.t_update, jnp.int32),
            unopposed=jnp.zeros((n_envs,), bool),
        )

    def adversary_updates(learners, buffers, key, n_k, t, axis):
        """``n_k[i]`` updates of policy ``i`` (:func:`policy_updates`), from one sampling pass
        of ``max_a`` batches per policy; nothing runs when no policy is due."""

        def do(operand):
            learners, key = operand
            k_s, k_u = jax.random.split(key)
            batches = replay.sample_many_stacked(
                buffers, k_s, max_a, acfg.batch_size, axis, acfg.n_step, acfg.gamma
            )
            nonempty = batches.pop("nonempty")
            n_eff = jnp.where(nonempty, n_k, 0).astype(jnp.int32)
            w = kl_weight(t)

            zeros = {k: jnp.zeros((n_pol,), jnp.float32) for k in zeros_a}
            learners, sums = policy_updates(sac_a, learners, batches, k_u, n_eff, w, zeros, axis)
            return learners, sums, n_eff

        def skip(operand):
            zeros = {k: jnp.zeros((n_pol,), jnp.float32) for k in zeros_a}
            return operand[0], zeros, jnp.zeros((n_pol,), jnp.int32)

        return jax.lax.cond(any_seed(jnp.any(n_k > 0), axis), do, skip, (learners, key))

    def chunk(state: Stage2TrainState, axis: str | None = None):
        def body(carry, _):
            st, advs, acc, acting_e, acting_a = carry
            key, k_ae, k_aa, k_rand, k_env, k_draw, k_ue, k_ua = jax.random.split(st.key, 8)
            t = st.iteration * n_envs
            adv_phase = t < st.t_switch
            adv_warm = t < acfg.warmup_steps
            a_e = sac_e.act(
                acting_from(sac_e, acting_e, st.evader.actor_params), st.obs["evader"], k_ae, False
            )
            k_pol = jax.random.split(k_aa, n_pol)
            a_all = jnp.stack(
                [
                    sac_a.act(
                        acting_from(sac_a, acting_a[i], advs[i].actor_params),
                        st.obs["adversary"],
                        k_pol[i],
                        False,
                    )
                    for i in range(n_pol)
                ]
            )  # [n, N, K, 3]
            a_a = a_all[st.draw, jnp.arange(n_envs)]
            a_rand = jax.random.uniform(k_rand, a_a.shape, minval=-1.0, maxval=1.0)
            a_a = jnp.where(adv_warm, a_rand, a_a)
            # beyond the paper (stage2_aids; unchanged when the options are off)
            a_a = adversary_actions(a_a, s2, ~adv_phase, st.unopposed)
            env_state, obs, rew, term, trunc, info = vstep(
                jax.random.split(k_env, n_envs),
                st.env_state,
                {"evader": a_e, "adversary": a_a},
            )
            done = info["done"]
            # evader buffer: every env, from the start of Stage II
            eb = replay.insert(
                st.evader_buffer,
                st.obs["evader"],
                a_e,
                rew["evader"],
                term["evader"],
                trunc,
                jnp.ones((n_envs,), bool),
            )
            ab, inserted = route_adversaries(
                st.adversary_buffers,
                st.obs["adversary"],
                a_a,
                rew["adversary"],
                term["adversary"],
                trunc,
                st.env_state.adv_active,  # [N, K] before the step
                st.draw,
                n_pol,
            )
            # adversary updates (before t_update, after their warm-up)
            a_learn = adv_phase & ~adv_warm
            group_end = (st.iteration + 1) % every == 0
            # the last iteration of the adversary phase runs every due update (flush)
            last_adv = adv_phase & ((st.iteration + 1) * n_envs >= st.t_switch)
            counted = inserted if by_inserts else jnp.full_like(inserted, n_envs)
            n_a, a_credit = adversary_schedule(
                st.adversary_credit, counted, pa, qa, a_learn, group_end | last_adv
            )
            advs, a_sums, a_done = adversary_updates(advs, ab, k_ua, n_a, t, axis)
            # evader updates (from t_update)
            e_gain = jnp.where(adv_phase, 0, n_envs * pe)
            n_e, e_credit = evader_schedule(st.evader_credit, e_gain, qe, group_end)
            evader, e_sums, e_done = run_updates(
                sac_e.update,
                st.evader,
                eb,
                k_ue,
                n_e,
                max_e,
                ecfg.batch_size,
                zeros_e,
                axis,
                ecfg.n_step,
                ecfg.gamma,
            )
            acting_e = refresh_acting(sac_e, e_done > 0, evader.actor_params, acting_e, axis)
            acting_a = tuple(
                refresh_acting(sac_a, a_done[i] > 0, advs[i].actor_params, acting_a[i], axis)
                for i in range(n_pol)
            )
            # episode bookkeeping and the per-episode policy draw
            ret_e = st.ep_return_e + rew["evader"]
            ret_a = st.ep_return_a + rew["adversary"]
            new_draw = jax.random.randint(k_draw, (n_envs,), 0, n_pol, dtype=jnp.int32)
            draw = jnp.where(done, new_draw, st.draw)
            k_u = jax.random.fold_in(k_draw, 1)
            unopposed = draw_unopposed(k_u, done, st.unopposed, s2.unopposed_fraction)
            acc = tally(
                acc,
                done=done,
                info=info,
                draw=st.draw,
                new_draw=new_draw,
                ret_e=ret_e,
                ret_a=ret_a,
                unopposed_done=done & st.unopposed & ~adv_phase,
                evader=(e_done, e_sums),
                adversary=(a_done, a_sums),
                kl_weight=kl_weight(t),
            )
            new = st.replace(
                evader=evader,
                evader_buffer=eb,
                adversary_buffers=ab,
                env_state=env_state,
                obs=obs,
                draw=draw,
                key=key,
                iteration=st.iteration + 1,
                evader_credit=e_credit.astype(jnp.int32),
                adversary_credit=a_credit.astype(jnp.int32),
                evader_updates=st.evader_updates + e_done,
                adversary_updates=st.adversary_updates + a_done,
                ep_return_e=jnp.where(done, 0.0, ret_e),
                ep_return_a=jnp.where(done[:, None], 0.0, ret_a),
                unopposed=unopposed,
            )
            return (new, advs, acc, acting_e, acting_a), None

        acc0 = tally_zeros(n_pol, zeros_e, zeros_a)
        # inside the chunk the policies' learners are a tuple (one state per policy, see
        # policy_updates); the state keeps them stacked
        advs = unstack(state.adversaries, n_pol)
        carry0 = (
            state.replace(adversaries=None),
            advs,
            acc0,
            acting_cache(sac_e, state.evader.actor_params),
            tuple(acting_cache(sac_a, a.actor_params) for a in advs),
        )
        (state, advs, acc, _, _), _ = jax.lax.scan(body, carry0, None, length=iters)
        return state.replace(adversaries=restack(advs)), acc

    evaluate = make_evaluate(sac_e, test_env, config.run.eval_episodes, config.run.eval_stochastic)
    handover = make_handover(sac_e, sac_a, env, n_pol, config.run.eval_episodes)

    return Stage2Trainer(
        config=config,
        env_params=env,
        test_params=test_env,
        evader_sac=sac_e,
        adversary_sac=sac_a,
        n_policies=n_pol,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        evaluate=jax.jit(evaluate),
        eval_key=eval_key(config.run.seed, EVAL_TAG),
        kl_weight=jax.jit(kl_weight),
        handover=jax.jit(handover),
        eval_tag=EVAL_TAG,
        init_seeds=jax.jit(jax.vmap(init)),
        chunk_seeds=jax.jit(
            jax.vmap(lambda st: chunk(st, SEED_AXIS), axis_name=SEED_AXIS), donate_argnums=0
        ),
    )
