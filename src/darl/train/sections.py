"""Moved to darl.runfmt.sections; kept so that older imports work."""

from darl.runfmt.sections import *  # noqa: F401,F403
