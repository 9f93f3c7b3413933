"""Moved to darl.runfmt.arrayfile; kept so that older imports work."""

from darl.runfmt.arrayfile import *  # noqa: F401,F403
