"""Moved to darl.runfmt.stage2_config; kept so that older imports work."""

from darl.runfmt.stage2_config import *  # noqa: F401,F403
