r"""Soft actor-critic (Haarnoja et al. 2018, "SAC: algorithms and applications") with an
optional divergent-policy KL loss for populations of adversary policies.

Notation (all quantities per transition ``(s, a, r, s', d)``, ``d = 1`` meaning "terminal,
do not bootstrap"):

* policy: ``a = tanh(u)``, ``u = mu_phi(s) + sigma_phi(s) * eps``, ``eps ~ N(0, I)``;
* twin critics ``Q_theta_k``, ``k = 1, 2``, with Polyak-averaged targets ``Q_theta_bar_k``;
* temperature ``alpha = exp(log_alpha)`` (units: return per nat of entropy);
* target entropy ``H_bar`` (nats, of the squashed action distribution).

Equations implemented (numbers refer to Haarnoja et al. 2018b, arXiv:1812.05905):

* (TD)    ``y = r + gamma (1 - d) (min_k Q_theta_bar_k(s', a') - alpha log pi(a'|s'))``,
  ``a' ~ pi(.|s')``                                                       [eq. 3 / 5]
* (Q)     ``J_Q(theta) = sum_k E[0.5 (Q_theta_k(s, a) - y)^2]``, ``y`` held fixed   [eq. 5]
* (pi)    ``J_pi(phi) = E_s E_eps[alpha log pi(a~|s) - min_k Q_theta_k(s, a~)]``,
  ``a~ = tanh(mu + sigma eps)`` (reparameterised)                          [eq. 7]
* (alpha) ``J(alpha) = E[-alpha (log pi(a~|s) + H_bar)]``, ``log pi`` held fixed  [eq. 18]
* (tanh)  ``log pi(a|s) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]``,
  with ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (numerically stable) [eq. 26]
* (Polyak) ``theta_bar <- tau theta + (1 - tau) theta_bar``.

Divergent loss (adversary population of ``n >= 2`` policies, policy ``i``, batch ``s`` from
buffer ``i``; the other policies ``pi_j`` are evaluated on the same ``s`` and held fixed):

    L_KL_i = w / (n - 1) * sum_{j != i} (c_KL - KL_ij)^2,
    KL_ij  = mean_{s in batch, dims d} KL(N(mu_i,d(s), sigma_i,d(s)) || N(mu_j,d(s), sigma_j,d(s)))

(KL between the PRE-squash diagonal Gaussians, in nats per action dimension), added to
``J_pi`` of policy ``i``; ``w(t) = alpha_KL * schedule(t)`` (:func:`kl_schedule`).

All three gradient steps of :meth:`SAC.update` are computed from the same parameter
snapshot (a simultaneous update, as in the original implementation, where the three losses
share one computation graph); the target critic is then moved towards the NEW critic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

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

Params = Any
Batch = dict[str, jax.Array]

LOG_2 = math.log(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

#: Defaults of the divergent loss (SPEC): c_KL, alpha_KL and the linear decay window
#: [t_start, t_stop] in environment steps.
DEFAULT_KL_C = 1.0
DEFAULT_KL_ALPHA = 100.0
DEFAULT_KL_T_START = 0.0
DEFAULT_KL_T_STOP = 10e6


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_real(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (defaults follow the project SPEC).

    Attributes:
        gamma: discount factor, in [0, 1).
        batch_size: transitions per gradient step (B), integer >= 1.
        actor_lr, critic_lr, alpha_lr: Adam learning rates (> 0).
        tau: Polyak coefficient of the target critic update, in (0, 1].
        init_temperature: initial alpha (> 0); ``log_alpha_0 = log(init_temperature)``.
        target_entropy: H_bar in nats of the squashed action distribution (finite; must be
            below the maximum entropy ``act_dim * log 2`` of a density on ``[-1, 1]^act_dim``,
            checked in :func:`make_sac`). The paper uses 0.3, the reference code used 0.1.
        grad_clip: maximum global L2 norm of each gradient (critic, actor, temperature),
            applied by ``optax.clip_by_global_norm`` before Adam; > 0.
        hidden: hidden layer widths of both actor and critic, tuple of ints >= 1.
        output: actor output activation, ``"linear"`` or ``"sine"``
            (see :class:`darl.agents.networks.Actor`).
        warmup_steps: environment steps of random actions before learning starts (>= 0).
        training_intensity: RLlib meaning, transitions replayed / transitions inserted (> 0);
            see :func:`updates_per_insert`.
        buffer_capacity: replay capacity in transitions (>= 1).
        matmul_dtype: precision of the hidden layers' matrix products, ``"float32"`` (default)
            or ``"bfloat16"`` (mixed precision: bfloat16 kernels, inputs kept to ~16 bits,
            float32 accumulation, parameters and everything else float32; see
            :mod:`darl.agents.networks`). An addition to SPEC §7 for bfloat16 matrix hardware;
            the presets keep float32.
        activation: hidden-layer activation of actor and critic, ``"relu"`` (default, SPEC
            §7) or ``"tanh"`` (the reference's go-to-goal controller recipe, SPEC §5).
    """

    gamma: float = 0.99
    batch_size: int = 256
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    tau: float = 0.005
    init_temperature: float = 1.0
    target_entropy: float = 0.3
    grad_clip: float = 10.0
    hidden: tuple[int, ...] = (512, 512)
    output: str = "linear"
    warmup_steps: int = 1500
    training_intensity: float = 3.0
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"
    activation: str = "relu"

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field and its allowed range."""

        def real(name: str) -> float:
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v):
                raise ValueError(f"sac.{name} must be a finite real number, got {v!r}")
            return float(v)

        def integer(name: str, low: int) -> None:
            v = getattr(self, name)
            if not _is_int(v) or v < low:
                raise ValueError(f"sac.{name} must be an integer >= {low}, got {v!r}")

        if not 0.0 <= real("gamma") < 1.0:
            raise ValueError(f"sac.gamma must be in [0, 1), got {self.gamma!r}")
        integer("batch_size", 1)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature", "grad_clip"):
            if not real(name) > 0.0:
                raise ValueError(f"sac.{name} must be in (0, inf), got {getattr(self, name)!r}")
        if not 0.0 < real("tau") <= 1.0:
            raise ValueError(f"sac.tau must be in (0, 1], got {self.tau!r}")
        real("target_entropy")
        if not real("training_intensity") > 0.0:
            raise ValueError(
                f"sac.training_intensity must be in (0, inf), got {self.training_intensity!r}"
            )
        if (
            not isinstance(self.hidden, tuple)
            or len(self.hidden) == 0
            or not all(_is_int(h) and h >= 1 for h in self.hidden)
        ):
            raise ValueError(
                f"sac.hidden must be a non-empty tuple of integers >= 1, got {self.hidden!r}"
            )
        if self.output not in ACTOR_OUTPUTS:
            raise ValueError(f"sac.output must be one of {ACTOR_OUTPUTS}, got {self.output!r}")
        integer("warmup_steps", 0)
        integer("buffer_capacity", 1)
        if self.matmul_dtype not in MATMUL_DTYPES:
            raise ValueError(
                f"sac.matmul_dtype must be one of {MATMUL_DTYPES}, got {self.matmul_dtype!r}"
            )
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"sac.activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}"
            )


def updates_per_insert(config: SACConfig) -> float:
    """Gradient updates per inserted transition: ``training_intensity / batch_size``.

    RLlib meaning of training intensity: ``intensity = replayed / inserted`` transitions.
    One update replays ``B = batch_size`` transitions, so one update is done per
    ``B / intensity`` inserted transitions. Defaults: ``3 / 256 ~ 0.0117`` updates per
    transition, i.e. one update every ~85.3 environment transitions.
    """
    return config.training_intensity / config.batch_size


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


# --------------------------------------------------------------------------------------
# Pure math helpers
# --------------------------------------------------------------------------------------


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


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss ``J(alpha) = mean[-alpha (log pi + H_bar)]``, ``alpha = exp(log_alpha)``.

    SAC eq. 18, optimised over ``log_alpha``: ``dJ/dlog_alpha = alpha (H - H_bar)`` with the
    batch entropy estimate ``H = -mean(log pi)``; so alpha decreases when the entropy is above
    the target and increases when below. ``log_prob`` is held fixed (stop_gradient).
    """
    log_prob = jax.lax.stop_gradient(log_prob)
    return -jnp.exp(log_alpha) * jnp.mean(log_prob + target_entropy)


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


