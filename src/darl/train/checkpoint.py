"""Moved to darl.runfmt.checkpoint; kept so that older imports work."""

from darl.runfmt.checkpoint import *  # noqa: F401,F403
