"""Moved to darl.train.stage2.evaluation; kept so that older imports work."""

from darl.train.stage2.evaluation import *  # noqa: F401,F403
