"""The policy and loss functions of one SAC learner, built by :func:`darl.agents.sac.make_sac`.

:func:`make_policy_fns` gives the reparameterised tanh-Gaussian sample with its log-density
(eq. 26), the action and the acting parameters of an :class:`~darl.agents.networks.Actor`;
:func:`make_loss_fns` the critic loss (eq. 5), the actor loss (eq. 7 [+ the divergent KL
loss]) and the temperature loss (eq. 18), from the pure losses of
:mod:`darl.agents.sac_losses`. Each is a closure over its networks and configuration.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from darl.agents.networks import Actor, Critic, cast_hidden_kernels
from darl.agents.sac_config import SACConfig, actor_hidden
from darl.agents.sac_losses import (
    LOG_SQRT_2PI,
    Params,
    alpha_loss,
    divergent_kl_loss,
    log1m_tanh_sq,
    td_loss,
    td_target,
)

Batch = dict[str, jax.Array]

__all__ = ["make_loss_fns", "make_policy_fns"]


def make_policy_fns(cfg: SACConfig, actor: Actor) -> tuple[Callable, ...]:
    """The policy functions of ``actor``: ``(sample, sample_and_log_prob, act,
    acting_params)``; ``sample(actor_params, obs, key)`` gives ``(action, log_prob, mean,
    log_std)`` (what the actor loss needs), the other three are those of :class:`SAC`."""

    def _sample(actor_params: Params, obs: jax.Array, key: jax.Array):
        mean, log_std = actor.apply(actor_params, obs)
        eps = jax.random.normal(key, mean.shape, mean.dtype)
        u = mean + jnp.exp(log_std) * eps
        # Gaussian part via eps directly (z = eps exactly), tanh part via the stable identity.
        gauss = -0.5 * jnp.square(eps) - log_std - LOG_SQRT_2PI
        log_prob = jnp.sum(gauss - log1m_tanh_sq(u), axis=-1)
        return jnp.tanh(u), log_prob, mean, log_std

    def sample_and_log_prob(
        actor_params: Params, obs: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """Reparameterised sample ``a = tanh(mu + sigma eps)`` and ``log pi(a|s)`` (eq. 26).

        ``obs`` ``[..., obs_dim]`` -> ``action`` ``[..., act_dim]``, ``log_prob`` ``[...]``;
        differentiable w.r.t. ``actor_params``.
        """
        action, log_prob, _, _ = _sample(actor_params, obs, key)
        return action, log_prob

    def acting_params(actor_params: Params) -> Params:
        """``actor_params`` prepared for many :meth:`act` calls: the identity in float32; with
        ``matmul_dtype="bfloat16"`` the hidden kernels cast once (same actions, see
        :func:`darl.agents.networks.cast_hidden_kernels`). Works on stacked parameters too."""
        if cfg.matmul_dtype == "float32":
            return actor_params
        return cast_hidden_kernels(actor_params, len(actor_hidden(cfg)), cfg.matmul_dtype)

    def act(
        actor_params: Params, obs: jax.Array, key: jax.Array, deterministic: bool | jax.Array
    ) -> jax.Array:
        """Action in ``[-1, 1]^act_dim`` for a (batch of) observation(s).

        ``deterministic``: ``tanh(mu(s))``; otherwise a sample ``tanh(mu + sigma eps)``. It may
        be a Python bool or a traced boolean (selected with ``jnp.where``).
        """
        mean, log_std = actor.apply(actor_params, obs)
        eps = jax.random.normal(key, mean.shape, mean.dtype)
        u = jnp.where(deterministic, mean, mean + jnp.exp(log_std) * eps)
        return jnp.tanh(u)

    return _sample, sample_and_log_prob, act, acting_params


def make_loss_fns(
    cfg: SACConfig,
    actor: Actor,
    critic: Critic,
    sample: Callable,
    sample_and_log_prob: Callable,
    c_kl: float,
) -> tuple[Callable, Callable, Callable]:
    """The three losses of :class:`SAC`: ``(critic_loss, actor_loss, alpha_loss)`` (eq. 5,
    eq. 7 [+ L_KL], eq. 18), sampling with the functions of :func:`make_policy_fns`."""

    def critic_loss(
        critic_params: Params,
        target_critic_params: Params,
        actor_params: Params,
        log_alpha: jax.Array,
        batch: Batch,
        key: jax.Array,
    ) -> tuple[jax.Array, dict]:
        """``J_Q = sum_k mean_B rho(Q_k(s, a) - y)`` with ``y`` from :func:`td_target` (eq. 5) and
        ``rho`` = :func:`td_loss` of ``config.critic_loss`` (squared error or RLlib's Huber).

        ``a' ~ pi(.|s')`` is sampled with ``key``; ``y`` is held fixed (stop_gradient).
        Returns ``(loss, {"q_mean", "td_target_mean"})``.
        """
        alpha = jnp.exp(log_alpha)
        next_action, next_log_prob = sample_and_log_prob(actor_params, batch["next_obs"], key)
        next_q = critic.apply(target_critic_params, batch["next_obs"], next_action)
        gamma = batch["discount"] if "discount" in batch else cfg.gamma  # n-step: gamma^m
        y = td_target(batch["reward"], batch["terminal"], next_q, next_log_prob, alpha, gamma)
        y = jax.lax.stop_gradient(y)
        q = critic.apply(critic_params, batch["obs"], batch["action"])
        loss = jnp.sum(jnp.mean(td_loss(q - y[:, None], cfg.critic_loss), axis=0))
        return loss, {"q_mean": jnp.mean(q), "td_target_mean": jnp.mean(y)}

    def actor_loss(
        actor_params: Params,
        critic_params: Params,
        log_alpha: jax.Array,
        obs: jax.Array,
        key: jax.Array,
        kl_weight: jax.Array | float = 0.0,
        other_actor_params: Params | None = None,
    ) -> tuple[jax.Array, dict]:
        """``J_pi = mean_B[alpha log pi(a~|s) - min_k Q_k(s, a~)]`` (eq. 7) + ``L_KL`` if given.

        ``alpha`` and the critic are held fixed (only ``actor_params`` is differentiated by
        :meth:`update`). ``other_actor_params``: the n-1 other policies stacked on axis 0
        (``None`` = no divergent loss); their outputs are stop-gradiented.
        Returns ``(loss, aux)`` with ``aux["log_prob"]`` ``[B]`` and, with other policies,
        ``aux["kl_loss"]`` and ``aux["kl_pairs"]`` ``[n-1]``.
        """
        alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
        action, log_prob, mean, log_std = sample(actor_params, obs, key)
        q = critic.apply(critic_params, obs, action)
        sac_loss = jnp.mean(alpha * log_prob - jnp.min(q, axis=-1))
        aux = {"log_prob": log_prob, "sac_actor_loss": sac_loss}
        loss = sac_loss
        if other_actor_params is not None:
            means_j, log_stds_j = jax.vmap(actor.apply, in_axes=(0, None))(other_actor_params, obs)
            kl_loss, kl_pairs = divergent_kl_loss(
                mean, log_std, means_j, log_stds_j, c_kl, kl_weight
            )
            loss = loss + kl_loss
            aux["kl_loss"] = kl_loss
            aux["kl_pairs"] = kl_pairs
        return loss, aux

    def bound_alpha_loss(log_alpha: jax.Array, log_prob: jax.Array) -> jax.Array:
        """:func:`alpha_loss` with ``H_bar = config.target_entropy`` (eq. 18) in the form
        ``config.alpha_loss``."""
        return alpha_loss(log_alpha, log_prob, cfg.target_entropy, cfg.alpha_loss)

    return critic_loss, actor_loss, bound_alpha_loss
