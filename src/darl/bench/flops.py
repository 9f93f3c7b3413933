r"""The analytic FLOP count of one SAC update, for ``darl bench learner``'s utilisation figure.

Counting rule: only dense-layer matrix products count; a layer ``[B, i] @ [i, o]`` costs
``2 B i o`` FLOPs (multiply + add) forward, ``2 B i o`` for its weight gradient when its
parameters are differentiated and ``2 B i o`` for its input gradient when an upstream quantity
is differentiated (never for the observations). Biases, activations, losses, sampling, gradient
clipping, Adam and Polyak averaging are not counted (XLA's count, which the benchmark reports
alongside, includes them: about 1 % more).
"""

from __future__ import annotations

from typing import Any


def sac_update_flops(
    obs_dim: int, act_dim: int, hidden: tuple[int, ...], batch: int
) -> dict[str, Any]:
    """Matrix-product FLOPs of one SAC update (counting rule in the module docstring).

    Networks: actor MLP ``obs -> hidden -> 2 act`` and twin critic, two MLPs
    ``obs + act -> hidden -> 1``. Parts of one update:

    * critic loss: actor forward on ``s'`` (no gradient), target twin-critic forward on
      ``(s', a')``, twin-critic forward on ``(s, a)`` and backward (weight gradients of every
      layer, input gradients of every layer but the first);
    * actor loss: actor forward on ``s`` and backward (weights of every layer, inputs of every
      layer but the first), twin-critic forward on ``(s, a~)`` and backward to ``a~`` only
      (input gradients of every layer but the first; of the first layer only the ``act_dim``
      action columns), no critic weight gradient.

    Returns ``model`` (the sum of the parts: what a straightforward implementation such as the
    PyTorch reference executes, up to the full first-layer input gradient PyTorch computes for
    ``concat(s, a~)``), ``executed`` (``model`` minus the observation half of the online critic's
    first-layer forward, ``s @ W_obs``, which is the same product in both online-critic calls and
    is computed once by XLA), and ``parts``.
    """
    widths_in = lambda d_in: [d_in, *hidden]
    mm = lambda i, o: 2 * batch * i * o

    def layers(d_in: int, d_out: int) -> list[tuple[int, int]]:
        return list(zip(widths_in(d_in), [*hidden, d_out], strict=True))

    actor = layers(obs_dim, 2 * act_dim)
    q = layers(obs_dim + act_dim, 1)
    fwd = lambda ls: sum(mm(i, o) for i, o in ls)
    dx_after_first = lambda ls: sum(mm(i, o) for i, o in ls[1:])
    twin = 2
    parts = {
        "next_action_actor_forward": fwd(actor),
        "target_critic_forward": twin * fwd(q),
        "critic_forward": twin * fwd(q),
        "critic_backward": twin * (fwd(q) + dx_after_first(q)),
        "actor_forward": fwd(actor),
        "actor_backward": fwd(actor) + dx_after_first(actor),
        "policy_critic_forward": twin * fwd(q),
        "policy_critic_backward": twin * (dx_after_first(q) + mm(act_dim, hidden[0])),
    }
    model = sum(parts.values())
    shared = twin * mm(obs_dim, hidden[0])
    return {"model": int(model), "executed": int(model - shared), "parts": parts}
