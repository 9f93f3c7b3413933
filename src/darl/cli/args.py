"""argparse value types shared by the ``darl`` commands."""

from __future__ import annotations

import argparse


def int_at_least(name, low: int):
    """argparse type: an integer >= ``low``, with an error naming the option."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be an integer >= {low}, got {text!r}"
            ) from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {low}, got {v}")
        return v

    return parse


def positive_int(name):
    """argparse type: an integer >= 1, with an error naming the option."""
    return int_at_least(name, 1)
