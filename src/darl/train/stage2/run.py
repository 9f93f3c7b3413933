"""Stage II run: divergent adversaries, then the evader, into a run directory (docs/spec.md §8).

:func:`train_stage2` plugs the compiled trainer of :mod:`darl.train.stage2.trainer` into the
one outer loop (:func:`darl.train.driver.drive`): the evader comes from a finished Stage I
run, the Stage I evader (BE) starts the validation curve (its evaluation against the expert
blocker + collider at step 0), every chunk logs :func:`chunk_summary` (losses per policy, KL
per pair, outcome rates, the phase), and the run writes the files of Stage I: ``checkpoint.*``
of kind ``stage2`` tagged with the method (without the two replay buffers unless
``run.checkpoint_buffers``) and the final ``evader.*`` (kind ``stage2_evader``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from darl.agents.sac import SACState
from darl.runfmt.config import TrainConfig
from darl.train.driver import FinalSave, RunView, drive
from darl.train.stage1 import load_stage1_evader
from darl.train.stage2.evaluation import END_CAUSES
from darl.train.stage2.trainer import Stage2Trainer, Stage2TrainState, make_stage2_trainer
from darl.train.toolkit import LOSS_KEYS
from darl.world import stage2
from darl.world.common import CAUSE_NAMES


def chunk_summary(acc: dict, n_pol: int) -> dict[str, float]:
    """Per-chunk means for logging (losses per policy, KL per pair, outcome rates...)."""
    acc = jax.device_get(acc)
    out: dict[str, float] = {"train/kl_weight": float(acc["kl_weight"])}
    ne = int(acc["evader_updates"])
    out["evader/updates_in_chunk"] = ne
    if ne:
        for k, v in acc["evader_metric_sums"].items():
            out[f"evader/{k}"] = float(v) / ne
    for i in range(n_pol):
        na = int(acc["adversary_updates"][i])
        out[f"adversary_{i}/updates_in_chunk"] = na
        if na:
            for k, v in acc["adversary_metric_sums"].items():
                if k.startswith("kl_") and k[3:].isdigit():
                    j = int(k[3:])
                    j = j if j < i else j + 1  # the k-th other policy of i
                    out[f"adversary_{i}/kl_to_{j}"] = float(v[i]) / na
                else:
                    out[f"adversary_{i}/{k}"] = float(v[i]) / na
        ended = float(acc["ended_per_policy"][i])
        if ended:
            out[f"adversary_{i}/return_mean"] = float(acc["adversary_return_sum"][i]) / ended
        out[f"adversary_{i}/episodes_drawn"] = int(acc["draws"][i])
    eps = int(acc["episodes"])
    out["train/episodes"] = eps
    if int(acc["unopposed_episodes"]):
        out["train/unopposed_episodes"] = int(acc["unopposed_episodes"])
    if eps:
        out["train/evader_return_mean"] = float(acc["evader_return_sum"]) / eps
        for i, name in enumerate(stage2.RESULT_NAMES):
            out[f"train/{name}_rate"] = float(acc["results"][i]) / eps
        for c in END_CAUSES:
            out[f"train/{c}_rate"] = float(acc["causes"][CAUSE_NAMES.index(c)]) / eps
    return out


def stage2_view(trainer: Stage2Trainer) -> RunView:
    """How the driver reads a Stage II state of ``trainer``'s run (its config and evaluation
    key): the evader's actor, the update counters and the handover diagnostics of the chunk
    that ends the adversary phase."""
    n_pol = trainer.n_policies
    chunk_steps = trainer.config.run.num_envs * trainer.config.run.chunk_iterations
    method = trainer.config.stage2.method.upper()

    def updates(state: Stage2TrainState) -> int:
        return int(state.evader_updates) + int(jnp.sum(state.adversary_updates))

    def scalars(state: Stage2TrainState, env_steps: int) -> dict:
        t_switch = int(state.t_switch)
        out = {"train/phase_evader": float(env_steps > t_switch)}
        if env_steps - chunk_steps < t_switch <= env_steps:  # the chunk that ends the phase
            hand = jax.device_get(
                trainer.handover(
                    state.evader.actor_params,
                    state.adversaries.actor_params,
                    jax.random.fold_in(trainer.eval_key, 0x4A7D),
                )
            )
            out.update({f"handover/{k}": float(v) for k, v in hand.items()})
            out["handover/t_switch"] = float(t_switch)
        return out

    return RunView(
        buffers=("evader_buffer", "adversary_buffers"),
        actor=lambda state: state.evader.actor_params,
        updates=updates,
        summary=lambda acc: chunk_summary(acc, n_pol),
        scalars=scalars,
        checkpoint_extra=lambda state: None,
        counters=lambda state: {
            "evader_updates": int(state.evader_updates),
            "adversary_updates": [int(x) for x in state.adversary_updates],
        },
        steps_per_s=False,
        snapshot=lambda state, env_steps: (
            {"stage": "stage2", "method": method} if env_steps > int(state.t_switch) else None
        ),
    )


def _seed_evader_dir(evader_dir: str | Path, seed: int) -> Path:
    """A batched run's Stage I evader of ``seed``: ``evader_dir/seed<s>`` when the Stage I
    run was batched too, else ``evader_dir`` itself (one evader for every seed)."""
    d = Path(evader_dir) / f"seed{seed}"
    return d if d.is_dir() else Path(evader_dir)


def train_stage2(
    config: TrainConfig,
    out: str | Path,
    evader_dir: str | Path | None = None,
    resume: bool = False,
    stop_after_chunks: int | None = None,
    evader_learner: SACState | None = None,
    trainer: Stage2Trainer | None = None,
    seed_dirs: list[str | Path] | None = None,
    seed_evaders: list[str | Path] | None = None,
) -> dict[str, Any]:
    """Run (or resume) Stage II of ``config.stage2.method`` into ``out``.

    The evader starts from the finished Stage I run in ``evader_dir`` (``evader.*``; or from
    ``evader_learner`` directly); on ``resume`` it comes from ``out``'s checkpoint. Writes the
    same files as Stage I (``checkpoint.*`` of kind ``stage2`` tagged with the method, and the
    final ``evader.*``). Returns ``env_steps``, ``evader_updates``, ``adversary_updates`` (per
    policy), ``wall_s``, ``final_state`` and the last evaluation. Raises
    :class:`darl.train.toolkit.TrainingDiverged` on NaN/inf losses.

    With ``run.seeds`` every seed trains together into ``out/seed<s>``
    (:mod:`darl.train.seeds`), seed ``s`` from ``evader_dir/seed<s>`` when that exists (a
    batched Stage I run), else from ``evader_dir``; the result then holds ``runs``.
    ``seed_dirs`` / ``seed_evaders``: each seed's run directory / Stage I run instead.
    """
    if trainer is None:
        trainer = make_stage2_trainer(config)
    elif trainer.config != config:
        raise ValueError("trainer was built for another config")
    run = config.run
    s2 = config.stage2
    method = s2.method
    n_pol = trainer.n_policies

    def learner_of(evader_dir):
        learner = evader_learner
        if learner is None:
            if evader_dir is None and not resume:
                raise ValueError("Stage II needs the Stage I run directory (--stage1 RUN)")
            if evader_dir is not None:
                learner, _ = load_stage1_evader(evader_dir, trainer.evader_sac)
            else:  # resuming: the checkpoint holds the evader; any same-shape learner will do
                learner = trainer.evader_sac.init(jax.random.PRNGKey(0))
        return learner

    loss_tags = {f"evader/{k}" for k in LOSS_KEYS} | {
        f"adversary_{i}/{k}" for i in range(n_pol) for k in (*LOSS_KEYS, "kl_loss")
    }
    kw = dict(
        kind="stage2",
        method=method,
        total_steps=config.stage2.total_steps,
        label=f"stage II {method.upper()}",
        final=FinalSave("evader", "stage2_evader", lambda state: state.evader),
        loss_tags=loss_tags,
        stop_after_chunks=stop_after_chunks,
    )
    if run.seeds is not None:
        from darl.train import seeds

        def evader_of(i: int, seed: int):
            if seed_evaders is not None:
                return seed_evaders[i]
            return None if evader_dir is None else _seed_evader_dir(evader_dir, seed)

        def init_seeds(members):
            ev = [learner_of(evader_of(i, m.run.seed)) for i, m in enumerate(members)]
            learners = jax.tree.map(lambda *xs: jnp.stack(xs), *ev)
            return trainer.init_seeds(seeds.seed_keys([m.run.seed for m in members]), learners)

        ev0 = jax.eval_shape(trainer.evader_sac.init, jax.random.PRNGKey(0))
        size = seeds.tree_bytes(jax.eval_shape(trainer.init, jax.random.PRNGKey(0), ev0))
        return seeds.train_seeds(
            config, out, resume, trainer, init_seeds, size, stage2_view, "Stage II", seed_dirs, **kw
        )

    def init() -> Stage2TrainState:
        return trainer.init(jax.random.PRNGKey(run.seed), learner_of(evader_dir))

    return drive(
        trainer, run, config.to_json(), out, resume, init=init, view=stage2_view(trainer), **kw
    )
