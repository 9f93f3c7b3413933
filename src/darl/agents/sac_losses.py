r"""The pure loss functions of SAC (:mod:`darl.agents.sac`) and of the divergent loss, each
for one batch, each citing the equation it implements.

Notation (all quantities per transition ``(s, a, r, s', d)``, ``d = 1`` meaning "terminal,
do not bootstrap"):

* policy: ``a = tanh(u)``, ``u = mu_phi(s) + sigma_phi(s) * eps``, ``eps ~ N(0, I)``;
* twin critics ``Q_theta_k``, ``k = 1, 2``, with Polyak-averaged targets ``Q_theta_bar_k``;
* temperature ``alpha = exp(log_alpha)`` (units: return per nat of entropy);
* target entropy ``H_bar`` (nats, of the squashed action distribution).

Equations (numbers refer to Haarnoja et al. 2018b, arXiv:1812.05905); the critic and actor
losses that apply the networks are built by :func:`darl.agents.sac.make_sac` from these:

* (TD)    ``y = r + gamma (1 - d) (min_k Q_theta_bar_k(s', a') - alpha log pi(a'|s'))``,
  ``a' ~ pi(.|s')``                                       [eq. 3 / 5; :func:`td_target`]
* (Q)     ``J_Q(theta) = sum_k E[rho(Q_theta_k(s, a) - y)]``, ``y`` held fixed, with
  ``rho(x) = 0.5 x^2`` (eq. 5, ``critic_loss="squared"``) or RLlib's Huber loss with
  ``delta = 1`` (the reference's SAC, ``critic_loss="huber"``)          [:func:`td_loss`]
* (pi)    ``J_pi(phi) = E_s E_eps[alpha log pi(a~|s) - min_k Q_theta_k(s, a~)]``,
  ``a~ = tanh(mu + sigma eps)`` (reparameterised)                          [eq. 7]
* (alpha) ``J(alpha) = E[-alpha (log pi(a~|s) + H_bar)]``, ``log pi`` held fixed
  [eq. 18; :func:`alpha_loss`]
* (tanh)  ``log pi(a|s) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]``,
  with ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (numerically stable)
  [eq. 26; :func:`tanh_gaussian_log_prob`, :func:`log1m_tanh_sq`]

Divergent loss (adversary population of ``n >= 2`` policies, policy ``i``, batch ``s`` from
buffer ``i``; the other policies ``pi_j`` are evaluated on the same ``s`` and held fixed):

    L_KL_i = w / (n - 1) * sum_{j != i} (c_KL - KL_ij)^2,
    KL_ij  = mean_{s in batch, dims d} KL(N(mu_i,d(s), sigma_i,d(s)) || N(mu_j,d(s), sigma_j,d(s)))

(KL between the PRE-squash diagonal Gaussians, in nats per action dimension,
:func:`gaussian_kl`), added to ``J_pi`` of policy ``i`` (:func:`divergent_kl_loss`);
``w(t) = alpha_KL * schedule(t)`` (:func:`kl_schedule`); :func:`stack_others` gives each of
n vmapped learners its n-1 others.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents.sac_config import (
    DEFAULT_KL_ALPHA,
    DEFAULT_KL_T_START,
    DEFAULT_KL_T_STOP,
    _is_real,
)

Params = Any

LOG_2 = math.log(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def log1m_tanh_sq(u: jax.Array) -> jax.Array:
    """``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``, exact and stable for all u.

    Derivation: ``1 - tanh^2 u = sech^2 u = 4 / (e^u + e^-u)^2`` and
    ``log(e^u + e^-u) = u + softplus(-2u)``.
    """
    return 2.0 * (LOG_2 - u - jax.nn.softplus(-2.0 * u))


def tanh_gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log-density of ``a = tanh(u)``, ``u ~ N(mean, exp(log_std)^2)`` (diagonal), at ``tanh(u)``.

    ``log pi(a) = sum_i [-0.5 ((u_i - mean_i)/std_i)^2 - log_std_i - 0.5 log(2 pi)
    - log(1 - tanh(u_i)^2)]`` (change of variables, SAC eq. 26). Sum over the last axis.
    """
    z = (u - mean) * jnp.exp(-log_std)
    gauss = -0.5 * jnp.square(z) - log_std - LOG_SQRT_2PI
    return jnp.sum(gauss - log1m_tanh_sq(u), axis=-1)


