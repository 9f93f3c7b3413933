"""The ``darl`` command line as a newcomer meets it: help on every command and option, the
version, one vocabulary, and no option that is parsed and then dropped.

Parser-level only: nothing here trains or plays an episode.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from darl import cli
from darl.cli import args as cli_args
from darl.cli import bench as cli_bench

#: options hidden from the help on purpose: deprecated spellings kept for old scripts
HIDDEN = {(("train", "stage2"), "--evader")}

#: every option defined on a parser that has sub-commands, with the proof that the
#: handlers read it (test_parent_options_are_read). A new parent-level option must be
#: added here, and read by every sub-command's handler.
PARENT_OPTIONS = {(("controller",), "--controller")}


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """``(path, parser)`` of ``parser`` and of every sub-parser below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _walk(child, (*path, name))


def _options(parser):
    return [
        a
        for a in parser._actions
        if a.option_strings and not isinstance(a, argparse._HelpAction | argparse._VersionAction)
    ]


def _has_subcommands(parser) -> bool:
    return any(isinstance(a, argparse._SubParsersAction) for a in parser._actions)


def _value(action, avoid, tmp_path: Path) -> tuple[list[str], object]:
    """Command-line words that give ``action`` a value other than ``avoid``, and the value the
    namespace should then hold."""
    if action.nargs == 0:
        return [], action.const
    if action.choices:
        pick = next(c for c in action.choices if c != avoid)
        return [str(pick)], pick
    for text in (str(tmp_path), "7", "0.5"):
        try:
            value = action.type(text) if action.type else text
        except (argparse.ArgumentTypeError, ValueError, TypeError):
            continue
        if value != avoid:
            return [text], [value] if action.nargs is None and _appends(action) else value
    raise AssertionError(f"no sentinel value for {action.option_strings or action.dest}")


def _appends(action) -> bool:
    return isinstance(action, argparse._AppendAction)


def _required_words(parser, tmp_path: Path) -> list[str]:
    """Words that satisfy ``parser``'s required options and positionals."""
    words: list[str] = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction | argparse._HelpAction):
            continue
        if a.option_strings and a.required:
            words += [a.option_strings[0], *_value(a, None, tmp_path)[0]]
        elif not a.option_strings:
            words += _value(a, None, tmp_path)[0]
    return words


@pytest.fixture(scope="module")
def parser():
    return cli.build_parser()


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"darl {version('darl')}"


def test_every_command_has_a_description_examples_and_help(parser):
    assert parser.description and "docs/spec.md" in parser.description
    assert parser.epilog and "examples:" in parser.epilog
    for path, p in _walk(parser):
        name = " ".join(("darl", *path))
        assert p.description, f"{name}: no description"
        assert p.epilog and p.epilog.startswith("examples:\n  darl"), f"{name}: no examples"
        p.format_help()  # renders
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    assert choice.help, f"{name} {choice.dest}: no help in the list"
                continue
            if isinstance(action, argparse._HelpAction | argparse._VersionAction):
                continue
            flag = action.option_strings[0] if action.option_strings else action.dest
            if (path, flag) in HIDDEN:
                assert action.help == argparse.SUPPRESS
                continue
            assert action.help and action.help != argparse.SUPPRESS, f"{name} {flag}: no help"
            default = action.default
            if action.option_strings and action.nargs != 0 and default not in (None, [], False):
                shown = p._get_formatter()._get_help_string(action)
                assert "default" in shown.lower(), f"{name} {flag}: the default is not shown"


def test_help_texts_cite_the_spec_in_the_tree(parser):
    for path, p in _walk(parser):
        text = p.format_help()
        assert not re.search(r"SPEC §|SPEC\.md", text), " ".join(path)  # not in a clone
        if "§" in text:
            assert "docs/spec.md §" in text, " ".join(path)


