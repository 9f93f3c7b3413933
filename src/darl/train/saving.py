"""What a training run writes besides its logs (the steps of :func:`darl.train.driver.
drive_seeds`): each member's checkpoints (with the replay buffers while the run goes on), its
actor snapshots (``run.snapshot_interval``) and, at the end, its final save, after which the
buffer files are deleted. ``d`` is the driver's state of the run (``members``, ``outs``,
``kind``, ``method``, ``cfg_dicts``, ``buffers``, ``run``, ``batched``, ``seed_state``)."""

from __future__ import annotations

from darl.runfmt import checkpoint as ckpt
from darl.runfmt.actor_record import save_evader_actor, snapshot_dir


def save_seed(d, i: int, state, ps: list, env_steps: int, final_chunk: bool) -> None:
    """Checkpoint member ``i`` at ``env_steps`` (with the buffers if ``run.checkpoint_buffers``
    and the run goes on)."""
    keep = d.run.checkpoint_buffers and not final_chunk
    ckpt.save_checkpoint(
        d.outs[i],
        d.seed_state(state, i, keep),
        kind=d.kind,
        method=d.method,
        step=env_steps,
        config=d.cfg_dicts[i],
        extra=d.members[i].view.checkpoint_extra(ps[i]),
        buffers=d.buffers if keep else (),
    )


def snapshot(d, i: int, part, env_steps: int) -> None:
    """Member ``i``'s actor snapshot at ``env_steps``, when its view has one due there."""
    m = d.members[i]
    meta = m.view.snapshot(part, env_steps)
    if meta is not None:
        save_evader_actor(
            snapshot_dir(d.outs[i], env_steps),
            m.view.actor(part),
            step=env_steps,
            config_json=m.config_json,
            **meta,
        )


def final_save(d, final, state, ps: list, wall_done: float) -> None:
    """Save each member's ``final`` checkpoint and delete its buffer files."""
    for i in range(len(d.members)):
        ckpt.save_checkpoint(
            d.outs[i],
            final.fn(ps[i] if d.batched else state),
            kind=final.kind,
            method=d.method,
            step=d.total_env_steps,
            config=d.cfg_dicts[i],
            name=final.name,
            extra=final.extra(wall_done, d.total_env_steps),
        )
        ckpt.drop_buffers(d.outs[i])
