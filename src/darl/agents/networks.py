"""Flax linen networks for SAC: a tanh-Gaussian actor head and a twin-Q critic.

Both networks are plain multilayer perceptrons with ReLU hidden activations,

    h_0 = x,    h_{k+1} = relu(W_k h_k + b_k),    k = 0 .. len(hidden) - 1,

followed by a linear output layer.  Observations and actions are unitless
(normalised by the environment); Q values are in units of return (discounted
sum of rewards).

Matrix-product precision (``matmul_dtype``): ``"float32"`` (the default, the product's
precision) computes every layer with ``nn.Dense`` in float32 at
``lax.Precision.HIGHEST`` (:data:`F32_PRECISION`). ``"bfloat16"`` is mixed
precision for machines with bfloat16 matrix units (Intel AMX, GPU tensor cores); see
:func:`mixed_dot`. In every layer but the output layer the kernels are rounded to bfloat16,
the layer inputs keep ~16 mantissa bits (two bfloat16 halves, :func:`mixed_dot`'s
``split_input``) and the
products accumulate in float32; the gradients' products use single bfloat16 operands.
Parameters, biases, activations, outputs, losses and optimiser states stay float32; the output
layer (``hidden[-1] -> out_dim``) is float32. The network is then the float32 network with
bfloat16-rounded kernels, a smooth function of its inputs.

Why the inputs are split: rounding them to bfloat16 as well made Q a noisy function of the
action. On a trained ``quick`` Stage I critic (|Q| ~ 160, up to ~1e3) the Q differences between
actions at one state (mean 2.7) were off by 0.27 on average (0.03 with split inputs), and the
one-obstacle learning check (``tests/test_learning_slow.py``, 600k steps) reached 0.9
evaluation success in 0 of 3 seeds (float32: 3 of 3; split inputs: 5 of 7 over two XLA
threading settings; `docs/benchmarks.md`, "bfloat16 mixed precision").
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

#: Allowed values of :attr:`Actor.output`.
ACTOR_OUTPUTS = ("linear", "sine")

#: Allowed hidden-layer activations (``activation`` of :class:`MLP`, :class:`Actor`,
#: :class:`Critic`): ReLU (the default, docs/spec.md §7) or tanh (the reference's go-to-goal
#: controller, docs/spec.md §5).
ACTIVATIONS = {"relu": nn.relu, "tanh": jnp.tanh}

#: Bounds of the pre-squash log standard deviation for the ``linear`` output
#: (the usual SAC clip; std in [e^-20, e^2] ~ [2e-9, 7.4]).
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0

#: Allowed values of ``matmul_dtype`` (see the module docstring).
MATMUL_DTYPES = ("float32", "bfloat16")

#: Precision of every float32 matrix product of the networks. JAX's default precision lets a
#: GPU with tensor cores (A100, H100) compute float32 products in TF32 (inputs rounded to a
#: 10-bit mantissa), which would make "float32" there a different, rounded network (the
#: bfloat16 note above shows what input rounding does to Q). ``HIGHEST`` asks every backend for
#: true float32 products; on the CPU it is the computation of the default precision
#: (bit-identical outputs and gradients, checked in ``tests/test_networks.py``).
F32_PRECISION = lax.Precision.HIGHEST


def _physical_transpose(x: jnp.ndarray) -> jnp.ndarray:
    """``x.T`` of a 2-D array, materialised in row-major order.

    XLA would otherwise fold the transpose into the following product as a transposed operand
    layout. On the CPU that product (contracting the batch axis of both operands) misses the
    fast bfloat16 matrix kernel and runs at float32 speed; a real transposed copy (the
    optimisation barrier keeps the flat copy from being simplified away) costs a few percent
    of the product and keeps it on the fast kernel (measured: weight gradient 256 x 512 x 512
    0.91 ms folded vs 0.27 ms with the copy, float32 1.27 ms).
    """
    flat = lax.optimization_barrier(x.T.reshape(-1))
    return flat.reshape(x.shape[1], x.shape[0])


def _dot(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """``a @ b`` for 2-D operands, accumulated (and returned) in float32."""
    return lax.dot_general(a, b, (((1,), (0,)), ((), ())), preferred_element_type=jnp.float32)


@functools.cache
def _make_mixed_dot(dtype_name: str, split_input: bool):
    dtype = jnp.dtype(dtype_name)

    def forward(x, w):
        xh = x.astype(dtype)
        wc = w.astype(dtype)  # a no-op for a kernel cast beforehand (cast_hidden_kernels)
        if not split_input:
            return _dot(xh, wc), xh, wc
        # x = xh + xl to ~16 mantissa bits; both halves times the same rounded kernel, as one
        # product of twice the rows (faster than two products)
        xl = (x - xh.astype(x.dtype)).astype(dtype)
        y2 = _dot(jnp.concatenate([xh, xl], axis=0), wc)
        n = x.shape[0]
        return y2[:n] + y2[n:], xh, wc

    @jax.custom_vjp
    def mixed_dot(x, w):
        return forward(x, w)[0]

    def fwd(x, w):
        y, xc, wc = forward(x, w)
        return y, (xc, wc)

    def bwd(res, g):
        xc, wc = res
        gc = g.astype(dtype)
        # g @ w^T: XLA's folded transpose of w stays on the fast kernel here (measured).
        dx = lax.dot_general(gc, wc, (((1,), (1,)), ((), ())), preferred_element_type=jnp.float32)
        dw = _dot(_physical_transpose(xc), gc)
        return dx, dw

    mixed_dot.defvjp(fwd, bwd)
    return mixed_dot


def mixed_dot(
    x: jnp.ndarray, w: jnp.ndarray, dtype: str = "bfloat16", split_input: bool = False
) -> jnp.ndarray:
    """``x @ w`` with bfloat16 (``dtype``) operands and float32 accumulation.

    ``x``: ``[..., i]`` float32, ``w``: ``[i, o]`` float32 (or already ``dtype``); returns
    ``[..., o]`` float32.

    * Forward: ``round(x) @ round(w)``; with ``split_input``, ``x`` is split into
      ``xh = round(x)`` and ``xl = round(x - xh)`` and the result is
      ``(xh + xl) @ round(w)``: the input keeps ~16 mantissa bits, so the output is a smooth
      function of ``x`` (the rounded kernel only makes it a slightly different network).
    * Gradient (mixed precision, Micikevicius et al. 2018, without loss scaling, which
      bfloat16's float32 exponent range makes unnecessary): the output cotangent ``g`` is
      rounded too; ``dx = g @ round(w)^T`` and ``dw = round(x)^T @ g`` accumulate in float32.
    """
    lead = x.shape[:-1]
    x2 = x.reshape(-1, x.shape[-1])
    y = _make_mixed_dot(jnp.dtype(dtype).name, bool(split_input))(x2, w)
    return y.reshape(*lead, w.shape[-1])


def cast_hidden_kernels(params, n_hidden: int, dtype: str):
    """``params`` of an :class:`Actor` or :class:`Critic` with the hidden layers' kernels
    (``Dense_i``, ``i < n_hidden``, of every MLP) cast to ``dtype``; biases and the output
    layer unchanged.

    With ``matmul_dtype="bfloat16"`` the networks compute the same outputs from these as from
    the float32 parameters (the products round the kernels to bfloat16 anyway), so a policy
    that acts many times between updates can cast once instead of at every call (acting at 64
    envs, 512 x 512: 0.66 -> 0.43 ms for the evader). Not for gradients: the parameters a loss
    differentiates stay float32.
    """
    hidden = {f"Dense_{i}" for i in range(n_hidden)}

    def cast(tree):
        out = {}
        for k, v in tree.items():
            if k in hidden:
                out[k] = {n: (w.astype(dtype) if n == "kernel" else w) for n, w in v.items()}
            elif hasattr(v, "items"):
                out[k] = cast(v)
            else:
                out[k] = v
        return out

    return cast(params)


class _ConcatDense(nn.Dense):
    """``nn.Dense`` applied to ``concatenate(parts, axis=-1)`` without forming the concatenation.

    Same parameters (``kernel`` ``[sum of part widths, features]``, ``bias``), initialisers and
    parameter names as ``nn.Dense`` on the concatenated input; the product is computed as
    ``sum_p parts[p] @ kernel[rows of p]`` (equal up to float rounding). This lets XLA skip
    the input gradient of parts that are not differentiated (the observation in the actor
    loss) and share ``obs @ kernel[:obs_dim]`` between critic calls on the same observations.
    With ``matmul_dtype="bfloat16"`` each product is a :func:`mixed_dot` with split inputs
    (~16 mantissa bits; module docstring).
    """

    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, parts: tuple[jnp.ndarray, ...]) -> jnp.ndarray:  # type: ignore[override]
        in_dim = sum(p.shape[-1] for p in parts)
        kernel = self.param("kernel", self.kernel_init, (in_dim, self.features), self.param_dtype)
        bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
        if self.matmul_dtype == "float32":
            *parts, kernel, bias = self.promote_dtype(*parts, kernel, bias, dtype=self.dtype)
        # else: mixed_dot rounds the operands itself; a kernel already cast to bfloat16
        # (cast_hidden_kernels) is used as it is
        y = None
        start = 0
        for p in parts:
            width = p.shape[-1]
            rows = kernel[start : start + width]
            if self.matmul_dtype == "float32":
                term = lax.dot_general(
                    p, rows, (((p.ndim - 1,), (0,)), ((), ())), precision=self.precision
                )
            else:
                term = mixed_dot(p, rows, self.matmul_dtype, split_input=True)
            y = term if y is None else y + term
            start += width
        return y + jnp.reshape(bias, (1,) * (y.ndim - 1) + (-1,))


class MLP(nn.Module):
    """Multilayer perceptron (hidden ``activation`` ReLU or tanh, :data:`ACTIVATIONS`) with a
    linear output layer of width ``out_dim``.

    ``x`` is an array ``[..., in_dim]`` or a tuple of arrays, meaning their concatenation on
    the last axis (see :class:`_ConcatDense`). Layers are named ``Dense_0 .. Dense_{L}``.
    ``matmul_dtype`` applies to the hidden layers; the output layer is float32 (module
    docstring).
    """

    hidden: Sequence[int]
    out_dim: int
    matmul_dtype: str = "float32"
    activation: str = "relu"

    @nn.compact
    def __call__(self, x: jnp.ndarray | tuple[jnp.ndarray, ...]) -> jnp.ndarray:
        if self.matmul_dtype not in MATMUL_DTYPES:
            raise ValueError(
                f"matmul_dtype must be one of {MATMUL_DTYPES}, got {self.matmul_dtype!r}"
            )
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}"
            )
        act = ACTIVATIONS[self.activation]
        for i, width in enumerate(self.hidden):
            if isinstance(x, tuple):
                x = _ConcatDense(
                    width,
                    matmul_dtype=self.matmul_dtype,
                    precision=F32_PRECISION,
                    name=f"Dense_{i}",
                )(x)
            elif self.matmul_dtype != "float32":
                x = _ConcatDense(width, matmul_dtype=self.matmul_dtype, name=f"Dense_{i}")((x,))
            else:
                x = nn.Dense(width, precision=F32_PRECISION, name=f"Dense_{i}")(x)
            x = act(x)
        out = f"Dense_{len(self.hidden)}"
        if isinstance(x, tuple):  # no hidden layer
            return _ConcatDense(self.out_dim, precision=F32_PRECISION, name=out)(x)
        return nn.Dense(self.out_dim, precision=F32_PRECISION, name=out)(x)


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
    matmul_dtype: str = "float32"
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        if self.output not in ACTOR_OUTPUTS:
            raise ValueError(f"actor output must be one of {ACTOR_OUTPUTS}, got {self.output!r}")
        z = MLP(tuple(self.hidden), 2 * self.act_dim, self.matmul_dtype, self.activation)(obs)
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
    With ``matmul_dtype="bfloat16"`` the layer inputs are split (module docstring) so that Q
    stays a smooth function of the action.
    """

    hidden: tuple[int, ...]
    matmul_dtype: str = "float32"
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = (obs, action)  # = concatenate([obs, action], -1), see _ConcatDense
        q1 = MLP(tuple(self.hidden), 1, self.matmul_dtype, self.activation, name="q1")(x)
        q2 = MLP(tuple(self.hidden), 1, self.matmul_dtype, self.activation, name="q2")(x)
        return jnp.concatenate([q1, q2], axis=-1)