def anchor_kl_loss(
    mean: jax.Array,
    log_std: jax.Array,
    mean_0: jax.Array,
    log_std_0: jax.Array,
    weight: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """Trust-region loss to a fixed anchor policy: ``w * KL(pi || pi_0)`` and the KL.

    ``KL`` is the mean over batch and action dimensions of :func:`gaussian_kl` of the
    pre-squash Gaussians (tanh is a bijection, so it equals the KL of the squashed policies).
    The anchor's outputs are stop-gradiented. Not in the paper: a Stage II option (darl's
    ``stage2.anchor_kl``) that keeps the evader near its Stage I policy (issue 17).
    """
    mean_0 = jax.lax.stop_gradient(mean_0)
    log_std_0 = jax.lax.stop_gradient(log_std_0)
    kl = jnp.mean(gaussian_kl(mean, log_std, mean_0, log_std_0))
    return weight * kl, kl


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


def make_sac(config: SACConfig, obs_dim: int, act_dim: int, c_kl: float = DEFAULT_KL_C) -> SAC:
    """Build the pure SAC functions for observations ``[.., obs_dim]`` and actions ``[.., act_dim]``.

    ``c_kl`` is the target KL of the divergent loss (default 1.0 nat per action dimension).
    Every returned function is jit-able; :meth:`SAC.update` is also vmap-able over a leading
    learner axis of ``state``, ``batch``, ``key``, ``kl_weight`` and ``other_actor_params``.
    """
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

    cfg = config
    actor = Actor(
        hidden=cfg.hidden,
        act_dim=act_dim,
        output=cfg.output,
        matmul_dtype=cfg.matmul_dtype,
        activation=cfg.activation,
    )
    critic = Critic(hidden=cfg.hidden, matmul_dtype=cfg.matmul_dtype, activation=cfg.activation)
    actor_tx = make_optimizer(cfg.actor_lr, cfg.grad_clip)
    critic_tx = make_optimizer(cfg.critic_lr, cfg.grad_clip)
    alpha_tx = make_optimizer(cfg.alpha_lr, cfg.grad_clip)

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
            actor_opt_state=actor_tx.init(actor_params),
            critic_opt_state=critic_tx.init(critic_params),
            alpha_opt_state=alpha_tx.init(log_alpha),
            step=jnp.zeros((), jnp.int32),
        )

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
        return cast_hidden_kernels(actor_params, len(cfg.hidden), cfg.matmul_dtype)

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

    def critic_loss(
        critic_params: Params,
        target_critic_params: Params,
        actor_params: Params,
        log_alpha: jax.Array,
        batch: Batch,
        key: jax.Array,
    ) -> tuple[jax.Array, dict]:
        """``J_Q = sum_k mean_B 0.5 (Q_k(s, a) - y)^2`` with ``y`` from :func:`td_target` (eq. 5).

        ``a' ~ pi(.|s')`` is sampled with ``key``; ``y`` is held fixed (stop_gradient).
        Returns ``(loss, {"q_mean", "td_target_mean"})``.
        """
        alpha = jnp.exp(log_alpha)
        next_action, next_log_prob = sample_and_log_prob(actor_params, batch["next_obs"], key)
        next_q = critic.apply(target_critic_params, batch["next_obs"], next_action)
        y = td_target(batch["reward"], batch["terminal"], next_q, next_log_prob, alpha, cfg.gamma)
        y = jax.lax.stop_gradient(y)
        q = critic.apply(critic_params, batch["obs"], batch["action"])
        loss = jnp.sum(jnp.mean(0.5 * jnp.square(q - y[:, None]), axis=0))
        return loss, {"q_mean": jnp.mean(q), "td_target_mean": jnp.mean(y)}

    def actor_loss(
        actor_params: Params,
        critic_params: Params,
        log_alpha: jax.Array,
        obs: jax.Array,
        key: jax.Array,
        kl_weight: jax.Array | float = 0.0,
        other_actor_params: Params | None = None,
        anchor_actor_params: Params | None = None,
        anchor_weight: jax.Array | float = 0.0,
    ) -> tuple[jax.Array, dict]:
        """``J_pi = mean_B[alpha log pi(a~|s) - min_k Q_k(s, a~)]`` (eq. 7) + ``L_KL`` if given
        + the anchor term :func:`anchor_kl_loss` if ``anchor_actor_params`` is given.

        ``alpha`` and the critic are held fixed (only ``actor_params`` is differentiated by
        :meth:`update`). ``other_actor_params``: the n-1 other policies stacked on axis 0
        (``None`` = no divergent loss); their outputs are stop-gradiented.
        Returns ``(loss, aux)`` with ``aux["log_prob"]`` ``[B]`` and, with other policies,
        ``aux["kl_loss"]`` and ``aux["kl_pairs"]`` ``[n-1]``.
        """
        alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
        action, log_prob, mean, log_std = _sample(actor_params, obs, key)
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
        if anchor_actor_params is not None:
            mean_0, log_std_0 = actor.apply(anchor_actor_params, obs)
            a_loss, a_kl = anchor_kl_loss(mean, log_std, mean_0, log_std_0, anchor_weight)
            loss = loss + a_loss
            aux["anchor_kl"] = a_kl
        return loss, aux

    def bound_alpha_loss(log_alpha: jax.Array, log_prob: jax.Array) -> jax.Array:
        """:func:`alpha_loss` with ``H_bar = config.target_entropy`` (eq. 18)."""
        return alpha_loss(log_alpha, log_prob, cfg.target_entropy)

    def update(
        state: SACState,
        batch: Batch,
        key: jax.Array,
        kl_weight: jax.Array | float = 0.0,
        other_actor_params: Params | None = None,
        anchor_actor_params: Params | None = None,
        anchor_weight: jax.Array | float = 0.0,
    ) -> tuple[SACState, dict]:
        """One simultaneous gradient step on critic (eq. 5), actor (eq. 7 [+ L_KL]) and
        temperature (eq. 18), each through ``clip_by_global_norm(grad_clip) -> adam``, then the
        Polyak update ``theta_bar <- tau theta_new + (1 - tau) theta_bar``.

        ``batch``: obs ``[B, obs_dim]``, action ``[B, act_dim]``, reward ``[B]``,
        next_obs ``[B, obs_dim]``, terminal ``[B]`` (1.0 = no bootstrap); extra keys ignored.
        Metrics (jnp scalars): critic_loss, actor_loss (total), sac_actor_loss, alpha_loss,
        temperature (alpha before the step), entropy (-mean log pi), q_mean, td_target_mean,
        {critic,actor,alpha}_grad_norm (global norms BEFORE clipping); with other policies:
        kl_loss, kl_weight, kl_mean and kl_{k} for k < n-1; with an anchor policy
        (``anchor_actor_params``, a fixed actor such as the Stage I evader): anchor_kl (nats
        per action dimension) and anchor_weight.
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
            anchor_actor_params,
            anchor_weight,
        )
        t_loss, t_grad = jax.value_and_grad(bound_alpha_loss)(state.log_alpha, a_aux["log_prob"])

        c_upd, critic_opt_state = critic_tx.update(
            c_grads, state.critic_opt_state, state.critic_params
        )
        critic_params = optax.apply_updates(state.critic_params, c_upd)
        a_upd, actor_opt_state = actor_tx.update(a_grads, state.actor_opt_state, state.actor_params)
        actor_params = optax.apply_updates(state.actor_params, a_upd)
        t_upd, alpha_opt_state = alpha_tx.update(t_grad, state.alpha_opt_state, state.log_alpha)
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
        if anchor_actor_params is not None:
            metrics["anchor_kl"] = a_aux["anchor_kl"]
            metrics["anchor_weight"] = jnp.asarray(anchor_weight, jnp.float32)
        return new_state, metrics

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
