"""The SAC actor of :class:`darl.agents.networks.Actor` as an ONNX graph, node by node.

Why onnx's helper API (``onnx.helper.make_node`` / ``make_graph`` / ``make_model``) and not a
converter (jax2onnx, tf2onnx via jax2tf, torch.onnx): the actor is a plain MLP, a handful of
``MatMul`` / ``Add`` / activation nodes whose weights are the Flax parameters, so writing the
graph directly takes no extra dependency (``onnx`` and ``onnxruntime`` are the whole
``[export]`` extra), gives a small graph that any runtime reads (opset 17, IR 8), and names
every node after the Flax layer it comes from.

The graph (D observation values, widths h_1 .. h_L, act_dim = 3)::

    obs (batch, D)
    h_k   = act(h_{k-1} @ Dense_k.kernel + Dense_k.bias)      k = 0 .. L-1, act = Relu | Tanh
    z     = h_L @ Dense_L.kernel + Dense_L.bias               (batch, 6)
    z     = Sin(z)                                            output "sine" only
    mean, raw = Split(z, [3, 3], axis=-1)
    log_std = Clip(raw, -20, 2)                              output "linear"; "sine": raw
    action  = Tanh(mean)                                      (batch, 3) in [-1, 1]

Outputs ``action`` (the mean action, as the env applies it: normalised thrust), ``log_std``
(pre-squash) and ``mean`` (pre-squash mu): a sample is ``tanh(mean + exp(log_std) * eps)``,
``eps ~ N(0, I)``.

``matmul_dtype="bfloat16"`` actors are exported with float32 weights equal to what the trained
network computes with: its hidden kernels rounded to bfloat16 (stored as float32), biases and
the output layer float32 (:mod:`darl.agents.networks`). The trained network also splits each
hidden layer's input into two bfloat16 halves (~16 mantissa bits), which a float32 graph
computes exactly, so the exported model matches JAX to the input split's rounding (~1e-5 on
smoke-size networks) instead of float32 rounding (~1e-7).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from darl.agents.networks import ACTIVATIONS, ACTOR_OUTPUTS, LOG_STD_MAX, LOG_STD_MIN
from darl.agents.sac import SACConfig
from darl.agents.sac_config import actor_hidden
from darl.evaluate.onnx_format import ACT_DIM, INPUT, OUTPUTS, import_extra

OPSET = 17
IR_VERSION = 8
_ONNX_ACTIVATION = {"relu": "Relu", "tanh": "Tanh"}


def actor_layers(actor_params: Any, n_hidden: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(kernel (in, out), bias (out,)), ...]`` float32 of ``Dense_0 .. Dense_{n_hidden}``
    from an :class:`~darl.agents.networks.Actor`'s Flax parameters. ValueError naming the
    missing or mis-shaped layer."""
    try:
        mlp = actor_params["params"]["MLP_0"]
    except (KeyError, TypeError):
        raise ValueError(
            "actor parameters must be an Actor's Flax tree {'params': {'MLP_0': {'Dense_i': "
            "{'kernel', 'bias'}}}}"
        ) from None
    names = [f"Dense_{i}" for i in range(n_hidden + 1)]
    if sorted(mlp) != sorted(names):
        raise ValueError(f"actor layers are {sorted(mlp)}, the config implies {names}")
    out = []
    for name in names:
        w = np.asarray(mlp[name]["kernel"], np.float32)
        b = np.asarray(mlp[name]["bias"], np.float32)
        if w.ndim != 2 or b.shape != (w.shape[1],):
            raise ValueError(f"actor layer {name}: kernel {w.shape} and bias {b.shape} do not fit")
        out.append((w, b))
    return out


def _check_config(config: SACConfig) -> None:
    if config.output not in ACTOR_OUTPUTS:
        raise ValueError(f"sac.output must be one of {ACTOR_OUTPUTS}, got {config.output!r}")
    if config.activation not in _ONNX_ACTIVATION or config.activation not in ACTIVATIONS:
        raise ValueError(
            f"sac.activation must be one of {tuple(_ONNX_ACTIVATION)}, got {config.activation!r}"
        )
    if config.matmul_dtype not in ("float32", "bfloat16"):
        raise ValueError(
            f"sac.matmul_dtype must be 'float32' or 'bfloat16', got {config.matmul_dtype!r}"
        )


