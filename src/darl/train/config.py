"""Moved to darl.runfmt.config; kept so that older imports work."""

from darl.runfmt.config import *  # noqa: F401,F403
