r"""Soft actor-critic (Haarnoja et al. 2018, "SAC: algorithms and applications") with an
optional divergent-policy KL loss for populations of adversary policies.

Four rooms: the hyperparameters (:class:`SACConfig`, :func:`updates_per_insert`) are
:mod:`darl.agents.sac_config`; the pure loss functions with their notation and equations
(soft TD target eq. 3 / 5, temperature loss eq. 18, tanh-Gaussian log-density eq. 26, the
divergent KL loss ``L_KL_i = w / (n - 1) * sum_{j != i} (c_KL - KL_ij)^2`` and its schedule)
are :mod:`darl.agents.sac_losses`; the learner's policy functions and its critic loss
(eq. 5), actor loss (eq. 7 [+ L_KL]) and temperature loss, closed over its networks, are
:mod:`darl.agents.sac_fns`; this module holds the learner state (:class:`SACState`), the
optimiser (:func:`make_optimizer`) and :func:`make_sac`, which builds the networks, the
initialisation, those functions and the update step. It re-exports every name of
:mod:`~darl.agents.sac_config` and :mod:`~darl.agents.sac_losses`, so
``from darl.agents.sac import ...`` keeps working.

All three gradient steps of :meth:`SAC.update` are computed from the same parameter
snapshot (a simultaneous update, as in the original implementation, where the three losses
share one computation graph); the target critic is then moved towards the NEW critic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import flax
import jax
import jax.numpy as jnp
import optax

from darl.agents.networks import (
    ACTIVATIONS,
    ACTOR_OUTPUTS,
    MATMUL_DTYPES,
    Actor,
    Critic,
    cast_hidden_kernels,
)
from darl.agents.sac_config import (
    DEFAULT_KL_ALPHA,
    DEFAULT_KL_C,
    DEFAULT_KL_T_START,
    DEFAULT_KL_T_STOP,
    SACConfig,
    _is_int,
    _is_real,
    actor_hidden,
    updates_per_insert,
)
from darl.agents.sac_fns import Batch, make_loss_fns, make_policy_fns
from darl.agents.sac_losses import (
    LOG_2,
    LOG_SQRT_2PI,
    Params,
    alpha_loss,
    divergent_kl_loss,
    gaussian_kl,
    kl_schedule,
    log1m_tanh_sq,
    stack_others,
    tanh_gaussian_log_prob,
    td_loss,
    td_target,
)

__all__ = [
    "ACTIVATIONS",
    "ACTOR_OUTPUTS",
    "DEFAULT_KL_ALPHA",
    "DEFAULT_KL_C",
    "DEFAULT_KL_T_START",
    "DEFAULT_KL_T_STOP",
    "LOG_2",
    "LOG_SQRT_2PI",
    "MATMUL_DTYPES",
    "SAC",
    "Actor",
    "Batch",
    "Critic",
    "Params",
    "SACConfig",
    "SACState",
    "alpha_loss",
    "cast_hidden_kernels",
    "divergent_kl_loss",
    "gaussian_kl",
    "kl_schedule",
    "log1m_tanh_sq",
    "make_optimizer",
    "make_sac",
    "stack_others",
    "tanh_gaussian_log_prob",
    "td_target",
    "updates_per_insert",
    "td_loss",
    "actor_hidden",
]


# --------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------


@flax.struct.dataclass
class SACState:
    """Learner state (a pytree; stack on a leading axis to vmap several learners).

    ``log_alpha`` is a float32 scalar (``alpha = exp(log_alpha)``); ``step`` counts
    gradient updates (int32 scalar).
    """

    actor_params: Params
    critic_params: Params
    target_critic_params: Params
    log_alpha: jax.Array
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    alpha_opt_state: optax.OptState
    step: jax.Array


def make_optimizer(learning_rate: float, grad_clip: float) -> optax.GradientTransformation:
    """``clip_by_global_norm(grad_clip)`` followed by Adam(learning_rate).

    Clipping: ``g <- g * min(1, grad_clip / ||g||_2)`` (global norm over the pytree).
    """
    return optax.chain(optax.clip_by_global_norm(grad_clip), optax.adam(learning_rate))


# --------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------


class SAC(NamedTuple):
    """Pure functions of one SAC learner (see :func:`make_sac`)."""

    config: SACConfig
    obs_dim: int
    act_dim: int
    actor: Actor
    critic: Critic
    init: Callable[..., SACState]
    act: Callable[..., jax.Array]
    sample_and_log_prob: Callable[..., tuple[jax.Array, jax.Array]]
    td_target: Callable[..., jax.Array]
    critic_loss: Callable[..., tuple[jax.Array, dict]]
    actor_loss: Callable[..., tuple[jax.Array, dict]]
    alpha_loss: Callable[..., jax.Array]
    update: Callable[..., tuple[SACState, dict]]
    acting_params: Callable[[Params], Params]


class _Optimizers(NamedTuple):
    """The three optimisers of a learner (:func:`make_optimizer` of each learning rate)."""

    actor: optax.GradientTransformation
    critic: optax.GradientTransformation
    alpha: optax.GradientTransformation


def make_sac(config: SACConfig, obs_dim: int, act_dim: int, c_kl: float = DEFAULT_KL_C) -> SAC:
    """Build the pure SAC functions for observations ``[.., obs_dim]`` and actions ``[.., act_dim]``.

    ``c_kl`` is the target KL of the divergent loss (default 1.0 nat per action dimension).
    Every returned function is jit-able; :meth:`SAC.update` is also vmap-able over a leading
    learner axis of ``state``, ``batch``, ``key``, ``kl_weight`` and ``other_actor_params``.
    """
    _check_sac_args(config, obs_dim, act_dim, c_kl)
    cfg = config
    actor = Actor(
        hidden=actor_hidden(cfg),
        act_dim=act_dim,
        output=cfg.output,
        matmul_dtype=cfg.matmul_dtype,
        activation=cfg.activation,
    )
    critic = Critic(hidden=cfg.hidden, matmul_dtype=cfg.matmul_dtype, activation=cfg.activation)
    txs = _Optimizers(
        actor=make_optimizer(cfg.actor_lr, cfg.grad_clip),
        critic=make_optimizer(cfg.critic_lr, cfg.grad_clip),
        alpha=make_optimizer(cfg.alpha_lr, cfg.grad_clip),
    )
    init = _make_init(cfg, obs_dim, act_dim, actor, critic, txs)
    sample, sample_and_log_prob, act, acting_params = make_policy_fns(cfg, actor)
    critic_loss, actor_loss, bound_alpha_loss = make_loss_fns(
        cfg, actor, critic, sample, sample_and_log_prob, c_kl
    )
    update = _make_update(cfg, txs, critic_loss, actor_loss, bound_alpha_loss)
    return SAC(
        config=cfg,
        obs_dim=obs_dim,
        act_dim=act_dim,
        actor=actor,
        critic=critic,
        init=init,
        act=act,
        sample_and_log_prob=sample_and_log_prob,
        td_target=td_target,
        critic_loss=critic_loss,
        actor_loss=actor_loss,
        alpha_loss=bound_alpha_loss,
        update=update,
        acting_params=acting_params,
    )


def _check_sac_args(config: SACConfig, obs_dim: int, act_dim: int, c_kl: float) -> None:
    """Raise ``ValueError`` unless the sizes are integers >= 1, ``config.target_entropy`` is
    below the maximum entropy ``act_dim * log 2`` on ``[-1, 1]^act_dim`` and ``c_kl`` is finite."""
    if not _is_int(obs_dim) or obs_dim < 1:
        raise ValueError(f"obs_dim must be an integer >= 1, got {obs_dim!r}")
    if not _is_int(act_dim) or act_dim < 1:
        raise ValueError(f"act_dim must be an integer >= 1, got {act_dim!r}")
    max_entropy = act_dim * LOG_2
    if config.target_entropy >= max_entropy:
        raise ValueError(
            f"sac.target_entropy must be < act_dim * log 2 = {max_entropy:.4f} (the maximum "
            f"entropy of a density on [-1, 1]^{act_dim}), got {config.target_entropy!r}"
        )
    if not _is_real(c_kl) or not math.isfinite(c_kl):
        raise ValueError(f"c_kl must be a finite real number, got {c_kl!r}")


def _make_init(
    cfg: SACConfig, obs_dim: int, act_dim: int, actor: Actor, critic: Critic, txs: _Optimizers
) -> Callable[[jax.Array], SACState]:
    """:meth:`SAC.init` of these networks and optimisers."""

    def init(key: jax.Array) -> SACState:
        """Initialise networks (``target = critic``), ``log_alpha = log(init_temperature)``,
        optimiser states, and ``step = 0``."""
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, obs_dim), jnp.float32)
        action = jnp.zeros((1, act_dim), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, action)
        log_alpha = jnp.asarray(math.log(cfg.init_temperature), jnp.float32)
        return SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=jax.tree_util.tree_map(jnp.copy, critic_params),
            log_alpha=log_alpha,
            actor_opt_state=txs.actor.init(actor_params),
            critic_opt_state=txs.critic.init(critic_params),
            alpha_opt_state=txs.alpha.init(log_alpha),
            step=jnp.zeros((), jnp.int32),
        )

    return init


def _make_update(
    cfg: SACConfig,
    txs: _Optimizers,
    critic_loss: Callable,
    actor_loss: Callable,
    bound_alpha_loss: Callable,
) -> Callable[..., tuple[SACState, dict]]:
    """:meth:`SAC.update` of these losses (:func:`make_loss_fns`) and optimisers."""

    def update(
        state: SACState,
        batch: Batch,
        key: jax.Array,
        kl_weight: jax.Array | float = 0.0,
        other_actor_params: Params | None = None,
    ) -> tuple[SACState, dict]:
        """One simultaneous gradient step on critic (eq. 5), actor (eq. 7 [+ L_KL]) and
        temperature (eq. 18), each through ``clip_by_global_norm(grad_clip) -> adam``, then the
        Polyak update ``theta_bar <- tau theta_new + (1 - tau) theta_bar``.

        ``batch``: obs ``[B, obs_dim]``, action ``[B, act_dim]``, reward ``[B]``,
        next_obs ``[B, obs_dim]``, terminal ``[B]`` (1.0 = no bootstrap); extra keys ignored.
        Metrics (jnp scalars): critic_loss, actor_loss (total), sac_actor_loss, alpha_loss,
        temperature (alpha before the step), entropy (-mean log pi), q_mean, td_target_mean,
        {critic,actor,alpha}_grad_norm (global norms BEFORE clipping); with other policies:
        kl_loss, kl_weight, kl_mean and kl_{k} for k < n-1.
        """
        k_critic, k_actor = jax.random.split(key)
        (c_loss, c_aux), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
            state.critic_params,
            state.target_critic_params,
            state.actor_params,
            state.log_alpha,
            batch,
            k_critic,
        )
        (a_loss, a_aux), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor_params,
            state.critic_params,
            state.log_alpha,
            batch["obs"],
            k_actor,
            kl_weight,
            other_actor_params,
        )
        t_loss, t_grad = jax.value_and_grad(bound_alpha_loss)(state.log_alpha, a_aux["log_prob"])

        c_upd, critic_opt_state = txs.critic.update(
            c_grads, state.critic_opt_state, state.critic_params
        )
        critic_params = optax.apply_updates(state.critic_params, c_upd)
        a_upd, actor_opt_state = txs.actor.update(
            a_grads, state.actor_opt_state, state.actor_params
        )
        actor_params = optax.apply_updates(state.actor_params, a_upd)
        t_upd, alpha_opt_state = txs.alpha.update(t_grad, state.alpha_opt_state, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, t_upd)
        target = optax.incremental_update(critic_params, state.target_critic_params, cfg.tau)

        new_state = SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=target,
            log_alpha=log_alpha,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            alpha_opt_state=alpha_opt_state,
            step=state.step + 1,
        )
        metrics = {
            "critic_loss": c_loss,
            "actor_loss": a_loss,
            "sac_actor_loss": a_aux["sac_actor_loss"],
            "alpha_loss": t_loss,
            "temperature": jnp.exp(state.log_alpha),
            "entropy": -jnp.mean(a_aux["log_prob"]),
            "q_mean": c_aux["q_mean"],
            "td_target_mean": c_aux["td_target_mean"],
            "critic_grad_norm": optax.tree.norm(c_grads),
            "actor_grad_norm": optax.tree.norm(a_grads),
            "alpha_grad_norm": optax.tree.norm(t_grad),
        }
        if other_actor_params is not None:
            kl_pairs = a_aux["kl_pairs"]
            metrics["kl_loss"] = a_aux["kl_loss"]
            metrics["kl_weight"] = jnp.asarray(kl_weight, jnp.float32)
            metrics["kl_mean"] = jnp.mean(kl_pairs)
            for k in range(kl_pairs.shape[0]):
                metrics[f"kl_{k}"] = kl_pairs[k]
        return new_state, metrics

    return update
