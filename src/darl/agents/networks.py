"""Flax linen networks for SAC: a tanh-Gaussian actor head and a twin-Q critic.

Both networks are plain multilayer perceptrons with ReLU hidden activations,

    h_0 = x,    h_{k+1} = relu(W_k h_k + b_k),    k = 0 .. len(hidden) - 1,

followed by a linear output layer.  Observations and actions are unitless
(normalised by the environment); Q values are in units of return (discounted
sum of rewards).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp

#: Allowed values of :attr:`Actor.output`.
ACTOR_OUTPUTS = ("linear", "sine")

#: Bounds of the pre-squash log standard deviation for the ``linear`` output
#: (the usual SAC clip; std in [e^-20, e^2] ~ [2e-9, 7.4]).
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class MLP(nn.Module):
    """ReLU multilayer perceptron with a linear output layer of width ``out_dim``."""

    hidden: Sequence[int]
    out_dim: int

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out_dim)(x)


class Actor(nn.Module):
    """Diagonal-Gaussian policy head, returning the PRE-squash ``(mean, log_std)``.

    The final dense layer outputs ``z = [z_mean, z_logstd]`` of size ``2 * act_dim``:

    * ``output="linear"``: ``mean = z_mean``, ``log_std = clip(z_logstd, -20, 2)``;
    * ``output="sine"``:   ``(mean, log_std) = sin(z)``, i.e. sin() is applied to the
      whole final layer output, so ``mean, log_std in [-1, 1]`` (std in [e^-1, e]).

    The action distribution is ``a = tanh(u)``, ``u ~ N(mean, diag(exp(log_std))^2)``,
    so actions lie in ``[-1, 1]^act_dim`` (see :mod:`darl.agents.sac`).

    Input: ``obs`` of shape ``(..., obs_dim)``; output: two arrays of shape
    ``(..., act_dim)``.
    """

    hidden: tuple[int, ...]
    act_dim: int
    output: str = "linear"

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        if self.output not in ACTOR_OUTPUTS:
            raise ValueError(f"actor output must be one of {ACTOR_OUTPUTS}, got {self.output!r}")
        z = MLP(tuple(self.hidden), 2 * self.act_dim)(obs)
        if self.output == "sine":
            z = jnp.sin(z)
            mean, log_std = jnp.split(z, 2, axis=-1)
        else:
            mean, log_std = jnp.split(z, 2, axis=-1)
            log_std = jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)
        return mean, log_std


class Critic(nn.Module):
    """Twin soft Q network ``Q_k(s, a)``, ``k = 1, 2`` (clipped double-Q, Fujimoto et al. 2018).

    Each Q is an independent MLP on ``concat(obs, action)``; the two scalar outputs are
    stacked on the last axis.

    Inputs: ``obs`` ``(..., obs_dim)``, ``action`` ``(..., act_dim)``; output ``(..., 2)``.
    """

    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = jnp.concatenate([obs, action], axis=-1)
        q1 = MLP(tuple(self.hidden), 1, name="q1")(x)
        q2 = MLP(tuple(self.hidden), 1, name="q2")(x)
        return jnp.concatenate([q1, q2], axis=-1)
