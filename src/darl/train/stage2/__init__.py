"""Stage II training: divergent adversaries, then the evader (docs/spec.md §8, Alg. 1).

The package's public face is what this module re-exports: :func:`train_stage2` (a run into a
run directory), :func:`make_stage2_trainer` (the compiled trainer of one config),
:func:`stage2_view` and :func:`chunk_summary` (how the outer loop reads a Stage II state and
logs a chunk). Its modules, each with one job:

- :mod:`darl.train.stage2.run`: the run driver glue (:func:`train_stage2`, the run view);
- :mod:`darl.train.stage2.trainer`: the compiled trainer, its state and its chunk;
- :mod:`darl.train.stage2.phases`: one iteration of Alg. 1 as named pure phases;
- :mod:`darl.train.stage2.policies`: the adversary policies' buffers, update credits and
  one-at-a-time updates;
- :mod:`darl.train.stage2.tally`: the per-chunk sums a chunk returns for logging;
- :mod:`darl.train.stage2.evaluation`: the validation curve and the handover balance;
- :mod:`darl.train.stage2.aids`: aids to the evader phase that are not in the paper (off by
  default).

The Stage II section of the run config is :mod:`darl.runfmt.stage2_config`.
"""

from darl.train.stage2.evaluation import END_CAUSES
from darl.train.stage2.policies import policy_updates, restack, unstack
from darl.train.stage2.run import chunk_summary, stage2_view, train_stage2
from darl.train.stage2.trainer import Stage2Trainer, Stage2TrainState, make_stage2_trainer

__all__ = [
    "END_CAUSES",
    "Stage2TrainState",
    "Stage2Trainer",
    "chunk_summary",
    "make_stage2_trainer",
    "policy_updates",
    "restack",
    "stage2_view",
    "train_stage2",
    "unstack",
]
