"""Moved to darl.train.stage2.trainer; kept so that older imports work."""

from darl.train.stage2.trainer import *  # noqa: F401,F403