def rounded_hidden_kernels(layers, matmul_dtype: str):
    """``layers`` with the hidden kernels rounded to bfloat16 (as float32) when the network was
    trained with ``matmul_dtype="bfloat16"``; unchanged for float32 (module docstring)."""
    if matmul_dtype == "float32":
        return layers
    import jax.numpy as jnp

    def rnd(w):
        return np.asarray(jnp.asarray(w).astype(jnp.bfloat16).astype(jnp.float32))

    return [(rnd(w), b) for w, b in layers[:-1]] + [layers[-1]]


def actor_model(
    config: SACConfig, obs_dim: int, actor_params: Any, metadata: dict[str, str], doc: str = ""
):
    """The ONNX ``ModelProto`` of the actor ``config`` / ``actor_params`` (module docstring),
    with ``metadata`` as its ``metadata_props``; checked with ``onnx.checker``.

    ``obs_dim``: observation values D (the first kernel must have D rows). Raises ValueError
    for an actor output, activation or matmul_dtype darl does not know, or parameters that do
    not fit ``config`` / ``obs_dim``; :class:`~darl.evaluate.onnx_policy.MissingExtraError`
    without onnx.
    """
    onnx = import_extra("onnx")
    from onnx import TensorProto, helper, numpy_helper

    _check_config(config)
    layers = rounded_hidden_kernels(
        actor_layers(actor_params, len(actor_hidden(config))), config.matmul_dtype
    )
    widths = [w.shape[1] for w, _ in layers]
    if layers[0][0].shape[0] != obs_dim or widths != [*actor_hidden(config), 2 * ACT_DIM]:
        raise ValueError(
            f"actor parameters of shapes {[w.shape for w, _ in layers]} do not fit observations "
            f"of {obs_dim} values, hidden {list(actor_hidden(config))} and {2 * ACT_DIM} outputs"
        )
    inits, nodes = [], []
    x = INPUT
    for i, (w, b) in enumerate(layers):
        name = f"Dense_{i}"
        inits += [
            numpy_helper.from_array(w, f"{name}.kernel"),
            numpy_helper.from_array(b, f"{name}.bias"),
        ]
        nodes += [
            helper.make_node(
                "MatMul", [x, f"{name}.kernel"], [f"{name}.matmul"], name=f"{name}/MatMul"
            ),
            helper.make_node(
                "Add", [f"{name}.matmul", f"{name}.bias"], [f"{name}.out"], name=f"{name}/Add"
            ),
        ]
        x = f"{name}.out"
        if i < len(layers) - 1:
            op = _ONNX_ACTIVATION[config.activation]
            nodes.append(helper.make_node(op, [x], [f"{name}.act"], name=f"{name}/{op}"))
            x = f"{name}.act"
    if config.output == "sine":
        nodes.append(helper.make_node("Sin", [x], ["z_sin"], name="output/Sin"))
        x = "z_sin"
    raw = "log_std" if config.output == "sine" else "log_std_raw"
    inits.append(numpy_helper.from_array(np.array([ACT_DIM, ACT_DIM], np.int64), "split_sizes"))
    nodes.append(
        helper.make_node("Split", [x, "split_sizes"], ["mean", raw], axis=-1, name="output/Split")
    )
    if config.output == "linear":
        inits += [
            numpy_helper.from_array(np.array(LOG_STD_MIN, np.float32), "log_std_min"),
            numpy_helper.from_array(np.array(LOG_STD_MAX, np.float32), "log_std_max"),
        ]
        nodes.append(
            helper.make_node(
                "Clip", [raw, "log_std_min", "log_std_max"], ["log_std"], name="output/Clip"
            )
        )
    nodes.append(helper.make_node("Tanh", ["mean"], ["action"], name="output/Tanh"))
    batch = ["batch", ACT_DIM]
    graph = helper.make_graph(
        nodes,
        "darl_actor",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["batch", obs_dim])],
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, batch) for n in OUTPUTS],
        initializer=inits,
        doc_string=doc,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        ir_version=IR_VERSION,
        producer_name="darl",
        doc_string=doc,
    )
    helper.set_model_props(model, {str(k): str(v) for k, v in metadata.items()})
    onnx.checker.check_model(model)
    return model
