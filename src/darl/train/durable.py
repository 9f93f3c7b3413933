"""Moved to darl.runfmt.durable; kept so that older imports work."""

from darl.runfmt.durable import *  # noqa: F401,F403
