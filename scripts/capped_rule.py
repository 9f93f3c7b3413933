"""The ``sensed-reactive`` rule played through the most decisive tanh-Gaussian a SAC actor can
have at a given entropy: what the entropy target alone costs a policy that knows what to do.

A plugin evader for ``darl evaluate`` (docs: ``darl.evaluate.plugins``)::

    darl evaluate --preset quick --evader scripts/capped_rule.py:h_0p1 --adversaries experts
    darl evaluate --preset quick --evader scripts/capped_rule.py:h_m1 --adversaries experts

``h_0p1``: 0.1 nat per axis (the presets' ``sac.target_entropy = 0.3`` over 3 axes);
``h_m1``: -1 nat per axis (``-3``, SAC's usual ``-dim A``). SAC's temperature holds the
actor's entropy estimate, ``E[-log pi(a|s)]`` of the squashed action, at the target, so an
actor cannot be more decisive than this on average. Per axis, for entropy ``h``, the pair
(``mu_max``, ``sigma``) maximising ``E[tanh u]``, ``u ~ N(mu_max, sigma)``, subject to
``H = 1/2 log(2 pi e sigma^2) + E[log(1 - tanh^2 u)] >= h`` is found on a grid (Gauss-Hermite
quadrature); the rule's action ``a`` is then played as ``tanh(u)``, ``u ~ N(clip(atanh a,
+-mu_max), sigma)``. Run as a script it prints the pair for each entropy.
"""

from __future__ import annotations

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np

from darl.agents import experts

_X, _W = np.polynomial.hermite_e.hermegauss(80)  # E over N(0, 1): sum(W * f(X)) / sqrt(2 pi)
_W = _W / _W.sum()


def _squashed_entropy(mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Entropy (nats) of tanh(u), u ~ N(mu, sigma), per element."""
    u = mu[..., None] + sigma[..., None] * _X
    log_det = np.log(np.maximum(1.0 - np.tanh(u) ** 2, 1e-300))
    return 0.5 * np.log(2 * np.pi * np.e * sigma**2) + (log_det * _W).sum(-1)


def _mean_action(mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    return (np.tanh(mu[..., None] + sigma[..., None] * _X) * _W).sum(-1)


@functools.cache
def most_decisive(h: float) -> tuple[float, float]:
    """(mu_max, sigma) of the tanh-Gaussian with entropy >= ``h`` nats whose mean action is
    largest."""
    mu, sigma = np.meshgrid(np.linspace(0.0, 4.0, 401), np.linspace(0.01, 3.0, 600))
    ok = _squashed_entropy(mu, sigma) >= h
    score = np.where(ok, _mean_action(mu, sigma), -np.inf)
    i = np.unravel_index(np.argmax(score), score.shape)
    return float(mu[i]), float(sigma[i])


def make_capped(h: float):
    """A plugin factory: the rule at entropy ``h`` nats per axis."""

    def factory(params):
        mu_max, sigma = most_decisive(h)

        def act(key, obs, state):
            a = experts.sensed_reactive(obs, params)
            mean = jnp.clip(jnp.arctanh(jnp.clip(a, -0.999, 0.999)), -mu_max, mu_max)
            return jnp.tanh(mean + sigma * jax.random.normal(key, mean.shape))

        return act

    return factory


h_0p1 = make_capped(0.1)
h_m1 = make_capped(-1.0)

if __name__ == "__main__":
    for h in [float(x) for x in sys.argv[1:]] or [0.1, -1.0]:
        mu, s = most_decisive(h)
        print(
            f"h {h:+.2f} nat/axis: mu_max {mu:.2f}, sigma {s:.2f}, E[tanh u] {_mean_action(np.array(mu), np.array(s)):.3f}"
        )
