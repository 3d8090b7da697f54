"""Every command's help says what each option does and what it defaults to."""

import argparse
from importlib.metadata import entry_points

import pytest

COMMANDS = sorted(entry_points(group="mocaplab.commands"), key=lambda e: e.name)


def parsers_of(command) -> list[argparse.ArgumentParser]:
    """The argument parsers a command builds (its subcommands' too), caught as it parses."""
    caught = []
    real = argparse.ArgumentParser.parse_args

    def catch(self, args=None, namespace=None):
        caught.append(self)
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = catch
    try:
        command.load()(["--help"])
    except SystemExit:
        pass
    finally:
        argparse.ArgumentParser.parse_args = real
    out = []
    for p in caught:
        out.append(p)
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                out += list(action.choices.values())
    return out


@pytest.mark.parametrize("command", COMMANDS, ids=[c.name for c in COMMANDS])
def test_every_option_has_help_with_its_default(command):
    parsers = parsers_of(command)
    assert parsers, f"{command.name} built no parser"
    for p in parsers:
        assert p.description and p.description[0].isupper(), f"{p.prog}: a description that begins a sentence"
        text = p.format_help()
        for action in p._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            name = action.option_strings[0] if action.option_strings else action.dest
            assert action.help, f"{p.prog} {name}: no help text"
            if action.option_strings and action.default not in (None, False, "", [], ()):
                shown = "default" in action.help or f"(default: {action.default})" in " ".join(text.split())
                assert shown, f"{p.prog} {name}: its default {action.default!r} is not in the help"


@pytest.mark.parametrize("command", COMMANDS, ids=[c.name for c in COMMANDS])
def test_no_help_names_a_source_file(command):
    """Issue 41, item 6: ``simulate --help`` sent its reader to simulators/faults.py; a help
    text says what it means, or names a document."""
    import re

    for p in parsers_of(command):
        text = p.format_help()
        assert not re.search(r"\b[\w/]+\.py\b", text), (command.name, text)
