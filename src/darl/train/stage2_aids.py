"""Moved to darl.train.stage2.aids; kept so that older imports work."""

from darl.train.stage2.aids import *  # noqa: F401,F403
