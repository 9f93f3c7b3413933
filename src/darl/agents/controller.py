"""The learned go-to-goal controller c() of the test experts (docs/spec.md §5 [decision]).

c() maps a 6-value command ``g = goal - state`` (m, m/s) to a normalised thrust in [-1, 1]³:
the actor of a SAC run on the controller task (:mod:`darl.world.controller`,
``darl train controller``), fed :func:`darl.world.controller.controller_input` of ``g``.
``deterministic=False`` samples ``tanh(mean + std · eps)`` (the test protocol's default, as the
reference's RLlib experts did); ``True`` gives ``tanh(mean)``.

Files: ``controller.msgpack`` (the actor parameters, flax msgpack, never pickle) and
``controller.json`` (the checkpoint sidecar of :mod:`darl.runfmt.checkpoint`: kind
``"controller"``, shapes, sha256 and size of the msgpack, and under ``extra`` the network
settings and how it was trained). The package ships the calibrated pair in
``darl/data/controller/`` (:func:`shipped_controller`, the default experts) and the strong one
of 2026-12-15 in ``darl/data/controller_strong/`` (:data:`NAMED_CONTROLLERS`);
:func:`load_controller` reads any run directory. A missing or
corrupt pair raises an error that names the file and the checksum.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from darl.agents.networks import ACTIVATIONS, Actor
from darl.world.controller import controller_input

KIND = "controller"
#: The docs/spec.md §5 table of the reference controller (mean action, Δv = 0):
#: ‖Δp‖ -> (‖a‖, cos).
REFERENCE_RESPONSE = {1.0: (0.99, 0.93), 0.5: (0.77, 0.87), 0.2: (0.53, 0.48)}


def controller_meta(
    hidden, output, position_scale, velocity_scale, trained, activation: str = "relu"
) -> dict:
    """The ``extra`` block of a controller sidecar (JSON-able). ``activation`` is the hidden
    layers' (a sidecar without it means ``"relu"``, the controllers written before it)."""
    return {
        "network": {
            "hidden": list(hidden),
            "output": output,
            "activation": activation,
            "act_dim": 3,
            "obs_dim": 6,
        },
        "input": {"position_scale_m": position_scale, "velocity_scale_m_s": velocity_scale},
        "trained": trained,
    }


@dataclass(frozen=True, eq=False)
class Controller:
    """A loaded controller: actor parameters and the settings to apply them (hashable by
    identity, so policies closing over it are valid ``jax.jit`` static arguments)."""

    params: Any
    hidden: tuple[int, ...]
    output: str
    position_scale: float
    velocity_scale: float
    source: str
    sha256: str
    meta: dict
    activation: str = "relu"

    @property
    def actor(self) -> Actor:
        return Actor(self.hidden, 3, self.output, activation=self.activation)

    def distribution(self, g: jnp.ndarray):
        """Pre-squash ``(mean, log_std)`` for commands ``g`` (..., 6) in m and m/s."""
        x = controller_input(g, self.position_scale, self.velocity_scale)
        return self.actor.apply(self.params, x)

    def action(self, g: jnp.ndarray, key: jax.Array, deterministic: bool = False):
        """Thrust (..., 3) in [-1, 1] for commands ``g`` (..., 6); sampled unless
        ``deterministic``."""
        mean, log_std = self.distribution(g)
        if deterministic:
            return jnp.tanh(mean)
        eps = jax.random.normal(key, mean.shape, mean.dtype)
        return jnp.tanh(mean + jnp.exp(log_std) * eps)


def _fail(path: Path, why: str) -> ValueError:
    return ValueError(f"controller file {path}: {why}")


