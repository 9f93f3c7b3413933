"""Pieces shared by the ``darl`` commands: the parser class, the help formatter, argparse
value types and the checks handlers run before any work.

Nothing here imports JAX, so building the ``darl`` parser (and ``darl --help``) stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

#: Stage II methods as the command line spells them (accepted in any case).
STAGE2_METHODS = ("SA", "MA", "DARL", "NSA")
#: Shipped controllers by name (kept in sync with darl.agents.controller.NAMED_CONTROLLERS;
#: tested), not imported here so that building the parser stays cheap.
CONTROLLER_NAMES = ("calibrated", "strong")
#: Packaged presets, smallest first (kept in sync with darl.runfmt.sections.PRESETS; tested).
PRESETS = ("smoke", "quick", "paper", "paper-nstep")

PRESET_COSTS = (
    "  smoke        a few minutes: checks that everything runs; the numbers mean nothing\n"
    "  quick        about 45 minutes per seed on a 2-core CPU; results of reduced scale\n"
    "  paper        the paper's full scale: a GPU job, far too long for a CPU\n"
    "  paper-nstep  paper with quick's evader settings (target entropy -3, 10-step Stage II\n"
    "               targets, unopposed episodes)\n"
    '  FILE         a preset TOML file of your own (base = "quick" starts from a preset)'
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs as written (examples keep their lines); each option's help
    ends with its default, ``(default: X)``, unless the help already says it or there is
    no meaningful default (None, False, an empty list). Help lines break at spaces only, so
    specs such as ``lqr-experts@0.6`` stay whole."""

    def _split_lines(self, text, width):
        import textwrap

        text = " ".join(text.split())
        return textwrap.wrap(text, width, break_on_hyphens=False)

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or "default" in text.lower()
            or default is None
            or default is False
            or default is argparse.SUPPRESS
            or default == []
            or not action.option_strings
            or action.nargs == 0
        ):
            return text
        if isinstance(default, tuple | list):
            shown = ",".join(str(v) for v in default)
        else:
            shown = str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


class DarlParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose sub-parsers share its class and help formatter, whose
    error for a missing required option can explain the choices (``missing_hints``), and
    which can complete its help texts only when the help is shown (``before_help``, called
    once with the parser: for texts that are costly to compute)."""

    def __init__(self, *args, missing_hints: dict[str, str] | None = None, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.missing_hints = dict(missing_hints or {})
        self.before_help = None

    def format_help(self):
        hook, self.before_help = self.before_help, None
        if hook is not None:
            hook(self)
        return super().format_help()

    def error(self, message):
        if message.startswith("the following arguments are required"):
            for flag, hint in self.missing_hints.items():
                if flag in message:
                    message = f"{message}\n{hint}"
        super().error(message)


def command(subparsers, name: str, *, help: str, description: str, examples: str = "", **kw):
    """Add the sub-command ``name``: ``help`` for its parent's list, ``description`` above its
    options and ``examples`` (lines of shell) below them."""
    epilog = "examples:\n" + examples.rstrip() if examples else None
    kw.setdefault("formatter_class", HelpFormatter)
    return subparsers.add_parser(
        name, help=help, description=wrap_paragraphs(description), epilog=epilog, **kw
    )


def wrap_paragraphs(text: str, width: int = 88) -> str:
    """``text`` with each one-line paragraph (paragraphs: separated by a blank line) filled to
    ``width`` columns; paragraphs of several lines (tables, lists) are kept as written."""
    import textwrap

    out = []
    for para in text.split("\n\n"):
        out.append(para if "\n" in para else textwrap.fill(para, width, break_on_hyphens=False))
    return "\n\n".join(out)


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


def stage2_method(name: str):
    """argparse type: a Stage II method in any case (``darl`` -> ``DARL``), errors naming the
    option ``name`` and the allowed methods."""

    def parse(text: str) -> str:
        key = text.strip().upper()
        if key not in STAGE2_METHODS:
            raise argparse.ArgumentTypeError(
                f"{name} must be one of {', '.join(STAGE2_METHODS)} (any case), got {text!r}"
            )
        return key

    return parse


def check_stage2_method(flag: str, value: str) -> str:
    """``value`` as an upper-case Stage II method; ``ValueError`` naming ``flag`` otherwise."""
    key = str(value).strip().upper()
    if key not in STAGE2_METHODS:
        raise ValueError(
            f"{flag} must be one of {', '.join(STAGE2_METHODS)} (any case), got {value!r}"
        )
    return key


def check_controller(flag: str, value) -> None:
    """``ValueError`` / ``FileNotFoundError`` naming ``flag`` unless ``value`` is None, a
    shipped controller name or an existing directory (its contents are checked where it is
    loaded)."""
    if value is None or str(value) in CONTROLLER_NAMES:
        return
    path = Path(value).expanduser()
    if not path.exists():
        raise FileNotFoundError(
            f"{flag} {value}: no such directory (give a controller directory, a `darl train "
            f"controller` run, or a shipped name: {', '.join(CONTROLLER_NAMES)})"
        )
    if not path.is_dir():
        raise ValueError(f"{flag} {value}: not a directory")


def check_dir(flag: str, value, what: str) -> None:
    """``FileNotFoundError`` / ``ValueError`` naming ``flag`` unless ``value`` is None or an
    existing directory (``what`` says what it should be)."""
    if value is None:
        return
    path = Path(value).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"{flag} {value}: no such directory ({what})")
    if not path.is_dir():
        raise ValueError(f"{flag} {value}: not a directory ({what})")


class DeprecatedAlias(argparse.Action):
    """Stores like the option it stands for (same ``dest``) and prints a one-line note that
    names the option to use instead (``use=``) to stderr."""

    def __init__(self, option_strings, dest, use: str, **kw):
        self.use = use
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        print(f"darl: note: {option_string} is deprecated; use {self.use}", file=sys.stderr)
        setattr(namespace, self.dest, values)
