"""The single-agent SAC run: its state and one compiled chunk (docs/spec.md §7).

Stage I (:mod:`darl.train.stage1`) and the controller task (:mod:`darl.controller.train`)
differ only in their environment, their evaluation and what they save at the end. Both build
their :class:`Trainer` here: :func:`make_init` (a fresh learner, an empty buffer, the envs) and
:func:`make_chunk`: ``chunk(state, arg)`` runs ``iters`` iterations in one ``lax.scan`` (act,
step the vectorised auto-reset envs, insert into the replay buffer, the due gradient updates
at the exact training intensity; see the Stage I module docstring). ``arg`` is a traced
per-chunk argument of the env's reset (the Stage I obstacle count), so it never recompiles.
The outer loop is :func:`darl.train.driver.drive`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import flax
import jax
import jax.numpy as jnp

from darl.agents import replay
from darl.agents.sac import SAC, SACState
from darl.train.toolkit import (
    SEED_AXIS,
    acting_cache,
    acting_from,
    count_finished,
    eval_key,
    refresh_acting,
    run_updates,
)
from darl.world.common import CAUSE_NAMES
from darl.world.rollout import auto_reset


@flax.struct.dataclass
class AgentRunState:
    """Whole training state of a single-agent run (a pytree; checkpointed at chunk boundaries).

    ``iteration``: iterations done (env steps = iteration * num_envs); ``credit``: update
    accumulator numerator in [0, q); ``num_updates``: gradient updates done;
    ``ep_return`` / ``ep_length``: running per-env episode return and length.
    """

    learner: SACState
    buffer: replay.ReplayBuffer | None
    env_state: Any
    obs: jax.Array
    key: jax.Array
    iteration: jax.Array
    credit: jax.Array
    num_updates: jax.Array
    ep_return: jax.Array
    ep_length: jax.Array


class Trainer(NamedTuple):
    """Pure (jitted) functions of one single-agent run."""

    config: Any
    env_params: Any
    sac: SAC
    ratio: tuple[int, int]
    max_updates: int
    init: Callable[[jax.Array], AgentRunState]
    chunk: Callable[[AgentRunState, jax.Array], tuple[AgentRunState, dict]]
    evaluate: Callable[[Any, jax.Array], dict]
    eval_key: jax.Array
    eval_tag: int
    init_seeds: Callable[[jax.Array], AgentRunState]
    chunk_seeds: Callable[[AgentRunState, jax.Array], tuple[AgentRunState, dict]]


def jit_trainer(config, env, sac: SAC, ratio, max_n: int, init, chunk, evaluate, eval_tag_: int):
    """The :class:`Trainer` of the pure ``init`` / ``chunk(state, arg, axis)`` / ``evaluate``
    (jitted; the chunk donates its state); its evaluation key is
    ``fold_in(PRNGKey(run.seed), eval_tag_)``. ``init_seeds`` / ``chunk_seeds``: the same
    over a leading axis of seeds (``vmap``; :mod:`darl.train.seeds`), the chunk argument
    shared."""
    return Trainer(
        config=config,
        env_params=env,
        sac=sac,
        ratio=ratio,
        max_updates=max_n,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        evaluate=jax.jit(evaluate),
        eval_key=eval_key(config.run.seed, eval_tag_),
        eval_tag=eval_tag_,
        init_seeds=jax.jit(jax.vmap(init)),
        chunk_seeds=jax.jit(
            jax.vmap(
                lambda st, arg: chunk(st, arg, SEED_AXIS), in_axes=(0, None), axis_name=SEED_AXIS
            ),
            donate_argnums=0,
        ),
    )


def make_init(sac: SAC, n_envs: int, capacity: int, n_float: int, n_hist: int, reset0):
    """``init(key)`` of a run: a fresh learner, an empty buffer, ``n_envs`` envs from
    ``reset0(key) -> (env_state, obs)``."""

    def init(key: jax.Array) -> AgentRunState:
        k_learner, k_env, k_run = jax.random.split(key, 3)
        env_state, obs = jax.vmap(reset0)(jax.random.split(k_env, n_envs))
        return AgentRunState(
            learner=sac.init(k_learner),
            buffer=replay.init_buffer(capacity, n_envs, n_float, n_hist, sac.act_dim),
            env_state=env_state,
            obs=obs,
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            credit=jnp.zeros((), jnp.int32),
            num_updates=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((n_envs,), jnp.float32),
            ep_length=jnp.zeros((n_envs,), jnp.int32),
        )

    return init


def make_chunk(
    sac: SAC,
    env,
    n_envs: int,
    iters: int,
    every: int,
    ratio,
    max_n: int,
    zeros,
    reset,
    step,
    observe,
):
    """``chunk(state, arg, axis=None)``: ``iters`` iterations of ``n_envs`` envs (``reset(key, env, arg)``,
    ``step(key, state, action, env)``, ``observe(state, env)``) and their SAC updates. Returns
    ``(state, stats)`` with per-chunk sums: ``updates``, ``metric_sums``, ``episodes``,
    ``causes`` (finished episodes per end cause), ``return_sum``, ``length_sum``. ``axis``: the
    seed axis name when the chunk runs inside a ``vmap`` over seeds."""
    scfg = sac.config
    p, q = ratio

    def chunk(state: AgentRunState, arg: jax.Array, axis: str | None = None):
        step_auto = auto_reset(lambda k, prm: reset(k, prm, arg), step, observe)
        vstep = jax.vmap(lambda k, s, a: step_auto(k, s, a, env))

        def body(carry, _):
            st, acc, acting = carry
            key, k_act, k_rand, k_env, k_upd = jax.random.split(st.key, 5)
            warm = st.iteration * n_envs < scfg.warmup_steps
            a_pol = sac.act(acting_from(sac, acting, st.learner.actor_params), st.obs, k_act, False)
            a_rand = jax.random.uniform(k_rand, (n_envs, sac.act_dim), minval=-1.0, maxval=1.0)
            action = jnp.where(warm, a_rand, a_pol)
            env_state, obs, reward, term, trunc, info = vstep(
                jax.random.split(k_env, n_envs), st.env_state, action
            )
            buffer = replay.insert(
                st.buffer, st.obs, action, reward, term, trunc, jnp.ones((n_envs,), bool)
            )
            # update scheduling: exact integer credit, after the warm-up
            credit = st.credit + jnp.where(~warm, n_envs * p, 0)
            group_end = (st.iteration + 1) % every == 0
            n_upd = jnp.where(group_end, credit // q, 0).astype(jnp.int32)
            credit = jnp.where(group_end, credit % q, credit)
            learner, sums, n_done = run_updates(
                sac.update,
                st.learner,
                buffer,
                k_upd,
                n_upd,
                max_n,
                scfg.batch_size,
                zeros,
                axis,
                scfg.n_step,
                scfg.gamma,
            )
            acting = refresh_acting(sac, n_done > 0, learner.actor_params, acting, axis)
            done = term | trunc
            ep_return = st.ep_return + reward
            ep_length = st.ep_length + 1
            causes = count_finished(info["cause"], len(CAUSE_NAMES), done)
            acc = dict(
                updates=acc["updates"] + n_done,
                metric_sums={k: acc["metric_sums"][k] + sums[k] for k in sums},
                episodes=acc["episodes"] + jnp.sum(done, dtype=jnp.int32),
                causes=acc["causes"] + causes,
                return_sum=acc["return_sum"] + jnp.sum(jnp.where(done, ep_return, 0.0)),
                length_sum=acc["length_sum"] + jnp.sum(jnp.where(done, ep_length, 0)),
            )
            new = st.replace(
                learner=learner,
                buffer=buffer,
                env_state=env_state,
                obs=obs,
                key=key,
                iteration=st.iteration + 1,
                credit=credit.astype(jnp.int32),
                num_updates=st.num_updates + n_done,
                ep_return=jnp.where(done, 0.0, ep_return),
                ep_length=jnp.where(done, 0, ep_length),
            )
            return (new, acc, acting), None

        acc0 = dict(
            updates=jnp.zeros((), jnp.int32),
            metric_sums=zeros,
            episodes=jnp.zeros((), jnp.int32),
            causes=jnp.zeros((len(CAUSE_NAMES),), jnp.int32),
            return_sum=jnp.zeros((), jnp.float32),
            length_sum=jnp.zeros((), jnp.int32),
        )
        acting0 = acting_cache(sac, state.learner.actor_params)
        (state, acc, _), _ = jax.lax.scan(body, (state, acc0, acting0), None, length=iters)
        return state, acc

    return chunk
