"""Several training seeds in one compiled program (``run.seeds``), as PureJaxRL does.

``vmap`` over K seeds gives every operation K times the work, which pays where one seed
leaves the hardware idle (a GPU); on the 2-core development CPU the learners are already
compute-bound and K seeds take nearly K times as long (``docs/benchmarks.md``, "Seeds as a
batch axis"). A batched run is the K separate runs of ``config.for_seed(s)``, one per seed
``s`` of :meth:`~darl.runfmt.sections.RunConfig.seed_list`, trained together:

* the state is the separate runs' states stacked on a leading seed axis: each seed has its
  own env states, replay buffers, learners and keys (``trainer.init_seeds``); the chunk is
  the separate runs' chunk under ``vmap`` (``trainer.chunk_seeds``). The update schedule is
  the same for every seed, so the update branches test "due for any seed" across the seed
  axis (:mod:`darl.agents.seed_axis`) and stay real branches (a batched ``cond``
  would run both sides for every seed); a seed with nothing due keeps its state;
* each seed writes what its separate run writes, into ``<out>/seed<s>`` (``config.json``
  with ``run.seed = s``, logs, checkpoints, evaluations with its own evaluation key, the
  final ``evader.*``), so ``darl evaluate``, ``render`` and ``report`` read it unchanged, and
  ``<out>/seeds.json`` lists the seeds and their directories;
* resume: every seed resumes from its own checkpoint (all at the same step);
* results: each seed's numbers equal its separate run's up to float rounding of the batched
  matrix products (tested: ``tests/test_seeds.py``, which states the tolerance);
* memory: K times the buffers. :func:`check_memory` estimates the state before it is
  allocated and refuses (:class:`~darl.errors.InsufficientMemory`, with the estimate and the
  limit) when it will not fit.

A seed whose losses turn NaN/inf stops the whole batch (naming the seed); the other seeds
keep their last checkpoints and resume as a batch or one by one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from darl.errors import InsufficientMemory
from darl.files import atomic_write_text
from darl.train.driver import Member, RunView, drive_seeds
from darl.train.toolkit import reseed

GIB = 2**30


def seed_dirs(out: str | Path, seeds: Sequence[int]) -> list[Path]:
    """The run directory of each seed of a batched run into ``out``: ``out/seed<s>``."""
    return [Path(out) / f"seed{s}" for s in seeds]


def tree_bytes(tree) -> int:
    """Bytes of every array leaf of a pytree (of arrays or ``ShapeDtypeStruct``)."""
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def memory_limit() -> tuple[int, str]:
    """``(bytes, what)``: the memory a new training state may take: the free memory of the
    accelerator JAX uses, or on CPU the host's available memory (``MemAvailable``)."""
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        stats = dev.memory_stats() or {}
        if "bytes_limit" in stats:
            free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
            return free, f"free memory of {dev.device_kind}"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024, "available host memory"
    except OSError:
        pass
    pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    return int(pages), "available host memory"


def check_memory(per_seed: int, n_seeds: int, checkpoint_buffers: bool, what: str) -> int:
    """Refuse a run whose state will not fit: ``n_seeds`` states of ``per_seed`` bytes, plus
    two host copies of one seed's state while its checkpoint is written when checkpoints hold
    the buffers. Returns the estimate (bytes); raises :class:`InsufficientMemory` naming the
    estimate, the limit and what to shrink."""
    need = n_seeds * per_seed + (2 * per_seed if checkpoint_buffers else 0)
    limit, where = memory_limit()
    if need > limit:
        raise InsufficientMemory(
            f"{what}: {n_seeds} seed(s) need about {need / GIB:.2f} GiB "
            f"({per_seed / GIB:.2f} GiB per seed, replay buffers included"
            f"{', plus 2 copies while checkpointing the buffers' if checkpoint_buffers else ''})"
            f", but the {where} is {limit / GIB:.2f} GiB; train fewer seeds at once "
            "(run.seeds), shrink the buffers (sac.buffer_capacity, "
            "adversary_sac.buffer_capacity) or set run.checkpoint_buffers=false"
        )
    return need


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """``[K, 2]``: ``PRNGKey(s)`` of every seed (the key a separate run starts from)."""
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def train_seeds(
    config,
    out: str | Path | None,
    resume: bool,
    trainer,
    init: Callable[[Sequence[Any]], Any],
    per_seed_bytes: int,
    view_of: Callable[[Any], RunView] = lambda trainer: RunView(),
    what: str = "training",
    dirs: Sequence[str | Path] | None = None,
    **drive_kw,
) -> dict[str, Any]:
    """Train the seeds of ``config.run.seeds`` together into ``out/seed<s>`` (or into
    ``dirs``, one run directory per seed, in seed order: ``darl reproduce``'s layout; then
    ``out`` may be ``None`` and no ``seeds.json`` is written).

    ``trainer``: the compiled trainer of any seed's config; ``init(members)`` the batched fresh
    state (called after the memory check); ``per_seed_bytes`` the size of one seed's state;
    ``view_of(trainer_s)`` each seed's :class:`RunView`; ``drive_kw`` the keyword arguments of
    :func:`~darl.train.driver.drive_seeds`. Returns ``seeds``, ``runs`` (each seed's summary,
    as its separate run returns), ``wall_s``, ``env_steps_per_s`` (summed over seeds) and
    ``memory_estimate_bytes``.
    """
    seeds = config.run.seed_list()
    if seeds is None:
        raise ValueError("train_seeds needs run.seeds (a count or a list)")
    need = check_memory(per_seed_bytes, len(seeds), config.run.checkpoint_buffers, what)
    if dirs is None:
        dirs = seed_dirs(out, seeds)
    elif len(dirs) != len(seeds):
        raise ValueError(f"{len(dirs)} run directories for {len(seeds)} seeds")
    members = []
    for s, d in zip(seeds, dirs, strict=True):
        cfg = config.for_seed(s)
        tr = reseed(trainer, cfg)
        members.append(Member(tr, cfg.run, cfg.to_json(), d, view_of(tr)))
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        listing = {"seeds": list(seeds), "dirs": [Path(d).name for d in dirs]}
        atomic_write_text(Path(out) / "seeds.json", json.dumps(listing, indent=1))
    runs = drive_seeds(members, resume, lambda: init(members), batched=True, **drive_kw)
    wall = max(r["wall_s"] for r in runs)
    out_d: dict[str, Any] = {"seeds": list(seeds), "runs": runs, "wall_s": wall}
    if all("env_steps_per_s" in r for r in runs):
        out_d["env_steps_per_s"] = sum(r["env_steps_per_s"] for r in runs)
    out_d["memory_estimate_bytes"] = need
    return out_d
