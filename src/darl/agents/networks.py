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
from jax import lax

#: Allowed values of :attr:`Actor.output`.
ACTOR_OUTPUTS = ("linear", "sine")

#: Bounds of the pre-squash log standard deviation for the ``linear`` output
#: (the usual SAC clip; std in [e^-20, e^2] ~ [2e-9, 7.4]).
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class _ConcatDense(nn.Dense):
    """``nn.Dense`` applied to ``concatenate(parts, axis=-1)`` without forming the concatenation.

    Same parameters (``kernel`` ``[sum of part widths, features]``, ``bias``), initialisers and
    parameter names as ``nn.Dense`` on the concatenated input; the product is computed as
    ``sum_p parts[p] @ kernel[rows of p]`` (equal up to float rounding). This lets XLA skip
    the input gradient of parts that are not differentiated (the observation in the actor
    loss) and share ``obs @ kernel[:obs_dim]`` between critic calls on the same observations.
    """

    @nn.compact
    def __call__(self, parts: tuple[jnp.ndarray, ...]) -> jnp.ndarray:  # type: ignore[override]
        in_dim = sum(p.shape[-1] for p in parts)
        kernel = self.param("kernel", self.kernel_init, (in_dim, self.features), self.param_dtype)
        bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
        *parts, kernel, bias = self.promote_dtype(*parts, kernel, bias, dtype=self.dtype)
        y = None
        start = 0
        for p in parts:
            width = p.shape[-1]
            term = lax.dot_general(
                p,
                kernel[start : start + width],
                (((p.ndim - 1,), (0,)), ((), ())),
                precision=self.precision,
            )
            y = term if y is None else y + term
            start += width
        return y + jnp.reshape(bias, (1,) * (y.ndim - 1) + (-1,))


class MLP(nn.Module):
    """ReLU multilayer perceptron with a linear output layer of width ``out_dim``.

    ``x`` is an array ``[..., in_dim]`` or a tuple of arrays, meaning their concatenation on
    the last axis (see :class:`_ConcatDense`). Layers are named ``Dense_0 .. Dense_{L}``.
    """

    hidden: Sequence[int]
    out_dim: int

    @nn.compact
    def __call__(self, x: jnp.ndarray | tuple[jnp.ndarray, ...]) -> jnp.ndarray:
        for i, width in enumerate(self.hidden):
            if isinstance(x, tuple):
                x = _ConcatDense(width, name=f"Dense_{i}")(x)
            else:
                x = nn.Dense(width, name=f"Dense_{i}")(x)
            x = nn.relu(x)
        if isinstance(x, tuple):  # no hidden layer
            return _ConcatDense(self.out_dim, name=f"Dense_{len(self.hidden)}")(x)
        return nn.Dense(self.out_dim, name=f"Dense_{len(self.hidden)}")(x)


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
        x = (obs, action)  # = concatenate([obs, action], -1), see _ConcatDense
        q1 = MLP(tuple(self.hidden), 1, name="q1")(x)
        q2 = MLP(tuple(self.hidden), 1, name="q2")(x)
        return jnp.concatenate([q1, q2], axis=-1)
