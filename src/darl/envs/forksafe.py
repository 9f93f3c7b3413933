"""Fail fast instead of deadlocking in a forked child that inherited an initialised JAX.

JAX (XLA) runs thread pools; a child made with ``os.fork()`` (multiprocessing's default
``fork`` start method on Linux before Python 3.14, used by Gymnasium's ``AsyncVectorEnv`` unless
told otherwise, and by SB3's ``SubprocVecEnv(start_method="fork")``) inherits the parent's JAX
state but not its threads, and its first JAX call can hang forever. :func:`os.register_at_fork`
marks such a child when the parent had initialised a JAX backend; every adapter calls
:func:`check_not_forked` before touching JAX, which raises :class:`ForkedJaxError` at once. A
child forked *before* the parent used JAX is fine.

The fix the message names: ``spawn`` / ``forkserver`` workers, which start as fresh
interpreters that have not imported darl, so the env is made by its ``darl:`` id
(``"darl:darl/ObstacleAvoidance-v0"``: Gymnasium imports the module ``darl`` before it looks the
id up); or the native vector env, one process.
"""

from __future__ import annotations

import os
import sys

MESSAGE = (
    "darl: this process was forked from a parent that had already initialised JAX, and JAX "
    "cannot run in a forked child (it would deadlock). Start the workers with the 'spawn' or "
    "'forkserver' method and make the env by its 'darl:' id, so that each fresh worker imports "
    "darl itself (a plain 'darl/...' id can raise NamespaceNotFound there): "
    "gymnasium.vector.AsyncVectorEnv([lambda: gymnasium.make('darl:darl/ObstacleAvoidance-v0')] "
    "* N, context='spawn'), or stable_baselines3 make_vec_env('darl:darl/ObstacleAvoidance-v0', "
    "n_envs=N, vec_env_cls=SubprocVecEnv) (forkserver, SB3's default); or use the native vector "
    "env gymnasium.make_vec(env_id, num_envs=N, vectorization_mode='vector_entry_point'), which "
    "steps all N envs in one process."
)


class ForkedJaxError(RuntimeError):
    """Raised by the adapters in a forked child that inherited an initialised JAX."""


_forked_after_jax = False


def _jax_initialised() -> bool:
    xla_bridge = sys.modules.get("jax._src.xla_bridge")  # never import JAX here
    if xla_bridge is None:
        return False
    check = getattr(xla_bridge, "backends_are_initialized", None)
    if check is not None:
        return bool(check())
    return bool(getattr(xla_bridge, "_backends", None))  # pragma: no cover


def _after_fork_in_child() -> None:
    global _forked_after_jax
    if _forked_after_jax or _jax_initialised():
        _forked_after_jax = True


def forked_after_jax() -> bool:
    """Whether this process is a fork of one that had initialised JAX."""
    return _forked_after_jax


def check_not_forked() -> None:
    """Raise :class:`ForkedJaxError` in a forked child of a JAX-initialised parent."""
    if _forked_after_jax:
        raise ForkedJaxError(MESSAGE)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