def test_parent_options_reach_every_subcommand(parser, tmp_path):
    """An option given before a sub-command (``darl controller --controller DIR calibrate``)
    is in the namespace the sub-command's handler gets, whether or not the sub-command
    defines the same option; and the list of such options is PARENT_OPTIONS."""
    found = set()
    for path, p in _walk(parser):
        if not _has_subcommands(p):
            continue
        for option in _options(p):
            flag = option.option_strings[0]
            found.add((path, flag))
            words, want = _value(option, option.default, tmp_path)
            for sub_path, leaf in _walk(p):
                if not sub_path or leaf.get_default("func") is None:
                    continue
                argv = [*path, flag, *words, *sub_path]
                argv += _required_words(leaf, tmp_path)
                ns = parser.parse_args(argv)
                assert getattr(ns, option.dest) == want, (argv, getattr(ns, option.dest))
    assert found == PARENT_OPTIONS, (
        "a parent-level option was added or removed: make sure every sub-command's handler "
        "reads it, then list it in PARENT_OPTIONS with a test that proves it"
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["controller", "--controller", "{missing}"],
        ["controller", "--controller", "{missing}", "calibrate"],
        ["controller", "calibrate", "--controller", "{missing}"],
        ["evaluate", "--controller", "{missing}", "--out", "{out}"],
        ["render", "--controller", "{missing}", "--out", "{out}"],
    ],
)
def test_parent_options_are_read(argv, tmp_path, capsys):
    """The handlers read --controller before any work: a missing directory is an error that
    names the flag and the directory (the shipped controller is not used instead)."""
    missing = tmp_path / "no_such_controller"
    argv = [w.format(missing=missing, out=tmp_path / "out") for w in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"--controller {missing}: no such directory" in err
    assert not (tmp_path / "out").exists()


def test_calibrate_takes_controller_before_or_after(parser):
    ns = parser.parse_args(["controller", "--controller", "strong", "calibrate"])
    assert (ns.controller, ns.func.__name__) == ("strong", "_calibrate")
    ns = parser.parse_args(["controller", "calibrate", "--controller", "strong"])
    assert ns.controller == "strong"
    assert parser.parse_args(["controller", "calibrate"]).controller is None


def test_reproduce_needs_a_preset_and_says_what_each_costs(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["reproduce", "--out", "x"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "required: --preset" in err
    for name, words in [
        ("smoke", "a few minutes"),
        ("quick", "about 45 minutes per seed"),
        ("paper", "the paper's full scale"),
        ("paper-nstep", "paper with quick's evader settings"),
    ]:
        assert re.search(rf"^  {re.escape(name)} +{re.escape(words)}", err, re.M), name
    assert "GPU" in err


def test_stage1_option_and_its_deprecated_spelling(parser, capsys):
    base = ["train", "stage2", "--method", "darl", "--out", "o"]
    ns = parser.parse_args([*base, "--stage1", "runs/s1"])
    assert ns.stage1 == Path("runs/s1") and ns.method == "darl"
    assert capsys.readouterr().err == ""
    ns = parser.parse_args([*base, "--evader", "runs/s1"])
    assert ns.stage1 == Path("runs/s1") and not hasattr(ns, "evader")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--evader is deprecated; use --stage1" in err
    (stage2,) = (p for path, p in _walk(parser) if path == ("train", "stage2"))
    text = stage2.format_help()
    assert "--stage1 RUN" in text and "--evader" not in text


def test_method_names_are_upper_case_and_any_case_is_accepted(parser):
    lower = {m.lower() for m in cli_args.STAGE2_METHODS}
    for path, p in _walk(parser):
        for a in _options(p):
            assert not lower & set(a.choices or ()), (path, a.option_strings)
    assert parser.parse_args(["bench", "train", "--method", "nSa"]).method == "NSA"
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "train", "--method", "bogus"])
    text = " ".join(p.format_help() for _, p in _walk(parser))
    assert "{SA,MA,DARL,NSA}" in text and "EVADE,BE,SA,MA,DARL,NSA" in text


def test_seeds_help_says_number_of_seeds(parser):
    seen = 0
    for path, p in _walk(parser):
        for a in _options(p):
            if "--seeds" in a.option_strings:
                seen += 1
                assert re.search(r"numbers? of seeds", a.help), path
    assert seen == 5  # train stage1 / stage2 / controller, reproduce, bench train


def test_adversaries_help_documents_every_form(parser):
    from darl.cli.render import ADVERSARY_SPECS

    helps = [
        a.help for _, p in _walk(parser) for a in _options(p) if "--adversaries" in a.option_strings
    ]
    assert len(helps) == 3  # evaluate, render, steady
    for text in helps:
        for form in (*ADVERSARY_SPECS, ",det", ",N=S", ",c=strong", "@F", ",R=W"):
            assert form in text, form
        for form in ("RUN_DIR#k", "module:callable", "lqr-experts,R=1000", "experts,c=strong"):
            assert form in text, form


def test_names_kept_here_match_the_modules():
    from darl.agents.controller import NAMED_CONTROLLERS
    from darl.agents.networks import MATMUL_DTYPES
    from darl.bench.learner import TORCH_DEVICES
    from darl.bench.train import DEFAULT_CAPACITY
    from darl.runfmt.config import METHODS
    from darl.runfmt.sections import PRESETS

    assert cli_args.CONTROLLER_NAMES == tuple(NAMED_CONTROLLERS)
    assert set(cli_args.PRESETS) == set(PRESETS)
    assert cli_args.STAGE2_METHODS == tuple(m.upper() for m in METHODS)
    assert cli_bench.MATMUL_DTYPES == MATMUL_DTYPES
    assert cli_bench.TORCH_DEVICES == TORCH_DEVICES
    assert cli_bench.DEFAULT_CAPACITY == DEFAULT_CAPACITY


def test_help_does_not_import_jax():
    code = (
        "import sys; from darl.cli import build_parser; build_parser(); print('jax' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
