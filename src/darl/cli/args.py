"""argparse value types shared by the ``darl`` commands."""

from __future__ import annotations

import argparse


def positive_int(name):
    """argparse type: an integer >= 1, with an error naming the option."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be an integer >= 1, got {text!r}"
            ) from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= 1, got {v}")
        return v

    return parse
