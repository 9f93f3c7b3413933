"""The errors a run can stop with that the ``darl`` command reports as one line (no JAX
import here, so the command line catches them without loading the learners)."""

from __future__ import annotations


class TrainingDiverged(RuntimeError):
    """A loss became NaN/inf; the message names it. The last good checkpoint is kept."""


class InsufficientMemory(RuntimeError):
    """A run would not fit in memory: the message gives the estimate and the limit."""