def td_target(
    reward: jax.Array,
    terminal: jax.Array,
    next_q: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array | float,
    gamma: float,
) -> jax.Array:
    """Soft TD target ``y = r + gamma (1 - d) (min_k Q_bar_k(s', a') - alpha log pi(a'|s'))``.

    Args:
        reward: ``r``, shape ``[B]``.
        terminal: ``d`` in {0, 1}, shape ``[B]`` (1 = terminal, no bootstrap).
        next_q: target-critic values ``Q_bar_k(s', a')``, shape ``[B, 2]`` (min over last axis).
        next_log_prob: ``log pi(a'|s')``, shape ``[B]``.
        alpha: temperature.
        gamma: discount.

    Returns ``y`` of shape ``[B]`` (callers apply ``stop_gradient``).
    """
    soft_value = jnp.min(next_q, axis=-1) - alpha * next_log_prob
    return reward + gamma * (1.0 - terminal) * soft_value


def td_loss(td_error: jax.Array, kind: str) -> jax.Array:
    """Elementwise critic loss of the TD errors ``x = Q(s, a) - y``.

    ``"squared"``: ``0.5 x^2`` (SAC eq. 5). ``"huber"``: RLlib's ``huber_loss`` with
    ``delta = 1``, ``0.5 x^2`` for ``|x| < 1`` and ``|x| - 0.5`` beyond (the reference's SAC
    policy applies it to each twin's TD errors, ``custom_sac_torch_policy.py``): its gradient is
    bounded by 1, so with rewards of +-1000 the critic moves at most ~lr per update and step.
    """
    if kind == "squared":
        return 0.5 * jnp.square(td_error)
    if kind == "huber":
        a = jnp.abs(td_error)
        return jnp.where(a < 1.0, 0.5 * jnp.square(td_error), a - 0.5)
    raise ValueError(f"critic loss must be one of {CRITIC_LOSSES}, got {kind!r}")


CRITIC_LOSSES = ("squared", "huber")
"""The critic losses of :func:`td_loss`."""


def alpha_loss(
    log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float, form: str = "alpha"
) -> jax.Array:
    """Temperature loss, optimised over ``log_alpha`` (``alpha = exp(log_alpha)``).

    ``form="alpha"`` (default): ``J = mean[-alpha (log pi + H_bar)]``, SAC eq. 18 as written,
    ``dJ/dlog_alpha = alpha (H - H_bar)`` with the batch entropy estimate ``H = -mean(log pi)``.
    ``form="log_alpha"``: ``J = mean[-log_alpha (log pi + H_bar)]``, the reference's (RLlib's
    SAC), ``dJ/dlog_alpha = H - H_bar``: the same direction without the factor alpha, so
    alpha falls faster once it is small (Adam's normalisation removes a constant factor, not
    one that changes tenfold within its horizon). Either way alpha decreases when the entropy
    is above the target and increases when below. ``log_prob`` is held fixed (stop_gradient).
    """
    log_prob = jax.lax.stop_gradient(log_prob)
    gap = jnp.mean(log_prob + target_entropy)
    if form == "alpha":
        return -jnp.exp(log_alpha) * gap
    if form == "log_alpha":
        return -log_alpha * gap
    raise ValueError(f"temperature loss form must be one of {ALPHA_LOSSES}, got {form!r}")


ALPHA_LOSSES = ("alpha", "log_alpha")
"""The temperature-loss forms of :func:`alpha_loss`."""


