"""User plugins: a ``module:callable`` spec turned into a checked player.

``darl render`` / ``darl evaluate`` accept ``--evader module:callable`` and
``--adversaries module:callable`` (see :mod:`darl.evaluate.players` for every other spec);
:func:`load_plugin` imports and builds the player, :func:`validate_policy` checks it (and any
other policy the commands resolve) against the world's observation and action shapes
(the observations of docs/spec.md §4, the normalised thrust of docs/spec.md §1).

Plugin protocol
---------------
``module:callable`` names a factory: ``module`` is a dotted module name importable from
``sys.path`` (the current directory is tried too) or a path to a ``.py`` file, and ``callable`` an
attribute of it (dots allowed, e.g. ``pkg.mod:Factory.build``). The factory is called once with
the ``CatMouseParams`` of the episode and must return either

* a :class:`darl.agents.policy.Policy` ``(init, act, name)``, with
  ``carry = init(key, env_state)`` and ``action, carry = act(key, obs, env_state, carry)``
  (the carry returned by ``act`` must have the structure, shapes and dtypes of ``init``'s); or
* a plain function ``act(key, obs, env_state) -> action``, wrapped into a Policy with no carry.

``key`` is a JAX PRNG key, ``obs`` the player's own observation (the evader's (6 + m²,) vector:
goal offset / goal_distance, velocity / velocity_scale, the m × m proximity histogram; the
adversaries' (K, 12 + 6 (K - 1)) stack, positions / 60 m and velocities / velocity_scale) and
``env_state`` the full :class:`~darl.world.stage2.Stage2State` (positions in m, velocities in
m/s). The action is normalised thrust in [-1, 1] per axis (values outside are clipped, NaN → 0):
shape (3,) for an evader, (K, 3) for the adversaries, K = ``params.num_adversaries``. The
functions must be traceable by JAX (``jax.numpy``, no Python side effects on traced values): they
run inside ``jax.jit`` / ``lax.scan``. A Policy is a static argument of ``jax.jit``, so it must be
hashable (plain functions and closures are).

The plugin is checked when it is resolved: one reset and one ``act`` step are traced with
``jax.eval_shape`` (no computation). A wrong action shape, an exception raised by the factory or
inside the plugin, or a non-conforming return value gives a ``ValueError`` that names the plugin,
what was expected and what was returned or raised.

Example (``my_adv.py`` in the current directory, used as ``--adversaries my_adv:make``)::

    import jax.numpy as jnp

    def make(params):
        def act(key, obs, state):  # push every adversary towards the evader
            d = state.evader_pos - state.adv_pos  # (K, 3) m
            return jnp.clip(d / 10.0, -1.0, 1.0)
        return act
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

from darl.agents.policy import Policy
from darl.world import stage2
from darl.world.stage2 import CatMouseParams


def _no_carry(key, state):
    return ()


def _is_plugin(spec: str) -> bool:
    module, sep, attr = spec.rpartition(":")
    return bool(sep and module and attr)


@contextlib.contextmanager
def _cwd_on_path():
    cwd = os.getcwd()
    added = cwd not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, cwd)
    try:
        yield
    finally:
        if added:
            with contextlib.suppress(ValueError):
                sys.path.remove(cwd)


def _import_factory(spec: str, label: str):
    module_name, _, attr = spec.rpartition(":")
    try:
        if module_name.endswith(".py"):
            file = Path(module_name).expanduser()
            if not file.is_file():
                raise FileNotFoundError(f"{label}: file {module_name!r} does not exist")
            name = f"darl_plugin_{file.stem}_{abs(hash(str(file.resolve())))}"
            mod_spec = importlib.util.spec_from_file_location(name, file)
            module = importlib.util.module_from_spec(mod_spec)
            sys.modules[name] = module
            try:
                mod_spec.loader.exec_module(module)
            except BaseException:
                sys.modules.pop(name, None)
                raise
        else:
            with _cwd_on_path():
                module = importlib.import_module(module_name)
    except FileNotFoundError:
        raise
    except Exception as e:
        raise ValueError(
            f"{label}: cannot import module {module_name!r}: {type(e).__name__}: {e}"
        ) from e
    obj = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(
                f"{label}: module {module_name!r} has no attribute {attr!r}; expected a factory "
                "callable(params) returning a Policy or act(key, obs, env_state)"
            ) from None
    if not callable(obj):
        raise ValueError(
            f"{label}: {attr!r} in {module_name!r} is a {type(obj).__name__}, not a callable "
            "factory(params)"
        )
    return obj


def _as_policy(out: Any, label: str, default_name: str) -> Policy:
    if isinstance(out, Policy):
        return out
    init, act = getattr(out, "init", None), getattr(out, "act", None)
    if callable(init) and callable(act) and not callable(out):
        return Policy(init, act, str(getattr(out, "name", default_name)))
    if callable(out):
        fn = out

        def act3(key, obs, state, carry):
            return fn(key, obs, state), carry

        return Policy(_no_carry, act3, default_name)
    raise ValueError(
        f"{label}: the factory must return a darl.agents.policy.Policy or a function "
        f"act(key, obs, env_state) -> action, got {type(out).__name__}"
    )


def load_plugin(spec: str, params: CatMouseParams, role: str) -> Policy:
    """Import, build and validate the ``module:callable`` plugin ``spec`` for ``role``
    (``"evader"`` or ``"adversaries"``); see the module docstring for the protocol."""
    label = f"{role} plugin {spec!r}"
    factory = _import_factory(spec, label)
    try:
        out = factory(params)
    except Exception as e:
        raise ValueError(
            f"{label}: the factory raised {type(e).__name__}: {e} when called with the "
            "CatMouseParams"
        ) from e
    policy = _as_policy(out, label, spec.rpartition(":")[2])
    return validate_policy(policy, params, role, label)


def _describe(tree: Any) -> str:
    leaves = jax.tree.leaves(tree)
    if len(leaves) == 1 and leaves[0] is tree:
        return f"shape {tuple(tree.shape)} {tree.dtype}"
    return str(jax.tree.map(lambda x: f"{tuple(x.shape)} {x.dtype}", tree))


def validate_policy(policy: Policy, params: CatMouseParams, role: str, label: str) -> Policy:
    """Check ``policy`` by tracing one reset, ``init`` and ``act`` with ``jax.eval_shape``.

    ``role``: ``"evader"`` (action shape (3,)) or ``"adversaries"`` ((K, 3)). Returns the policy;
    raises ValueError naming ``label`` on an exception, a wrong action shape or dtype, a carry
    whose structure changes, or an unhashable policy.
    """
    if role not in ("evader", "adversaries"):
        raise ValueError(f"role must be 'evader' or 'adversaries', got {role!r}")
    want = (3,) if role == "evader" else (params.num_adversaries, 3)
    obs_key = "evader" if role == "evader" else "adversary"
    try:
        hash(policy)
    except TypeError as e:
        raise ValueError(f"{label}: the Policy must be hashable (jax.jit static): {e}") from None

    def probe(key):
        k_reset, k_init, k_act = jax.random.split(key, 3)
        state, obs = stage2.reset(k_reset, params)
        carry = policy.init(k_init, state)
        out = policy.act(k_act, obs[obs_key], state, carry)
        return carry, out

    try:
        carry, out = jax.eval_shape(probe, jax.random.key(0))
    except Exception as e:
        raise ValueError(
            f"{label}: expected {role} actions of shape {want}, but tracing one step raised "
            f"{type(e).__name__}: {e}"
        ) from e
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(
            f"{label}: Policy.act must return (action, carry), got {type(out).__name__}"
        )
    action, carry2 = out
    if not hasattr(action, "shape") or not hasattr(action, "dtype"):
        raise ValueError(
            f"{label}: expected a {role} action array of shape {want}, got "
            f"{type(action).__name__}: {action!r}"
        )
    if tuple(action.shape) != want:
        raise ValueError(
            f"{label}: expected {role} actions of shape {want} (normalised thrust per axis), "
            f"got shape {tuple(action.shape)}"
        )
    if not (np.issubdtype(action.dtype, np.floating) or np.issubdtype(action.dtype, np.integer)):
        raise ValueError(f"{label}: expected a numeric {role} action, got dtype {action.dtype}")
    s1 = jax.tree.map(lambda x: (tuple(x.shape), np.dtype(x.dtype)), carry)
    s2 = jax.tree.map(lambda x: (tuple(x.shape), np.dtype(x.dtype)), carry2)
    if jax.tree.structure(carry) != jax.tree.structure(carry2) or s1 != s2:
        raise ValueError(
            f"{label}: the carry returned by act must match the one from init; init gave "
            f"{_describe(carry)}, act returned {_describe(carry2)}"
        )
    return policy
