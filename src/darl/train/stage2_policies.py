"""Moved to darl.train.stage2.policies; kept so that older imports work."""

from darl.train.stage2.policies import *  # noqa: F401,F403