def gaussian_kl(
    mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array, log_std_q: jax.Array
) -> jax.Array:
    """Elementwise KL(N(mean_p, std_p^2) || N(mean_q, std_q^2)) in nats (per dimension).

    ``KL = log(std_q / std_p) + (std_p^2 + (mean_p - mean_q)^2) / (2 std_q^2) - 1/2``.
    No reduction: the result has the broadcast shape of the inputs.
    """
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    mahal = jnp.square((mean_p - mean_q) * jnp.exp(-log_std_q))
    return (log_std_q - log_std_p) + 0.5 * (var_ratio + mahal) - 0.5


def divergent_kl_loss(
    mean_i: jax.Array,
    log_std_i: jax.Array,
    means_j: jax.Array,
    log_stds_j: jax.Array,
    c_kl: float,
    weight: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """Divergent loss ``L_KL_i = w / (n-1) * sum_j (c_KL - KL_ij)^2`` and the pair KLs.

    ``KL_ij = mean over batch and action dims of gaussian_kl(pi_i, pi_j)`` on the same states.
    The other policies are held fixed: ``stop_gradient`` is applied to ``means_j`` and
    ``log_stds_j``, so no gradient reaches them.

    Args:
        mean_i, log_std_i: pre-squash Gaussian of policy i, shape ``[B, act_dim]``.
        means_j, log_stds_j: the n-1 other policies on the same states, ``[n-1, B, act_dim]``.
        c_kl: target KL ``c_KL`` (nats per action dimension).
        weight: ``w`` (e.g. :func:`kl_schedule`).

    Returns:
        ``(loss, kl_pairs)`` with ``loss`` a scalar and ``kl_pairs`` of shape ``[n-1]``.
    """
    means_j = jax.lax.stop_gradient(means_j)
    log_stds_j = jax.lax.stop_gradient(log_stds_j)
    kl = gaussian_kl(mean_i[None], log_std_i[None], means_j, log_stds_j)
    kl_pairs = jnp.mean(kl, axis=tuple(range(1, kl.ndim)))
    loss = weight * jnp.mean(jnp.square(c_kl - kl_pairs))
    return loss, kl_pairs


def kl_schedule(
    t: jax.Array | float,
    alpha: float = DEFAULT_KL_ALPHA,
    t_start: float = DEFAULT_KL_T_START,
    t_stop: float = DEFAULT_KL_T_STOP,
) -> jax.Array:
    """Divergent-loss weight ``w(t) = alpha * schedule(t)`` at environment step ``t``.

    ``schedule(t) = 1`` for ``t <= t_start``, ``(t_stop - t) / (t_stop - t_start)`` in between,
    ``0`` for ``t >= t_stop`` (a step at ``t_start`` when ``t_stop == t_start``). Jit-able in
    ``t``; returns a float32 scalar/array of the shape of ``t``.
    """
    if _is_real(t_start) and _is_real(t_stop) and t_stop < t_start:
        raise ValueError(f"kl_schedule needs t_stop >= t_start, got {t_start=} {t_stop=}")
    t = jnp.asarray(t, jnp.float32)
    span = jnp.maximum(jnp.float32(t_stop) - jnp.float32(t_start), jnp.float32(1e-30))
    frac = jnp.clip((t - t_start) / span, 0.0, 1.0)
    return jnp.float32(alpha) * (1.0 - frac)


def stack_others(stacked: Params) -> Params:
    """For a pytree stacked on a leading axis of size n, return the "others" stack.

    Output leaves have shape ``[n, n-1, ...]``: entry ``[i]`` holds all policies ``j != i``
    in increasing ``j``. Use as ``other_actor_params`` when vmapping :meth:`SAC.update` over
    n learners (``kl_{k}`` metrics of learner i then refer to the k-th j != i).
    """
    n = jax.tree_util.tree_leaves(stacked)[0].shape[0]
    if n < 2:
        raise ValueError(f"stack_others needs n >= 2 stacked policies, got {n}")
    idx = jnp.array([[j for j in range(n) if j != i] for i in range(n)], dtype=jnp.int32)
    return jax.tree_util.tree_map(lambda x: x[idx], stacked)