def load_controller(directory: str | Path) -> Controller:
    """The controller in ``directory`` (``controller.msgpack`` + ``controller.json``).

    Raises ``FileNotFoundError`` naming the missing file, ``ValueError`` naming the file for a
    corrupt one (sha256 or size differ from the sidecar, the expected and the actual checksum
    are given), another checkpoint kind, or shapes that do not match the sidecar's network."""
    d = Path(directory)
    data_path, meta_path = d / "controller.msgpack", d / "controller.json"
    for p in (meta_path, data_path):
        if not p.is_file():
            raise FileNotFoundError(
                f"controller file {p} not found (a controller directory holds controller.msgpack "
                "and controller.json, written by `darl train controller`)"
            )
    try:
        meta = json.loads(meta_path.read_text())
        net = meta["extra"]["network"]
        scales = meta["extra"]["input"]
        hidden = tuple(int(h) for h in net["hidden"])
        output = str(net["output"])
        activation = str(net.get("activation", "relu"))
        if activation not in ACTIVATIONS:
            raise ValueError(f"network.activation must be one of {tuple(ACTIVATIONS)}")
    except (ValueError, KeyError, TypeError) as e:
        raise _fail(meta_path, f"unreadable sidecar ({type(e).__name__}: {e})") from None
    if meta.get("kind") != KIND:
        raise _fail(meta_path, f"is a {meta.get('kind')!r} checkpoint, expected {KIND!r}")
    data = data_path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != meta.get("sha256") or len(data) != meta.get("bytes"):
        raise _fail(
            data_path,
            f"corrupt: sha256 {digest} ({len(data)} bytes) but the sidecar {meta_path.name} "
            f"expects sha256 {meta.get('sha256')} ({meta.get('bytes')} bytes)",
        )
    actor = Actor(hidden, 3, output, activation=activation)
    template = jax.tree.map(np.asarray, actor.init(jax.random.key(0), jnp.zeros((1, 6))))
    try:
        params = flax.serialization.from_bytes(template, data)
    except Exception as e:  # msgpack / flax raise assorted errors on bad data
        raise _fail(data_path, f"undecodable ({type(e).__name__}: {e})") from None
    want = jax.tree.map(lambda x: x.shape, template)
    got = jax.tree.map(lambda x: np.shape(x), params)
    if want != got:
        raise _fail(data_path, f"shapes {got} do not match the network {hidden} ({want})")
    return Controller(
        params=jax.tree.map(jnp.asarray, params),
        hidden=hidden,
        output=output,
        position_scale=float(scales["position_scale_m"]),
        velocity_scale=float(scales["velocity_scale_m_s"]),
        source=str(d),
        sha256=digest,
        meta=meta.get("extra", {}),
        activation=activation,
    )


#: The controllers that ship with darl, by name -> package data directory. ``calibrated`` is
#: the default experts' c() (chosen by the docs/spec.md §5 calibration, the paper's strength);
#: ``strong`` is the controller of 2026-12-15 (ReLU, lr 1e-3, intensity 8: far stronger
#: experts), kept as a named variant for sensitivity studies (``experts,c=strong``).
NAMED_CONTROLLERS = {"calibrated": "controller", "strong": "controller_strong"}
DEFAULT_CONTROLLER = "calibrated"


def _check_name(name: str) -> str:
    if name not in NAMED_CONTROLLERS:
        raise ValueError(
            f"controller name must be one of {tuple(NAMED_CONTROLLERS)} (or a controller "
            f"directory), got {name!r}"
        )
    return NAMED_CONTROLLERS[name]


def shipped_controller_dir(name: str = DEFAULT_CONTROLLER) -> Path:
    """The package data directory of the shipped controller ``name``."""
    return Path(str(resources.files("darl") / "data" / _check_name(name)))


@functools.lru_cache(maxsize=4)
def shipped_controller(name: str = DEFAULT_CONTROLLER) -> Controller:
    """A controller that ships with darl (cached); the default defines the test protocol."""
    with resources.as_file(resources.files("darl") / "data" / _check_name(name)) as d:
        return load_controller(d)


@functools.lru_cache(maxsize=16)
def controller_from(directory: str | None) -> Controller:
    """``shipped_controller()`` for ``None``, the shipped controller of that name for a name
    in :data:`NAMED_CONTROLLERS` (``"strong"``; a directory of that name: ``./strong``),
    else :func:`load_controller` (cached per path)."""
    if directory is None:
        return shipped_controller()
    if str(directory) in NAMED_CONTROLLERS:
        return shipped_controller(str(directory))
    return load_controller(directory)


def response_table(
    controller: Controller, distances=(1.0, 0.5, 0.2), n_dirs: int = 2000, seed: int = 0
) -> dict:
    """c()'s mean-action response to held commands ``g = (Δp, 0)`` with ‖Δp‖ in ``distances``
    (m) over ``n_dirs`` random directions: per distance the mean ‖a‖ and the mean
    cosine(a, Δp), beside :data:`REFERENCE_RESPONSE`; and the mean action at g = 0 (bias)."""
    v = jax.random.normal(jax.random.key(seed), (n_dirs, 3))
    u = v / jnp.linalg.norm(v, axis=-1, keepdims=True)
    rows = []
    for r in distances:
        g = jnp.concatenate([u * r, jnp.zeros_like(u)], axis=-1)
        a = controller.action(g, jax.random.key(0), deterministic=True)
        na = jnp.linalg.norm(a, axis=-1)
        cos = jnp.sum(a * u, axis=-1) / jnp.maximum(na, 1e-12)
        ref = REFERENCE_RESPONSE.get(float(r), (float("nan"), float("nan")))
        rows.append(
            {
                "distance_m": float(r),
                "norm_a": float(jnp.mean(na)),
                "cosine": float(jnp.mean(cos)),
                "reference_norm_a": ref[0],
                "reference_cosine": ref[1],
            }
        )
    mean0, log_std0 = controller.distribution(jnp.zeros((6,)))
    return {
        "rows": rows,
        "bias_at_zero": [float(x) for x in jnp.tanh(mean0)],
        "pre_tanh_std_at_zero": [float(x) for x in jnp.exp(log_std0)],
    }
