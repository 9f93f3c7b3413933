"""Stage II compiled trainer: divergent adversaries, then the evader (docs/spec.md §8, Alg. 1).

State: one evader SAC learner (initialised from a finished Stage I run), ``n`` adversary SAC
learners stacked on a leading axis (``vmap`` over policies), one evader replay buffer
(columns = ``num_envs``) and ``n`` stacked adversary buffers (columns = ``num_envs * K``, one
per (env, adversary slot)).

A chunk is one jitted ``lax.scan`` of iterations (as in Stage I), its carry a
:class:`~darl.train.stage2.phases.ChunkCarry`; one iteration
(:func:`~darl.train.stage2.phases.iteration`) is Alg. 1 as the named pure phases of
:mod:`darl.train.stage2.phases`: act and step, store, learn the adversaries (before
``t_update``), learn the evader (from ``t_update``), tally.

Evaluation (the paper's validation curve): the deterministic evader against the expert
blocker + collider under the test protocol (:meth:`TrainConfig.stage2_test_env`), on a fixed
key; success / partial / failure rates. The run itself (resume, logs, checkpoints) is
:func:`darl.train.stage2.run.train_stage2`.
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
from darl.train.stage2.evaluation import make_evaluate, make_handover
from darl.train.stage2.phases import (  # noqa: F401  (evader_schedule: re-exported)
    ChunkCarry,
    Stage2Setup,
    evader_schedule,
    iteration,
)
from darl.train.stage2.policies import (  # noqa: F401  (re-exported)
    adversary_schedule,
    policy_updates,
    restack,
    route_adversaries,
    unstack,
)
from darl.train.stage2.tally import tally_zeros
from darl.train.toolkit import (
    SEED_AXIS,
    acting_cache,
    eval_key,
    max_updates_per_iteration,
    metric_template,
    reseed,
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
    return reseed(_stage2_trainer(config.for_compile()), config)


def _setup(config: TrainConfig, env: stage2.CatMouseParams) -> Stage2Setup:
    """The static pieces the phases of a Stage II iteration read (:class:`Stage2Setup`)."""
    s2 = config.stage2
    n_pol = s2.num_policies
    n_envs = config.run.num_envs
    k_adv = env.num_adversaries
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

    def kl_weight(t):
        if not s2.spec.divergent:
            return jnp.float32(0.0)
        return kl_schedule(t, s2.kl_alpha, s2.kl_t_start, s2.kl_t_stop)

    step_auto = auto_reset(lambda k, p: stage2.reset(k, p), stage2.step, stage2.observe)
    vstep = jax.vmap(lambda k, s, a: step_auto(k, s, a, env))
    return Stage2Setup(
        s2=s2,
        sac_e=sac_e,
        sac_a=sac_a,
        ecfg=ecfg,
        acfg=acfg,
        n_pol=n_pol,
        n_envs=n_envs,
        every=every,
        pe=pe,
        qe=qe,
        pa=pa,
        qa=qa,
        max_e=max_e,
        max_a=max_a,
        zeros_e=zeros_e,
        zeros_a=zeros_a,
        by_inserts=s2.update_counting == "inserts",
        vstep=vstep,
        kl_weight=kl_weight,
    )


def _init_state(
    ctx: Stage2Setup, env: stage2.CatMouseParams, key: jax.Array, evader: SACState
) -> Stage2TrainState:
    """A fresh Stage II state: new adversary learners and buffers, reset envs, the first
    per-episode policy draw; the evader learner as given (a finished Stage I run's)."""
    n_pol, n_envs, ecfg, acfg = ctx.n_pol, ctx.n_envs, ctx.ecfg, ctx.acfg
    obs_e, obs_a, act_dim = env.evader_obs_dim, env.adversary_obs_dim, 3
    cols = n_envs * env.num_adversaries
    k_adv_init, k_env, k_draw, k_run = jax.random.split(key, 4)
    adversaries = jax.vmap(ctx.sac_a.init)(jax.random.split(k_adv_init, n_pol))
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
        ep_return_a=jnp.zeros((n_envs, env.num_adversaries), jnp.float32),
        t_switch=jnp.asarray(ctx.s2.t_update, jnp.int32),
        unopposed=jnp.zeros((n_envs,), bool),
    )


def _chunk(
    ctx: Stage2Setup, iters: int, state: Stage2TrainState, axis: str | None = None
) -> tuple[Stage2TrainState, dict]:
    """``iters`` iterations of Alg. 1 (:func:`darl.train.stage2.phases.iteration`) in one
    ``lax.scan``; returns the state and the chunk's sums (:mod:`darl.train.stage2.tally`)."""
    acc0 = tally_zeros(ctx.n_pol, ctx.zeros_e, ctx.zeros_a)
    # inside the chunk the policies' learners are a tuple (one state per policy, see
    # policy_updates); the state keeps them stacked
    advs = unstack(state.adversaries, ctx.n_pol)
    carry0 = ChunkCarry(
        state=state.replace(adversaries=None),
        adversaries=advs,
        acc=acc0,
        acting_e=acting_cache(ctx.sac_e, state.evader.actor_params),
        acting_a=tuple(acting_cache(ctx.sac_a, a.actor_params) for a in advs),
    )

    def body(carry: ChunkCarry, _) -> tuple[ChunkCarry, None]:
        return iteration(ctx, carry, axis), None

    carry, _ = jax.lax.scan(body, carry0, None, length=iters)
    return carry.state.replace(adversaries=restack(carry.adversaries)), carry.acc


@functools.lru_cache(maxsize=8)
def _stage2_trainer(config: TrainConfig) -> Stage2Trainer:
    env = config.stage2_env()
    test_env = config.stage2_test_env()
    if env.num_adversaries < 1:
        raise ValueError("env2.num_adversaries must be >= 1 for Stage II training")
    ctx = _setup(config, env)
    iters = config.run.chunk_iterations

    def init(key: jax.Array, evader: SACState) -> Stage2TrainState:
        """A fresh state (:func:`_init_state`) from the Stage I learner ``evader``."""
        return _init_state(ctx, env, key, evader)

    def chunk(state: Stage2TrainState, axis: str | None = None):
        """``run.chunk_iterations`` iterations of Alg. 1 (:func:`_chunk`)."""
        return _chunk(ctx, iters, state, axis)

    n_pol = ctx.n_pol
    evaluate = make_evaluate(
        ctx.sac_e, test_env, config.run.eval_episodes, config.run.eval_stochastic
    )
    handover = make_handover(ctx.sac_e, ctx.sac_a, env, n_pol, config.run.eval_episodes)

    return Stage2Trainer(
        config=config,
        env_params=env,
        test_params=test_env,
        evader_sac=ctx.sac_e,
        adversary_sac=ctx.sac_a,
        n_policies=n_pol,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        evaluate=jax.jit(evaluate),
        eval_key=eval_key(config.run.seed, EVAL_TAG),
        kl_weight=jax.jit(ctx.kl_weight),
        handover=jax.jit(handover),
        eval_tag=EVAL_TAG,
        init_seeds=jax.jit(jax.vmap(init)),
        chunk_seeds=jax.jit(
            jax.vmap(lambda st: chunk(st, SEED_AXIS), axis_name=SEED_AXIS), donate_argnums=0
        ),
    )
